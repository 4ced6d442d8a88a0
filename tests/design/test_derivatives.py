"""Exact forward derivatives against central finite differences."""

import numpy as np
import pytest
from scipy import special

from hisrig.design.batch import NUMERIC_KEYS, PAIR_KEYS, RideSettings, evaluate_designs
from hisrig.design.dual import Dual, dissipative_factor
from hisrig.design.objectives import OBJECTIVES, objective_values
from hisrig.design.sensitivity import local_sensitivities, signed_summary
from hisrig.model.params import default_rig

ST = RideSettings(n=120)


def test_dissipative_factor_matches_scipy_bessel_and_its_derivative():
    k = np.geomspace(1e-4, 150, 400) * np.exp(3j * np.pi / 4)
    ref = np.sqrt(-special.jve(0, k) / special.jve(2, k))
    ref = np.where(ref.real < 0, -ref, ref)
    got = dissipative_factor(Dual(k, np.ones_like(k)))
    big = np.abs(k) > 1e-2  # below, scipy's own ratio loses digits; the series is the reference there
    assert np.max(np.abs(got.v[big] / ref[big] - 1)) < 1e-11
    h = 1e-5
    fd = (dissipative_factor(k * (1 + h)).v - dissipative_factor(k * (1 - h)).v) / (2 * h * k)
    mid = (np.abs(k) > 0.05) & (np.abs(k) < 100)
    assert np.max(np.abs(fd[mid] / got.d[mid] - 1)) < 1e-7


def _value(rig, key, x):
    return evaluate_designs(rig, {key: np.array([x])}, ST)


@pytest.mark.parametrize(
    "rig_values",
    [{}, {"bushing.stiffness": 3e5, "bushing.damping": 200.0, "hydraulics.valves.cylinder_position": 0.2,
          "vehicle.tyre_damping": 100.0, "vehicle.spring_damping": 300.0}],
    ids=["default", "bushing"],
)
def test_every_index_derivative_matches_finite_differences(rig_values):
    rig = default_rig().with_values(rig_values)
    keys = [k for k in NUMERIC_KEYS if not (k in ("bushing.stiffness", "bushing.damping") and not rig_values)]
    for key in keys:
        v = rig.get(key)
        x = float(v[0] if key in PAIR_KEYS else v)
        if x == 0.0:
            continue
        exact = evaluate_designs(rig, {key: np.array([x])}, ST, tangents={key: np.array([1.0])})
        h = 1e-5 * x
        up, dn = _value(rig, key, x + h), _value(rig, key, x - h)
        for name in exact.indices:
            fd = (up.indices[name][0] - dn.indices[name][0]) / (2 * h)
            d = exact.derivatives[name][0]
            scale = abs(exact.indices[name][0]) / x  # d/dx of a quantity of this size
            assert abs(d - fd) <= 1e-5 * max(abs(fd), scale * 1e-3), f"d {name} / d {key}: exact {d:.6e}, FD {fd:.6e}"


def test_objective_and_normalised_sensitivities_match_finite_differences():
    rig = default_rig()
    base = {"hydraulics.valves.cylinder": 7e8, "vehicle.spring_stiffness": 2e4}
    keys = ["hydraulics.valves.cylinder", "vehicle.spring_stiffness", "vehicle.sprung_mass", "hydraulics.line.diameter"]
    names = OBJECTIVES[:3]
    loc = local_sensitivities(rig, base, keys, names, ST)
    for key in keys:
        x = base.get(key, rig.get(key))
        x = float(x[0] if isinstance(x, tuple) else x)
        h = 1e-5
        cols = {k: np.array([v, v]) for k, v in base.items()}
        cols[key] = np.array([x * np.exp(h), x * np.exp(-h)])
        f, _ = objective_values(evaluate_designs(rig, cols, ST), names)
        fd = (np.log(f[0]) - np.log(f[1])) / (2 * h)
        for j, o in enumerate(names):
            assert loc[key][o] == pytest.approx(fd[j], rel=1e-5, abs=1e-8), (key, o)


def test_signed_summary():
    local = {"a": {"p": {"J": 0.5, "K": -0.3, "L": 0.001}}, "b": {"p": {"J": 0.2, "K": 0.3, "L": -0.001}}}
    assert signed_summary(local) == {"p": {"J": "+", "K": "+/-", "L": "0"}}
