"""ActuatorCommander safety: stroke, rate limits, heartbeat and the safe-state sequence.

Two far ends: a tiny fake servo node on python-can's ``virtual`` interface (a thread answering
``ACT_CMD`` with ``ACT_STATUS``, wall clock) and the simulated rig bus ``hisrig_sim`` on the toy
signal source of ``conftest.py`` (virtual time, commander heartbeat on the bus clock).
"""

from __future__ import annotations

import itertools
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits, RateLimiter, limit_trajectory
from hisrig.errors import ActuatorFault, DriverError, DriverTimeoutError, SetpointError
from hisrig.frames import ActuatorCommand, ActuatorState, ActuatorStatus

pytestmark = pytest.mark.timeout(60)

DT = 0.002
CODEC = FrameCodec()


class FakeServo:
    """A servo node on a virtual bus: follows ACT_CMD, publishes ACT_STATUS every 10 ms."""

    def __init__(self, channel: str, *, status_period: float = 0.01, start_position: float = 0.0) -> None:
        self.codec = FrameCodec()
        self.bus = can.Bus(channel, interface="virtual")
        self.status_period = status_period
        self.position = start_position
        self.state = ActuatorState.DISABLED
        self.fault = 0
        self.silent = False
        self.commands: list[ActuatorCommand] = []
        self.last_cmd_perf: float | None = None
        self.idle_polls = 0  # polls that found nothing to read
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_status = time.perf_counter()
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.001)
            now = time.perf_counter()
            if msg is None:
                self.idle_polls += 1
            if msg is not None and msg.arbitration_id == self.codec.command_id:
                cmd = self.codec.decode(msg)
                assert isinstance(cmd, ActuatorCommand)
                with self._lock:
                    self.commands.append(cmd)
                    self.last_cmd_perf = now
                    if self.state != ActuatorState.FAULT:
                        if cmd.enable:
                            self.state = ActuatorState.ENABLED
                            self.position = cmd.setpoint
                        elif self.state == ActuatorState.ENABLED:
                            self.state = ActuatorState.HOLDING
            if now >= next_status:
                next_status += self.status_period
                if not self.silent:
                    self._send_status(now)

    def _send_status(self, now: float) -> None:
        age = 0.0 if self.last_cmd_perf is None else min(now - self.last_cmd_perf, 6.5)
        status = ActuatorStatus(0.0, self.state, self.fault, round(self.position / 2e-6) * 2e-6, age, 0)
        msg = self.codec.encode(status)
        self.codec_counter = getattr(self, "codec_counter", -1) + 1
        msg.data[7] = self.codec_counter % 256
        self.bus.send(msg)

    def inject_fault(self, code: int = 3) -> None:
        with self._lock:
            self.state = ActuatorState.FAULT
            self.fault = code

    def received(self) -> list[ActuatorCommand]:
        """The commands read so far (live: frames still on the way are not in yet)."""
        with self._lock:
            return list(self.commands)

    def received_all(self, timeout: float = 30.0) -> list[ActuatorCommand]:
        """Every command sent before this call: waits until the servo has polled an empty bus.

        The servo thread polls the bus; on a loaded machine it may be behind the commander,
        whose last frames (the disable frames) are then still queued when close() returns.
        """
        start = self.idle_polls
        deadline = time.monotonic() + timeout
        while self.idle_polls < start + 2 and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.001)
        return self.received()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.bus.shutdown()


@pytest.fixture
def rig_pair() -> Iterator[tuple[can.BusABC, FakeServo]]:
    channel = f"act-{uuid.uuid4().hex}"
    bus = can.Bus(channel, interface="virtual")
    servo = FakeServo(channel)
    yield bus, servo
    servo.close()
    bus.shutdown()


FAST = ActuatorLimits(
    stroke_m=0.05,
    max_velocity_m_s=0.5,
    max_acceleration_m_s2=100.0,
    safe_velocity_m_s=0.1,
    safe_acceleration_m_s2=5.0,
    status_timeout_s=0.5,  # generous: the wall-clock tests share a 2-core machine with others
    startup_timeout_s=5.0,
)


def assert_safe_ending(cmds: list[ActuatorCommand], hold: float = 0.0, *, limits: ActuatorLimits = FAST) -> None:
    """Ramp to hold within the safe limits, then enable=0 frames only (and at least one)."""
    assert cmds, "no command frames"
    enables = [c.enable for c in cmds]
    assert not enables[-1], "the last frame must disable the actuator"
    last_on = max((i for i, e in enumerate(enables) if e), default=-1)
    tail = cmds[last_on + 1 :]
    assert len(tail) >= 1 and all(not c.enable for c in tail)
    for c in tail:
        assert abs(c.setpoint - hold) <= 2e-6, f"disable frame at {c.setpoint} instead of hold {hold}"
    if last_on >= 0:
        assert abs(cmds[last_on].setpoint - hold) <= 2e-6, "not at the hold position before disabling"


