"""Ride evaluation against the ISO tables and simple limits (docs/impedance-model.md §5.2-§5.4)."""

import numpy as np
import pytest

from hisrig.model.params import default_rig
from hisrig.model.ride import iso2631_weighting, parse_sweep, ride_indices, road_psd, sensitivity_sweep


def test_wk_matches_the_iso_2631_check_values():
    f = np.array([0.5, 1, 2, 4, 6.3, 8, 16, 20])
    expect = [0.418, 0.482, 0.531, 0.967, 1.054, 1.036, 0.769, 0.636]
    assert np.allclose(np.abs(iso2631_weighting(f, "Wk")), expect, atol=1.5e-3)


def test_we_and_wd_band_behaviour():
    f = np.array([0.1, 1.0, 10.0, 1000.0])
    we = np.abs(iso2631_weighting(f, "We"))
    assert we[1] > we[0] and we[1] > we[2] > we[3]
    assert np.allclose(np.abs(iso2631_weighting(f, "none")), 1.0)
    with pytest.raises(ValueError, match="weighting"):
        iso2631_weighting(f, "Wz")  # type: ignore[arg-type]


def test_iso_8608_psd():
    v = 20.0
    f = np.array([2.0])  # n = 0.1 cycle/m at 20 m/s
    assert road_psd(f, "C", v)[0] == pytest.approx(256e-6 / v)
    assert road_psd(f * 2, "C", v)[0] == pytest.approx(256e-6 / v / 4)
    assert road_psd(f, "D", v)[0] == pytest.approx(4 * road_psd(f, "C", v)[0])
    with pytest.raises(ValueError, match="road_class"):
        road_psd(f, "Z", v)


def test_coherent_tracks_remove_the_roll_input():
    rig = default_rig()
    apart = ride_indices(rig, coherence=0.0)
    same = ride_indices(rig, coherence=1.0)
    assert same.indices["roll_acc_weighted"] < 1e-6 * apart.indices["roll_acc_weighted"]
    assert same.indices["bounce_acc_weighted"] > apart.indices["bounce_acc_weighted"]


def test_indices_scale_with_the_road_and_sweep():
    rig = default_rig()
    b = ride_indices(rig, road_class="B")
    c = ride_indices(rig, road_class="C")
    for k, v in b.indices.items():
        assert c.indices[k] == pytest.approx(2 * v, rel=1e-9)
    sweep = sensitivity_sweep(rig, "hydraulics.valves.cylinder", [2e8, 2e9])
    assert sweep[0][1]["susp_defl_left"] > sweep[1][1]["susp_defl_left"]  # more damping, less travel
    assert parse_sweep("a.b=log:1:100:3") == ("a.b", [1.0, 10.0, 100.0])
    assert parse_sweep("a.b=1,2") == ("a.b", [1.0, 2.0])
    with pytest.raises(ValueError, match="--sweep"):
        parse_sweep("a.b")
