"""ActuatorCommander: the safe-state paths when something goes wrong on the way there.

Each test breaks one thing (a dying heartbeat, a bus that refuses frames during the ramp, an
actuator fault while ramping, a second shutdown, SIGTERM during the ramp) and checks that the
actuator still ends in its safe state: the frames that reached it stay within the limits, the
last ones disable it, nothing hangs and nothing escapes from ``close()``.

Far ends: the simulated rig bus ``hisrig_sim`` on the conftest toy source, pumped from the test
thread (virtual time, deterministic, immune to a loaded machine), and python-can's ``virtual``
interface with the small fake servo of ``test_actuators.py`` for the wall-clock heartbeat.
Waits are on events and states with generous timeouts, never on sleeps of a guessed length.
Signals are sent to the process (``os.kill``, as a shell or a service manager does), not with
``signal.raise_signal`` from a helper thread: that targets the calling thread, and a main thread
blocked in a long sleep then handles the signal only when the sleep ends.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.drivers.session import terminate_on_sigterm
from hisrig.errors import ActuatorFault
from hisrig.frames import ActuatorCommand

pytestmark = pytest.mark.timeout(120)

_spec = importlib.util.spec_from_file_location("_t_act", Path(__file__).with_name("test_actuators.py"))
assert _spec is not None and _spec.loader is not None
_t_act = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_t_act)
FakeServo = _t_act.FakeServo
assert_safe_ending = _t_act.assert_safe_ending
assert_within_rate_limits = _t_act.assert_within_rate_limits

DT = 0.002
CODEC = FrameCodec()
LIMITS = ActuatorLimits(
    stroke_m=0.05,
    max_velocity_m_s=0.5,
    max_acceleration_m_s2=100.0,
    safe_velocity_m_s=0.05,
    safe_acceleration_m_s2=2.0,
    status_timeout_s=0.5,  # wall-clock tests share a 2-core machine
    startup_timeout_s=10.0,
)
GENEROUS_S = 30.0


class FlakyBus(can.BusABC):
    """A bus that forwards to ``inner`` but lets the test make ``send`` fail.

    ``arm(fail_after, n_fail, exc)``: after ``fail_after`` more good sends, the next ``n_fail``
    sends raise ``exc`` (``n_fail=None``: all of them).  Counts attempts and failures.
    """

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.channel_info = "flaky"
        self.attempts = 0
        self.failures = 0
        self._lock = threading.Lock()
        self._good_left: int | None = None
        self._fail_left: int | None = 0
        self._exc: Callable[[], BaseException] = lambda: can.CanOperationError("tx refused")
        super().__init__(channel="flaky")

    def arm(
        self, fail_after: int = 0, n_fail: int | None = None, exc: Callable[[], BaseException] | None = None
    ) -> None:
        with self._lock:
            self._good_left = fail_after
            self._fail_left = n_fail
            if exc is not None:
                self._exc = exc

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            self.attempts += 1
            if self._good_left is not None:
                if self._good_left > 0:
                    self._good_left -= 1
                elif self._fail_left is None or self._fail_left > 0:
                    if self._fail_left is not None:
                        self._fail_left -= 1
                    self.failures += 1
                    raise self._exc()
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()


def decode(frames: list[can.Message]) -> list[ActuatorCommand]:
    out = [CODEC.decode(m) for m in frames]
    assert all(isinstance(c, ActuatorCommand) for c in out)
    return out  # type: ignore[return-value]


def disable_tail(cmds: list[ActuatorCommand]) -> int:
    """Number of enable=0 frames after the last enabled one."""
    last_on = max(i for i, c in enumerate(cmds) if c.enable)
    return len(cmds) - last_on - 1


def when(
    pred: Callable[[], bool], action: Callable[[], None], timeout: float = GENEROUS_S, *, start: bool = True
) -> threading.Thread:
    """A thread that runs ``action`` as soon as ``pred()`` holds (polled, generous timeout)."""
    fired = threading.Event()

    def run() -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                action()
                fired.set()
                return
            time.sleep(0.001)

    th = threading.Thread(target=run, daemon=True)
    th.fired = fired  # type: ignore[attr-defined]
    if start:
        th.start()
    return th


def wait_for(pred: Callable[[], bool], timeout: float = GENEROUS_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


# ----------------------------------------------------------------- pumped virtual-time rig


class PumpedRig:
    """A commander on ``FlakyBus(hisrig_sim)``, heartbeat on the bus clock, pumped by the test."""

    def __init__(self, sim: Any, limits: ActuatorLimits = LIMITS) -> None:
        self.sim = sim
        self.bus = FlakyBus(sim)
        self.sent: list[can.Message] = []
        self.cmd = ActuatorCommander(
            self.bus, CODEC, limits=limits, clock="bus", pump=self.pump, on_tx=self.sent.append
        )

    def pump(self) -> None:
        msg = self.sim.recv(timeout=0.05)
        if msg is not None:
            self.cmd.on_message_received(msg)

    def run_until(self, pred: Callable[[], bool], max_frames: int = 200_000) -> None:
        for _ in range(max_frames):
            if pred():
                return
            self.pump()
        raise AssertionError("condition not reached in simulated time")

    def at(self, x: float) -> bool:
        return bool(self.sent) and abs(decode(self.sent[-1:])[0].setpoint - x) < 2e-7 and self.cmd._limiter.at_rest

    def servo_targets(self) -> np.ndarray:
        return np.array([x for _, x in self.sim.simulator.targets])


@pytest.fixture
def pumped(make_toy_bus: Callable[..., Any]) -> Iterator[PumpedRig]:
    rig = PumpedRig(make_toy_bus())
    yield rig
    rig.bus.shutdown()


def test_transient_send_failures_during_the_ramp_keep_the_received_frames_within_limits(
    pumped: PumpedRig,
) -> None:
    """A few refused frames mid-ramp: the servo's frames stay within the (gentle) limits."""
    cmd = pumped.cmd
    cmd.start()
    cmd.set_setpoint(0.01)
    pumped.run_until(lambda: pumped.at(0.01))
    n_before = len(pumped.servo_targets())
    pumped.bus.arm(fail_after=40, n_fail=6)  # six frames in a row refused, well inside the ramp
    cmd.close()
    assert cmd.stopped and cmd.fault is None  # fewer than ten in a row is not a fault
    assert pumped.bus.failures == 6 and cmd.stats.send_errors == 6
    targets = pumped.servo_targets()
    ramp = targets[n_before - 1 :]
    # frame by frame as the servo received them: the gentle ramp limits, no jump over the gap
    assert_within_rate_limits(ramp, LIMITS.safe_velocity_m_s, LIMITS.safe_acceleration_m_s2)
    assert_within_rate_limits(targets, LIMITS.max_velocity_m_s, LIMITS.max_acceleration_m_s2)
    assert_safe_ending(decode(pumped.sent), limits=LIMITS)
    assert pumped.sim.servo.state.name in ("HOLDING", "DISABLED")