def assert_within_rate_limits(setpoints: np.ndarray, v_max: float, a_max: float, dt: float = DT) -> None:
    q = 1e-7  # DBC quantisation of actuator_setpoint
    v = np.diff(setpoints) / dt
    assert np.max(np.abs(v), initial=0.0) <= v_max + 2 * q / dt
    a = np.diff(v) / dt
    assert np.max(np.abs(a), initial=0.0) <= a_max + 4 * q / dt**2


def servo_got_everything(cmd: ActuatorCommander, servo: FakeServo, timeout: float = 30.0) -> bool:
    """Wait until the fake servo has read every frame the commander sent (it polls the bus)."""
    return wait_for(lambda: len(servo.received()) >= cmd.stats.frames_sent, timeout)


def wait_for(pred: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


# ---------------------------------------------------------------------------- pure parts


def test_limits_validation() -> None:
    with pytest.raises(ValueError, match="stroke_m"):
        ActuatorLimits(stroke_m=0.0)
    with pytest.raises(ValueError, match="max_velocity_m_s"):
        ActuatorLimits(max_velocity_m_s=math.inf)
    lim = ActuatorLimits(stroke_m=0.01)
    assert lim.check_setpoint(-0.01) == -0.01
    with pytest.raises(SetpointError, match=r"setpoint=0\.0125.*stroke_m=0\.01"):
        lim.check_setpoint(0.0125)
    with pytest.raises(SetpointError, match="not finite"):
        lim.check_setpoint(math.nan)


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(st.floats(-0.05, 0.05), min_size=1, max_size=8),
    v_max=st.floats(0.01, 1.0),
    a_max=st.floats(0.5, 200.0),
)
def test_rate_limiter_respects_limits(steps: list[float], v_max: float, a_max: float) -> None:
    ref = np.repeat(np.asarray(steps), 200)
    y, _, _ = limit_trajectory(ref, DT, v_max=v_max, a_max=a_max, y0=0.0)
    y = np.concatenate([[0.0, 0.0], y])  # from rest
    v = np.diff(y) / DT
    a = np.diff(v) / DT
    assert np.max(np.abs(v)) <= v_max * (1 + 1e-9) + 1e-12
    assert np.max(np.abs(a)) <= a_max * (1 + 1e-9) + 1e-9


def test_rate_limiter_tracks_feasible_trajectory_exactly() -> None:
    t = np.arange(2000) * DT
    ref = 0.002 * np.sin(2 * np.pi * 2.0 * t) * np.sin(np.pi * t / t[-1]) ** 2
    y, nv, na = limit_trajectory(ref, DT, v_max=0.5, a_max=100.0)
    assert nv == 0 and na == 0
    assert np.max(np.abs(y - ref)) < 1e-12


def test_rate_limiter_step_settles_without_big_overshoot() -> None:
    y, nv, na = limit_trajectory(np.full(3000, 0.01), DT, v_max=0.05, a_max=1.0, y0=0.0)
    assert nv > 0 and na > 0
    assert abs(y[-1] - 0.01) < 1e-9
    assert np.max(y) - 0.01 < 1e-5  # the discrete braking distance leaves at most a hair of overshoot
    # minimum time: accelerate 0.05 s, cruise, brake: about 0.01/0.05 + 0.05 = 0.25 s
    t_reach = np.argmax(np.abs(y - 0.01) < 1e-6) * DT
    assert 0.24 < t_reach < 0.3


def test_rate_limiter_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="v_max"):
        RateLimiter(0.0, 1.0, DT)


# ------------------------------------------------------------------ virtual bus + fake servo


def test_constructor_rejects_hold_beyond_stroke_before_sending(
    rig_pair: tuple[can.BusABC, FakeServo],
) -> None:
    bus, servo = rig_pair
    with pytest.raises(SetpointError, match=r"hold_position=0\.06.*stroke_m=0\.05"):
        ActuatorCommander(bus, CODEC, limits=FAST, hold_position=0.06)
    time.sleep(0.05)
    assert servo.received_all() == []


def test_setpoint_beyond_stroke_rejected_before_sending(
    rig_pair: tuple[can.BusABC, FakeServo],
) -> None:
    bus, servo = rig_pair
    with ActuatorCommander(bus, CODEC, limits=FAST) as cmd:
        assert cmd.state == "running"
        with pytest.raises(SetpointError, match=r"setpoint=0\.07.*stroke_m=0\.05"):
            cmd.set_setpoint(0.07)
        with pytest.raises(SetpointError, match=r"setpoints\[1\]=-0\.08.*stroke_m=0\.05"):
            cmd.play([0.0, -0.08, 0.0])
        time.sleep(0.05)
    cmds = servo.received_all()
    assert max(abs(c.setpoint) for c in cmds) <= 1e-9  # nothing but the hold position went out
    assert_safe_ending(cmds)


