"""The pre-test check's verdicts on synthetic signals with known flat lines, limits, rates and noise,
and its run on the simulated bus (virtual time) with a stuck sensor."""

from __future__ import annotations

import math
from typing import Any

import can
import numpy as np
import pytest

from hisrig.drivers.check import (
    ActuatorAnswer,
    CheckReport,
    CheckThresholds,
    SignalSpec,
    evaluate_check,
    evaluate_signal,
    signal_specs,
)
from hisrig.drivers.check_bus import run_check
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.drivers.simbus import parse_faults
from hisrig.io.dbc import dbc_layout
from hisrig.model.params import load_rig, resolve_dbc_path

pytestmark = pytest.mark.timeout(120)

LSB = 2e-6
SPEC = SignalSpec("body_disp_left", "RIG_BODY_DISP", 0x101, "m", 0.001, LSB, -0.065536, 0.065534)


def quantised(x: np.ndarray) -> np.ndarray:
    """``x`` on the DBC's LSB grid, as a decoder returns it."""
    return np.round(x / LSB) * LSB


def noise(n: int, sigma: float, seed: int = 1) -> np.ndarray:
    return quantised(np.random.default_rng(seed).normal(0.0, sigma, n))


def test_healthy_signal_is_go_with_its_noise_in_units() -> None:
    sigma = 5 * LSB
    v = evaluate_signal(SPEC, noise(2000, sigma), 2.0)
    assert v.go and v.problems == ()
    assert v.flat is False and v.at_limit is None
    assert v.rate_hz == pytest.approx(1000.0) and v.expected_hz == pytest.approx(1000.0)
    # std(diff)/sqrt(2) of white noise is its std (quantisation adds LSB^2/12 in variance)
    assert v.noise == pytest.approx(math.sqrt(sigma**2 + LSB**2 / 12), rel=0.06)
    assert v.to_dict()["unit"] == "m"


def test_noise_ignores_a_slow_drift() -> None:
    t = np.arange(2000) / 1000.0
    x = quantised(1e-3 * np.sin(2 * np.pi * 0.5 * t) + np.random.default_rng(2).normal(0, 5 * LSB, t.size))
    v = evaluate_signal(SPEC, x, 2.0)
    assert v.noise == pytest.approx(5 * LSB, rel=0.1)  # the 1 mm drift is not noise


def test_flat_line_whole_window_and_part_way() -> None:
    whole = evaluate_signal(SPEC, np.full(2000, 1.234e-3), 2.0)
    assert not whole.go and whole.flat is True and whole.flat_run == 2000
    assert any("flat line at 0.001234 m for 2000 of 2000 samples" in p for p in whole.problems)
    x = noise(2000, 5 * LSB)
    x[1200:] = x[1200]  # stuck from sample 1200: 800 samples = 0.8 s
    part = evaluate_signal(SPEC, x, 2.0)
    assert part.flat is True and part.flat_run == 800
    assert any("for 800 of 2000 samples (0.8 s)" in p for p in part.problems)
    # a run below the share is not a flat line (a short rest of a noisy signal)
    x = noise(2000, 5 * LSB)
    x[100:400] = x[100]
    assert evaluate_signal(SPEC, x, 2.0).go
    # too few samples to judge (a slow temperature)
    few = evaluate_signal(SPEC, np.full(20, 25.0e-3), 2.0, frames=2000)
    assert few.flat is None and not any("flat" in p for p in few.problems)


def test_range_limit_is_named_before_a_flat_line() -> None:
    v = evaluate_signal(SPEC, np.full(2000, SPEC.maximum), 2.0)
    assert v.at_limit == "maximum" and v.limit_share == 1.0
    assert len(v.problems) == 1 and "at its DBC maximum 0.06553 m in 100 % of the samples" in v.problems[0]
    x = noise(2000, 5 * LSB)
    x[:40] = SPEC.minimum  # 2 % clipped at the minimum
    v = evaluate_signal(SPEC, x, 2.0)
    assert v.at_limit == "minimum" and v.limit_share == pytest.approx(0.02)
    x[:10] = x[10]  # 0.5 % left: below limit_fraction = 1 %
    x[10:40] = noise(30, 5 * LSB, seed=3)
    x[:10] = SPEC.minimum
    assert evaluate_signal(SPEC, x, 2.0).at_limit is None


def test_rate_against_the_dbc_cycle() -> None:
    assert evaluate_signal(SPEC, noise(2001, 5 * LSB), 2.0).go  # one frame more: the window's phase
    slow = evaluate_signal(SPEC, noise(1500, 5 * LSB), 2.0)
    assert not slow.go and slow.rate_hz == pytest.approx(750.0)
    assert slow.problems == ("rate 750 Hz, expected 1000 Hz (DBC cycle 1 ms)",)
    # a 100 ms message: 20 frames in 2 s, 10 % = 2 frames either way allowed, 3 not
    oil = SignalSpec("oil_temperature", "RIG_OIL", 0x180, "degC", 0.1, 0.01, -327.68, 327.67)
    x = 25.0 + np.random.default_rng(4).normal(0, 0.02, 23)
    assert evaluate_signal(oil, x[:22], 2.0).go and evaluate_signal(oil, x[:18], 2.0).go
    assert not evaluate_signal(oil, x[:17], 2.0).go and not evaluate_signal(oil, x, 2.0).go
    # a 10 ms message over 0.05 s: 5 frames, the one-frame floor of the tolerance
    status = SignalSpec("s", "M", 0x60, "", 0.01, 1.0, 0.0, 15.0)
    y = np.arange(7.0) + 3.0  # away from the range limits
    assert evaluate_signal(status, y[:4], 0.05).go and evaluate_signal(status, y[:6], 0.05).go
    assert not evaluate_signal(status, y[:3], 0.05).go and not evaluate_signal(status, y, 0.05).go