def test_a_bus_that_refuses_everything_during_the_ramp_does_not_hang_close(pumped: PumpedRig) -> None:
    cmd = pumped.cmd
    cmd.start()
    cmd.set_setpoint(0.01)
    pumped.run_until(lambda: pumped.at(0.01))
    pumped.bus.arm(fail_after=20, n_fail=None)
    attempts_before = pumped.bus.attempts
    cmd.close()  # must return, and not raise the bus error
    assert cmd.stopped
    assert cmd.fault is not None and "sends failing" in str(cmd.fault)
    # gave up after a bounded number of attempts (it does not retry for the whole close timeout)
    assert pumped.bus.attempts - attempts_before < 20 + 200
    with pytest.raises(ActuatorFault, match="sends failing"):
        cmd.check()


def test_send_failures_while_running_go_safe_once_the_bus_recovers(pumped: PumpedRig) -> None:
    cmd = pumped.cmd
    cmd.start()
    cmd.set_setpoint(0.01)
    pumped.run_until(lambda: pumped.at(0.01))
    pumped.bus.arm(fail_after=0, n_fail=12)  # ten in a row is a fault: the commander goes safe
    pumped.run_until(lambda: cmd.fault is not None)
    pumped.run_until(lambda: cmd.stopped)
    assert "sends failing" in str(cmd.fault)
    targets = pumped.servo_targets()
    assert_within_rate_limits(targets, LIMITS.max_velocity_m_s, LIMITS.max_acceleration_m_s2)
    assert_safe_ending(decode(pumped.sent), limits=LIMITS)
    cmd.close()