def test_normal_exit_ramps_to_hold_then_disables(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    t_begin = time.perf_counter()
    with ActuatorCommander(bus, CODEC, limits=FAST) as cmd:
        cmd.set_setpoint(0.004)
        assert wait_for(lambda: abs(servo.position - 0.004) < 1e-6)
        assert servo.state == ActuatorState.ENABLED
    elapsed = time.perf_counter() - t_begin
    assert cmd.stopped and cmd.state == "stopped"
    cmds = servo.received_all()
    assert_safe_ending(cmds)
    on = np.array([c.setpoint for c in cmds if c.enable])
    assert_within_rate_limits(on, FAST.max_velocity_m_s, FAST.max_acceleration_m_s2)
    # the ramp back (after the peak) stays within the gentle safe limits
    ramp_start = int(np.nonzero(np.abs(on - 0.004) < 2e-7)[0][-1])
    assert_within_rate_limits(on[ramp_start:], FAST.safe_velocity_m_s, FAST.safe_acceleration_m_s2)
    # alive counters increment by one per frame
    counters = [c.alive_counter for c in cmds]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(counters))
    st_ = cmd.stats
    assert st_.frames_sent == len(cmds) and st_.fault is None
    # Timing on the wall clock, load-proof: the deadline scheduler never sends more than one
    # frame per cycle, however late the thread runs (was: mean interval within 50 % of 2 ms,
    # which failed on a busy machine where cycles are skipped and counted as overruns).  The
    # exact cycle accounting is checked in virtual time in test_actuator_heartbeat.py.
    assert st_.frames_sent <= elapsed / DT + 2
    assert st_.interval_min_s <= st_.interval_mean_s <= st_.interval_max_s
    assert st_.interval_mean_s * (st_.frames_sent - 1) <= elapsed


