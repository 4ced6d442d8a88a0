"""The simulated servo controller: state machine, watchdog, stroke check, alive counter, recovery."""

from __future__ import annotations

from typing import Any

import can
import cantools
import pytest

from hisrig.drivers.servo import ServoConfig, ServoController, ServoFault, ServoState
from hisrig.model.params import load_rig, resolve_dbc_path

DB = cantools.database.load_file(str(resolve_dbc_path(load_rig())))
CMD = DB.get_message_by_name("ACT_CMD")
MS = 1_000_000  # ns


class FakeActuator:
    def __init__(self) -> None:
        self.targets: list[float] = []
        self.enabled: list[bool] = []
        self.position = 0.0

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        assert left is not None
        self.targets.append(left)

    def set_actuator_enabled(self, enabled: bool) -> None:
        self.enabled.append(enabled)


def _servo(**kw: Any) -> tuple[ServoController, FakeActuator]:
    act = FakeActuator()
    return ServoController(act, ServoConfig(**kw), lambda: act.position), act


def _feed(servo: ServoController, t0_ms: int, n: int, setpoint: float, enable: bool, alive0: int) -> int:
    for i in range(n):
        t = (t0_ms + 2 * i) * MS
        servo.on_time(t)
        servo.on_command(t, setpoint, enable, (alive0 + i) & 0xFF)
    return (alive0 + n) & 0xFF


def test_enable_follow_disable_hold_then_off() -> None:
    servo, act = _servo(hold_time_s=0.1)
    assert servo.state is ServoState.DISABLED and act.enabled == [False]
    alive = _feed(servo, 0, 10, 0.004, True, 0)
    assert servo.state is ServoState.ENABLED
    assert act.enabled[-1] is True and act.targets[-1] == 0.004
    _feed(servo, 20, 1, 0.0, False, alive)
    assert servo.state is ServoState.HOLDING and act.enabled[-1] is False
    servo.on_time(20 * MS + 99 * MS)
    assert servo.state is ServoState.HOLDING
    servo.on_time(20 * MS + 100 * MS)
    assert servo.state is ServoState.DISABLED and servo.fault is ServoFault.NONE


def test_watchdog_fault_holds_position_and_needs_fresh_enable() -> None:
    servo, act = _servo(watchdog_s=0.05)
    alive = _feed(servo, 0, 10, 0.003, True, 0)  # last command at 18 ms
    act.position = 0.0029
    servo.on_time(18 * MS + 50 * MS)
    assert servo.state is ServoState.ENABLED  # exactly the watchdog time: still fine
    assert servo.next_deadline_ns() == 18 * MS + 50 * MS + 1
    servo.on_time(18 * MS + 50 * MS + 1)
    assert (servo.state, servo.fault) == (ServoState.FAULT, ServoFault.WATCHDOG)
    assert act.targets[-1] == 0.0029  # holds where the pad is
    # commands with enable=1 do not clear the fault
    alive = _feed(servo, 100, 5, 0.001, True, alive)
    assert servo.state is ServoState.FAULT and act.targets[-1] == 0.0029
    # a fresh disable acknowledges, then enable works again
    alive = _feed(servo, 120, 1, 0.0, False, alive)
    assert (servo.state, servo.fault) == (ServoState.DISABLED, ServoFault.NONE)
    _feed(servo, 122, 1, 0.001, True, alive)
    assert servo.state is ServoState.ENABLED and act.targets[-1] == 0.001


def test_setpoint_beyond_stroke_rejected_and_held() -> None:
    servo, act = _servo(stroke_m=0.05)
    alive = _feed(servo, 0, 3, 0.01, True, 0)
    act.position = 0.0099
    _feed(servo, 6, 1, 0.0501, True, alive)
    assert (servo.state, servo.fault) == (ServoState.FAULT, ServoFault.SETPOINT_OUT_OF_RANGE)
    assert 0.0501 not in act.targets and act.targets[-1] == 0.0099
    assert servo.commands_rejected == 1
    # from DISABLED: an out-of-range enable never enables
    servo2, act2 = _servo(stroke_m=0.05)
    _feed(servo2, 0, 1, -0.06, True, 0)
    assert servo2.state is ServoState.FAULT and act2.enabled == [False, False]
    _feed(servo2, 2, 1, float("nan"), True, 1)
    assert servo2.state is ServoState.FAULT


