"""The batched kernel against the reference model (hisrig.model.ride) and closed forms."""

import math

import numpy as np
import pytest
from _tolerances import assert_rel_close

from hisrig.design.batch import INDEX_NAMES, RideSettings, evaluate_designs
from hisrig.model.params import default_rig
from hisrig.model.ride import ride_indices
from hisrig.model.system import HalfCarModel
from hisrig.units import gauge_to_absolute

VARIANTS = {
    "default": {},
    "conventional": {"hydraulics.arrangement": "none", "vehicle.spring_damping": 1500.0},
    "anti-synchronous": {"hydraulics.arrangement": "anti-synchronous"},
    "bushing and valve position": {"bushing.stiffness": 2e5, "bushing.damping": 300.0,
                                   "hydraulics.valves.cylinder_position": 0.3},
    "rod-down, linear friction, asymmetric": {"hydraulics.cylinder.orientation": "rod-down",
                                              "hydraulics.fluid.line_model": "linear-friction",
                                              "vehicle.half_track": [0.7, 0.8], "vehicle.unsprung_mass": [45.0, 55.0]},
    "lossless, tyre damping": {"hydraulics.fluid.line_model": "lossless", "vehicle.tyre_damping": 200.0},
    "bottomed accumulator": {"hydraulics.accumulator.precharge": 25e5},
}


@pytest.mark.parametrize("coherence", [0.0, 0.6])
@pytest.mark.parametrize("name", list(VARIANTS))
def test_one_design_equals_the_reference_model(name, coherence):
    rig = default_rig().with_values(VARIANTS[name])
    with pytest.warns() if name == "bottomed accumulator" else _nothing():
        ref = ride_indices(rig, n=300, coherence=coherence).indices
    got = evaluate_designs(rig, {}, RideSettings(n=300, coherence=coherence)).indices
    for k, v in ref.items():
        assert_rel_close(got[k][0], v, 1e-9, f"{name}: {k}")


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def test_a_batch_of_random_designs_equals_one_by_one():
    rig = default_rig()
    rng = np.random.default_rng(3)
    n = 7
    designs = {
        "hydraulics.valves.cylinder": 10 ** rng.uniform(7.5, 9.5, n),
        "hydraulics.valves.accumulator": 10 ** rng.uniform(7, 9.5, n),
        "hydraulics.line.diameter": rng.uniform(0.008, 0.02, n),
        "hydraulics.accumulator.gas_volume": 10 ** rng.uniform(-4, -2.7, n),
        "vehicle.spring_stiffness": rng.uniform(5e3, 6e4, n),
        "bushing.stiffness": np.where(rng.random(n) < 0.5, 0.0, 3e5),
        "hydraulics.arrangement": np.array(["anti-oppositional", "none", "anti-synchronous", "none",
                                            "anti-oppositional", "anti-oppositional", "none"], dtype=object),
    }
    got = evaluate_designs(rig, designs, RideSettings(n=200))
    for i in range(n):
        one = rig.with_values({k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in designs.items()})
        ref = ride_indices(one, n=200).indices
        for k, v in ref.items():
            assert_rel_close(got.indices[k][i], v, 1e-9, f"design {i}: {k}")


def test_static_roll_stiffness_is_the_closed_form():
    """§3.3: 2 b^2 (A_t + A_b)^2 / C_tot from the HIS plus 2 k_s b^2 from the springs (wheels held)."""
    rig = default_rig()
    hyd, cyl, v = rig.hydraulics, rig.hydraulics.cylinder, rig.vehicle
    p, p0, n = gauge_to_absolute(hyd.mean_pressure), gauge_to_absolute(hyd.accumulator.precharge), hyd.accumulator.polytropic_index
    c_a = hyd.accumulator.gas_volume * (p0 / p) ** (1 / n) / (n * p)
    beta = hyd.fluid.bulk_modulus
    c_tot = c_a + hyd.line.area * hyd.line.length / beta + (cyl.chamber_volume_top + cyl.chamber_volume_bottom) / beta
    b = v.half_track[0]
    expect = 2 * b**2 * (cyl.area_top + cyl.area_bottom) ** 2 / c_tot + 2 * v.spring_stiffness[0] * b**2
    got = evaluate_designs(rig, {}).indices["roll_stiffness"][0]
    assert_rel_close(got, expect, 1e-12, "roll stiffness")
    conventional = evaluate_designs(rig.with_values({"hydraulics.arrangement": "none"}), {}).indices["roll_stiffness"][0]
    assert_rel_close(conventional, 2 * v.spring_stiffness[0] * b**2, 1e-12, "conventional roll stiffness")


def test_static_roll_stiffness_is_the_low_frequency_limit_of_the_full_model():
    for extra in ({}, {"bushing.stiffness": 1e5}, {"vehicle.half_track": [0.6, 0.9]}):
        rig = default_rig().with_values(extra)
        model = HalfCarModel(rig)
        s = np.array([2j * math.pi * 1e-6])
        k_strut = model.strut_stiffness(s)[0].real + np.diag(rig.vehicle.spring_stiffness)
        lb = np.array(rig.strut_matrix)[:, :2]
        kb = lb.T @ k_strut @ lb
        expect = kb[1, 1] - kb[0, 1] ** 2 / kb[0, 0]
        got = evaluate_designs(rig, {}).indices["roll_stiffness"][0]
        assert_rel_close(got, expect, 1e-6, f"roll stiffness {extra}")


def test_index_names_and_errors():
    res = evaluate_designs(default_rig(), {"vehicle.sprung_mass": np.array([900.0, 1100.0])})
    assert set(res.indices) == set(INDEX_NAMES)
    assert res.indices["bounce_acc_weighted"].shape == (2,)
    with pytest.raises(ValueError, match="rows"):
        evaluate_designs(default_rig(), {"vehicle.sprung_mass": [1.0, 2.0], "vehicle.roll_inertia": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="not a model key"):
        evaluate_designs(default_rig(), {"can.bitrate": [1.0]})
    with pytest.raises(ValueError, match=r"accumulator\.position"):
        evaluate_designs(default_rig(), {"hydraulics.valves.cylinder_position": [0.2], "hydraulics.accumulator.position": [0.1]})
    with pytest.raises(ValueError, match="coherence"):
        RideSettings(coherence=1.5)