def test_exception_inside_with_goes_safe(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    with (
        pytest.raises(RuntimeError, match="boom"),
        ActuatorCommander(bus, CODEC, limits=FAST) as cmd,
    ):
        cmd.set_setpoint(-0.003)
        assert wait_for(lambda: abs(servo.position + 0.003) < 1e-6)
        raise RuntimeError("boom")

    assert_safe_ending(servo.received_all())


@pytest.fixture
def default_sigint() -> Iterator[None]:
    """Ctrl-C raises KeyboardInterrupt here even if the test runner was started with SIGINT ignored.

    A shell starts background jobs (``pytest ... &``, many CI runners) with SIGINT ignored, and
    Python then keeps it ignored: ``raise_signal(SIGINT)`` did nothing and the tests failed.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.usefixtures("default_sigint")
def test_keyboard_interrupt_goes_safe(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    with pytest.raises(KeyboardInterrupt), ActuatorCommander(bus, CODEC, limits=FAST) as cmd:
        cmd.set_setpoint(0.002)
        assert wait_for(lambda: abs(servo.position - 0.002) < 1e-6)
        signal.raise_signal(signal.SIGINT)  # Ctrl-C: Python raises KeyboardInterrupt here
        time.sleep(1.0)

    assert_safe_ending(servo.received_all())


@pytest.mark.usefixtures("default_sigint")
def test_ctrl_c_during_the_safe_ramp_is_deferred_then_raised(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    # regression (review): an interrupt arriving while close() ramped to hold was swallowed, so
    # the program went on and the process exited 0 after a SIGTERM
    bus, servo = rig_pair
    cmd = ActuatorCommander(bus, CODEC, limits=FAST)
    cmd.start()
    cmd.set_setpoint(0.01)  # 0.12 s of ramp back at the safe velocity
    assert wait_for(lambda: abs(servo.position - 0.01) < 1e-6)
    # Ctrl-C as soon as close() has started the ramp (a state, not a guessed delay: a fixed
    # 50 ms timer could fire before close() or after the ramp on a loaded machine)
    state_at_signal: list[str] = []

    def interrupt() -> None:
        while cmd.state == "running":
            time.sleep(0.0005)
        with cmd._lock:  # the heartbeat cannot end the ramp between the check and the signal
            state_at_signal.append(cmd.state)
            os.kill(os.getpid(), signal.SIGINT)  # to the process, as Ctrl-C (not this thread)

    sender = threading.Thread(target=interrupt, daemon=True)
    sender.start()
    with pytest.raises(KeyboardInterrupt):
        try:
            cmd.close()
        finally:
            sender.join(30)  # the interrupt is delivered inside pytest.raises in any case
    assert state_at_signal == ["stopping"]
    assert cmd.stopped
    assert_safe_ending(servo.received_all())


def test_a_stroke_override_may_only_narrow_the_servo_stroke() -> None:
    from hisrig.model.params import load_rig

    rig = load_rig()
    assert ActuatorLimits.from_rig(rig, stroke_m=0.01).stroke_m == 0.01
    with pytest.raises(ValueError, match="beyond the servo's stroke"):
        ActuatorLimits.from_rig(rig, stroke_m=1.0)


def test_fault_status_goes_safe_and_raises(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    with (
        pytest.raises(ActuatorFault, match="fault=following_error"),
        ActuatorCommander(bus, CODEC, limits=FAST) as cmd,
    ):
        cmd.set_setpoint(0.003)
        assert wait_for(lambda: abs(servo.position - 0.003) < 1e-6)
        servo.inject_fault(3)
        assert wait_for(lambda: cmd.stopped)
        with pytest.raises(ActuatorFault):
            cmd.set_setpoint(0.0)

    assert_safe_ending(servo.received_all(), hold=0.0)


def test_lost_status_goes_safe_and_raises(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    with (
        pytest.raises(ActuatorFault, match="ACT_STATUS stopped arriving"),
        ActuatorCommander(bus, CODEC, limits=FAST) as cmd,
    ):
        cmd.set_setpoint(0.003)
        assert wait_for(lambda: abs(servo.position - 0.003) < 1e-6)
        servo.silent = True
        assert wait_for(lambda: cmd.fault is not None)
        cmd.wait(timeout=5.0)  # raises the fault
    assert_safe_ending(servo.received_all())


def test_no_status_at_start_times_out_and_disables() -> None:
    channel = f"act-{uuid.uuid4().hex}"
    with can.Bus(channel, interface="virtual") as bus, can.Bus(channel, interface="virtual") as spy:
        limits = ActuatorLimits(startup_timeout_s=0.2)
        with pytest.raises(DriverTimeoutError, match="no ACT_STATUS"):
            ActuatorCommander(bus, CODEC, limits=limits).start()
        msgs = []
        while (m := spy.recv(timeout=0.05)) is not None:
            msgs.append(CODEC.decode(m))
        assert msgs and all(isinstance(c, ActuatorCommand) and not c.enable for c in msgs)


def test_play_trajectory_follows_and_fires_cues(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    fired: list[tuple[str, float]] = []
    t = np.arange(500) * DT
    traj = 0.002 * np.sin(2 * np.pi * 2 * t) * np.sin(np.pi * t / t[-1]) ** 2
    with ActuatorCommander(bus, CODEC, limits=FAST) as cmd:
        cmd.play(
            traj,
            cues=[
                (0.0, lambda tb: fired.append(("start", tb))),
                (0.5, lambda tb: fired.append(("mid", tb))),
            ],
        )
        assert cmd.wait(timeout=10.0)
    assert servo_got_everything(cmd, servo)
    st_ = cmd.stats
    assert [f[0] for f in fired] == ["start", "mid"]
    # a cue fires at the first heartbeat cycle at or after its time: never early, and late by
    # no more than the cycles the heartbeat skipped on a loaded machine (counted as overruns)
    gap = fired[1][1] - fired[0][1]
    assert 0.5 - 1e-6 <= gap <= 0.5 + (st_.overruns + 2) * DT
    on = np.array([c.setpoint for c in servo.received_all() if c.enable])
    if st_.overruns == 0:
        # played on time, the feasible trajectory is followed as sampled (exactness in virtual
        # time: test_sim_play_follows_a_feasible_trajectory_exactly); skipped cycles make the
        # sampled reference jump, and limiting it then is the limiter doing its job
        assert np.max(np.abs(on)) == pytest.approx(np.max(np.abs(traj)), rel=0.01)
        assert st_.velocity_limited == 0
    assert_within_rate_limits(on, FAST.max_velocity_m_s, FAST.max_acceleration_m_s2)


def test_rate_limits_shape_sent_frames(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    slow = ActuatorLimits(
        max_velocity_m_s=0.02,
        max_acceleration_m_s2=0.5,
        safe_velocity_m_s=0.02,
        safe_acceleration_m_s2=0.5,
        status_timeout_s=0.5,
    )
    with ActuatorCommander(bus, CODEC, limits=slow) as cmd:
        cmd.set_setpoint(0.004)
        time.sleep(0.1)
        cmd.set_setpoint(-0.004)
        time.sleep(0.3)
        stats = cmd.stats
    assert stats.velocity_limited > 0 and stats.acceleration_limited > 0
    on = np.array([c.setpoint for c in servo.received_all() if c.enable])
    assert_within_rate_limits(on, slow.max_velocity_m_s, slow.max_acceleration_m_s2)


def test_commander_state_errors(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, _servo = rig_pair
    cmd = ActuatorCommander(bus, CODEC, limits=FAST)
    with pytest.raises(DriverError, match="idle"):
        cmd.set_setpoint(0.0)
    cmd.close()
    cmd.close()  # idempotent
    with pytest.raises(ValueError, match="clock"):
        ActuatorCommander(bus, CODEC, limits=FAST, clock="sun")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- SIGTERM (subprocess)

_CHILD = textwrap.dedent(
    """
    import importlib.util, json, sys, time, uuid
    import can
    spec = importlib.util.spec_from_file_location("t_act", {test_file!r})
    mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)
    from hisrig.drivers.actuators import ActuatorCommander
    from hisrig.drivers.codec import FrameCodec
    from hisrig.drivers.session import terminate_on_sigterm
    channel = uuid.uuid4().hex
    bus = can.Bus(channel, interface="virtual")
    servo = mod.FakeServo(channel)
    code = 0
    try:
        with terminate_on_sigterm():
            with ActuatorCommander(bus, FrameCodec(), limits=mod.FAST) as cmd:
                cmd.set_setpoint(0.003)
                print("ready", flush=True)
                time.sleep(30)
    except SystemExit as exc:
        code = exc.code
    finally:
        time.sleep(0.05)
        cmds = [[c.setpoint, c.enable] for c in servo.received_all()]
        servo.close(); bus.shutdown()
        with open({out!r}, "w") as fh:
            json.dump({{"code": code, "cmds": cmds}}, fh)
    """
)


def test_sigterm_goes_safe(tmp_path: Path) -> None:
    import json

    out = tmp_path / "cmds.json"
    script = _CHILD.format(test_file=str(Path(__file__).resolve()), out=str(out))
    with subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "ready"
            time.sleep(0.3)
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    result = json.loads(out.read_text())
    assert result["code"] == 128 + signal.SIGTERM
    cmds = [ActuatorCommand(0.0, s, bool(e), 0) for s, e in result["cmds"]]
    assert any(abs(c.setpoint - 0.003) < 1e-6 for c in cmds)
    assert_safe_ending(cmds)


# ---------------------------------------------------------------------------- hisrig_sim, bus clock


def _sim_commander(bus: Any, sent: list[can.Message], **kw: Any) -> ActuatorCommander:
    return ActuatorCommander(bus, CODEC, limits=kw.pop("limits", FAST), clock="bus", on_tx=sent.append, **kw)


def _decode_all(sent: list[can.Message]) -> list[ActuatorCommand]:
    out = [CODEC.decode(m) for m in sent]
    assert all(isinstance(c, ActuatorCommand) for c in out)
    return out  # type: ignore[return-value]


def test_sim_bus_clock_heartbeat_is_exact(make_toy_bus: Callable[..., Any]) -> None:
    bus = make_toy_bus()
    sent: list[can.Message] = []
    with _sim_commander(bus, sent) as cmd:
        cmd.play(np.zeros(500))
        assert cmd.wait(timeout=20)
    ts = np.array([m.timestamp for m in sent])
    assert np.allclose(np.diff(ts), DT, atol=1e-9)  # one command per 2 ms of simulated time
    cmds = _decode_all(sent)
    assert_safe_ending(cmds)
    servo = bus.servo
    assert servo.alive_repeats == 0 and servo.alive_gaps == 0
    assert servo.state.name in ("HOLDING", "DISABLED")


def test_sim_velocity_acceleration_limits_on_sent_frames(make_toy_bus: Callable[..., Any]) -> None:
    bus = make_toy_bus()
    sent: list[can.Message] = []
    slow = ActuatorLimits(
        max_velocity_m_s=0.05,
        max_acceleration_m_s2=2.0,
        safe_velocity_m_s=0.05,
        safe_acceleration_m_s2=2.0,
    )
    t = np.arange(1000) * DT
    infeasible = 0.01 * np.sin(2 * np.pi * 5.0 * t)  # 0.31 m/s, 9.9 m/s^2 wanted
    with _sim_commander(bus, sent, limits=slow) as cmd:
        cmd.play(infeasible)
        assert cmd.wait(timeout=20)
        cmd.set_setpoint(0.02)
        cmd.play(np.full(300, 0.02))
        assert cmd.wait(timeout=20)
        stats = cmd.stats
    assert stats.velocity_limited > 0 and stats.acceleration_limited > 0
    cmds = _decode_all(sent)
    on = np.array([c.setpoint for c in cmds if c.enable])
    assert_within_rate_limits(on, slow.max_velocity_m_s, slow.max_acceleration_m_s2)
    assert_safe_ending(cmds, limits=slow)
    # the servo followed: its targets are exactly what was sent
    targets = np.array([x for _, x in bus.simulator.targets])
    assert np.allclose(targets, on, atol=1e-9)


def test_sim_watchdog_fault_goes_safe(make_toy_bus: Callable[..., Any]) -> None:
    """A fault reported by the simulated servo (a watchdog shorter than the heartbeat)."""
    bus = make_toy_bus(servo={"watchdog_s": 0.001})
    sent: list[can.Message] = []
    cmd = _sim_commander(bus, sent)
    with pytest.raises(ActuatorFault, match="fault=watchdog"), cmd:  # fault during start()
        cmd.set_setpoint(0.001)
        assert wait_for(lambda: cmd.stopped, timeout=10)
    assert cmd.stopped
    cmds = _decode_all(sent)
    assert not cmds[-1].enable and all(not c.enable for c in cmds[-cmd.disable_cycles :])
    assert bus.servo.fault.name == "NONE"  # the final disable acknowledged the fault


def test_sim_status_silence_goes_safe(make_toy_bus: Callable[..., Any]) -> None:
    # In virtual time the heartbeat thread advances simulated time while the main thread waits
    # for the enabled state, so the silence starts late enough (3 s of simulated time) that a
    # loaded machine cannot make it fall inside the start-up (it did at 0.3 s in a CI run).
    silent_from = 3.0
    bus = make_toy_bus(faults=f"silent=servo@{silent_from}")
    sent: list[can.Message] = []
    with pytest.raises(ActuatorFault, match="stopped arriving"), _sim_commander(bus, sent) as cmd:
        cmd.set_setpoint(0.002)
        assert wait_for(lambda: cmd.stopped, timeout=10)

    cmds = _decode_all(sent)
    assert_safe_ending(cmds)
    assert max(c.timestamp for c in cmds) < silent_from + FAST.status_timeout_s + 0.2


def test_sim_play_follows_a_feasible_trajectory_exactly(make_toy_bus: Callable[..., Any]) -> None:
    """Bus clock, pumped: every cycle on time, so the trajectory goes out sample for sample."""
    bus = make_toy_bus()
    sent: list[can.Message] = []
    fired: list[tuple[str, float]] = []

    def pump() -> None:
        m = bus.recv(timeout=0.05)
        if m is not None:
            cmd.on_message_received(m)

    cmd = ActuatorCommander(bus, CODEC, limits=FAST, clock="bus", pump=pump, on_tx=sent.append)
    t = np.arange(500) * DT
    traj = 0.002 * np.sin(2 * np.pi * 2 * t) * np.sin(np.pi * t / t[-1]) ** 2
    with cmd:
        cmd.play(
            traj, cues=[(0.0, lambda tb: fired.append(("start", tb))), (0.5, lambda tb: fired.append(("mid", tb)))]
        )
        assert cmd.wait(timeout=60)
        st_ = cmd.stats
    assert st_.velocity_limited == 0 and st_.acceleration_limited == 0 and st_.overruns == 0
    assert [f[0] for f in fired] == ["start", "mid"]
    assert fired[1][1] - fired[0][1] == pytest.approx(0.5, abs=1e-9)
    on = np.array([c.setpoint for c in _decode_all(sent) if c.enable])
    shift = int(np.argmax(on)) - int(np.argmax(traj))  # where playback started in the frames
    assert shift >= 0 and shift + traj.size <= on.size
    np.testing.assert_allclose(on[shift : shift + traj.size], traj, rtol=0, atol=1e-7)  # DBC quantisation


def test_sim_run_is_deterministic(make_toy_bus: Callable[..., Any]) -> None:
    def run() -> list[tuple[float, float, bool]]:
        bus = make_toy_bus()
        sent: list[can.Message] = []
        t = np.arange(400) * DT
        with _sim_commander(bus, sent) as cmd:
            cmd.play(0.002 * np.sin(2 * np.pi * 3 * t) * np.sin(np.pi * t / t[-1]) ** 2)
            cmd.wait(timeout=20)
        return [(m.timestamp, c.setpoint, c.enable) for m, c in zip(sent, _decode_all(sent), strict=True)]

    a, b = run(), run()
    # the start of playback depends on when the main thread called play(); compare the shape
    sa = [x for x in a if x[1] != 0.0]
    sb = [x for x in b if x[1] != 0.0]
    assert [x[1:] for x in sa] == [x[1:] for x in sb]


@pytest.mark.skipif(os.environ.get("CI_NO_SUBPROCESS") == "1", reason="no subprocesses")
def test_module_importable_without_side_effects() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            "import hisrig.drivers.actuators, threading; print(threading.active_count())",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "1"


def test_commander_over_socketcand_drives_paced_sim(make_toy_bus: Callable[..., Any]) -> None:
    """Wall-clock heartbeat through python-can's socketcand client to the simulated servo."""
    from hisrig.drivers.socketcand import SocketcandServer

    # generous watchdog; wall-clock status and start-up timeouts as hang guards only: four threads
    # and a TCP hop on a busy machine can hold the status stream for more than half a second
    sim = make_toy_bus(realtime=True, servo={"watchdog_s": 0.5})
    limits = ActuatorLimits(status_timeout_s=5.0, startup_timeout_s=30.0)
    with SocketcandServer(sim).start() as server:
        client = can.Bus(interface="socketcand", host="127.0.0.1", port=server.port, channel="rig0")
        try:
            with ActuatorCommander(client, CODEC, limits=limits) as cmd:
                t = np.arange(250) * DT
                cmd.play(0.002 * np.sin(2 * np.pi * 2 * t) * np.sin(np.pi * t / t[-1]) ** 2)
                assert cmd.wait(timeout=10)
                status = cmd.status
            # the last frames cross the TCP hop after the commander is done
            assert wait_for(lambda: sim.servo.state.name in ("HOLDING", "DISABLED"), timeout=10)
        finally:
            client.shutdown()
    assert status is not None and status.state == ActuatorState.ENABLED
    targets = np.array([x for _, x in sim.simulator.targets])
    assert np.max(np.abs(targets)) == pytest.approx(
        0.002 * np.max(np.sin(2 * np.pi * 2 * t) * np.sin(np.pi * t / t[-1]) ** 2), rel=0.02
    )
    assert abs(targets[-1]) < 2e-6
    assert sim.servo.state.name in ("HOLDING", "DISABLED") and sim.servo.fault.name == "NONE"


