"""Free vibration: the root search against the lumped eigenvalues and closed forms (docs/impedance-model.md §4.2)."""

import math

import numpy as np
import pytest

from hisrig.model import HalfCarModel
from hisrig.model.lumped import lumped_model
from hisrig.model.modes import count_roots, find_modes, fluid_mode_shape
from hisrig.model.params import default_rig, load_rig

MULTIBODY = {"bounce", "roll", "wheel_hop_sync", "wheel_hop_opp"}


@pytest.mark.parametrize("arrangement", ["anti-oppositional", "anti-synchronous"])
def test_no_root_missed_or_duplicated_against_the_lumped_eigenvalues(arrangement):
    rig = default_rig().with_values({"hydraulics.fluid.line_model": "linear-friction", "hydraulics.arrangement": arrangement})
    modes = find_modes(rig, f_max_hz=1000)
    ev = lumped_model(rig, segments_per_metre=40).eigenvalues()
    ev = ev[(ev.imag > 0) & (np.abs(ev) < 2 * np.pi * 1000) & (np.abs(ev) > 2 * np.pi * 0.05)]
    roots = np.array([m.s for m in modes])
    # every root has a lumped eigenvalue within 1 %, and each eigenvalue is used once
    used = set()
    for r in roots:
        k = int(np.argmin(np.abs(ev - r)))
        assert abs(ev[k] - r) < 0.01 * abs(r), f"root {r / 2 / np.pi} Hz has no lumped match"
        assert k not in used, f"two roots matched one eigenvalue near {r / 2 / np.pi} Hz"
        used.add(k)
    # the lumped model's extra eigenvalues are ones the exact model does not share: modes that
    # do not couple to the struts in the anti-synchronous layout show up as pole-zero pairs
    unmatched = [e for i, e in enumerate(ev) if i not in used]
    model = HalfCarModel(rig)
    for e in unmatched:
        assert arrangement == "anti-synchronous", f"lumped eigenvalue {e / 2 / np.pi} Hz not found"
        # such an eigenvalue is a blocked-circuit resonance hidden from the struts
        assert min(abs(np.array([cm.transfer.c[0] for cm in model.circuit_models(np.array([e]))]))) < 1e-2


def test_root_count_matches_the_argument_principle():
    rig = default_rig()
    modes = find_modes(rig, verify=False)
    assert count_roots(HalfCarModel(rig), 0.05, 1000.0) == len(modes)
    for mode in modes:
        la = np.linalg.slogdet(HalfCarModel(rig).dynamic_matrix(np.array([mode.s, 1.001 * mode.s])))[1]
        assert la[0] - la[1] < math.log(1e-4), "an accepted root is a root"


@pytest.mark.parametrize("arrangement", ["anti-oppositional", "anti-synchronous", "none"])
def test_the_four_multibody_modes_are_named_once(arrangement):
    modes = find_modes(default_rig().with_values({"hydraulics.arrangement": arrangement}), f_max_hz=300)
    names = [m.name for m in modes if m.name in MULTIBODY]
    assert sorted(names) == sorted(MULTIBODY)
    assert all(m.f_n_hz < 20 for m in modes if m.name in MULTIBODY)


def test_conventional_undamped_modes_match_the_eigenvalues_of_M_K():
    rig = default_rig().with_values({"hydraulics.arrangement": "none"})
    model = HalfCarModel(rig)
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(model.mech.M, model.mech.K)).real)
    modes = find_modes(rig, f_max_hz=100)
    fn = np.sort([m.f_n_hz for m in modes])
    assert np.allclose(fn, np.sqrt(w2) / (2 * np.pi), rtol=1e-9)
    assert all(abs(m.zeta) < 1e-9 for m in modes)


def test_fluid_modes_come_in_near_degenerate_pairs_at_the_published_frequencies():
    modes = find_modes(default_rig())
    fluid = sorted(m.f_n_hz for m in modes if m.name == "fluid")
    assert len(fluid) % 2 == 0 and len(fluid) >= 4
    pairs = list(zip(fluid[::2], fluid[1::2], strict=True))
    for lo, hi in pairs:
        assert (hi - lo) / lo < 0.01, f"fluid pair {lo:.1f}/{hi:.1f} Hz is not near-degenerate"
    first = pairs[0]
    assert 179 < first[0] < 185 and 179 < first[1] < 185, "first pair near the published 182/183 Hz"
    # published: first oppositional (182) below first synchronous (183)
    pair = [m for m in modes if m.name == "fluid"][:2]
    opp = min(pair, key=lambda m: m.participation["wheel_hop_sync"])
    syn = max(pair, key=lambda m: m.participation["wheel_hop_sync"])
    assert opp.f_n_hz < syn.f_n_hz