def test_too_much_noise_is_no_go() -> None:
    # 1 % of the 0.131 m range is 1.31 mm
    v = evaluate_signal(SPEC, noise(2000, 2e-3), 2.0)
    assert not v.go and v.noise == pytest.approx(2e-3, rel=0.06)
    assert any(p.startswith("noise 0.00") and "(1 % of the DBC range)" in p for p in v.problems)
    assert evaluate_signal(SPEC, noise(2000, 1e-3), 2.0).go


def test_absent_signal() -> None:
    v = evaluate_signal(SPEC, [], 2.0, frames=0)
    assert not v.go and v.problems == ("absent: no frame of RIG_BODY_DISP (0x101) in 2 s",)
    v = evaluate_signal(SPEC, [np.nan] * 10, 2.0, frames=10)
    assert v.problems == ("absent: 10 frames of RIG_BODY_DISP but no valid value",)


def test_report_names_losses_errors_load_and_the_actuator() -> None:
    ok = ActuatorAnswer(200, True, 0.0017, None, "holding")
    good = {"body_disp_left": noise(2000, 5 * LSB)}
    clean = {"alive_counter_missed": {}, "error_frames": 0}
    r = evaluate_check([SPEC], good, {"RIG_BODY_DISP": 2000}, 2.0, losses=clean, bus_load=0.5, bitrate=1e6, actuator=ok)
    assert r.go and r.to_dict()["go"] is True and r.to_dict()["actuator"]["go"] is True
    bad = evaluate_check(
        [SPEC],
        good,
        {"RIG_BODY_DISP": 2000},
        2.0,
        losses={"alive_counter_missed": {"0x101": 3, "0x102": 1}, "error_frames": 2},
        bus_load=0.95,
        bitrate=1e6,
        actuator=ActuatorAnswer(200, True, 0.06, None, "enabled"),
    )
    assert bad.missed == 4 and bad.error_frames == 2
    assert bad.problems == (
        "alive counters: 4 frames missed (0x101 3, 0x102 1)",
        "bus: 2 error frames",
        "bus: load 95 % above 80 %",
        "actuator: command age up to 60 ms (> 20 ms): the servo misses hisrig's ACT_CMD frames",
        (
            "actuator: after the safe sequence the servo reports enabled, expected holding or disabled "
            "(enable=0 acknowledged)"
        ),
    )
    silent = ActuatorAnswer(0, False, math.nan, "no ACT_STATUS (0x060) within startup_timeout_s=2.0 s", None)
    assert silent.problems() == [
        "no ACT_STATUS received: the servo does not answer",
        "no ACT_STATUS (0x060) within startup_timeout_s=2.0 s",
    ]


def test_wrong_lengths_are_a_no_go_unknown_ids_only_reported() -> None:
    good = {"body_disp_left": noise(2000, 5 * LSB)}
    losses = {"wrong_dlc": {"0x101": 7}, "unknown_ids": {"0x7FF": 100}}
    r = evaluate_check(
        [SPEC], good, {"RIG_BODY_DISP": 2000}, 2.0, losses=losses, bus_load=0.5, bitrate=1e6, actuator=None
    )
    assert r.problems == ("bus: frames whose length is not the DBC's (0x101 7): is this the rig's DBC?",)
    assert r.to_dict()["losses"]["unknown_ids"] == {"0x7FF": 100} and r.to_dict()["actuator"] is None


def test_thresholds_are_checked() -> None:
    with pytest.raises(ValueError, match="flat_share"):
        CheckThresholds(flat_share=0.0)
    with pytest.raises(ValueError, match="max_missed"):
        CheckThresholds(max_missed=-1)


def test_signal_specs_of_the_rig_dbc() -> None:
    specs = {s.name: s for s in signal_specs(dbc_layout(resolve_dbc_path(load_rig("uts-half-car"))))}
    assert "alive_counter" not in specs and "actuator_state" not in specs and "actuator_setpoint" not in specs
    s = specs["body_disp_left"]
    assert (s.message, s.unit, s.cycle_s, s.resolution) == ("RIG_BODY_DISP", "m", 0.001, 2e-6)
    assert s.minimum == pytest.approx(-0.065536) and s.maximum == pytest.approx(0.065534)
    assert specs["oil_temperature"].cycle_s == pytest.approx(0.1)