def test_commander_is_thread_safe(rig_pair: tuple[can.BusABC, FakeServo]) -> None:
    bus, servo = rig_pair
    errors: list[BaseException] = []
    slow = ActuatorLimits(
        max_velocity_m_s=0.05,
        max_acceleration_m_s2=5.0,
        safe_velocity_m_s=0.05,
        safe_acceleration_m_s2=5.0,
        status_timeout_s=0.5,
    )
    with ActuatorCommander(bus, CODEC, limits=slow) as cmd:

        def hammer(seed: int) -> None:
            rng = np.random.default_rng(seed)
            try:
                for _ in range(200):
                    cmd.set_setpoint(float(rng.uniform(-0.004, 0.004)))
                    _ = cmd.stats
                    time.sleep(0.001)
            except BaseException as err:  # noqa: BLE001 - collected for the assertion
                errors.append(err)

        threads = [threading.Thread(target=hammer, args=(i,)) for i in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    assert errors == []
    cmds = servo.received_all()
    counters = [c.alive_counter for c in cmds]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(counters))
    on = np.array([c.setpoint for c in cmds if c.enable])
    assert_within_rate_limits(on, slow.max_velocity_m_s, slow.max_acceleration_m_s2)
    assert_safe_ending(cmds)


def test_going_safe_from_fast_motion_brakes_hard_then_ramps_gently(make_toy_bus: Callable[..., Any]) -> None:
    """Regression: the ramp to hold used the gentle acceleration from full speed and overshot."""
    bus = make_toy_bus()
    sent: list[can.Message] = []
    flag: list[float] = []

    def pump() -> None:  # single-threaded virtual time: exact and deterministic
        m = bus.recv(timeout=0.05)
        if m is not None:
            cmd.on_message_received(m)

    cmd = ActuatorCommander(bus, CODEC, limits=FAST, clock="bus", pump=pump, on_tx=sent.append)
    t = np.arange(5000) * DT
    fast = 0.01 * np.sin(2 * np.pi * 4.0 * t) * np.minimum(1.0, t / 0.25)  # up to 0.25 m/s
    with pytest.raises(RuntimeError, match="abort"), cmd:
        cmd.play(fast, cues=[(0.625, flag.append)])  # a zero crossing at full speed
        while not flag:
            pump()
        raise RuntimeError("abort")
    cmds = _decode_all(sent)
    on = np.array([c.setpoint for c in cmds if c.enable])
    after = np.array([c.setpoint for m, c in zip(sent, cmds, strict=True) if m.timestamp > flag[0]])
    # from about 0.25 m/s at x = 0: braking at max_acceleration stops within v^2/2a = 0.3 mm
    # (plus two cycles of reaction); coasting at safe_acceleration would run out 6 mm
    assert np.max(np.abs(after)) <= 0.25**2 / (2 * FAST.max_acceleration_m_s2) + 2 * 0.25 * DT + 2e-4
    assert_within_rate_limits(on, FAST.max_velocity_m_s, FAST.max_acceleration_m_s2)
    assert_safe_ending(cmds)


