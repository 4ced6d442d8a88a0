"""Small-amplitude agreement of the nonlinear simulation with the impedance model.

Tolerances (stated honestly):

- linear valves (``simulator.valve_law = "linear"``, no seal friction): the lumped-segment,
  fixed-step simulation reproduces the distributed-line impedance model within 1 % in magnitude
  and 1° in phase over 0.5-20 Hz (measured: <= 0.3 %, <= 0.1°);
- quadratic valves at 2 mm against the harmonic-balance linearisation with one R_eq per valve
  (:attr:`EquivalentLinearRig.model`): within 4 % and 3° (measured over 1-20 Hz: <= 3.3 %,
  <= 1.5°; the rest is higher harmonics and the describing-function treatment of seal friction);
- against the rig-file form with one energy-weighted coefficient per valve group
  (:attr:`EquivalentLinearRig.rig`, what a fit of ``hydraulics.valves.*`` should find): 6 % / 6°
  on the driven side (body_disp_left, roll), 6 % / 10° for bounce and 18 % / 11° on the far side
  (body_disp_right), because the driven side's valves see up to three times the far side's flow.
"""

from __future__ import annotations

import numpy as np
import pytest

from hisrig.model import find_modes, frequency_response
from hisrig.model.params import load_rig
from hisrig.sim.compare import compare_steps
from hisrig.sim.experiments import sine_dwell
from hisrig.sim.valves import SineExcitation, equivalent_linear_rig

OUTPUTS = ("body_disp_left", "body_disp_right", "bounce", "roll")


def _errors(h_sim, h_model):
    return np.abs(np.abs(h_sim) / np.abs(h_model) - 1.0), np.abs(np.degrees(np.angle(h_sim / h_model)))


def test_linear_valves_reproduce_the_impedance_model():
    rig = load_rig("uts-half-car", {"simulator.valve_law": "linear", "simulator.seal_friction": 0.0})
    f = [0.7, 2.3, 6.0, 15.0]
    res = sine_dwell(rig, f, 0.002, outputs=OUTPUTS, settle_min_s=2.0, measure_cycles=3)
    fr = frequency_response(rig, f, outputs=list(OUTPUTS))
    for out in OUTPUTS:
        mag, ph = _errors(res.get(out), fr.get(out, "road_left"))
        assert mag.max() < 0.01, (out, mag)
        assert ph.max() < 1.0, (out, ph)


def test_quadratic_valves_at_2mm_agree_with_the_equivalent_linear_rig():
    rig = load_rig("uts-half-car")
    f = [1.0, 3.0, 8.0, 20.0]
    res = sine_dwell(rig, f, 0.002, outputs=OUTPUTS, settle_min_s=2.0, measure_cycles=4)
    tol_group = {
        "body_disp_left": (0.06, 6.0),
        "roll": (0.06, 6.0),
        "bounce": (0.06, 10.0),
        "body_disp_right": (0.18, 11.0),
    }
    worse_nominal = 0
    for i, fi in enumerate(f):
        eq = equivalent_linear_rig(rig, SineExcitation(float(res.road_amplitude[i]), fi))
        assert eq.converged
        fr_valve = frequency_response(eq.model, [fi], outputs=list(OUTPUTS))
        fr_group = frequency_response(eq.rig, [fi], outputs=list(OUTPUTS))
        fr_nom = frequency_response(rig, [fi], outputs=list(OUTPUTS))
        for out in OUTPUTS:
            h = res.get(out)[i : i + 1]
            mag, ph = _errors(h, fr_valve.get(out, "road_left"))
            assert mag[0] < 0.04 and ph[0] < 3.0, (out, fi, mag, ph)
            mag, ph = _errors(h, fr_group.get(out, "road_left"))
            assert mag[0] < tol_group[out][0] and ph[0] < tol_group[out][1], (out, fi, mag, ph)
            mag_nom, _ = _errors(h, fr_nom.get(out, "road_left"))
            worse_nominal += int(mag_nom[0] > mag[0])
    # the nominal (rig-file) coefficients describe the 2 mm simulation worse than harmonic balance
    assert worse_nominal >= 12