def test_stuck_fault_parses_and_names_unknown_signals() -> None:
    f = parse_faults("stuck=body_disp_left@0.5-1.5,stuck=road_left@1")
    assert f.stuck == (("body_disp_left", 0.5, 1.5), ("road_left", 1.0, None)) and f.any
    assert parse_faults({"stuck": [("road_left", 0.0, None)]}).stuck == (("road_left", 0.0, None),)
    with pytest.raises(ValueError, match="stuck=SIGNAL@START"):
        parse_faults("stuck=road_left")
    with pytest.raises(ValueError, match="nosuch: not a signal of the rig's DBC"):
        can.Bus(interface="hisrig_sim", channel="rig0", faults="stuck=nosuch@0")


def _sim_check(faults: str | None = None, duration_s: float = 1.0) -> tuple[CheckReport, dict[str, Any]]:
    bus = can.Bus(interface="hisrig_sim", channel="rig0", faults=faults, seed=3)
    codec = FrameCodec.from_rig(bus.rig)
    try:
        report = run_check(
            bus,
            codec,
            duration_s=duration_s,
            limits=ActuatorLimits.from_rig(bus.rig),
            bitrate=bus.bitrate,
            clock="bus",
        )
        stats = bus.stats
        cmd = codec.message_codec("ACT_CMD")
        stats["commands"] = [cmd.decode(d) for fid, d in bus.host_frames_on_wire if fid == codec.command_id]
    finally:
        bus.shutdown()
    return report, stats


def test_run_check_on_the_simulated_rig_leaves_the_actuator_safe() -> None:
    report, stats = _sim_check()
    assert report.go, report.problems
    a = report.actuator
    assert a.enabled and a.status_frames >= 90 and a.final_state == "holding"
    assert stats["servo_state"] in ("holding", "disabled")  # the servo took enable=0
    # the actuator never moved: every command holds one position; the last ones disable it
    commands = stats["commands"]
    assert 500 <= len(commands) < 1024
    assert len({c["actuator_setpoint"] for c in commands}) == 1
    assert commands[-1]["enable"] == 0 and any(c["enable"] == 1 for c in commands)
    assert report.window_s == pytest.approx(1.0, abs=2e-3)
    # the frames' bus bits against the wire's own busy time (which runs a little past the window)
    assert report.bus_load == pytest.approx(stats["bus_load"], rel=0.15)


def test_run_check_names_a_sensor_stuck_part_way() -> None:
    report, _ = _sim_check("stuck=wheel_disp_right@0.4")
    assert not report.go
    assert len(report.problems) == 1
    assert report.problems[0].startswith("wheel_disp_right: flat line at ")
    bad = [v.spec.name for v in report.signals if not v.go]
    assert bad == ["wheel_disp_right"]


def test_run_check_counts_error_frames() -> None:
    report, stats = _sim_check("error=0.002")
    assert 0 < report.error_frames <= stats["error_frames"]
    assert f"bus: {report.error_frames} error frames" in report.problems


def test_run_check_refuses_a_long_listen() -> None:
    bus = can.Bus(interface="hisrig_sim", channel="rig0")
    try:
        with pytest.raises(ValueError, match="at most 60 s"):
            run_check(bus, FrameCodec.from_rig(bus.rig), duration_s=61.0, limits=ActuatorLimits(), bitrate=1e6)
    finally:
        bus.shutdown()


def test_run_check_counts_missed_frames_by_the_alive_counter() -> None:
    report, _ = _sim_check("drop:0x103=0.05")
    missed = report.losses["alive_counter_missed"]
    assert list(missed) == ["0x103"] and 20 < missed["0x103"] < 90  # about 5 % of 1000
    received = next(v.samples for v in report.signals if v.spec.name == "pressure_left_top")
    assert abs(received + missed["0x103"] - 1000) <= 2  # every frame of the window: received or missed
    assert report.problems == (f"alive counters: {missed['0x103']} frames missed (0x103 {missed['0x103']})",)


def test_a_silent_servo_is_an_actuator_no_go() -> None:
    # the commander's start-up waits startup_timeout_s of wall time for a status (its hang guard);
    # the verdict does not depend on how much bus time passes meanwhile
    report, _ = _sim_check("silent=servo@0")
    assert report.actuator is not None and report.actuator.status_frames == 0
    assert report.problems == (
        "actuator: no ACT_STATUS received: the servo does not answer",
        "actuator: no ACT_STATUS (0x060) within startup_timeout_s=2.0 s",
    )
    assert all(v.go for v in report.signals)


def test_listen_only_sends_nothing() -> None:
    bus = can.Bus(interface="hisrig_sim", channel="rig0", seed=3)
    try:
        report = run_check(
            bus,
            FrameCodec.from_rig(bus.rig),
            duration_s=0.5,
            limits=ActuatorLimits(),
            bitrate=bus.bitrate,
            clock="bus",
            actuator=False,
        )
        assert bus.host_frames_on_wire == () and bus.stats["servo_state"] == "disabled"
    finally:
        bus.shutdown()
    assert report.go and report.actuator is None and report.to_dict()["actuator"] is None