def test_limits_from_rig_use_the_servo_stroke() -> None:
    from hisrig.model.params import load_rig

    rig = load_rig("uts-half-car")
    assert ActuatorLimits.from_rig(rig).stroke_m == 0.05
    lim = ActuatorLimits.from_rig(rig, max_velocity_m_s=0.2)
    assert lim.max_velocity_m_s == 0.2 and lim.stroke_m == 0.05
    assert ActuatorLimits.from_rig(rig, stroke_m=0.02).stroke_m == 0.02


def test_rate_limiter_brakes_before_the_end_stop() -> None:
    # Regression (review): with a jumpy reference inside the stroke, the limited output overshot
    # the stroke by up to 7 mm and the end-stop clamp then stopped it in one cycle (250 m/s^2).
    rng = np.random.default_rng(1)
    dt, stroke, v_max, a_max = 0.002, 0.05, 0.5, 100.0
    worst_y, worst_a = 0.0, 0.0
    for _ in range(300):
        sig = rng.choice([0.005, 0.01, 0.02])
        ref = np.clip(stroke * 0.9 + np.cumsum(rng.normal(0, sig, 200)), -stroke, stroke)
        lim = RateLimiter(v_max, a_max, dt, float(ref[0]), stroke=stroke)
        y = np.array([lim.step(float(r)) for r in ref])
        worst_y = max(worst_y, float(np.abs(y).max()))
        sent = np.clip(y, -stroke, stroke)
        worst_a = max(worst_a, float(np.abs(np.diff(sent, 2)).max() / dt**2))
    # was 7.4 mm beyond and 2.5 x a_max, then 50 um and 1.12 x: now exact up to rounding
    assert worst_y <= stroke
    assert worst_a <= a_max * (1 + 1e-9)


