"""The coupled model against closed forms and physical identities (docs/impedance-model.md §4.4, §11)."""

import numpy as np
import pytest
from _tolerances import assert_rel_close

from hisrig.model import HalfCarModel, frequency_response
from hisrig.model.circuit import accumulator_capacitance
from hisrig.model.params import default_rig

W = 2 * np.pi * np.geomspace(0.05, 1500, 400)
S = 1j * W


def _c_tot(rig):
    hyd = rig.hydraulics
    c_line = hyd.line.area * hyd.line.length / hyd.fluid.bulk_modulus
    c_ch = (hyd.cylinder.chamber_volume_top + hyd.cylinder.chamber_volume_bottom) / hyd.fluid.bulk_modulus
    return accumulator_capacitance(hyd) + c_line + c_ch


@pytest.mark.parametrize("orientation", ["rod-up", "rod-down"])
@pytest.mark.parametrize("line_model", ["dissipative", "linear-friction", "lossless"])
def test_anti_oppositional_low_frequency_stiffness(orientation, line_model):
    rig = default_rig().with_values(
        {"hydraulics.cylinder.orientation": orientation, "hydraulics.fluid.line_model": line_model}
    )
    cyl = rig.hydraulics.cylinder
    at, ab = cyl.area_top, cyl.area_bottom
    s0 = np.array([2j * np.pi * 1e-4])
    k = (s0[:, None, None] * HalfCarModel(rig).hydraulic_matrix(s0))[0].real
    ct = _c_tot(rig)
    expect = np.array([[at**2 + ab**2, -2 * at * ab], [-2 * at * ab, at**2 + ab**2]]) / ct
    assert_rel_close(k, expect, 1e-3, "K_h (s -> 0)")
    b = rig.vehicle.half_track[0]
    bounce = k @ np.array([1.0, 1.0])
    assert_rel_close(bounce, np.full(2, cyl.area_rod**2 / ct), 1e-3, "added bounce stiffness per wheel")
    roll = b * (k @ np.array([b, -b]))
    roll_moment = roll[0] - roll[1]
    assert_rel_close(roll_moment, 2 * b**2 * (at + ab) ** 2 / ct, 1e-3, "added roll stiffness")


def test_anti_synchronous_low_frequency_stiffness():
    rig = default_rig().with_values({"hydraulics.arrangement": "anti-synchronous"})
    cyl = rig.hydraulics.cylinder
    at, ab = cyl.area_top, cyl.area_bottom
    s0 = np.array([2j * np.pi * 1e-4])
    k = (s0[:, None, None] * HalfCarModel(rig).hydraulic_matrix(s0))[0].real
    ct = _c_tot(rig)
    bounce = k @ np.array([1.0, 1.0])
    assert_rel_close(bounce, np.full(2, 2 * (at**2 + ab**2) / ct), 1e-3, "anti-sync bounce stiffness")
    roll = k @ np.array([1.0, -1.0])
    assert np.all(np.abs(roll) < 1e-6 * np.abs(bounce)), "anti-sync adds no quasi-static roll stiffness"


@pytest.mark.parametrize("arrangement", ["anti-oppositional", "anti-synchronous"])
@pytest.mark.parametrize("line_model", ["dissipative", "linear-friction", "lossless"])
def test_passivity_and_reciprocity(arrangement, line_model):
    rig = default_rig().with_values(
        {"hydraulics.arrangement": arrangement, "hydraulics.fluid.line_model": line_model}
    )
    model = HalfCarModel(rig)
    z = model.fluid_impedance(S)
    h = model.hydraulic_matrix(S, z)
    assert np.allclose(z, np.swapaxes(z, 1, 2), rtol=1e-9, atol=0), "Z_sys symmetric (reciprocal)"
    for mat in (z, h):
        herm = 0.5 * (mat + np.conj(np.swapaxes(mat, 1, 2)))
        eig = np.linalg.eigvalsh(herm)
        scale = np.abs(eig).max(axis=1, keepdims=True)
        assert np.all(eig >= -1e-9 * scale), "Hermitian part PSD on s = jw (passive)"
    d = model.dynamic_matrix(S)
    asym = np.abs(d - np.swapaxes(d, 1, 2)).max(axis=(1, 2))
    assert np.all(asym <= 1e-12 * np.abs(d).max(axis=(1, 2))), "D(s) symmetric"


