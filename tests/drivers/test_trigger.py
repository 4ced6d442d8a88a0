"""Triggered recording: conditions, pre/post-trigger windows (lossless), re-trigger, manual, session, CLI."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.session import RecordingSession
from hisrig.drivers.trigger import SignalCondition, TriggerConfig, TriggeredRecorder, parse_condition
from hisrig.io import open_recording
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.model.params import load_rig

pytestmark = pytest.mark.timeout(120)
RIG = load_rig("uts-half-car")
CODEC = FrameCodec()
BODY_DISP = CODEC.layout("RIG_BODY_DISP").frame_id


# ---------------------------------------------------------------------------------- conditions
def test_parse_condition_units_and_errors() -> None:
    c = parse_condition("body_disp_left > 5 mm", CODEC)
    assert (c.signal, c.op, c.threshold) == ("body_disp_left", ">", pytest.approx(0.005))
    assert parse_condition("pressure_left_top falling 15 bar", CODEC).threshold == pytest.approx(15e5)
    assert parse_condition("body_acc_left>=0.5g", CODEC).threshold == pytest.approx(0.5 * 9.80665)
    assert parse_condition("actuator_force <= -2e3", CODEC).threshold == -2000.0
    with pytest.raises(ValueError, match="expected 'SIGNAL OP VALUE"):
        parse_condition("body_disp_left above 5 mm")
    with pytest.raises(ValueError, match="unknown unit 'furlong'"):
        parse_condition("body_disp_left > 5 furlong")
    with pytest.raises(ValueError, match="not a signal of the DBC"):
        parse_condition("body_displacement > 5 mm", CODEC)
    with pytest.raises(ValueError, match="not a unit of body_disp_left"):
        parse_condition("body_disp_left > 5 bar", CODEC)
    with pytest.raises(ValueError, match="pre_s"):
        TriggerConfig(pre_s=-1.0)
    with pytest.raises(ValueError, match="max_windows"):
        TriggerConfig(max_windows=0)


def test_condition_edges() -> None:
    level = SignalCondition("x", ">", 1.0)
    edge = SignalCondition("x", "rising", 1.0)
    assert level.holds(2.0) and not level.holds(1.0) and not level.edge_only
    assert edge.holds(2.0) and edge.edge_only
    assert SignalCondition("x", "falling", 1.0).holds(0.5)
    with pytest.raises(ValueError, match="op="):
        SignalCondition("x", "==", 1.0)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- windows
def _bus_frames(make_toy_bus: Callable[..., Any], n: int, seed: int = 0) -> list[can.Message]:
    bus = make_toy_bus(seed=seed)
    out = []
    while len(out) < n:
        m = bus.recv(timeout=1.0)
        assert m is not None
        out.append(m)
    return out


def _body_disp(msgs: list[can.Message]) -> tuple[np.ndarray, np.ndarray]:
    t, v = [], []
    for m in msgs:
        if m.arbitration_id == BODY_DISP:
            t.append(m.timestamp)
            v.append(float(CODEC.decode_signals(m)["body_disp_left"]))  # type: ignore[index]
    return np.array(t), np.array(v)


def _record(tmp_path: Path, msgs: list[can.Message], config: TriggerConfig, name: str = "t.mcap") -> Any:
    path = tmp_path / name
    with McapCanWriter(path, rig=RIG) as writer:
        trig = TriggeredRecorder(writer, config, CODEC)
        for m in msgs:
            trig.on_message_received(m)
        stats = trig.close()
    return open_recording(path), stats


def _expected(msgs: list[can.Message], windows: list[tuple[float, float]]) -> list[tuple[int, int]]:
    return sorted(
        (round(m.timestamp * 1e9), m.arbitration_id) for m in msgs if any(lo <= m.timestamp <= hi for lo, hi in windows)
    )


def _trigger_events(rec: Any) -> list[dict[str, Any]]:
    return [e for e in rec.events if e["name"] == "trigger_start"]


def _recorded(rec: Any) -> list[tuple[int, int]]:
    fr = rec.frames
    return sorted(zip(fr["timestamp_ns"].tolist(), fr["arbitration_id"].tolist(), strict=True))


def test_start_stop_windows_are_lossless_and_rearm(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    msgs = _bus_frames(make_toy_bus, 8000)  # ~1 s of the toy rig: body_disp_left = 1 mm sin(2 pi 3 t)
    t, v = _body_disp(msgs)
    thr_on, thr_off = 0.8e-3, -0.8e-3
    pre, post = 0.05, 0.02
    # independent reference: crossings of the decoded signal
    windows, state, k = [], "armed", 0
    start = 0.0
    for i in range(1, len(t)):
        if state == "armed" and v[i - 1] <= thr_on < v[i]:
            start, state = t[i], "active"
        elif state == "active" and v[i - 1] >= thr_off > v[i]:
            windows.append((start - pre, t[i] + post))
            state, k = "armed", k + 1
            if k == 2:
                break
    assert len(windows) == 2
    config = TriggerConfig(
        start=f"body_disp_left rising {thr_on * 1e3} mm",
        stop=f"body_disp_left falling {thr_off * 1e3} mm",
        pre_s=pre,
        post_s=post,
        max_windows=2,
    )
    rec, stats = _record(tmp_path, msgs, config)
    assert _recorded(rec) == _expected(msgs, windows)  # every frame of both windows, nothing else
    assert rec.losses["alive_counter_missed"] == {}  # the gap between windows is not a loss
    assert stats["state"] == "done" and len(stats["windows"]) == 2 and stats["buffer_overflow"] == 0
    assert stats["frames_written"] + stats["frames_discarded"] == len(msgs)
    names = [e["name"] for e in rec.events]
    assert names == ["segment_start", "trigger_start", "trigger_stop", "trigger_window"] * 2
    assert [e["timestamp_s"] for e in rec.events if e["name"] == "segment_start"] == [
        pytest.approx(w[0], abs=2e-3) for w in windows
    ]
    first = _trigger_events(rec)[0]
    assert first["data"]["signal"] == "body_disp_left" and first["data"]["value"] > thr_on
    assert first["timestamp_s"] == pytest.approx(windows[0][0] + pre)
    assert rec.metadata["trigger"]["start_signal"] == "body_disp_left"
    assert rec.metadata["trigger"]["pre_s"] == repr(pre)
    assert len(json.loads(rec.metadata["trigger.summary"]["windows"])) == 2


def test_start_without_stop_keeps_post_time_and_retriggers(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    msgs = _bus_frames(make_toy_bus, 4000)
    t, v = _body_disp(msgs)
    thr = 0.9e-3
    crossings = [t[i] for i in range(1, len(t)) if v[i - 1] <= thr < v[i]]
    assert len(crossings) >= 1
    pre = 0.03
    # post time longer than the 3 Hz period: later crossings re-trigger the same window
    rec, stats = _record(tmp_path, msgs, TriggerConfig(start=f"body_disp_left rising {thr}", pre_s=pre, post_s=0.4))
    windows, lo, hi = [], None, None
    for c in crossings:
        if hi is not None and c <= hi:
            hi = c + 0.4
            continue
        if lo is not None:
            windows.append((lo, hi))
        lo, hi = c - pre, c + 0.4
    windows.append((lo, hi))
    assert _recorded(rec) == _expected(msgs, windows)
    assert len(stats["windows"]) == len(windows) and stats["windows"][0]["retriggers"] >= 1


def test_manual_trigger_single_shot_and_stop_only(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    msgs = _bus_frames(make_toy_bus, 3000)
    path = tmp_path / "m.mcap"
    with McapCanWriter(path, rig=RIG) as writer:
        trig = TriggeredRecorder(writer, TriggerConfig(pre_s=0.02, post_s=0.05, max_windows=1), CODEC)
        t_manual = msgs[1500].timestamp
        for i, m in enumerate(msgs):
            trig.on_message_received(m)
            if i == 1500:
                assert trig.trigger(reason="operator", note="bump")
        assert trig.state == "done" and not trig.trigger()
        trig.close()
    rec = open_recording(path)
    assert _recorded(rec) == _expected(msgs, [(t_manual - 0.02, t_manual + 0.05)])
    first = _trigger_events(rec)[0]
    assert first["data"]["reason"] == "operator" and first["data"]["note"] == "bump"

    # stop only: open from the first frame, closed post_s after the stop condition, then done
    t, v = _body_disp(msgs)
    i_stop = next(i for i in range(1, len(t)) if v[i - 1] >= -0.5e-3 > v[i])
    rec, stats = _record(
        tmp_path, msgs, TriggerConfig(stop="body_disp_left falling -0.5 mm", post_s=0.01), name="s.mcap"
    )
    assert _recorded(rec) == _expected(msgs, [(msgs[0].timestamp, t[i_stop] + 0.01)])
    assert stats["state"] == "done"


def test_ring_buffer_cap_counts_what_it_gave_up(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    msgs = _bus_frames(make_toy_bus, 2000)
    rec, stats = _record(
        tmp_path,
        msgs,
        TriggerConfig(start="body_disp_left rising 0.5 mm", pre_s=1.0, post_s=0.01, max_buffer_frames=50),
    )
    assert stats["buffer_overflow"] > 0
    first = _trigger_events(rec)[0]
    assert first["name"] == "trigger_start" and first["data"]["buffered_frames"] == 50
    assert stats["frames_written"] + stats["frames_discarded"] == len(msgs)


# ---------------------------------------------------------------------------------- session and CLI
def test_session_trigger_on_simulated_rig(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    out = tmp_path / "trig.mcap"
    config = TriggerConfig(start="body_disp_left > 0.9 mm", pre_s=0.02, post_s=0.03)
    with RecordingSession(make_toy_bus(), out, rig=RIG, clock="bus", trigger=config) as session:
        session.record_for(0.5)
        assert session.trigger(reason="manual")  # a manual window on top
        session.record_for(0.1)
    summary = session.summary
    assert summary is not None and summary.trigger is not None
    doc = summary.to_dict()
    assert doc["trigger"]["starts"] >= 2 and doc["trigger"]["manual_triggers"] == 1
    rec = open_recording(out)
    assert len(rec.frames) == doc["trigger"]["frames_written"] < summary.frames_rx
    assert rec.losses["alive_counter_missed"] == {}
    assert {"trigger_start", "trigger_window"} <= {e["name"] for e in rec.events}
    assert rec.metadata["trigger"]["start"] == "body_disp_left > 0.9 mm"
    sig = rec.signals()
    assert sig["body_disp_left"].max() > 0.9e-3


def test_session_without_trigger_manual_is_a_marker(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    out = tmp_path / "plain.mcap"
    with RecordingSession(make_toy_bus(), out, rig=RIG, clock="bus") as session:
        session.record_for(0.05)
        assert not session.trigger(reason="x")
        assert session.trigger_stats is None
    assert "marker" in [e["name"] for e in open_recording(out).events]


def test_record_cli_trigger_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hisrig.cli import main

    out = tmp_path / "cli.mcap"
    rc = main(
        [
            "record",
            "--simulated",
            "--out",
            str(out),
            "--test",
            "free-decay",
            "--duration",
            "1.0",
            "--trigger-start",
            "body_disp_left rising 1 mm",
            "--pre-trigger",
            "0.1",
            "--post-trigger",
            "0.2",
            "--trigger-count",
            "1",
            "--no-progress",
            "--json",
        ]
    )
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    trig = doc["trigger"]
    assert trig["state"] == "done" and len(trig["windows"]) == 1  # the pulse lifts the body past 1 mm once
    w = trig["windows"][0]
    assert math.isclose(w["trigger_s"] - w["start_s"], 0.1, abs_tol=0.002)
    assert math.isclose(w["end_s"] - w["trigger_s"], 0.2, abs_tol=1e-9)
    rec = open_recording(out)
    assert len(rec.frames) == trig["frames_written"] == w["frames"]
    assert rec.info()["duration_s"] == pytest.approx(0.3, abs=0.003)
    assert rec.metadata["trigger"]["max_windows"] == "1"
    assert rec.losses["dropped"] == 0
    sig = rec.signals()
    assert sig["body_disp_left"].max() > 1e-3
    assert {"actuator_enabled", "pulse", "actuator_disabled"} <= {e["name"] for e in rec.events}  # steps: always
    assert main(["record", "--simulated", "--out", str(tmp_path / "x.mcap"), "--pre-trigger", "0.1"]) == 1
    assert "needs --trigger-start" in capsys.readouterr().err
    bad = ["record", "--simulated", "--out", str(tmp_path / "y.mcap"), "--trigger-start", "body_disp_left > 5 bar"]
    assert main(bad) == 1
    assert "not a unit of body_disp_left" in capsys.readouterr().err
    assert not (tmp_path / "y.mcap").exists()  # refused before the bus and the file were opened
    assert main(["record", "--simulated", "--out", str(tmp_path / "z.mcap"), "--rt-priority", "1"]) == 1
    assert "--rt-priority 1: must lie in 2..99" in capsys.readouterr().err


def test_sigusr2_fires_a_manual_trigger() -> None:
    import os
    import signal

    from hisrig.cli.record import _trigger_on_sigusr2

    class Fake:
        def __init__(self) -> None:
            self.calls: list[dict[str, Any]] = []

        def trigger(self, **kw: Any) -> bool:
            self.calls.append(kw)
            return True

    fake = Fake()
    before = signal.getsignal(signal.SIGUSR2)
    with _trigger_on_sigusr2(fake, True):
        os.kill(os.getpid(), signal.SIGUSR2)
    assert fake.calls == [{"reason": "manual", "source": "SIGUSR2"}]
    assert signal.getsignal(signal.SIGUSR2) == before
    with _trigger_on_sigusr2(fake, False):  # not a triggered recording: the handler stays
        assert signal.getsignal(signal.SIGUSR2) == before