def test_linear_valve_steps_reproduce_the_model_modes():
    rig = load_rig("uts-half-car", {"simulator.valve_law": "linear", "simulator.seal_friction": 0.0})
    cmp = compare_steps(rig, [0.002], duration=2.5, linear_reference=False)
    by_name = {m.name: m for m in cmp.modes}
    for name, (tol_f, tol_z) in {
        "bounce": (0.005, 0.02),
        "roll": (0.005, 0.02),
        "wheel_hop_sync": (0.015, 0.03),
        "wheel_hop_opp": (0.02, 0.05),
    }.items():
        m = by_name[name]
        s = m.simulated[0.002]
        assert s.f_n_hz == pytest.approx(m.model_f_n_hz, rel=tol_f), name
        assert s.zeta == pytest.approx(m.model_zeta, rel=tol_z), name
    names = {m.name for m in find_modes(rig, f_max_hz=60.0)}
    assert {"bounce", "roll"} <= names


def test_quadratic_valves_make_the_modes_amplitude_dependent():
    rig = load_rig("uts-half-car")
    cmp = compare_steps(rig, [0.002, 0.02], duration=2.5, linear_reference=False)
    roll = next(m for m in cmp.modes if m.name == "roll")
    small, large = roll.simulated[0.002], roll.simulated[0.02]
    assert abs(large.f_n_hz / small.f_n_hz - 1.0) > 0.03
    bounce = next(m for m in cmp.modes if m.name == "bounce")
    assert abs(bounce.simulated[0.02].zeta / bounce.simulated[0.002].zeta - 1.0) > 0.05


@pytest.mark.parametrize(
    "overrides",
    [
        {"hydraulics.arrangement": "anti-synchronous"},
        {"hydraulics.cylinder.orientation": "rod-down"},
        {"hydraulics.valves.cylinder_position": 0.3, "hydraulics.accumulator.position": 0.4},
        {"hydraulics.accumulator.position": 0.0},
        {"hydraulics.fluid.line_model": "linear-friction"},
        {"vehicle.half_track": [0.7, 0.8], "vehicle.unsprung_mass": [50.0, 60.0]},
    ],
    ids=[
        "anti-synchronous",
        "rod-down",
        "valve-and-accumulator-positions",
        "accumulator-at-port",
        "linear-friction",
        "asymmetric-car",
    ],
)
def test_topology_variants_match_the_impedance_model(overrides):
    rig = load_rig("uts-half-car", {"simulator.valve_law": "linear", "simulator.seal_friction": 0.0, **overrides})
    outs = ("bounce", "roll", "wheel_disp_left", "pressure_left_top", "pressure_right_bottom")
    f = [1.5, 8.0]
    res = sine_dwell(rig, f, 0.002, outputs=outs, settle_min_s=2.0, measure_cycles=3)
    fr = frequency_response(rig, f, outputs=list(outs))
    for out in outs:
        mag, ph = _errors(res.get(out), fr.get(out, "road_left"))
        assert mag.max() < 0.01, (out, mag)
        assert ph.max() < 0.5, (out, ph)


@pytest.mark.slow
@pytest.mark.parametrize("amplitude", [0.002, 0.02])
def test_full_band_agreement_with_per_valve_harmonic_balance(amplitude):
    """0.5-20 Hz, nine dwells (slow); measured <= 5.3 %/6.3° at 0.5 Hz, <= 3.3 %/1.7° above."""
    rig = load_rig("uts-half-car")
    f = [0.5, 1.0, 1.5, 2.3, 3.0, 5.0, 8.0, 12.0, 20.0]
    res = sine_dwell(rig, f, amplitude, outputs=OUTPUTS, measure_cycles=6)
    for i, fi in enumerate(f):
        eq = equivalent_linear_rig(rig, SineExcitation(float(res.road_amplitude[i]), fi))
        fr = frequency_response(eq.model, [fi], outputs=list(OUTPUTS))
        for out in OUTPUTS:
            mag, ph = _errors(res.get(out)[i : i + 1], fr.get(out, "road_left"))
            tol = (0.06, 7.0) if fi < 0.8 else (0.04, 3.0)
            assert mag[0] < tol[0] and ph[0] < tol[1], (out, fi, mag, ph)