@pytest.mark.parametrize("arrangement", ["anti-oppositional", "anti-synchronous", "none"])
def test_quasi_static_transmissibility_is_one(arrangement):
    rig = default_rig().with_values({"hydraulics.arrangement": arrangement})
    f = np.array([1e-3])
    fr = frequency_response(rig, f)
    both = {o: fr.get(o, "road_left") + fr.get(o, "road_right") for o in fr.outputs}
    for out in ("bounce", "body_disp_left", "body_disp_right", "wheel_disp_left", "wheel_disp_right"):
        assert_rel_close(both[out], np.ones(1), 1e-4, f"{out} for both pads")
    b1, b2 = rig.vehicle.half_track
    assert_rel_close(fr.get("bounce", "road_left"), np.full(1, b2 / (b1 + b2)), 1e-3, "bounce per left pad")
    assert_rel_close(fr.get("roll", "road_left"), np.full(1, 1 / (b1 + b2)), 1e-3, "roll per left pad")
    assert np.all(np.abs(fr.get("susp_defl_left", "road_left")) < 1e-4)
    assert np.all(np.abs(both["tyre_force_left"]) < 1e-3 * rig.vehicle.tyre_stiffness[0])


def test_mirror_symmetry_of_a_symmetric_rig():
    fr = frequency_response(default_rig(), W / (2 * np.pi))
    pairs = [("body_disp_left", "body_disp_right"), ("wheel_disp_left", "wheel_disp_right"), ("tyre_force_left", "tyre_force_right")]
    for left, right in pairs:
        assert_rel_close(fr.get(left, "road_left"), fr.get(right, "road_right"), 1e-9, f"{left} mirror")
    assert_rel_close(fr.get("roll", "road_left"), -fr.get("roll", "road_right"), 1e-9, "roll mirror")
    # the mirror image of the left top chamber is the right top chamber (in the other circuit)
    assert_rel_close(fr.get("pressure_left_top", "road_left"), fr.get("pressure_right_top", "road_right"), 1e-9, "p mirror")


def test_both_orientations_give_the_same_body_motion():
    f = np.geomspace(0.3, 30, 60)
    up = frequency_response(default_rig(), f)
    down = frequency_response(default_rig().with_values({"hydraulics.cylinder.orientation": "rod-down"}), f)
    for out in ("bounce", "roll", "wheel_disp_left", "tyre_force_right"):
        assert_rel_close(down.get(out), up.get(out), 1e-9, f"{out}, rod-down vs rod-up")
    # the chambers swap roles: the rod-down top chamber is full bore, like the rod-up bottom one
    assert_rel_close(down.get("pressure_left_top"), up.get("pressure_left_bottom"), 1e-9, "chamber roles swap")


def test_stiff_bushing_tends_to_rigid_and_soft_bushing_decouples():
    f = np.geomspace(0.3, 30, 50)
    rigid = frequency_response(default_rig(), f)
    stiff = frequency_response(default_rig().with_values({"bushing.stiffness": 1e12, "bushing.damping": 0.0}), f)
    assert_rel_close(stiff.get("body_disp_left"), rigid.get("body_disp_left"), 1e-4, "stiff bushing")
    soft = frequency_response(default_rig().with_values({"bushing.stiffness": 1e-3}), f)
    none = frequency_response(default_rig().with_values({"hydraulics.arrangement": "none"}), f)
    assert_rel_close(soft.get("body_disp_left"), none.get("body_disp_left"), 1e-5, "soft bushing = no HIS")


