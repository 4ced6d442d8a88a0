"""Reading recordings needs mcap/numpy only: ``hisrig.io`` does not import python-can."""

from __future__ import annotations

import subprocess
import sys


def test_hisrig_io_imports_without_python_can():
    code = (
        "import sys; sys.modules['can'] = None\n"  # importing python-can would now fail
        "import hisrig.io, hisrig.io.frames, hisrig.io.dbc, hisrig.io.mcapfile, hisrig.io.convert\n"
        "assert 'can' in sys.modules and sys.modules['can'] is None\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