def test_interrupt_inside_a_bus_clock_tick_does_not_skip_a_frame(pumped: PumpedRig) -> None:
    """Ctrl-C landing inside the tick (pump mode): the limiter does not run ahead of the frames."""
    cmd = pumped.cmd
    cmd.start()
    cmd.set_setpoint(0.01)
    pumped.run_until(lambda: len(pumped.sent) > 30)
    pumped.bus.arm(fail_after=0, n_fail=1, exc=KeyboardInterrupt)
    with pytest.raises(KeyboardInterrupt):
        pumped.run_until(lambda: False, max_frames=1000)
    cmd.close()
    targets = pumped.servo_targets()
    assert_within_rate_limits(targets, LIMITS.max_velocity_m_s, LIMITS.max_acceleration_m_s2)
    assert_safe_ending(decode(pumped.sent), limits=LIMITS)


def test_double_close_is_one_safe_sequence(pumped: PumpedRig) -> None:
    cmd = pumped.cmd
    with cmd:
        cmd.set_setpoint(0.004)
        pumped.run_until(lambda: pumped.at(0.004))
        cmd.close()
        n = len(pumped.sent)
        cmd.close()
    cmd.close()
    assert len(pumped.sent) == n  # nothing more after the first safe sequence
    cmds = decode(pumped.sent)
    assert_safe_ending(cmds, limits=LIMITS)
    assert disable_tail(cmds) == cmd.disable_cycles


def test_close_after_the_bus_was_shut_down_does_not_raise(make_toy_bus: Callable[..., Any]) -> None:
    """The owner closed the bus first (wrong order): the commander records it, close() returns."""
    rig = PumpedRig(make_toy_bus())
    cmd = rig.cmd
    cmd.start()
    cmd.set_setpoint(0.002)
    rig.run_until(lambda: rig.at(0.002))
    rig.bus.arm(fail_after=0, n_fail=None, exc=lambda: can.CanOperationError("Cannot operate on a closed bus"))
    cmd.close()
    assert cmd.stopped and cmd.fault is not None


# ---------------------------------------------------------------- wall-clock heartbeat thread


@pytest.fixture
def wall_rig() -> Iterator[tuple[FlakyBus, Any]]:
    channel = f"safe-{uuid.uuid4().hex}"
    inner = can.Bus(channel, interface="virtual")
    bus = FlakyBus(inner)
    servo = FakeServo(channel)
    yield bus, servo
    servo.close()
    bus.shutdown()
    inner.shutdown()


def _at(servo: Any, x: float) -> Callable[[], bool]:
    return lambda: abs(servo.position - x) < 1e-6


