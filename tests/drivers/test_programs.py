"""Test programs: pure trajectory generation, step marking, limit checks, playback on the toy rig."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.drivers.programs import (
    PROGRAM_KINDS,
    Program,
    ProgramStep,
    check_program,
    check_program_scaled,
    cosine_envelope,
    free_decay_program,
    idle_program,
    make_program,
    multisine_lines,
    multisine_program,
    random_program,
    rebuild_program,
    run_program,
    sine_program,
    stepped_sine_program,
    sweep_program,
)
from hisrig.errors import SetpointError

DT = 0.002
LIMITS = ActuatorLimits()


def _starts_and_ends_at_rest(p: Program, hold: float = 0.0) -> None:
    x = p.setpoints
    assert x[0] == pytest.approx(hold, abs=1e-15) and x[-1] == pytest.approx(hold, abs=1e-12)
    tiny = 1e-3 * max(np.max(np.abs(x - hold)), 1e-12)
    assert abs(x[1] - x[0]) < tiny and abs(x[-1] - x[-2]) < tiny  # (near) zero slope at the ends


def test_envelope_shape() -> None:
    w = cosine_envelope(101, 20)
    assert w[0] == 0 and w[-1] == 0 and np.all(w[20:81] == 1)
    assert np.all(np.diff(w[:21]) >= 0) and np.allclose(w, w[::-1])
    assert cosine_envelope(3, 10)[1] == 1.0  # ramp shortened to fit
    with pytest.raises(ValueError, match="n=0"):
        cosine_envelope(0, 1)


def test_sine_program_layout() -> None:
    p = sine_program(0.002, 2.0, 2.0, ramp_s=0.5, settle_s=0.5)
    assert p.kind == "sine" and p.dt == DT
    assert p.duration_s == pytest.approx(3.0)
    assert p.setpoints.size == 1501 and p.t[-1] == pytest.approx(3.0)
    _starts_and_ends_at_rest(p)
    names = [s.name for s in p.steps]
    assert names == ["settle", "excitation_start", "steady", "ramp_out", "excitation_end", "end"]
    t = {s.name: s.t_s for s in p.steps}
    assert t["excitation_start"] == pytest.approx(0.5) and t["steady"] == pytest.approx(1.0)
    assert t["ramp_out"] == pytest.approx(2.0) and t["end"] == pytest.approx(3.0)
    # plateau: full amplitude at the right frequency
    plateau = p.setpoints[(p.t > 1.0) & (p.t < 2.0)]
    assert np.max(np.abs(plateau)) == pytest.approx(0.002, rel=1e-3)
    spec = np.abs(np.fft.rfft(plateau * np.hanning(plateau.size)))
    f = np.fft.rfftfreq(plateau.size, DT)
    assert f[np.argmax(spec)] == pytest.approx(2.0, abs=1.0)
    assert p.parameters["frequency_hz"] == 2.0
    check_program(p, LIMITS)


def test_sine_offset_is_hold_position() -> None:
    p = sine_program(0.001, 3.0, 2.0, offset_m=0.004)
    _starts_and_ends_at_rest(p, hold=0.004)
    assert np.max(p.setpoints) == pytest.approx(0.005, abs=1e-5)


def test_stepped_sine_dwells() -> None:
    p = stepped_sine_program(0.001, 1.0, 8.0, n_steps=4, dwell_s=2.0)
    dwells = [s for s in p.steps if s.name == "dwell"]
    freqs = [s.data["frequency_hz"] for s in dwells]
    assert freqs == pytest.approx([1.0, 2.0, 4.0, 8.0])
    starts = np.array([s.t_s for s in dwells])
    assert np.allclose(np.diff(starts), 2.0 + DT)
    _starts_and_ends_at_rest(p)
    check_program(p, LIMITS)


@pytest.mark.parametrize("method", ["linear", "log"])
def test_sweep_instantaneous_frequency(method: str) -> None:
    p = sweep_program(0.001, 1.0, 20.0, 10.0, method=method, ramp_s=0.2, settle_s=0.0)  # type: ignore[arg-type]
    x = p.setpoints
    # zero crossings give the instantaneous frequency
    zc = np.nonzero(np.diff(np.signbit(x)))[0]
    tz = zc * DT
    f_inst = 0.5 / np.diff(tz)
    t_mid = 0.5 * (tz[1:] + tz[:-1])
    sel = (t_mid > 1.0) & (t_mid < 9.0)
    if method == "linear":
        expected = 1.0 + 19.0 * t_mid[sel] / 10.0
    else:
        expected = 1.0 * 20.0 ** (t_mid[sel] / 10.0)
    assert np.allclose(f_inst[sel], expected, rtol=0.08)
    _starts_and_ends_at_rest(p)


def test_random_is_seeded_band_limited_and_peak_scaled() -> None:
    a = random_program(0.003, 2.0, 15.0, 20.0, seed=7, ramp_s=0.5)
    b = random_program(0.003, 2.0, 15.0, 20.0, seed=7, ramp_s=0.5)
    c = random_program(0.003, 2.0, 15.0, 20.0, seed=8, ramp_s=0.5)
    assert np.array_equal(a.setpoints, b.setpoints)
    assert not np.array_equal(a.setpoints, c.setpoints)
    assert np.max(np.abs(a.setpoints)) == pytest.approx(0.003)
    core = a.setpoints[(a.t > 1.5) & (a.t < 19.5)]
    spec = np.abs(np.fft.rfft(core)) ** 2
    f = np.fft.rfftfreq(core.size, DT)
    inband = spec[(f >= 2.0) & (f <= 15.0)].sum()
    out = spec[(f < 1.0) | (f > 20.0)].sum()
    assert out < 0.02 * inband
    _starts_and_ends_at_rest(a)
    check_program(a, LIMITS)


def test_idle_program() -> None:
    p = idle_program(1.0)
    assert p.setpoints.size == 501 and np.all(p.setpoints == 0)
    assert [s.name for s in p.steps] == ["idle", "end"]


def test_free_decay_pulse_and_release_actions() -> None:
    p = free_decay_program(3.0, method="pulse", force_n=800.0, pulse_s=0.04, settle_s=0.5)
    pulse = next(s for s in p.steps if s.name == "pulse")
    assert pulse.action == "apply_body_force" and pulse.t_s == pytest.approx(0.5)
    assert pulse.action_kwargs == {"force_n": 800.0, "duration_s": 0.04, "roll_arm_m": 0.25}
    assert np.all(p.setpoints == 0)
    r = free_decay_program(3.0, method="release", amplitude_m=0.004, roll_rad=0.01)
    rel = next(s for s in r.steps if s.name == "release")
    assert rel.action == "release_from"
    assert rel.action_kwargs == {"offset_bounce_m": 0.004, "offset_roll_rad": 0.01}


def test_free_decay_step_is_within_limits_and_fast() -> None:
    lim = ActuatorLimits(max_velocity_m_s=0.2, max_acceleration_m_s2=50.0)
    p = free_decay_program(2.0, method="step", amplitude_m=0.005, limits=lim, settle_s=0.5)
    check_program(p, lim)
    t_step = next(s.t_s for s in p.steps if s.name == "step")
    x = p.setpoints
    k = round(t_step / DT)
    assert x[k - 1] == pytest.approx(0.005) and x[k] < 0.005  # the step starts at its event
    # back at the hold position about as fast as the limits allow (0.005/0.2 + 0.2/50 = 29 ms)
    back = np.nonzero(np.abs(x[k:]) < 1e-6)[0][0] * DT
    assert 0.02 < back < 0.05
    assert abs(x[-1]) < 1e-15


def test_check_program_names_the_violation() -> None:
    big = sine_program(0.06, 1.0, 2.0)
    with pytest.raises(SetpointError, match=r"setpoint=-?0\.06.* stroke_m=0\.05"):
        check_program(big, LIMITS)
    fast = sine_program(0.01, 20.0, 2.0)  # 1.26 m/s
    with pytest.raises(SetpointError, match=r"velocity=.*max_velocity_m_s=0\.5"):
        check_program(fast, LIMITS)
    jerky = sine_program(0.002, 60.0, 2.0)  # 0.75 m/s and 284 m/s^2
    with pytest.raises(SetpointError, match=r"velocity|acceleration"):
        check_program(jerky, LIMITS)
    acc = sine_program(0.001, 60.0, 2.0)  # v 0.38 m/s, a 142 m/s^2
    with pytest.raises(SetpointError, match=r"acceleration=.*max_acceleration_m_s2=100"):
        check_program(acc, LIMITS)


@pytest.mark.parametrize(
    ("maker", "kwargs", "match"),
    [
        (sine_program, {"amplitude_m": -1.0, "frequency_hz": 1.0, "duration_s": 1.0}, "amplitude_m"),
        (sine_program, {"amplitude_m": 1e-3, "frequency_hz": 300.0, "duration_s": 1.0}, "samples per cycle"),
        (
            sweep_program,
            {"amplitude_m": 1e-3, "f_start_hz": 1.0, "f_end_hz": 5.0, "duration_s": 1.0, "method": "cubic"},
            "method",
        ),
        (random_program, {"amplitude_m": 1e-3, "f_start_hz": 5.0, "f_end_hz": 1.0, "duration_s": 1.0}, "f_start_hz"),
        (free_decay_program, {"duration_s": 1.0, "method": "kick"}, "method"),
        (stepped_sine_program, {"amplitude_m": 1e-3, "f_start_hz": 1.0, "f_end_hz": 2.0, "n_steps": 0}, "n_steps"),
        (idle_program, {"duration_s": 0.0}, "duration_s"),
    ],
)
def test_bad_options_are_named(maker: Callable[..., Program], kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        maker(**kwargs)


def test_make_program_registry() -> None:
    assert set(PROGRAM_KINDS) == {"free-decay", "sine", "stepped-sine", "sweep", "random", "multisine", "idle"}
    p = make_program("sine", amplitude_m=0.001, frequency_hz=1.0, duration_s=1.0)
    assert p.kind == "sine"
    with pytest.raises(ValueError, match="one of"):
        make_program("square")


@settings(max_examples=40, deadline=None)
@given(
    kind=st.sampled_from(["sine", "sweep", "random"]),
    amplitude=st.floats(1e-4, 0.003),
    f=st.floats(0.5, 8.0),
    duration=st.floats(1.0, 4.0),
)
def test_generated_programs_respect_default_limits(kind: str, amplitude: float, f: float, duration: float) -> None:
    if kind == "sine":
        p = sine_program(amplitude, f, duration)
    elif kind == "sweep":
        p = sweep_program(amplitude, f, 2 * f, duration)
    else:
        p = random_program(amplitude, 0.5 * f, 2 * f, duration, seed=1)
    check_program(p, LIMITS)
    _starts_and_ends_at_rest(p)
    assert all(a.t_s <= b.t_s for a, b in zip(p.steps, p.steps[1:], strict=False))
    assert p.steps[-1].name == "end" and p.steps[-1].t_s == pytest.approx(p.duration_s)


def test_multisine_lines_periods_events_and_rms() -> None:
    k = multisine_lines(0.3, 20.0, 20.0)
    assert k[0] == 7 and k[-1] == 399 and np.all(k % 2 == 1)
    kd = multisine_lines(0.3, 20.0, 20.0, detection_group=3, seed=4)
    assert kd.size == k.size - k.size // 3 and set(kd) < set(k)
    assert np.array_equal(kd, multisine_lines(0.3, 20.0, 20.0, detection_group=3, seed=4))
    p = multisine_program(0.001, 0.5, 10.0, period_s=2.0, periods=3, realisations=2, transient_periods=1,
                          detection_group=3, seed=7)
    check_program(p, LIMITS)
    _starts_and_ends_at_rest(p)
    n = round(2.0 / DT)
    per = [s for s in p.steps if s.name == "period"]
    assert len(per) == 2 * 4 and [s.data["transient"] for s in per[:4]] == [True, False, False, False]
    assert {s.data["realisation"] for s in per} == {0, 1}
    start = next(s for s in p.steps if s.name == "excitation_start")
    lines = np.array(start.data["excited_lines"])
    assert np.array_equal(lines, multisine_lines(0.5, 10.0, 2.0, detection_group=3, seed=7))
    spectra = []
    for m in (0, 1):
        steady = [s for s in per if s.data["realisation"] == m and not s.data["transient"]]
        i0 = round(steady[0].t_s / DT)
        seg = p.setpoints[i0:i0 + 3 * n].reshape(3, n)
        np.testing.assert_allclose(seg, seg[[0, 0, 0]], atol=1e-15)       # exactly periodic
        assert np.sqrt(np.mean(seg**2)) == pytest.approx(0.001, rel=1e-9)
        spec = np.fft.rfft(seg[0])
        on = np.zeros(spec.size, bool)
        on[lines] = True
        assert np.max(np.abs(spec[~on])) < 1e-9 * np.max(np.abs(spec[on]))   # only the excited lines
        np.testing.assert_allclose(np.abs(spec[on]), np.abs(spec[on])[0], rtol=1e-9)   # flat amplitude
        spectra.append(spec[on])
    assert not np.allclose(np.angle(spectra[0]), np.angle(spectra[1]))      # new phases per realisation
    assert p.duration_s == pytest.approx(2 * 0.5 + 2 * (2 * 0.5 + 4 * 2.0))
    again = rebuild_program("multisine", p.parameters)          # the analysis of a recording rebuilds it
    np.testing.assert_array_equal(again.setpoints, p.setpoints)
    assert again.steps == p.steps


def test_multisine_limits_and_bad_options() -> None:
    big = multisine_program(0.005, 0.3, 20.0)
    with pytest.raises(SetpointError, match="largest RMS within the limits for this band is ") as err:
        check_program_scaled(big, LIMITS, 0.005)
    largest = float(str(err.value).split(" is ")[-1].split()[0])
    check_program_scaled(multisine_program(0.999 * largest, 0.3, 20.0), LIMITS, 0.999 * largest)
    with pytest.raises(SetpointError):
        check_program(multisine_program(1.01 * largest, 0.3, 20.0), LIMITS)
    with pytest.raises(ValueError, match="integer number of command cycles"):
        multisine_program(0.001, 0.5, 5.0, period_s=1.0001)
    with pytest.raises(ValueError, match="two periods or two realisations"):
        multisine_program(0.001, 0.5, 5.0, periods=1, realisations=1)
    with pytest.raises(ValueError, match="no odd line"):
        multisine_program(0.001, 0.9, 1.2, period_s=2.0)
    with pytest.raises(ValueError, match="detection_group"):
        multisine_lines(0.5, 5.0, 2.0, detection_group=1)


# ---------------------------------------------------------------------------- playback on the toy rig


def test_run_program_on_toy_rig_marks_steps_and_fires_actions(make_toy_bus: Callable[..., Any]) -> None:
    bus = make_toy_bus()
    codec = FrameCodec()
    program = free_decay_program(0.5, method="pulse", settle_s=0.2)
    seen: list[tuple[ProgramStep, float]] = []
    progress: list[tuple[float, float]] = []
    with ActuatorCommander(bus, codec, limits=LIMITS, clock="bus") as cmd:
        t_start = bus.sim_time
        run_program(
            program, cmd, on_step=lambda s, t: seen.append((s, t)), progress=lambda a, b: progress.append((a, b))
        )
    assert [s.name for s, _ in seen] == [s.name for s in program.steps]
    t0 = seen[0][1]
    for step, t in seen:
        assert t - t0 == pytest.approx(step.t_s, abs=DT + 1e-9)
    forces = bus.simulator.forces
    assert len(forces) == 1 and forces[0][1] == 1000.0
    assert forces[0][0] == pytest.approx(t0 + 0.2, abs=0.005)
    assert t0 >= t_start
    assert progress[-1] == (program.duration_s, program.duration_s)


def test_run_program_rejects_actions_the_bus_lacks() -> None:
    import uuid

    import can

    channel = uuid.uuid4().hex
    with can.Bus(channel, interface="virtual") as bus:
        cmd = ActuatorCommander(bus, FrameCodec(), limits=LIMITS)
        with pytest.raises(ValueError, match=r"apply_body_force.*method='step'"):
            run_program(free_decay_program(1.0, method="pulse"), cmd)
        with pytest.raises(SetpointError, match="stroke"):
            run_program(sine_program(0.08, 1.0, 1.0), cmd)
        cmd.close()
