"""RecordingSession's writer choice: the process writer by default, the thread writer on request or as
the fallback when the child cannot start; ``hisrig record --writer``."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hisrig.cli import main
from hisrig.drivers.session import RecordingSession
from hisrig.errors import RecordingError
from hisrig.io import open_recording
from hisrig.io.mcap_process import McapProcessWriter
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.model.params import load_rig

pytestmark = pytest.mark.timeout(180)
RIG = load_rig()


def _record(bus: Any, path: Path, **kw: Any) -> tuple[Any, Any]:
    with RecordingSession(bus, path, rig=RIG, clock="bus", **kw) as session:
        session.add_event("mark", timestamp_s=0.01)
        session.record_for(0.3)
        writer = session.writer
    assert session.summary is not None
    return writer, session.summary


def test_the_process_writer_is_the_default_and_records_as_the_thread_writer(
    make_toy_bus: Callable[..., Any], tmp_path: Path
) -> None:
    proc, s_proc = _record(make_toy_bus(seed=3), tmp_path / "p.mcap")
    thread, s_thread = _record(make_toy_bus(seed=3), tmp_path / "t.mcap", writer="thread")
    assert isinstance(proc, McapProcessWriter) and isinstance(thread, McapCanWriter)
    assert s_proc.writer["frames"] == s_proc.frames_rx + s_proc.frames_tx > 0
    assert s_proc.writer["dropped_queue"] == 0 and s_proc.paths == (tmp_path / "p.mcap",)
    assert s_thread.frames_rx == s_proc.frames_rx and s_thread.writer["frames"] == s_proc.writer["frames"]
    with open_recording(tmp_path / "p.mcap") as a, open_recording(tmp_path / "t.mcap") as b:
        assert len(a.frames) == s_proc.writer["frames"]
        assert [e["name"] for e in a.events] == [e["name"] for e in b.events]
        assert a.metadata["run"]["test"] == b.metadata["run"]["test"]
        for d in (0, 1):  # virtual time: the same frames (rx and tx interleave by batch)
            fa, fb = a.frames[a.frames["direction"] == d], b.frames[b.frames["direction"] == d]
            np.testing.assert_array_equal(np.sort(fa["timestamp_ns"]), np.sort(fb["timestamp_ns"]))


def test_a_child_that_cannot_start_falls_back_to_the_thread_writer(
    make_toy_bus: Callable[..., Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise RecordingError("cannot start the writer process: no forkserver here")

    monkeypatch.setattr(McapProcessWriter, "__init__", refuse)
    with caplog.at_level(logging.WARNING, logger="hisrig.drivers.session"):
        writer, summary = _record(make_toy_bus(), tmp_path / "f.mcap")
    assert isinstance(writer, McapCanWriter) and summary.writer["frames"] > 0
    assert "writer thread instead" in caplog.text and "no forkserver" in caplog.text
    with pytest.raises(ValueError, match="writer"):
        RecordingSession(make_toy_bus(), tmp_path / "x.mcap", rig=RIG, writer="disk")  # type: ignore[arg-type]


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_record_cli_writer_option(tmp_path: Path, capsys: pytest.CaptureFixture[str], writer: str) -> None:
    out = tmp_path / f"{writer}.mcap"
    argv = ["record", "--simulated", "--duration", "0.3", "--out", str(out), "--writer", writer, "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["dropped"] == 0 and doc["frames"] > 0
    with open_recording(out) as rec:
        assert len(rec.frames) == doc["frames"]
        pid = rec.metadata["hisrig"]["pid"]
    import os

    assert (pid == str(os.getpid())) == (writer == "thread")  # the process writer's child wrote it