def test_an_exception_in_the_heartbeat_thread_still_ramps_to_hold(
    wall_rig: tuple[FlakyBus, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    bus, servo = wall_rig
    with pytest.raises(ActuatorFault, match="heartbeat"), ActuatorCommander(bus, CODEC, limits=LIMITS) as cmd:
        cmd.set_setpoint(0.003)
        assert wait_for(_at(servo, 0.003))
        real_step = cmd._limiter.step
        calls = [0]

        def step_once_broken(r: float) -> float:
            calls[0] += 1
            if calls[0] == 1:
                raise RuntimeError("a bug in the tick")
            return real_step(r)

        monkeypatch.setattr(cmd._limiter, "step", step_once_broken)
        assert wait_for(lambda: cmd.stopped)
    assert cmd._thread is not None and not cmd._thread.is_alive()
    assert_safe_ending(servo.received_all(), limits=LIMITS)  # a proper ramp to hold, then disabled


def test_a_heartbeat_that_keeps_failing_disables_directly(
    wall_rig: tuple[FlakyBus, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    bus, servo = wall_rig
    with pytest.raises(ActuatorFault, match="heartbeat"), ActuatorCommander(bus, CODEC, limits=LIMITS) as cmd:
        cmd.set_setpoint(0.003)
        assert wait_for(_at(servo, 0.003))

        def broken(r: float) -> float:
            raise RuntimeError("the limiter is broken")

        monkeypatch.setattr(cmd._limiter, "step", broken)
        assert wait_for(lambda: cmd.stopped)
    assert cmd._thread is not None and not cmd._thread.is_alive()
    cmds = servo.received_all()
    assert not cmds[-1].enable and all(not c.enable for c in cmds[-cmd.disable_cycles :])


def test_broken_pipe_from_send_in_the_heartbeat_thread(wall_rig: tuple[FlakyBus, Any]) -> None:
    """A socketcand link that drops raises OSError, not CanError: still no dead, silent thread."""
    bus, servo = wall_rig
    cmd = ActuatorCommander(bus, CODEC, limits=LIMITS)
    cmd.start()
    cmd.set_setpoint(0.003)
    assert wait_for(_at(servo, 0.003))
    bus.arm(fail_after=5, n_fail=3, exc=lambda: BrokenPipeError(32, "Broken pipe"))
    assert wait_for(lambda: bus.failures == 3)
    assert cmd.fault is None and cmd.state == "running"  # three refused frames: carried on
    bus.arm(fail_after=5, n_fail=None, exc=lambda: BrokenPipeError(32, "Broken pipe"))
    assert wait_for(lambda: cmd.fault is not None)
    cmd.close()  # returns, and does not raise the OSError
    assert cmd.stopped and "sends failing" in str(cmd.fault)
    assert cmd._thread is not None and not cmd._thread.is_alive()
    assert cmd.stats.send_errors >= 10


def test_actuator_fault_while_ramping_still_ends_disabled(wall_rig: tuple[FlakyBus, Any]) -> None:
    bus, servo = wall_rig
    cmd = ActuatorCommander(bus, CODEC, limits=LIMITS)
    with pytest.raises(ActuatorFault, match="fault=following_error"), cmd:
        cmd.set_setpoint(0.01)  # 0.2 s of ramp back at the safe velocity
        assert wait_for(_at(servo, 0.01))
        injector = when(lambda: cmd.state == "stopping", lambda: servo.inject_fault(3))
    assert injector.fired.is_set()  # type: ignore[attr-defined]
    assert cmd.stopped and cmd.fault is not None
    assert_safe_ending(servo.received_all(), limits=LIMITS)


def test_two_threads_closing_at_once_make_one_safe_sequence(wall_rig: tuple[FlakyBus, Any]) -> None:
    bus, servo = wall_rig
    cmd = ActuatorCommander(bus, CODEC, limits=LIMITS)
    cmd.start()
    cmd.set_setpoint(0.004)
    assert wait_for(_at(servo, 0.004))
    errors: list[BaseException] = []

    def close() -> None:
        try:
            cmd.close()
        except BaseException as err:  # noqa: BLE001 - collected for the assertion
            errors.append(err)

    threads = [threading.Thread(target=close) for _ in range(3)]
    for th in threads:
        th.start()
    cmd.close()
    for th in threads:
        th.join(GENEROUS_S)
    assert errors == [] and cmd.stopped
    cmds = servo.received_all()
    assert_safe_ending(cmds, limits=LIMITS)
    assert disable_tail(cmds) == cmd.disable_cycles


@pytest.fixture
def default_sigint() -> Iterator[None]:
    """Ctrl-C raises KeyboardInterrupt here even if the test runner was started with SIGINT ignored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_sigterm_during_the_ramp_is_deferred(wall_rig: tuple[FlakyBus, Any]) -> None:
    bus, servo = wall_rig
    cmd = ActuatorCommander(bus, CODEC, limits=LIMITS)
    state_at_signal: list[str] = []

    def terminate() -> None:
        with cmd._lock:  # the heartbeat cannot end the ramp between the check and the signal
            state_at_signal.append(cmd.state)
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(SystemExit) as exc_info, terminate_on_sigterm():
        sender = None
        try:
            with cmd:
                cmd.set_setpoint(0.02)  # 0.4 s of ramp back at the safe velocity
                assert wait_for(_at(servo, 0.02))
                sender = when(lambda: cmd.state == "stopping", terminate)
            # the block ended normally; close() ramps; SIGTERM lands during the ramp
        finally:
            if sender is not None:
                sender.join(GENEROUS_S)  # the signal is delivered inside the handler's context
    assert exc_info.value.code == 128 + signal.SIGTERM
    assert state_at_signal == ["stopping"]
    assert cmd.stopped
    assert_safe_ending(servo.received_all(), limits=LIMITS)


def test_sigterm_twice_during_the_ramp(wall_rig: tuple[FlakyBus, Any]) -> None:
    bus, servo = wall_rig
    cmd = ActuatorCommander(bus, CODEC, limits=LIMITS)
    states: list[str] = []

    def two_signals() -> None:  # no assert in here: a failure in a thread would go unseen
        os.kill(os.getpid(), signal.SIGTERM)
        wait_for(lambda: cmd.state == "stopping")
        n = len(servo.received())
        wait_for(lambda: len(servo.received()) > n + 5 or cmd.stopped)
        with cmd._lock:
            states.append(cmd.state)
            os.kill(os.getpid(), signal.SIGTERM)  # ignored by the handler while shutting down

    # the thread exists before it can signal, so the join below always happens (the first
    # SIGTERM may land while the main thread is still starting it)
    sender = when(lambda: True, two_signals, start=False)
    with pytest.raises(SystemExit) as exc_info, terminate_on_sigterm():
        try:
            with cmd:
                cmd.set_setpoint(0.02)
                assert wait_for(_at(servo, 0.02))
                sender.start()
                time.sleep(GENEROUS_S)  # interrupted by the first SIGTERM
        finally:
            if sender.ident is not None:
                sender.join(GENEROUS_S)  # both signals are delivered inside the handler's context
    assert exc_info.value.code == 128 + signal.SIGTERM
    assert states == ["stopping"]  # the second one landed during the ramp too
    assert cmd.stopped
    assert_safe_ending(servo.received_all(), limits=LIMITS)


def test_ctrl_c_twice_during_the_ramp_is_deferred(wall_rig: tuple[FlakyBus, Any], default_sigint: None) -> None:
    bus, servo = wall_rig
    cmd = ActuatorCommander(bus, CODEC, limits=LIMITS)
    cmd.start()
    cmd.set_setpoint(0.02)
    assert wait_for(_at(servo, 0.02))
    states: list[str] = []

    def interrupt() -> None:
        for _ in range(2):
            with cmd._lock:
                states.append(cmd.state)
                os.kill(os.getpid(), signal.SIGINT)
            n = len(servo.received())
            wait_for(lambda n=n: len(servo.received()) > n + 5 or cmd.stopped)  # type: ignore[misc]

    sender = when(lambda: cmd.state == "stopping", interrupt)
    with pytest.raises(KeyboardInterrupt):
        try:
            cmd.close()
        finally:
            sender.join(GENEROUS_S)  # a late second interrupt lands in here, still caught
    assert states == ["stopping", "stopping"]
    assert cmd.stopped
    assert_safe_ending(servo.received_all(), limits=LIMITS)