def _status(t: float, age: float, state: ActuatorState = ActuatorState.FAULT) -> ActuatorStatus:
    return ActuatorStatus(t, state, 1, 0.0, age, 0)


def test_a_watchdog_fault_names_the_late_side(monkeypatch: pytest.MonkeyPatch) -> None:
    """The servo saw no command for 60 ms: was this process's heartbeat late, or the way to the
    servo?  Decided from this process's own send times (fake clock: exact, no machine speed)."""
    from hisrig.drivers import actuators, sensors

    perf = [1000.0]
    monkeypatch.setattr(actuators.time, "perf_counter", lambda: perf[0])
    monkeypatch.setattr(sensors.time, "perf_counter", lambda: perf[0])
    bus = can.Bus(interface="virtual", channel=f"cause-{uuid.uuid4().hex}")
    try:
        cmd = ActuatorCommander(bus, CODEC, limits=ActuatorLimits())
        cmd.clock.update(10.0)  # bus time 10 s at perf 1000 s
        # heartbeat on time until 1000.1, then nothing for 70 ms (this process stalled)
        cmd._recent_sends.extend(1000.0 + k * DT for k in range(51))
        perf[0] = 1000.17
        cmd.clock.update(10.17)  # the status arrives on time
        with cmd._lock:
            ours = cmd._watchdog_cause(_status(10.17, 0.06))
        assert "hisrig's heartbeat was late" in ours and "70.0 ms" not in ours and "60.0 ms" in ours
        # the heartbeat kept going, but the servo saw nothing for 60 ms: late on the way
        cmd._recent_sends.extend(1000.1 + k * DT for k in range(1, 36))
        with cmd._lock:
            theirs = cmd._watchdog_cause(_status(10.17, 0.06))
        assert "sent ACT_CMD on time (longest gap 2.0 ms)" in theirs and "late by about 58 ms on the way" in theirs
        # a status that arrives 300 ms late: the servo's silence lies 300 ms back on our clock
        perf[0] = 1000.47
        with cmd._lock:
            delayed = cmd._watchdog_cause(_status(10.17, 0.06))
        assert "on the way" in delayed and "the frames received lag the bus by 0.300 s" in delayed
        # no usable command age, or a silence longer than the sends kept: said, not left blank
        with cmd._lock:
            unknown = cmd._watchdog_cause(_status(10.17, 0.0))
        assert "command age of 0.0 s" in unknown and "cannot be told" in unknown
        cmd._recent_sends.extend(1000.2 + k * DT for k in range(cmd._recent_sends.maxlen))
        with cmd._lock:
            forgotten = cmd._watchdog_cause(_status(10.17, 20.0))
        assert "20000.0 ms" in forgotten and "cannot be told" in forgotten
    finally:
        bus.shutdown()