def test_alive_counter_frozen_sender_trips_watchdog() -> None:
    servo, _ = _servo(watchdog_s=0.05)
    _feed(servo, 0, 5, 0.001, True, 0)
    for i in range(40):  # frames keep coming, but the counter is stuck
        t = (10 + 2 * i) * MS
        servo.on_time(t)
        servo.on_command(t, 0.001, True, 4)
    assert servo.alive_repeats == 40
    assert servo.fault is ServoFault.WATCHDOG
    # a jump of the counter is accepted (lost frames), and counted
    servo3, _ = _servo()
    servo3.on_command(0, 0.0, True, 0)
    servo3.on_command(2 * MS, 0.0, True, 5)
    assert servo3.alive_gaps == 1 and servo3.state is ServoState.ENABLED


def test_config_from_rig_table_and_overrides() -> None:
    assert ServoConfig.from_mapping(None) == ServoConfig()
    cfg = ServoConfig.from_mapping({"actuator_stroke": 0.04, "servo": {"watchdog_s": 0.02}})
    assert (cfg.stroke_m, cfg.watchdog_s, cfg.hold_time_s) == (0.04, 0.02, 0.5)
    assert ServoConfig.from_mapping({"actuator_stroke": 0.04}, stroke_m=0.03).stroke_m == 0.03
    with pytest.raises(ValueError, match="watchdog_s"):
        ServoConfig(watchdog_s=0.0)
    with pytest.raises(ValueError, match="unknown setting"):
        ServoConfig.from_mapping(None, watchdog=0.1)


# -- through the bus ---------------------------------------------------------------------


def _cmd(setpoint: float, enable: bool, alive: int) -> can.Message:
    data = CMD.encode({"actuator_setpoint": setpoint, "enable": int(enable), "alive_counter": alive})
    return can.Message(arbitration_id=0x50, data=data, is_extended_id=False)


def _drive(
    bus: Any, until_s: float, setpoint: float, enable: bool, alive: int, period_s: float = 0.002
) -> tuple[int, list[dict[str, Any]]]:
    """Consume frames up to ``until_s``, sending ACT_CMD every ``period_s``; ACT_STATUS decoded."""
    status = []
    next_t = bus.sim_time
    while True:
        msg = bus.recv(timeout=1.0)
        assert msg is not None
        if msg.arbitration_id == 0x60:
            status.append({"t": msg.timestamp, **DB.decode_message(0x60, msg.data)})
        if msg.timestamp >= until_s:
            return alive, status
        if period_s and msg.timestamp >= next_t:
            bus.send(_cmd(setpoint, enable, alive))
            alive = (alive + 1) & 0xFF
            next_t += period_s