def test_interconnection_controls_the_modal_properties():
    # anti-roll (anti-oppositional) stiffens roll; anti-bounce (anti-synchronous) stiffens bounce
    def freq(arr, name):
        return next(m.f_n_hz for m in find_modes(default_rig().with_values({"hydraulics.arrangement": arr}), f_max_hz=50) if m.name == name)

    assert freq("anti-oppositional", "roll") > 1.5 * freq("none", "roll")
    assert freq("anti-synchronous", "bounce") > 1.5 * freq("none", "bounce")


def test_orientation_does_not_change_the_modes():
    up = find_modes(default_rig(), f_max_hz=300)
    down = find_modes(default_rig().with_values({"hydraulics.cylinder.orientation": "rod-down"}), f_max_hz=300)
    assert np.allclose(sorted(m.f_n_hz for m in up), sorted(m.f_n_hz for m in down), rtol=1e-7)


def test_mode_shapes_and_fluid_shapes():
    modes = find_modes(default_rig(), f_max_hz=300)
    bounce = next(m for m in modes if m.name == "bounce")
    roll = next(m for m in modes if m.name == "roll")
    assert abs(bounce.shape[0]) == pytest.approx(1.0)
    assert abs(roll.shape[1]) * 0.75 == pytest.approx(1.0)
    shape = fluid_mode_shape(default_rig(), next(m for m in modes if m.name == "fluid"), n_points=41)
    assert set(shape) == {"A", "B"}
    x, p, _q = shape["A"]
    assert x[0] == 0 and x[-1] == pytest.approx(2.0) and p.shape == (41,)
    assert np.max(np.abs(p)) > 0


def test_bushing_modes_are_found():
    modes = find_modes(default_rig().with_values({"bushing.stiffness": 3e5, "bushing.damping": 300.0}), f_max_hz=300)
    assert {m.name for m in modes} >= MULTIBODY


def test_bottomed_accumulator_warns_and_stiffens_roll():
    from hisrig.errors import HisrigWarning

    with pytest.warns(HisrigWarning, match="bottomed out"):
        modes = find_modes(default_rig().with_values({"hydraulics.mean_pressure": 5e5}), f_max_hz=50)
    roll = next(m for m in modes if m.name == "roll")
    assert roll.f_n_hz > 3.0  # only oil compressibility left: far stiffer than with gas (2.35 Hz)


def test_equivalent_conventional_strut():
    modes = {m.name: m for m in find_modes(default_rig(), f_max_hz=50)}
    conv = {m.name: m for m in find_modes(default_rig().with_values({"hydraulics.arrangement": "none"}), f_max_hz=50)}
    assert conv["bounce"].equivalent_stiffness == pytest.approx(25000.0)
    assert conv["bounce"].equivalent_damping == pytest.approx(0.0)
    # the HIS adds roll stiffness and damping to the roll mode's equivalent strut
    assert modes["roll"].equivalent_stiffness > 2 * 25000.0
    assert modes["roll"].equivalent_damping > 1000.0


def test_mode_valve_flows_follow_the_piston_areas() -> None:
    """A cylinder valve at its chamber passes the piston's swept flow (chamber compliance aside)."""
    import warnings

    from hisrig.model.modes import mode_valve_flows

    rig = load_rig("uts-half-car", {"hydraulics.mean_pressure": 10e5})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes = {m.name: m for m in find_modes(rig, f_max_hz=30.0)}
    c = rig.hydraulics.cylinder
    for name in ("bounce", "roll"):
        fl = mode_valve_flows(rig, modes[name])
        for side in ("left", "right"):
            v = abs(fl[f"strut_vel_{side}"])
            assert abs(fl[f"flow_valve_{side}_top"]) == pytest.approx(c.area_top * v, rel=2e-3)
            assert abs(fl[f"flow_valve_{side}_bottom"]) == pytest.approx(c.area_bottom * v, rel=2e-3)
        # per unit body motion at the strut; the right-strut scaling differs by the mode shape
        right = mode_valve_flows(rig, modes[name], "right")
        assert abs(right["strut_vel_right"]) > 0
    with pytest.raises(ValueError, match="side"):
        mode_valve_flows(rig, modes["bounce"], "front")
