"""``hisrig record`` killed with SIGKILL loses at most one flush period (1 s) of recorded time,
in virtual time (the simulated rig runs as fast as the recorder reads) and in ``--realtime``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from hisrig.errors import HisrigWarning
from hisrig.io import open_recording
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.mcapfile import ChunkInfo, McapScan, recover_mcap

# the recorder, with the simulated bus reporting the bus time of what it delivered: the test
# kills in a state (10 s recorded), not after a guessed delay, and knows the bus time at the kill
RECORD = textwrap.dedent(
    """
    import os, sys
    from hisrig.drivers.simbus import SimulatedRigBus
    from hisrig.cli import main

    fd = os.open(sys.argv[1], os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    recv = SimulatedRigBus.recv
    n = [0]

    def reporting_recv(self, timeout=None):
        m = recv(self, timeout)
        if m is not None:
            n[0] += 1
            if n[0] % 20 == 0:
                os.write(fd, b"%.6f\\n" % m.timestamp)
        return m

    SimulatedRigBus.recv = reporting_recv
    sys.exit(main(sys.argv[2:]))
    """
)


def _last_reported(report: Path) -> float | None:
    try:
        lines = report.read_bytes().split(b"\n")
    except FileNotFoundError:
        return None
    for line in reversed(lines):
        try:
            return float(line)
        except ValueError:
            continue
    return None


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
@pytest.mark.parametrize(
    ("clock", "writer"),
    [("virtual", "process"), ("virtual", "thread"), ("realtime", "process")],
)
def test_sigkill_loses_at_most_one_second_of_record_time(tmp_path, clock, writer):
    out = tmp_path / "killed.mcap"
    report = tmp_path / "bus_time.txt"
    script = tmp_path / "record.py"
    script.write_text(RECORD)
    args = ["record", "--simulated", "--out", str(out), "--no-progress", "--writer", writer]
    if clock == "realtime":
        # passive: on a loaded machine the point here is the writer, not the actuator's heartbeat
        args += ["--realtime", "--duration", "600"]
    else:
        args += ["--test", "random", "--duration", "3000"]
    proc = subprocess.Popen([sys.executable, str(script), str(report), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 600  # ends a hang only: the test waits for a state
        while (_last_reported(report) or 0.0) < 10.0:
            if proc.poll() is not None:
                pytest.fail(f"the recorder ended early: {proc.stderr.read().decode()}")  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the recorder never reached 10 s of bus time"
            time.sleep(0.01)
        # the whole process group: the writer process too (alone, it would finish the file)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=60)
        proc.communicate()
    t_kill = _last_reported(report)
    assert t_kill is not None
    t_kill += 0.02  # at most 20 frames (4 ms at the rig's rate) after the last report
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with open_recording(out) as rec:
            fr = rec.frames
            losses = rec.losses
    assert losses["file_damage"]["truncated"] and not losses["file_damage"]["complete"]  # really killed
    rx = fr[fr["direction"] == 0]
    assert len(rx) > 0, "nothing readable in the killed recording"
    t_last = rx["timestamp_ns"].max() / 1e9
    assert t_kill - t_last <= 1.0, f"{t_kill - t_last:.3f} s of record time lost ({clock}, {writer})"
    # the frames kept are a prefix: no gap inside (the sensors' alive counters run on)
    assert losses["dropped"] == 0, losses
    rep = recover_mcap(out, tmp_path / "fixed.mcap")
    with pytest.warns(HisrigWarning, match="recovered from the damaged recording"), \
            open_recording(tmp_path / "fixed.mcap") as fixed:
        np.testing.assert_array_equal(fixed.frames, fr)
    assert rep.messages > 0


def test_chunks_follow_the_data_clock(tmp_path, make_messages):
    """Frames much faster than the wall clock (virtual time, a replay) still close a chunk every
    half flush period of their own time: a crash loses less than a period of data."""
    msgs = make_messages(10_000)  # 10 s of frame time at the rig's rate, written in less wall time
    path = tmp_path / "fast.mcap"
    with McapCanWriter(path, flush_period_s=1.0) as w:
        for m in msgs:
            w.on_message_received(m)
    scan = McapScan.open(path)
    try:
        spans = [(b.end_ns - b.start_ns) / 1e9 for b in scan.blocks if isinstance(b, ChunkInfo) and b.end_ns]
    finally:
        scan.close()
    # at most half a period, plus the one /can/frames message (256 frames: 51 ms) that crosses it
    assert len(spans) >= 10 and max(spans) <= 0.5 + 0.052, spans
