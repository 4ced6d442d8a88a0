"""The nonlinear valve law, its describing function and the harmonic-balance rig."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hisrig.model.params import load_rig
from hisrig.model.quadratic_law import TURBULENT_FACTOR
from hisrig.sim.valves import (
    RandomExcitation,
    SineExcitation,
    ValveLaw,
    equivalent_linear_rig,
    valve_laws,
)


def test_describing_function_limits_and_calibration():
    law = ValveLaw.from_linear(5e8, q_ref=1e-4, q_t=2e-5)
    assert float(law.equivalent_resistance(1e-4)) == pytest.approx(5e8, rel=1e-12)
    # laminar limit K Q_t, turbulent limit 8 K Q / (3 pi)
    assert float(law.equivalent_resistance(0.0)) == pytest.approx(law.k * law.q_t)
    assert float(law.equivalent_resistance(1e-9)) == pytest.approx(law.k * law.q_t, rel=1e-6)
    big = 1e-1
    assert float(law.equivalent_resistance(big)) == pytest.approx(TURBULENT_FACTOR * law.k * big, rel=1e-6)
    pure = ValveLaw(k=3e12, q_t=1e-30)
    q = np.array([1e-5, 1e-4, 1e-3])
    np.testing.assert_allclose(pure.equivalent_resistance(q), 8 * 3e12 * q / (3 * math.pi), rtol=1e-10)


def test_describing_function_equals_the_energy_per_cycle():
    law = ValveLaw.from_linear(5e8, q_ref=1e-4, q_t=2e-5)
    for qa in (5e-6, 3e-5, 2e-4):
        phi = np.linspace(0.0, 2 * math.pi, 200001)
        q = qa * np.sin(phi)
        energy = np.trapezoid(law.pressure_drop(q) * q, phi)  # ∫Δp Q dφ over a cycle
        r_energy = energy / (math.pi * qa**2)  # a linear R dissipates R Q̂² π per cycle
        assert float(law.equivalent_resistance(qa)) == pytest.approx(r_energy, rel=1e-8)


def test_random_linearisation_matches_monte_carlo():
    law = ValveLaw.from_linear(5e8, q_ref=1e-4, q_t=2e-5)
    rng = np.random.default_rng(1)
    q = rng.standard_normal(2_000_000) * 6e-5
    r_mc = np.mean(q * law.pressure_drop(q)) / np.mean(q * q)
    assert float(law.random_equivalent_resistance(6e-5)) == pytest.approx(r_mc, rel=5e-3)


def test_linear_law_and_bad_arguments():
    law = ValveLaw.from_linear(4e8, q_ref=1e-4, q_t=2e-5, law="linear")
    assert float(law.equivalent_resistance(7e-4)) == 4e8
    assert float(law.pressure_drop(1e-4)) == pytest.approx(4e4)
    with pytest.raises(ValueError, match="r="):
        ValveLaw.from_linear(-1.0, q_ref=1e-4, q_t=2e-5)


@pytest.fixture(scope="module")
def rig():
    return load_rig("uts-half-car")


def test_harmonic_balance_is_a_fixed_point(rig):
    from hisrig.model import frequency_response

    exc = SineExcitation(0.002, 2.0)
    eq = equivalent_linear_rig(rig, exc)
    assert eq.converged
    law_c, law_a = valve_laws(rig)
    fr = frequency_response(eq.model, [2.0], outputs=[f"flow_valve_{n}" for n in eq.q_amplitude])
    q = {n: abs(fr.get(f"flow_valve_{n}", "road_left")[0]) * 0.002 for n in eq.q_amplitude}
    for n, qa in q.items():
        assert qa == pytest.approx(eq.q_amplitude[n], rel=1e-4)
        law = law_a if n.startswith("accumulator") else law_c
        # the fixed point: each valve's coefficient is its own describing function
        assert eq.r_eq[n] == pytest.approx(float(law.equivalent_resistance(qa)), rel=1e-4)
    w = np.array([q[n] ** 2 for n in ("left_top", "left_bottom", "right_top", "right_bottom")])
    r = np.array([eq.r_eq[n] for n in ("left_top", "left_bottom", "right_top", "right_bottom")])
    assert eq.cylinder == pytest.approx(float((r * w).sum() / w.sum()), rel=5e-3)
    assert eq.rig.hydraulics.valves.cylinder == eq.cylinder
    # seal friction enters as equivalent viscous damping of the struts
    assert eq.rig.vehicle.spring_damping[0] == pytest.approx(eq.seal_damping[0])


def test_equivalent_coefficients_grow_with_amplitude(rig):
    small = equivalent_linear_rig(rig, SineExcitation(0.002, 1.0))
    large = equivalent_linear_rig(rig, SineExcitation(0.02, 1.0))
    assert large.cylinder > 2.0 * small.cylinder
    assert large.accumulator > 1.5 * small.accumulator
    rand = equivalent_linear_rig(rig, RandomExcitation(0.002, 0.5, 20.0))
    assert rand.converged and rand.cylinder > 0
    lin = equivalent_linear_rig(
        rig.with_values({"simulator.valve_law": "linear", "simulator.seal_friction": 0.0}), SineExcitation(0.02, 1.0)
    )
    assert lin.cylinder == pytest.approx(rig.hydraulics.valves.cylinder)


def test_equivalent_rig_without_hydraulics_has_no_seal_damping():
    # the simulator has cylinders (and seal friction) only with the hydraulic system
    from hisrig.model.params import default_rig
    from hisrig.sim.valves import SineExcitation, equivalent_linear_rig

    rig = default_rig().with_values({"hydraulics.arrangement": "none", "simulator.seal_friction": 20.0})
    eq = equivalent_linear_rig(rig, SineExcitation(amplitude=0.002, f_hz=1.0))
    assert eq.rig.vehicle.spring_damping == rig.vehicle.spring_damping