def test_a_startup_timeout_names_a_receive_lag(monkeypatch: pytest.MonkeyPatch) -> None:
    """Status frames that queue unread in this process (a starved host) are named as such."""
    from hisrig.drivers import actuators, sensors

    perf = [1000.0]
    monkeypatch.setattr(actuators.time, "perf_counter", lambda: perf[0])
    monkeypatch.setattr(sensors.time, "perf_counter", lambda: perf[0])
    bus = can.Bus(interface="virtual", channel=f"lag-{uuid.uuid4().hex}")
    try:
        cmd = ActuatorCommander(bus, CODEC, limits=ActuatorLimits())
        cmd.clock.update(10.0)
        perf[0] = 1001.0
        cmd.clock.update(10.2)  # 1 s later the newest frame read is stamped 0.2 s: 0.8 s behind
        with cmd._lock:
            note = cmd._receive_lag_note()
        assert note.startswith("; the frames received lag the bus by 0.800 s")
        cmd.clock.update(11.0)  # caught up
        with cmd._lock:
            assert cmd._receive_lag_note() == ""
            cmd._status = _status(11.0, 6.5535, ActuatorState.DISABLED)
            assert cmd._status_note().endswith("state=disabled at t=11.000000 s, no ACT_CMD received yet: the commands do not reach it")
            cmd._status = _status(11.0, 0.0123, ActuatorState.DISABLED)
            assert cmd._status_note().endswith("its last ACT_CMD 12.3 ms before")
        assert cmd._send(0.0, False, 0.0)  # the first ACT_CMD: bus time 11.0 at perf 1001
        perf[0] = 1003.0
        with cmd._lock:
            # a status stamped before it says nothing about the commands: the statuses are late
            cmd._status = _status(10.5, 6.5535, ActuatorState.DISABLED)
            assert cmd._status_note().endswith(
                "no ACT_CMD received yet, but it was stamped 0.500 s before hisrig's first ACT_CMD went out: "
                "the statuses received are late by at least 2.500 s (frames queued unread: this process "
                "reads the bus slower than it sends, or it was not read for a while)"
            )
            cmd._status = _status(11.3, 6.5535, ActuatorState.DISABLED)
            assert cmd._status_note().endswith(
                "no ACT_CMD received yet 0.300 s after hisrig's first ACT_CMD went out: the commands do not reach it"
            )
    finally:
        bus.shutdown()
