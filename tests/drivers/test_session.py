"""RecordingSession: bus -> writer glue, tx logging, events, metadata, determinism, safe exit."""

from __future__ import annotations

import importlib.util
import json
import signal
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import can
import numpy as np
import pytest

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.drivers.programs import free_decay_program, sine_program
from hisrig.drivers.session import RecordingSession, terminate_on_sigterm
from hisrig.errors import DriverError
from hisrig.frames import ActuatorCommand
from hisrig.model.params import load_rig

pytestmark = pytest.mark.timeout(120)
RIG = load_rig("uts-half-car")
CODEC = FrameCodec()


class WriterDouble:
    """In-memory stand-in with McapCanWriter's listener/user API."""

    instances: ClassVar[list[WriterDouble]] = []

    def __init__(self, path: Path, **kwargs: Any) -> None:
        self.path = Path(path)
        self.kwargs = kwargs
        self.rx: list[can.Message] = []
        self.tx: list[can.Message] = []
        self.events: list[tuple[str, float, dict[str, Any]]] = []
        self.metadata: dict[str, dict[str, str]] = {k: dict(v) for k, v in kwargs["metadata"].items()}
        self.stopped = False
        WriterDouble.instances.append(self)

    def on_message_received(self, msg: can.Message) -> None:
        assert not self.stopped
        self.rx.append(msg)

    def on_message_sent(self, msg: can.Message) -> None:
        assert not self.stopped
        self.tx.append(msg)

    def add_event(self, name: str, timestamp_s: float, **data: Any) -> None:
        self.events.append((name, timestamp_s, data))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self.metadata[name] = dict(data)

    def on_error(self, exc: Exception) -> None:
        raise AssertionError(exc)

    @property
    def stats(self) -> dict[str, Any]:
        return {"frames": len(self.rx) + len(self.tx), "dropped_queue": 0, "queued": 0}

    @property
    def paths(self) -> list[Path]:
        return [self.path]

    def stop(self) -> None:
        self.stopped = True


def _session(bus: Any, tmp_path: Path, **kw: Any) -> RecordingSession:
    kw.setdefault("clock", "bus")
    return RecordingSession(bus, tmp_path / "run.mcap", rig=RIG, writer_factory=WriterDouble, **kw)


def _tx_commands(writer: WriterDouble) -> list[ActuatorCommand]:
    out = [CODEC.decode(m) for m in writer.tx]
    assert all(isinstance(c, ActuatorCommand) for c in out)
    return out  # type: ignore[return-value]


