"""The root search is complete, or says where it is not: argument-principle counts per band."""

import itertools
import warnings

import numpy as np
import pytest

from hisrig.errors import HisrigWarning
from hisrig.model import HalfCarModel, find_modes, search_modes
from hisrig.model import modes as modes_mod
from hisrig.model.modes import characteristic_matrix, count_roots, search_regions
from hisrig.model.params import default_rig

BUSHING = {"bushing.stiffness": 3e5, "bushing.damping": 500.0}


def _variant(arrangement, line_model, kb, diameter, pressure, volume):
    return default_rig().with_values(
        {
            "hydraulics.arrangement": arrangement,
            "hydraulics.fluid.line_model": line_model,
            "bushing.stiffness": kb,
            "bushing.damping": 500.0 if kb else 0.0,
            "hydraulics.line.diameter": diameter,
            "hydraulics.mean_pressure": pressure,
            "hydraulics.cylinder.chamber_volume_top": volume,
            "hydraulics.cylinder.chamber_volume_bottom": volume,
        }
    )


def _search_quietly(rig, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = search_modes(rig, **kw)
    return result, [str(w.message) for w in caught if "bottomed out" not in str(w.message)]


def test_bushing_rig_finds_the_fluid_pairs_of_an_independent_solution():
    # an independent solution of the same equations: fluid pairs near 181.4/181.6, 626.7/627.3
    # and 693.4/693.7 Hz below 1 kHz (a bushed top mount hides the 246 and 698 Hz pairs)
    result, msgs = _search_quietly(default_rig().with_values(BUSHING))
    assert msgs == []
    assert result.complete
    fluid = sorted(m.f_n_hz for m in result.modes if m.name == "fluid")
    assert fluid == pytest.approx([181.4, 181.6, 626.7, 627.3, 693.4, 693.7], abs=0.06)
    assert len(result.modes) == 11


def test_a_missed_root_is_a_warning_naming_the_band(monkeypatch):
    # starve the search: no lumped seed above 100 Hz and no grid scan
    real = modes_mod._lumped_seeds
    monkeypatch.setattr(modes_mod, "_lumped_seeds", lambda *a: [s for s in real(*a) if s.imag < 2 * np.pi * 100])
    monkeypatch.setattr(modes_mod, "_grid_seeds", lambda *a, **k: [])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = search_modes(default_rig().with_values(BUSHING))
    msgs = [str(w.message) for w in caught if issubclass(w.category, HisrigWarning)]
    assert not any(m.name == "fluid" for m in result.modes)
    assert not result.complete
    bad = [r for r in result.regions if not r.ok]
    assert [(r.counted, r.found) for r in bad] == [(2, 0), (4, 0)]
    assert all(r.f_lo_hz > 100 for r in bad)
    assert msgs == [r.message() for r in bad]
    assert msgs[0].startswith(f"modes in {bad[0].f_lo_hz:.4g}-{bad[0].f_hi_hz:.4g} Hz (zeta < 0.95): "
                              "the argument principle counts 2 roots, the search found 0")
    with pytest.warns(HisrigWarning, match="modes may be missing"):  # find_modes says it too
        find_modes(default_rig().with_values(BUSHING), f_max_hz=400.0)


def test_the_bushing_pencil_has_the_determinant_of_D_times_the_bushing_block():
    model = HalfCarModel(default_rig().with_values(BUSHING))
    s = 2j * np.pi * np.array([0.7, 3.0, 45.0, 181.0, 650.0]) - np.array([1.0, 2.0, 10.0, 40.0, 100.0])
    a6 = characteristic_matrix(model, s)
    h = model.hydraulic_matrix(s)
    kb = np.diag(model.mech.kb)[None] + s[:, None, None] * np.diag(model.mech.cb)[None]
    expected = np.linalg.det(kb + s[:, None, None] * h) / np.linalg.det(kb) * np.linalg.det(model.dynamic_matrix(s))
    np.testing.assert_allclose(np.linalg.det(a6), expected, rtol=1e-9)


def test_a_stiff_bushing_tends_to_the_rigid_top_mount():
    rigid = find_modes(default_rig(), f_max_hz=300.0)
    stiff = find_modes(default_rig().with_values({"bushing.stiffness": 1e13, "bushing.damping": 0.0}), f_max_hz=300.0)
    assert [m.name for m in stiff] == [m.name for m in rigid]
    np.testing.assert_allclose([m.s for m in stiff], [m.s for m in rigid], rtol=1e-5)


def test_count_roots_now_counts_with_bushings():
    rig = default_rig().with_values(BUSHING)
    result, _ = _search_quietly(rig)
    assert count_roots(HalfCarModel(rig), 0.05, 1000.0) == len(result.modes) + len(result.spurious)


def test_band_edges_avoid_known_roots():
    roots = [2j * np.pi * 3.0, 2j * np.pi * 9.5]
    bands = search_regions(0.05, 1000.0, roots)
    edges = [hi for _, hi in bands[:-1]]
    assert bands[0][0] == 0.05 and bands[-1][1] == pytest.approx(1000.0)
    assert all(abs(np.log(e / 3.0)) > 0.05 and abs(np.log(e / 9.5)) > 0.05 for e in edges)


# A covering selection of the variant grid (every pair of arrangement and line model, every
# level of the other factors); the whole grid runs with -m slow.
GRID = [
    ("anti-oppositional", "lossless", 0.0, 0.0133, 10e5, 0.0),
    ("anti-oppositional", "linear-friction", 1e5, 0.0165, 15e5, 115e-6),
    ("anti-oppositional", "dissipative", 1e6, 0.0133, 20e5, 300e-6),
    ("anti-oppositional", "dissipative", 1e7, 0.0165, 25e5, 0.0),
    ("anti-oppositional", "lossless", 1e7, 0.0165, 10e5, 300e-6),
    ("anti-synchronous", "lossless", 1e6, 0.0165, 25e5, 115e-6),
    ("anti-synchronous", "linear-friction", 1e7, 0.0165, 10e5, 300e-6),  # a spurious zero lands on a pole
    ("anti-synchronous", "dissipative", 0.0, 0.0165, 20e5, 0.0),
    ("anti-synchronous", "dissipative", 1e5, 0.0133, 15e5, 300e-6),
    ("anti-synchronous", "lossless", 0.0, 0.0133, 25e5, 115e-6),
    ("none", "lossless", 1e5, 0.0133, 20e5, 115e-6),
    ("none", "dissipative", 1e7, 0.0165, 10e5, 0.0),
]

FULL_GRID = list(
    itertools.product(
        ["anti-oppositional", "anti-synchronous", "none"],
        ["lossless", "linear-friction", "dissipative"],
        [0.0, 1e5, 1e6, 1e7],
        [0.0133, 0.0165],
        [10e5, 15e5, 20e5, 25e5],
        [0.0, 115e-6, 300e-6],
    )
)


def _check_variant(variant):
    result, msgs = _search_quietly(_variant(*variant))
    assert msgs == [], msgs
    assert result.complete, [r.message() for r in result.regions if not r.ok]
    counted = sum(r.counted for r in result.regions)
    assert counted == len(result.modes) + len(result.spurious)
    model = HalfCarModel(_variant(*variant))
    for s in result.spurious:  # a spurious zero is not a root of det D (D may be infinite there)
        with np.errstate(all="ignore"):
            la = np.linalg.slogdet(model.dynamic_matrix(np.array([s, 1.001 * s])))[1]
        assert not np.isfinite(la[0]) or la[0] - la[1] > np.log(1e-4)
    names = [m.name for m in result.modes]
    for name in ("bounce", "roll", "wheel_hop_sync", "wheel_hop_opp"):
        assert names.count(name) == 1
    if variant[0] == "none":
        assert len(result.modes) == 4


@pytest.mark.parametrize("variant", GRID, ids=["-".join(str(v) for v in g) for g in GRID])
def test_root_counts_match_argument_principle_counts(variant):
    _check_variant(variant)


@pytest.mark.slow
@pytest.mark.parametrize("variant", FULL_GRID, ids=["-".join(str(v) for v in g) for g in FULL_GRID])
def test_root_counts_match_argument_principle_counts_on_the_whole_grid(variant):
    _check_variant(variant)
