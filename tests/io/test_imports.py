"""Reading recordings needs mcap/numpy only: ``hisrig.io`` does not import python-can."""

from __future__ import annotations

import subprocess
import sys


def test_reading_an_mcap_recording_needs_no_python_can(tmp_path, make_messages):
    """Frames, metadata and events need only numpy + mcap (DBC decoding needs cantools, which
    itself imports python-can)."""
    from hisrig.io.mcap_writer import McapCanWriter

    path = tmp_path / "r.mcap"
    with McapCanWriter(path) as w:
        for m in make_messages(20):
            w.on_message_received(m)
    code = (
        "import sys; sys.modules['can'] = None\n"
        "from hisrig.io import open_recording\n"
        f"rec = open_recording({str(path)!r})\n"
        "assert len(rec.frames) == 100 and rec.channel_names == ['rig0'] and 'hisrig' in rec.metadata\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_hisrig_io_imports_without_python_can():
    code = (
        "import sys; sys.modules['can'] = None\n"  # importing python-can would now fail
        "import hisrig.io, hisrig.io.frames, hisrig.io.dbc, hisrig.io.mcapfile, hisrig.io.convert\n"
        "assert 'can' in sys.modules and sys.modules['can'] is None\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
