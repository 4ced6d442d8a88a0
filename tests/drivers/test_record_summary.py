"""The live summary of ``hisrig record`` on the wall clock: the line from known counters, its
pacing, and the CLI on python-can's virtual bus with a terminal and without one."""

from __future__ import annotations

import io
import re
import sys
import uuid
from pathlib import Path
from typing import Any

import pytest
from _cli_doubles import FakeStream, oil_frames_on_virtual_bus

from hisrig.cli import main
from hisrig.cli._progress import Progress
from hisrig.cli.record_summary import LiveSummary, summary_line
from hisrig.drivers.session import LiveCounts

pytestmark = pytest.mark.timeout(120)
pytest.importorskip("tqdm")
LINE = re.compile(r"record passive  \d+\.\d/2\.0 s \| (\d+|-) frames/s \| load (\d+\.\d|-) % \| lost \d+")


def _counts(rx: int, bits: float, **kw: Any) -> LiveCounts:
    return LiveCounts(frames_rx=rx, frames_tx=kw.pop("tx", 0), bus_bits=bits, dropped=kw.pop("dropped", 0),
                      error_frames=kw.pop("error_frames", 0), **kw)


def test_the_line_from_known_counters() -> None:
    prev = _counts(1000, 100_000.0)
    # 1000 frames and 250 kbit of bus time in 0.5 s on a 1 Mbit/s bus: 2000 frames/s, 50 % load
    now = _counts(2000, 350_000.0, dropped=3, error_frames=2, actuator="running", servo="holding")
    line = summary_line("record sine", now, prev, elapsed_s=12.34, total_s=60.0, interval_s=0.5, bitrate=1e6)
    assert line == ("record sine  12.3/60.0 s | 2000 frames/s | load 50.0 % | lost 3 (2 error frames)"
                    " | actuator running (servo holding), fault none")
    passive = summary_line("record passive", _counts(10, 500.0), _counts(0, 0.0), elapsed_s=3.0, total_s=2.0,
                           interval_s=0.0, bitrate=5e5)
    assert passive == "record passive  2.0/2.0 s | - frames/s | load - % | lost 0"
    faulted = summary_line("record sine", _counts(5, 0.0, actuator="stopped", fault="following error"),
                           _counts(5, 0.0), elapsed_s=1.0, total_s=2.0, interval_s=1.0, bitrate=5e5)
    assert faulted.endswith("| 0 frames/s | load 0.0 % | lost 0 | actuator stopped, fault following error")


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_about_twice_a_second_and_always_the_last_report() -> None:
    tty = FakeStream(True)
    clock = FakeClock()
    reads: list[int] = []

    def read() -> LiveCounts:
        reads.append(1)
        return _counts(100 * len(reads), 0.0)

    summary = LiveSummary(read, Progress(10.0, desc="record passive", unit="s", stream=tty, bar_format="{desc}"),
                          desc="record passive", bitrate=5e5, clock=clock)
    summary(0.0, 10.0)  # the first snapshot: no line yet
    assert summary.lines == 0 and len(reads) == 1
    for _ in range(3):  # 1/8 s apart: nothing read
        clock.t += 0.125
        summary(1.0, 10.0)
    assert summary.lines == 0 and len(reads) == 1
    clock.t += 0.125
    summary(1.5, 10.0)  # 0.5 s after the snapshot
    assert summary.lines == 1 and "record passive  1.5/10.0 s | 200 frames/s" in tty.getvalue()
    clock.t += 0.01
    summary(10.0, 10.0)  # the end always shows
    assert summary.lines == 2 and "10.0/10.0 s | 10000 frames/s" in tty.getvalue()
    summary.close()
    off = LiveSummary(read, Progress(10.0, desc="x", unit="s", stream=FakeStream(False), bar_format="{desc}"),
                      desc="x", bitrate=5e5, clock=clock)
    n = len(reads)
    off(0.0, 10.0)
    off(10.0, 10.0)
    assert off.lines == 0 and len(reads) == n  # not on a terminal: nothing read, nothing shown


def _record_on_virtual_bus(tmp_path: Path, stderr: io.StringIO) -> tuple[int, str]:
    channel = f"summary-{uuid.uuid4().hex}"
    old = sys.stderr
    sys.stderr = stderr
    try:
        with oil_frames_on_virtual_bus(channel):
            rc = main(["record", "-i", "virtual", "-c", channel, "--duration", "2", "--out", str(tmp_path / "p.mcap")])
    finally:
        sys.stderr = old
    return rc, stderr.getvalue()


def test_record_on_a_terminal_shows_the_summary_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _record_on_virtual_bus(tmp_path, FakeStream(True))
    assert rc == 0, err
    lines = [m.group(0) for m in LINE.finditer(err)]
    assert lines, err  # the last report (2.0/2.0 s) always shows, however slow the machine
    assert any("2.0/2.0 s" in x for x in lines)
    assert "recorded" in capsys.readouterr().out  # the final report stays


def test_record_off_a_terminal_prints_no_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, err = _record_on_virtual_bus(tmp_path, FakeStream(False))
    assert rc == 0, err
    assert "frames/s" not in err and "\r" not in err
    assert "recorded" in capsys.readouterr().out