def test_bus_clock_session_records_rx_tx_events_metadata(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    bus = make_toy_bus()
    program = sine_program(0.002, 2.0, 1.0, ramp_s=0.25, settle_s=0.25)
    with _session(
        bus,
        tmp_path,
        operator="alice",
        metadata={"specimen": "A1"},
        writer_options={"max_bytes": 1_000_000, "max_duration_s": 60.0},
        flush_period_s=0.5,
    ) as session:
        session.run_program(program, tail_s=0.1)
        marker = session.add_event("marker", note="hello")
    w = WriterDouble.instances[-1]
    assert w.stopped
    # pass-through of the writer options, rig, DBC and loss window
    assert w.kwargs["max_bytes"] == 1_000_000 and w.kwargs["max_duration_s"] == 60.0
    assert w.kwargs["flush_period_s"] == 0.5 and w.kwargs["rig"] is RIG
    assert Path(w.kwargs["dbc"]).name == "uts-half-car.dbc"
    run = w.metadata["run"]
    for key in (
        "test", "parameters", "operator", "rig", "mass_configuration", "mean_pressure_pa",
        "hisrig_version", "host", "start_time",
    ):  # fmt: skip
        assert run[key] != "" or key == "test", key
    assert run["operator"] == "alice" and run["rig"] == "uts-half-car"
    assert float(run["mean_pressure_pa"]) == 20e5
    assert json.loads(run["mass_configuration"])["sprung_mass"] == 1100.0
    assert w.metadata["user"] == {"specimen": "A1"}
    assert w.metadata["test"]["kind"] == "sine"
    # events: every program step, at its program time after the first one
    names = [e[0] for e in w.events]
    steps = [s.name for s in program.steps]
    assert names[0] == "actuator_enabled" and names[1 : 1 + len(steps)] == steps
    assert names[-2:] == ["actuator_disabled", "marker"]
    t_settle = w.events[1][1]
    for (_, t, data), step in zip(w.events[1 : 1 + len(steps)], program.steps, strict=True):
        assert t - t_settle == pytest.approx(step.t_s, abs=0.0021)
        assert data["test"] == "sine"
    assert marker == w.events[-1][1]
    # tx: the whole heartbeat, 2 ms apart in simulated time, ending disabled
    cmds = _tx_commands(w)
    ts = np.array([m.timestamp for m in w.tx])
    assert np.allclose(np.diff(ts), 0.002, atol=1e-9)
    assert not cmds[-1].enable and cmds[0].enable is False  # starts disabled, ends disabled
    on = np.array([c.setpoint for c in cmds if c.enable])
    assert np.max(np.abs(on)) == pytest.approx(0.002, rel=1e-3)
    # rx: frames of every sensor message and the status; summary consistent
    ids = {m.arbitration_id for m in w.rx}
    assert set(CODEC.sensor_ids) | {CODEC.status_id} <= ids
    s = session.summary
    assert s is not None
    assert s.frames_rx == len(w.rx) and s.frames_tx == len(w.tx)
    assert s.events == len(w.events) and s.test == "sine"
    assert s.duration_s == pytest.approx(program.duration_s + 0.1, abs=0.1)
    d = s.to_dict()
    assert d["frames"] == len(w.rx) + len(w.tx) and d["dropped"] == 0
    assert d["actuator"]["frames_sent"] == len(w.tx) and d["actuator"]["fault"] is None


def test_bus_clock_session_is_deterministic(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    def run() -> tuple[list[tuple[float, bytes]], list[tuple[str, float]], list[tuple[float, int, bytes]]]:
        bus = make_toy_bus(seed=5)
        with _session(bus, tmp_path) as session:
            session.run_program(free_decay_program(0.3, method="pulse", settle_s=0.1))
        w = WriterDouble.instances[-1]
        return (
            [(m.timestamp, bytes(m.data)) for m in w.tx],
            [(e[0], e[1]) for e in w.events],
            [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in w.rx],
        )

    a, b = run(), run()
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
    assert len(a[0]) > 100


def test_passive_recording_duration(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    bus = make_toy_bus()
    seen: list[tuple[float, float]] = []
    with _session(bus, tmp_path) as session:
        session.record_for(0.5, progress=lambda a, b: seen.append((a, b)))
    w = WriterDouble.instances[-1]
    ts = [m.timestamp for m in w.rx]
    assert ts[-1] - ts[0] == pytest.approx(0.5, abs=0.002)
    assert w.tx == [] and seen[-1] == (0.5, 0.5)
    assert session.summary is not None and session.summary.commander is None


def test_exception_inside_session_goes_safe_and_finishes(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    bus = make_toy_bus()
    with pytest.raises(RuntimeError, match="operator abort"), _session(bus, tmp_path) as session:
        cmd = session.commander()
        cmd.start()
        cmd.set_setpoint(0.003)
        for _ in range(100):
            session.pump()
        raise RuntimeError("operator abort")
    w = WriterDouble.instances[-1]
    assert w.stopped
    cmds = _tx_commands(w)
    assert any(abs(c.setpoint - 0.003) < 1e-6 for c in cmds)
    assert not cmds[-1].enable and abs(cmds[-1].setpoint) < 2e-6
    assert bus.servo.state.name in ("HOLDING", "DISABLED")


def test_sigterm_handler_installed_and_restored(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    before = signal.getsignal(signal.SIGTERM)
    bus = make_toy_bus()
    with _session(bus, tmp_path):
        assert signal.getsignal(signal.SIGTERM) is not before
    assert signal.getsignal(signal.SIGTERM) is before
    with terminate_on_sigterm(), pytest.raises(SystemExit) as exc:
        signal.raise_signal(signal.SIGTERM)
    assert exc.value.code == 143
    assert signal.getsignal(signal.SIGTERM) is before


def test_session_argument_errors(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    bus = make_toy_bus()
    with pytest.raises(ValueError, match="flush_period_s"):
        _session(bus, tmp_path, flush_period_s=5.0)
    with pytest.raises(ValueError, match="clock"):
        _session(bus, tmp_path, clock="moon")
    s = _session(bus, tmp_path)
    with pytest.raises(DriverError, match="not running"):
        s.add_event("x")
    with s, pytest.raises(DriverError, match="pump"):
        RecordingSession(bus, tmp_path / "b.mcap", rig=RIG, clock="wall", writer_factory=WriterDouble).pump()


def _fake_servo_module() -> Any:
    path = Path(__file__).with_name("test_actuators.py")
    spec = importlib.util.spec_from_file_location("hisrig_test_actuators_fakes", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_wall_clock_session_on_virtual_bus(tmp_path: Path) -> None:
    fakes = _fake_servo_module()
    channel = f"sess-{uuid.uuid4().hex}"
    servo = fakes.FakeServo(channel)
    try:
        with can.Bus(channel, interface="virtual") as bus:
            limits = ActuatorLimits(status_timeout_s=0.5)  # a busy 2-core machine
            with _session(bus, tmp_path, clock="wall", limits=limits) as session:
                session.run_program(sine_program(0.001, 3.0, 0.6, ramp_s=0.2, settle_s=0.1))
            w = WriterDouble.instances[-1]
    finally:
        servo.close()
    names = [e[0] for e in w.events]
    assert "excitation_start" in names and names[-1] == "actuator_disabled"
    cmds = _tx_commands(w)
    assert len(cmds) == len(servo.received())
    assert [c.setpoint for c in cmds] == pytest.approx([c.setpoint for c in servo.received()])
    fakes.assert_safe_ending(servo.received())
    statuses = [m for m in w.rx if m.arbitration_id == CODEC.status_id]
    assert len(statuses) > 30


def test_real_writer_round_trip(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    from hisrig.io import open_recording

    bus = make_toy_bus()
    out = tmp_path / "sine.mcap"
    with RecordingSession(bus, out, rig=RIG, clock="bus", operator="bob", metadata={"k": "v"}) as session:
        session.run_program(sine_program(0.002, 2.0, 0.5, ramp_s=0.1, settle_s=0.1))
    rec = open_recording(out)
    direction = rec.frames["direction"]
    n_tx = int(np.sum(direction == 1))
    assert session.summary is not None
    assert n_tx == session.summary.frames_tx and n_tx > 100
    assert int(np.sum(direction == 0)) == session.summary.frames_rx
    names = [e["name"] for e in rec.events]
    assert names[0] == "actuator_enabled" and "excitation_start" in names and names[-1] == "actuator_disabled"
    assert rec.metadata["run"]["operator"] == "bob" and rec.metadata["user"] == {"k": "v"}
    sig = rec.signals()
    assert "actuator_setpoint" in sig.columns and sig["actuator_setpoint"].abs().max() == pytest.approx(0.002, rel=1e-3)


def test_wall_clock_session_on_paced_sim_stamps_tx_in_bus_time(
    make_toy_bus: Callable[..., Any], tmp_path: Path
) -> None:
    """Regression: the first commands were stamped with time.time() before a frame arrived."""
    bus = make_toy_bus(realtime=True, servo={"watchdog_s": 0.5})
    # wall-clock timeouts as hang guards only: a starved host may start the paced bus late
    limits = ActuatorLimits(status_timeout_s=5.0, startup_timeout_s=30.0)
    with _session(bus, tmp_path, clock="wall", limits=limits) as session:
        session.run_program(sine_program(0.001, 2.0, 0.4, ramp_s=0.1, settle_s=0.1))
        t_end = bus.sim_time  # the paced bus's own time when the session ends [s]
    w = WriterDouble.instances[-1]
    rx_t = [m.timestamp for m in w.rx]
    tx_t = [m.timestamp for m in w.tx]
    assert min(rx_t) < 0.5 and max(rx_t) < 30.0  # simulated time from 0, not the epoch
    # every stamp lies on the bus's time line: after the first frame, before the session's end
    # (a loaded host reads the last frames late, so commands may be stamped past the last one read)
    assert min(tx_t) >= min(rx_t) - 0.05 and max(tx_t) <= t_end + 0.05
    for _, t, _ in w.events:
        assert min(rx_t) - 0.05 <= t <= t_end + 0.05
    cmds = _tx_commands(w)
    assert not cmds[-1].enable


def test_ctrl_c_while_pumping_virtual_time_goes_safe(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    """KeyboardInterrupt arrives in the reading (main) thread mid-program: safe state, file done."""
    bus = make_toy_bus()
    program = sine_program(0.003, 2.0, 4.0, ramp_s=0.2, settle_s=0.1)

    def interrupt(_t: float) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), _session(bus, tmp_path) as session, session.commander() as cmd:
        cmd.play(program.setpoints, dt=program.dt, cues=[(1.2, interrupt)])
        cmd.wait()  # pumps the bus in this thread; the interrupt surfaces here
    w = WriterDouble.instances[-1]
    assert w.stopped
    cmds = _tx_commands(w)
    on = np.array([c.setpoint for c in cmds if c.enable])
    assert np.max(np.abs(on)) > 0.002  # it was moving
    assert not cmds[-1].enable and abs(cmds[-1].setpoint) < 2e-6
    last_on = max(i for i, c in enumerate(cmds) if c.enable)
    assert abs(cmds[last_on].setpoint) < 2e-6
    assert bus.servo.state.name in ("HOLDING", "DISABLED")


def test_several_programs_in_one_session(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    bus = make_toy_bus()
    with _session(bus, tmp_path) as session:
        session.run_program(sine_program(0.001, 2.0, 0.3, ramp_s=0.1, settle_s=0.05))
        session.run_program(free_decay_program(0.2, method="pulse", settle_s=0.05))
        n_listeners = len(session._listeners)
    w = WriterDouble.instances[-1]
    assert n_listeners == 2  # the gate (writer and stream) and only the active commander
    assert w.metadata["test"]["kind"] == "sine" and w.metadata["test.2"]["kind"] == "free-decay"
    names = [e[0] for e in w.events]
    assert names.count("actuator_enabled") == 2 and names.count("actuator_disabled") == 2
    assert len(bus.simulator.forces) == 1
    cmds = _tx_commands(w)
    assert not cmds[-1].enable


def test_pump_survives_a_failing_listener(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    class Broken(can.Listener):
        calls = 0

        def on_message_received(self, msg: can.Message) -> None:
            Broken.calls += 1
            raise RuntimeError("listener bug")

    bus = make_toy_bus()
    with _session(bus, tmp_path) as session:
        session._listeners.append(Broken())
        assert session.pump(10) == 10
    assert Broken.calls == 10
    assert len(WriterDouble.instances[-1].rx) == 10


def test_sigterm_during_stop_is_deferred_until_the_file_is_finished(
    make_toy_bus: Callable[..., Any], tmp_path: Path
) -> None:
    # Regression: a SIGTERM landing inside stop() raised in McapCanWriter.stop() and left the file
    # without its footer; it must wait for the writer to finish, then still stop the process.
    order: list[str] = []

    class SignallingWriter(WriterDouble):
        def stop(self) -> None:
            signal.raise_signal(signal.SIGTERM)  # arrives while the session is finishing
            order.append("writer stopped")
            super().stop()

    before = signal.getsignal(signal.SIGTERM)
    bus = make_toy_bus()
    session = RecordingSession(bus, tmp_path / "run.mcap", rig=RIG, writer_factory=SignallingWriter, clock="bus")
    session.start()
    with pytest.raises(SystemExit) as exc:
        session.stop()
    assert exc.value.code == 143
    assert order == ["writer stopped"]
    assert SignallingWriter.instances[-1].stopped
    assert signal.getsignal(signal.SIGTERM) is before


def test_gc_is_frozen_while_recording_and_unfrozen_after(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    import gc

    assert gc.get_freeze_count() == 0
    with _session(make_toy_bus(), tmp_path) as session:
        assert gc.get_freeze_count() > 0  # the set-up heap is out of the collector's generations
        session.record_for(0.05)
    assert gc.get_freeze_count() == 0
    with _session(make_toy_bus(), tmp_path, freeze_gc=False) as session:
        assert gc.get_freeze_count() == 0
        session.record_for(0.05)


def test_realtime_priority_for_receive_and_writer_threads(
    make_toy_bus: Callable[..., Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import os
    import threading

    calls: list[tuple[str, int, int]] = []

    def fake(pid: int, policy: int, param: Any) -> None:
        calls.append((threading.current_thread().name, policy, param.sched_priority))

    monkeypatch.setattr(os, "sched_setscheduler", fake, raising=False)
    out = tmp_path / "rt.mcap"
    # the thread writer: its thread is in this process, where the fake sees it
    with RecordingSession(make_toy_bus(), out, rig=RIG, clock="bus", realtime_priority=30, writer="thread") as session:
        session.record_for(0.05)
    fifo = os.SCHED_FIFO
    assert ("MainThread", fifo, 30) in calls and ("McapCanWriter", fifo, 29) in calls
    assert calls[-1] == ("MainThread", os.SCHED_OTHER, 0)  # the calling thread is restored
    calls.clear()
    channel = f"rt-{uuid.uuid4().hex}"
    with (
        can.Bus(channel, interface="virtual") as rx,
        can.Bus(channel, interface="virtual") as tx,
        RecordingSession(rx, tmp_path / "w.mcap", rig=RIG, realtime_priority=30, writer_factory=WriterDouble),
    ):
        tx.send(CODEC.encode_signals("RIG_OIL", {"oil_temperature": 30.0, "alive_counter": 0}))
        deadline = time.monotonic() + 120  # ends a hang only: the loop waits for the state
        while not calls and time.monotonic() < deadline:
            time.sleep(0.01)
    assert calls and calls[0][1:] == (fifo, 30) and calls[0][0] != "MainThread"  # the Notifier's thread
    with pytest.raises(ValueError, match="realtime_priority"):
        RecordingSession(make_toy_bus(), out, rig=RIG, realtime_priority=1)


def test_bus_state_changes_are_recorded(
    make_toy_bus: Callable[..., Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hisrig.io import open_recording

    bus = make_toy_bus()
    state = [can.BusState.ACTIVE]
    monkeypatch.setattr(type(bus), "state", property(lambda self: state[0]))
    out = tmp_path / "state.mcap"
    with RecordingSession(bus, out, rig=RIG, clock="bus") as session:
        session.record_for(0.2)
        state[0] = can.BusState.PASSIVE
        t_change = session.now()
        session.record_for(0.3)
        state[0] = can.BusState.ACTIVE
        session.record_for(0.3)
    rec = open_recording(out)
    ev = [e for e in rec.events if e["name"] == "bus_state"]
    assert [e["data"]["state"] for e in ev] == ["PASSIVE", "ACTIVE"]
    assert t_change <= ev[0]["timestamp_s"] <= t_change + 0.1  # polled every 256 frames
    assert rec.losses["bus_state_changes"] == 2


def test_bus_state_watch_in_wall_clock_mode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hisrig.io import open_recording

    channel = f"state-{uuid.uuid4().hex}"
    state = [can.BusState.ACTIVE]
    out = tmp_path / "wall.mcap"
    with can.Bus(channel, interface="virtual") as rx, can.Bus(channel, interface="virtual") as tx:
        monkeypatch.setattr(type(rx), "state", property(lambda self: state[0]))
        with RecordingSession(rx, out, rig=RIG) as session:
            tx.send(CODEC.encode_signals("RIG_OIL", {"oil_temperature": 30.0, "alive_counter": 0}))
            state[0] = can.BusState.ERROR
            deadline = time.monotonic() + 120  # ends a hang only: the loop waits for the state
            while session._bus_states == 0 and time.monotonic() < deadline:
                time.sleep(0.02)
    ev = [e for e in open_recording(out).events if e["name"] == "bus_state"]
    assert [e["data"]["state"] for e in ev] == ["ERROR"]


class _QueuedBus(can.BusABC):
    """Hands out ``frames`` one per read and sets ``backlog_read`` once the first ``backlog`` of
    them are read (frames that waited, e.g. in a socketcand server's per-client backlog, until
    somebody reads); the rest keep coming while the session starts."""

    def __init__(self, frames: list[can.Message], backlog: int) -> None:
        super().__init__(channel="queued")
        self.frames = frames
        self.backlog = backlog
        self.read = 0
        self.backlog_read = threading.Event()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.read >= self.backlog:
            self.backlog_read.set()
        if self.read < len(self.frames):
            self.read += 1
            return self.frames[self.read - 1], False
        time.sleep(min(timeout or 0.0, 0.001))
        return None, False


def test_a_wall_clock_session_reads_the_bus_while_its_writer_starts(tmp_path: Path) -> None:
    """The bus is read from the start: a writer that takes long to start (a process spawned on a
    loaded host) must not leave the frames to queue in the bus, or the commander started
    afterwards reads a backlog of stale statuses.  The writer gets the frames in order, the
    ones read while it started first, none lost or repeated at the hand-over."""
    frames = [can.Message(arbitration_id=0x100 + k % 5, data=bytes(8), timestamp=1e-3 * k) for k in range(20_000)]
    bus = _QueuedBus(frames, backlog=500)
    read_while_starting: list[bool] = []

    class SlowStartWriter(WriterDouble):
        def __init__(self, path: Path, **kwargs: Any) -> None:
            read_while_starting.append(bus.backlog_read.wait(timeout=10.0))  # hang guard only
            super().__init__(path, **kwargs)

    with RecordingSession(bus, tmp_path / "slow.mcap", rig=RIG, clock="wall", writer_factory=SlowStartWriter):
        pass
    assert read_while_starting == [True]
    got = [m.timestamp for m in WriterDouble.instances[-1].rx]
    assert len(got) >= 500
    assert got == [m.timestamp for m in frames[: len(got)]]


def test_live_counts_are_the_session_counters(make_toy_bus: Callable[..., Any], tmp_path: Path) -> None:
    """What the live summary reads: the gate's frame counts, the bus bits of every frame seen
    (checked against frame_bits of the frames the writer got) and the commander's state."""
    from hisrig.io.frames import ChannelTable, frame_bits
    from hisrig.io.messages import convert_messages

    bus = make_toy_bus()
    during: list[Any] = []
    with _session(bus, tmp_path) as session:
        before = session.live_counts()
        session.run_program(sine_program(0.001, 2.0, 0.3, ramp_s=0.1, settle_s=0.05),
                            progress=lambda e, t: during.append(session.live_counts()))
        after = session.live_counts()
    w = WriterDouble.instances[-1]
    assert before.actuator is None and before.servo is None and before.fault is None
    assert during and all(c.actuator == "running" for c in during)
    assert {c.servo for c in during} <= {"enabled", "holding"} and during[-1].fault is None
    assert after.actuator == "stopped" and after.dropped == 0 and after.error_frames == 0
    assert (after.frames_rx, after.frames_tx) == (len(w.rx), len(w.tx))
    channels = ChannelTable()
    rx, _ = convert_messages(w.rx, channels)
    tx, _ = convert_messages(w.tx, channels)
    assert after.bus_bits == pytest.approx(float(frame_bits(rx).sum() + frame_bits(tx).sum()))
    rx_counts = [c.frames_rx for c in during]
    assert rx_counts == sorted(rx_counts)  # counters only grow
    w.refused = 7  # type: ignore[attr-defined]  # frames the writer's full queue refused count as lost
    assert session.live_counts().dropped == 7
