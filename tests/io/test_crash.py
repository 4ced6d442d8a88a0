"""A recorder killed with SIGKILL loses at most the last flush period (~1 s)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest

from hisrig.errors import HisrigWarning
from hisrig.io import open_recording

CHILD = textwrap.dedent(
    """
    import sys, time, can
    from hisrig.io.mcap_writer import McapCanWriter
    w = McapCanWriter(sys.argv[1], flush_period_s=float(sys.argv[2]))
    print("ready", flush=True)
    rate = 2000.0
    t0 = time.perf_counter()
    k = 0
    while True:
        m = can.Message(timestamp=time.time(), arbitration_id=0x100, is_extended_id=False,
                        data=k.to_bytes(8, "little"))
        w.on_message_received(m)
        k += 1
        if k % 20 == 0:
            delay = t0 + k / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    """
)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
@pytest.mark.parametrize("flush_period_s", [1.0])
def test_sigkill_loses_at_most_one_flush_period(tmp_path, flush_period_s):
    path = tmp_path / "killed.mcap"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(path), str(flush_period_s)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(3.2)
        t_kill = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with open_recording(path) as rec:
            fr = rec.frames
    assert any(issubclass(w.category, HisrigWarning) for w in caught)
    assert len(fr) > 0, "nothing recovered from the killed recorder"
    counters = fr["data"][:, :8].copy().view("<u8").ravel()
    np.testing.assert_array_equal(counters, np.arange(len(fr)))  # a gap-free prefix
    t_last = fr["timestamp_ns"][-1] / 1e9
    # everything but at most the last flush period (+ scheduling margin) is in the file
    assert t_kill - t_last < flush_period_s + 0.35, (t_kill - t_last, len(fr))
    assert len(fr) > 2000 * (3.2 - flush_period_s - 0.5)
