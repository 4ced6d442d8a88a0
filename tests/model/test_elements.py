"""Two-port elements and circuits against closed forms (docs/impedance-model.md §3.3-§3.4)."""

import math

import numpy as np
import pytest
from _tolerances import assert_rel_close

from hisrig.model.circuit import CircuitModel, accumulator_capacitance, circuits_for
from hisrig.model.elements import (
    TwoPort,
    branch,
    compliance_admittance,
    line,
    line_operators,
    propagation_factor,
    resistance,
)
from hisrig.model.params import default_rig

S = 2j * np.pi * np.geomspace(0.05, 2000, 300)
S_COMPLEX = np.concatenate([S, -0.3 * np.abs(S) + S, -0.05 * np.abs(S) + S])


@pytest.mark.parametrize("model", ["lossless", "linear-friction", "dissipative"])
def test_line_determinant_is_one(model):
    fluid = default_rig().with_values({"hydraulics.fluid.line_model": model}).hydraulics.fluid
    g, zc = line_operators(S_COMPLEX, 0.00665, fluid)
    t = line(g, zc, 1.7)
    assert_rel_close(t.det(), np.ones_like(S_COMPLEX), 1e-8, f"det T of a {model} line")


def test_other_elements_have_unit_determinant():
    shape = S.shape
    for t in (resistance(5e8, shape), branch(compliance_admittance(S, 1e-4, 1.4e9)), branch(S * 1e-10 / (1 + S * 3e8 * 1e-10))):
        assert np.allclose(t.det(), 1.0)
    chain = TwoPort.identity(shape)
    for cm in CircuitModel(circuits_for(default_rig().hydraulics)[0], default_rig().hydraulics, S)._steps:
        chain = cm[3] @ chain
    assert_rel_close(chain.det(), np.ones(shape), 1e-7, "det of a whole circuit chain")


def test_dissipative_factor_limits():
    fluid = default_rig().hydraulics.fluid
    r = 0.00665
    nu = fluid.kinematic_viscosity
    s_low = 2j * np.pi * np.array([1e-4, 1e-3])
    n2 = propagation_factor(s_low, r, fluid) ** 2
    assert_rel_close(n2, 4 / 3 + 8 * nu / (r**2 * s_low), 1e-3, "low-frequency N^2")
    s_high = 2j * np.pi * np.array([1e6, 1e7])
    assert_rel_close(propagation_factor(s_high, r, fluid), np.ones(2), 2e-2, "high-frequency N")
    assert np.all(propagation_factor(S, r, fluid).real > 0)


def _pure_pipe_rig(model="lossless"):
    return default_rig().with_values(
        {
            "hydraulics.fluid.line_model": model,
            "hydraulics.cylinder.chamber_volume_top": 0.0,
            "hydraulics.cylinder.chamber_volume_bottom": 0.0,
            "hydraulics.valves.cylinder": 0.0,
            "hydraulics.mean_pressure": 5e5,  # below the precharge: no accumulator branch
        }
    )


def test_lossless_pipe_against_analytic_impedance():
    rig = _pure_pipe_rig()
    hyd = rig.hydraulics
    cm = CircuitModel(circuits_for(hyd)[0], hyd, S)
    zaa, zab, zbb = cm.impedance()
    c0 = hyd.fluid.wave_speed
    area = hyd.line.area
    zc = hyd.fluid.density * c0 / area
    gamma = S * hyd.line.length / c0
    assert_rel_close(zaa, zc * np.cosh(gamma) / np.sinh(gamma), 1e-9, "Z_aa")
    assert_rel_close(zab, zc / np.sinh(gamma), 1e-9, "Z_ab")
    assert_rel_close(zbb, zaa, 1e-12, "Z_bb = Z_aa")
    s0 = np.array([1e-3j])
    z0 = CircuitModel(circuits_for(hyd)[0], hyd, s0).impedance()
    expect = hyd.fluid.bulk_modulus / (s0 * area * hyd.line.length)
    assert_rel_close(np.array(z0).ravel(), np.repeat(expect, 3), 1e-6, "quasi-static pipe compliance")


def test_accumulator_only_and_series_valve():
    base = default_rig().with_values(
        {
            "hydraulics.line.length": 1e-6,
            "hydraulics.accumulator.position": 5e-7,
            "hydraulics.cylinder.chamber_volume_top": 0.0,
            "hydraulics.cylinder.chamber_volume_bottom": 0.0,
            "hydraulics.valves.cylinder": 0.0,
        }
    )
    hyd = base.hydraulics
    s = 2j * np.pi * np.geomspace(0.1, 50, 40)
    z = CircuitModel(circuits_for(hyd)[0], hyd, s).impedance()
    c_a = accumulator_capacitance(hyd)
    z_acc = hyd.valves.accumulator + 1 / (s * c_a)
    for k in z:
        assert_rel_close(k, z_acc, 1e-5, "accumulator-only circuit")
    # a valve at each port adds R to the diagonal only
    with_valve = base.with_values({"hydraulics.valves.cylinder": 7e8}).hydraulics
    zv = CircuitModel(circuits_for(with_valve)[0], with_valve, s).impedance()
    assert_rel_close(zv[0] - z[0], np.full(s.shape, 7e8), 1e-6, "R added to Z_aa")
    assert_rel_close(zv[1], z[1], 1e-9, "Z_ab unchanged by port valves")


def test_accumulator_capacitance_formula():
    hyd = default_rig().hydraulics
    p = 20e5 + 101325
    p0 = 8e5 + 101325
    vg = 0.75e-3 * (p0 / p) ** (1 / 1.4)
    assert math.isclose(accumulator_capacitance(hyd), vg / (1.4 * p), rel_tol=1e-12)
    bottomed = default_rig().with_values({"hydraulics.mean_pressure": 8e5}).hydraulics
    assert accumulator_capacitance(bottomed) == 0.0


def test_state_along_line_reaches_port_b():
    rig = default_rig()
    hyd = rig.hydraulics
    cm = CircuitModel(circuits_for(hyd)[0], hyd, S)
    zaa, zab, zbb = cm.impedance()
    qa, qb = np.full(S.shape, 1e-4 + 0j), np.full(S.shape, -3e-5 + 0j)
    pa = zaa * qa + zab * qb
    pb = zab * qa + zbb * qb
    p_end, q_end = cm.states(pa, qa)[-1][3:]
    assert_rel_close(p_end, pb, 1e-7, "P at port b")
    assert_rel_close(q_end, -qb, 1e-7, "circuit flow at port b is -Q_b")