def test_decoupled_quarter_cars_closed_form():
    # no HIS and I_s = m_s b^2: the half car splits into two quarter cars (docs/impedance-model.md §11)
    m_s, b, ks, kt, cs, mw = 1100.0, 0.75, 25000.0, 250000.0, 1500.0, 50.0
    rig = default_rig().with_values(
        {"hydraulics.arrangement": "none", "vehicle.roll_inertia": m_s * b**2, "vehicle.spring_damping": [cs, cs]}
    )
    f = np.geomspace(0.2, 40, 80)
    s = 2j * np.pi * f
    fr = frequency_response(rig, f)
    ms_q = m_s / 2
    # quarter car: [ms s^2 + cs s + ks, -(cs s + ks); -(cs s + ks), mw s^2 + cs s + ks + kt] [z; w] = [0; kt]
    a11 = ms_q * s**2 + cs * s + ks
    a12 = -(cs * s + ks)
    a22 = mw * s**2 + cs * s + ks + kt
    det = a11 * a22 - a12**2
    z = -a12 * kt / det
    w = a11 * kt / det
    assert_rel_close(fr.get("body_disp_left", "road_left"), z, 1e-9, "quarter-car body")
    assert_rel_close(fr.get("wheel_disp_left", "road_left"), w, 1e-9, "quarter-car wheel")
    assert np.allclose(fr.get("body_disp_right", "road_left"), 0, atol=1e-12)


def test_pressures_follow_the_flows():
    # P = Z_sys Q at every frequency and port: the reported pressures are the chamber pressures
    rig = default_rig()
    f = np.geomspace(0.5, 20, 20)
    fr = frequency_response(rig, f, outputs=["pressure_left_top", "susp_defl_left", "susp_defl_right", "flow_valve_left_top"])
    model = HalfCarModel(rig)
    s = 2j * np.pi * f
    z = model.fluid_impedance(s)
    g = model.mech.G
    d = np.stack([fr.get("susp_defl_left"), fr.get("susp_defl_right")], axis=1)
    q = s[:, None] * (d @ g.T)
    p = np.einsum("npq,nq->np", z, q)
    assert_rel_close(fr.get("pressure_left_top"), p[:, 0], 1e-9, "pressure_left_top = (Z Q)_1t")
    # with the valve at the port, the valve flow equals the piston flow minus the chamber compliance flow
    v = rig.hydraulics.cylinder.chamber_volume_top / rig.hydraulics.fluid.bulk_modulus
    assert_rel_close(fr.get("flow_valve_left_top"), q[:, 0] - s * v * p[:, 0], 1e-9, "valve flow")


def test_bad_frequencies_are_rejected():
    with pytest.raises(ValueError, match="f_hz must be finite and > 0"):
        frequency_response(default_rig(), [0.0, 1.0])
    with pytest.raises(ValueError, match="unknown outputs"):
        frequency_response(default_rig(), [1.0], outputs=["nope"])


def test_bottomed_accumulator_warns():
    from hisrig.errors import HisrigWarning

    with pytest.warns(HisrigWarning, match="bottomed out"):
        frequency_response(default_rig().with_values({"hydraulics.mean_pressure": 5e5}), [1.0])


def test_per_valve_coefficients():
    from hisrig.model.system import VALVE_NAMES

    rig = default_rig()
    f = np.geomspace(0.5, 20, 15)
    same = HalfCarModel(rig, {n: (5e8 if "accumulator" not in n else 3.2e8) for n in VALVE_NAMES})
    assert np.allclose(frequency_response(same, f).h, frequency_response(rig, f).h, rtol=1e-12)
    # raising only the left valves changes a left-pad response; the model stays passive and mirrors
    left = HalfCarModel(rig, {"left_top": 1e9, "left_bottom": 1e9})
    assert not np.allclose(frequency_response(left, f).get("bounce"), frequency_response(rig, f).get("bounce"))
    with pytest.raises(ValueError, match="unknown valve names"):
        HalfCarModel(rig, {"middle": 1.0})
    with pytest.raises(ValueError, match="must be finite and >= 0"):
        HalfCarModel(rig, {"left_top": -1.0})
