"""Limit checks of the simulated physics: closed-form eigenvalues, gas law, statics, impulse."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from hisrig.identification.damped import fit_damped_sinusoids
from hisrig.model.params import load_rig
from hisrig.sim import RigSimulator


def _closed_form_frequencies(rig):
    v = rig.vehicle
    b1, b2 = v.half_track
    lmat = np.array([[1, b1, -1, 0], [1, -b2, 0, -1]], dtype=float)
    k = lmat.T @ np.diag(v.spring_stiffness) @ lmat + np.diag([0, 0, *v.tyre_stiffness])
    m = np.diag([v.sprung_mass, v.roll_inertia, *v.unsprung_mass])
    return np.sort(np.sqrt(scipy.linalg.eigh(k, m, eigvals_only=True)) / (2 * math.pi))


def test_free_vibration_without_hydraulics_matches_closed_form_eigenvalues():
    rig = load_rig(
        "uts-half-car",
        {"hydraulics.arrangement": "none", "vehicle.half_track": [0.7, 0.8], "vehicle.unsprung_mass": [50.0, 60.0]},
    )
    f_exact = _closed_form_frequencies(rig)
    sim = RigSimulator(rig)
    sim.release_from(0.01, 0.01)
    sim.apply_body_force(3000.0, 0.004, roll_arm_m=0.5)  # also kicks the wheel-hop modes a little
    fs, n = 200.0, 1200
    t = np.arange(1, n + 1) / fs
    y = np.zeros((n, 4))
    for k in range(n):
        sim.advance(t[k])
        tr = sim.truth()
        y[k] = tr["bounce"], tr["roll"], tr["wheel_disp_left"], tr["wheel_disp_right"]
    t0 = t > 0.01  # after the pulse: undamped free vibration
    # guesses 2 % off the truth, as an FFT peak would give them
    fit = fit_damped_sinusoids(t[t0], y[t0], [(f * 1.02, 0.01) for f in f_exact])
    f_sim = np.array([m.f_n_hz for m in fit.modes])
    np.testing.assert_allclose(f_sim, f_exact, rtol=2e-5)
    assert max(m.zeta for m in fit.modes) < 1e-4  # no numerical damping (symplectic scheme)
    assert fit.fit_percent > 99.9


@pytest.fixture(scope="module")
def rig():
    return load_rig("uts-half-car")


def test_accumulator_gas_follows_the_polytropic_law(rig):
    sim = RigSimulator(rig.with_values({"simulator.right_pad_driven": True}))
    n_poly = rig.hydraulics.accumulator.polytropic_index
    tr = sim.truth()
    inv0 = {c: tr[f"gas_pressure_{c}"] * tr[f"gas_volume_{c}"] ** n_poly for c in "ab"}
    # the invariant p V^n equals the pre-charge state, absolute pressures
    p0 = rig.hydraulics.accumulator.precharge + 101325.0
    assert inv0["a"] == pytest.approx(p0 * rig.hydraulics.accumulator.gas_volume**n_poly, rel=1e-12)
    sim.set_pad_target(left=0.01, right=-0.01)  # roll: oil into / out of the accumulators
    swings = []
    for k in range(1, 400):
        sim.advance(k * 1e-3)
        tr = sim.truth()
        swings.append(tr["gas_pressure_a"])
        for c in "ab":
            inv = tr[f"gas_pressure_{c}"] * tr[f"gas_volume_{c}"] ** n_poly
            assert inv == pytest.approx(inv0[c], rel=1e-12)
    assert max(swings) - min(swings) > 1e4  # the gas was really compressed


def test_release_from_offset_starts_in_held_equilibrium_and_decays_back(rig):
    sim = RigSimulator(rig)
    sim.release_from(offset_bounce_m=0.01)
    tr = sim.truth()
    assert tr["bounce"] == 0.01
    assert tr["bounce_vel"] == 0.0
    # held equilibrium: the wheels carry the extra strut load through the tyres
    assert tr["wheel_disp_left"] > 0
    sim.advance(1e-3)
    w0 = sim.truth()["wheel_disp_left"]
    assert abs(w0 - tr["wheel_disp_left"]) < 1e-5  # wheels start at rest in equilibrium
    sim.advance(8.0)
    tr = sim.truth()
    assert abs(tr["bounce"]) < 2e-4
    assert abs(tr["pressure_left_top"] - rig.hydraulics.mean_pressure) < 2e3


def test_body_force_pulse_gives_the_impulse_momentum(rig):
    sim = RigSimulator(rig.with_values({"hydraulics.arrangement": "none"}))
    sim.apply_body_force(1100.0, 0.002)
    sim.advance(0.002)
    # J = F dt = 2.2 N s on 1100 kg: 2 mm/s (spring forces are negligible within 2 ms)
    assert sim.truth()["bounce_vel"] == pytest.approx(2.2 / 1100.0, rel=2e-3)
    sim2 = RigSimulator(rig.with_values({"hydraulics.arrangement": "none"}))
    sim2.apply_body_force(1000.0, 0.002, roll_arm_m=0.45)
    sim2.advance(0.002)
    assert sim2.truth()["roll_vel"] == pytest.approx(2.0 * 0.45 / 450.0, rel=2e-3)


def test_flow_saturation_limits_the_pad_speed_and_is_reported(rig):
    sim = RigSimulator(rig)
    sim.set_pad_target(left=0.02)
    speeds = []
    for k in range(1, 60):
        sim.advance(k * 1e-3)
        speeds.append(sim.truth()["pad_velocity_left"])
    assert max(speeds) == pytest.approx(0.25, rel=1e-9)  # simulator.actuator_max_velocity
    assert sim.fault_log[0].name == "flow_saturation"


def test_disabled_actuator_holds_the_pad_and_stroke_is_limited(rig):
    sim = RigSimulator(rig)
    sim.set_pad_target(left=0.003)
    sim.advance(0.3)
    sim.set_actuator_enabled(False)
    sim.set_pad_target(left=-0.003)
    sim.advance(0.6)
    assert sim.truth()["road_left"] == pytest.approx(0.003, abs=2e-5)
    sim.set_actuator_enabled(True)
    sim.set_pad_target(left=1.0)
    sim.advance(1.2)
    assert "stroke_limit" in {e.name for e in sim.fault_log}
    assert sim.truth()["road_left"] == pytest.approx(0.05, abs=1e-4)  # simulator.actuator_stroke


def test_anti_alias_filter_delays_but_keeps_dc(rig):
    sim = RigSimulator(rig.with_values({"simulator.anti_alias_cutoff": 100.0, "simulator.noise_displacement": 0.0}))
    sim.set_pad_target(left=0.002)
    sim.advance(0.004)
    assert sim.read_sensors()["road_left"] < sim.truth()["road_left"]  # lags during the rise
    sim.advance(0.5)
    assert sim.read_sensors()["road_left"] == pytest.approx(sim.truth()["road_left"], abs=1e-9)


def test_sensor_offsets_and_noise(rig):
    sim = RigSimulator(
        rig.with_values({"simulator.sensor_offsets": {"actuator_force": -6000.0}, "simulator.noise_pressure": 1000.0})
    )
    vals = []
    for k in range(1, 400):
        sim.advance(k * 1e-3)
        vals.append(sim.read_sensors())
    force = np.array([v["actuator_force"] for v in vals])
    static = sim.truth()["actuator_force"]
    assert np.mean(force) == pytest.approx(static - 6000.0, abs=1.0)
    p = np.array([v["pressure_left_top"] for v in vals])
    assert np.std(p) == pytest.approx(1000.0, rel=0.15)


def test_time_step_is_subdivided_when_the_rig_needs_it(rig):
    assert RigSimulator(rig).time_step == 1e-4
    sim = RigSimulator(rig.with_values({"simulator.line_segments_per_metre": 12.0}))
    assert sim.time_step == pytest.approx(1e-4 / 2)
    assert sim.highest_frequency() * sim.time_step < 2.2
    sim.set_pad_target(left=0.002)
    sim.advance(0.3)
    assert np.isfinite(sim.truth()["pressure_left_top"])


def test_bushing_with_a_light_strut_matches_the_impedance_model():
    from hisrig.model import frequency_response
    from hisrig.sim.experiments import sine_dwell

    rig = load_rig(
        "uts-half-car",
        {
            "simulator.valve_law": "linear",
            "simulator.seal_friction": 0.0,
            "bushing.stiffness": 3e5,
            "bushing.damping": 500.0,
            "simulator.strut_mass": 0.2,
        },
    )
    f = [1.0, 8.0]
    res = sine_dwell(rig, f, 0.002, outputs=("bounce", "roll"), settle_min_s=2.0, measure_cycles=3)
    fr = frequency_response(rig, f, outputs=["bounce", "roll"])
    for out in ("bounce", "roll"):
        ratio = res.get(out) / fr.get(out, "road_left")
        assert np.abs(np.abs(ratio) - 1).max() < 0.01
        assert np.abs(np.degrees(np.angle(ratio))).max() < 0.5


def test_undamped_mechanics_conserve_energy():
    rig = load_rig("uts-half-car", {"hydraulics.arrangement": "none"})
    v = rig.vehicle
    b1, b2 = v.half_track
    lmat = np.array([[1, b1, -1, 0], [1, -b2, 0, -1]], dtype=float)
    k = lmat.T @ np.diag(v.spring_stiffness) @ lmat + np.diag([0, 0, *v.tyre_stiffness])
    m = np.array([v.sprung_mass, v.roll_inertia, *v.unsprung_mass])
    sim = RigSimulator(rig)
    sim.release_from(0.01, 0.01)

    def energy():
        tr = sim.truth()
        x = np.array([tr["bounce"], tr["roll"], tr["wheel_disp_left"], tr["wheel_disp_right"]])
        vel = np.array([tr["bounce_vel"], tr["roll_vel"], tr["wheel_vel_left"], tr["wheel_vel_right"]])
        return 0.5 * float(m @ vel**2) + 0.5 * float(x @ k @ x)

    e0 = energy()
    es = []
    for step in range(1, 201):
        sim.advance(step * 0.1)
        es.append(energy())
    es = np.array(es)
    # symplectic: a bounded O(omega dt) ripple, no drift over 20 s (~ 240 wheel-hop periods)
    assert np.abs(es / e0 - 1.0).max() < 5e-3
    assert abs(es[-50:].mean() / es[:50].mean() - 1.0) < 1e-3


def test_large_seal_friction_behind_a_bushing_stays_stable(rig):
    sim = RigSimulator(rig.with_values({"bushing.stiffness": 3e5, "simulator.seal_friction": 100.0}))
    assert sim.time_step < 1e-4  # subdivided for the friction's viscous rate on the strut mass
    sim.set_pad_target(left=0.005)
    sim.advance(0.5)
    tr = sim.truth()
    assert np.isfinite(tr["bounce"]) and abs(tr["bounce"]) < 0.01