def test_bus_servo_follows_then_watchdog_then_recovers(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    alive, status = _drive(bus, 0.2, 0.004, True, 0)
    assert status[-1]["actuator_state"] == "enabled"
    assert status[-1]["actuator_position"] == pytest.approx(0.004, abs=4e-6)
    assert status[-1]["actuator_command_age"] < 0.003
    # commands stop: watchdog after 50 ms
    _, status = _drive(bus, 0.35, 0.0, True, alive, period_s=0.0)
    faulted = [s for s in status if s["actuator_state"] == "fault"]
    assert faulted and faulted[0]["actuator_fault"] == "watchdog"
    assert 0.05 < faulted[0]["actuator_command_age"] < 0.065
    assert faulted[0]["t"] - 0.2 == pytest.approx(0.055, abs=0.011)
    assert bus.servo.transitions[-1][1] is ServoState.FAULT
    # enable=1 alone does not recover; a disable then an enable does
    alive, status = _drive(bus, 0.4, 0.002, True, alive)
    assert status[-1]["actuator_state"] == "fault"
    # the rejected commands are no commands: the age still counts from the last valid one, so
    # a commander reads how long the silence that tripped the watchdog lasted
    assert status[-1]["actuator_command_age"] == pytest.approx(status[-1]["t"] - 0.2, abs=0.005)
    alive, status = _drive(bus, 0.45, 0.0, False, alive)
    assert status[-1]["actuator_state"] == "disabled" and status[-1]["actuator_fault"] == "none"
    alive, status = _drive(bus, 0.6, 0.002, True, alive)
    assert status[-1]["actuator_state"] == "enabled"
    assert status[-1]["actuator_position"] == pytest.approx(0.002, abs=4e-6)


def test_bus_setpoint_out_of_stroke_is_rejected(make_toy_bus: Any) -> None:
    bus = make_toy_bus(servo={"stroke_m": 0.01})
    alive, _ = _drive(bus, 0.1, 0.005, True, 0)
    alive, status = _drive(bus, 0.15, 0.02, True, alive)
    assert status[-1]["actuator_state"] == "fault"
    assert status[-1]["actuator_fault"] == "setpoint_out_of_range"
    assert status[-1]["actuator_position"] == pytest.approx(0.005, abs=1e-4)
    assert max(t for _, t in bus.simulator.targets) <= 0.01


def test_bus_lost_command_frames_trip_the_watchdog(make_toy_bus: Any) -> None:
    bus = make_toy_bus(faults="drop:0x50=1.0")
    _, status = _drive(bus, 0.15, 0.004, True, 0)
    assert all(s["actuator_state"] == "disabled" for s in status)  # never saw a command
    assert bus.servo.commands_accepted == 0
    assert bus.stats["dropped_fault"] == bus.stats["per_id"][0x50] > 50  # they took wire time


def test_real_simulator_pad_follows_setpoint() -> None:
    pytest.importorskip("hisrig.sim")
    from hisrig.drivers.simbus import SimulatedRigBus

    with SimulatedRigBus("rig0", seed=0) as bus:
        _, status = _drive(bus, 0.4, 0.003, True, 0)
        assert status[-1]["actuator_state"] == "enabled"
        assert status[-1]["actuator_position"] == pytest.approx(0.003, abs=3e-4)
        road = None
        while road is None:
            msg = bus.recv(timeout=0.01)
            if msg is not None and msg.arbitration_id == 0x100:
                road = DB.decode_message(0x100, msg.data)["road_left"]
        assert road == pytest.approx(0.003, abs=3e-4)


def test_following_error_fault_when_enabled() -> None:
    servo, act = _servo(following_error_m=0.001, following_time_s=0.02)
    _feed(servo, 0, 1, 0.004, True, 0)
    servo.check_following(0, 0.0)  # 4 mm behind: the timer starts
    servo.check_following(10 * MS, 0.0035)  # within 1 mm: reset
    servo.check_following(20 * MS, 0.0)
    servo.check_following(30 * MS, 0.0)
    assert servo.state is ServoState.ENABLED
    act.position = 0.0
    servo.check_following(40 * MS, 0.0)
    assert (servo.state, servo.fault) == (ServoState.FAULT, ServoFault.FOLLOWING_ERROR)
    assert act.targets[-1] == 0.0
    off, _ = _servo()  # disabled by default
    _feed(off, 0, 1, 0.004, True, 0)
    for k in range(10):
        off.check_following(k * 10 * MS, 0.0)
    assert off.state is ServoState.ENABLED


def test_bus_following_error_with_a_slow_pad(make_toy_bus: Any, toy_source: Any) -> None:
    from hisrig.drivers.simbus import SimulatedRigBus

    with SimulatedRigBus(
        "rig0", simulator=toy_source(0, tau_s=0.5), servo={"following_error_m": 0.001, "following_time_s": 0.03}
    ) as bus:
        _, status = _drive(bus, 0.3, 0.01, True, 0)
        assert status[-1]["actuator_state"] == "fault"
        assert status[-1]["actuator_fault"] == "following_error"
