"""Pure pieces of the campaign analysis: uniform time base, truth from the equivalent linear rig."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hisrig.campaign.analysis import forced_truth, free_decay_truth, uniform_time
from hisrig.model.modes import find_modes
from hisrig.model.params import load_rig


def test_uniform_time_snaps_jittered_epoch_stamps_without_drift() -> None:
    rng = np.random.default_rng(1)
    n = 60_000  # 60 s at 1 kHz: a median of float differences alone would drift by several slots
    t = 1.8e9 + np.arange(n) * 1e-3 + rng.uniform(0, 2.5e-4, n)
    t = np.delete(t, [100, 5000, 5001])  # dropped frames leave empty slots
    k, tu, period = uniform_time(t)
    assert period == pytest.approx(1e-3, rel=1e-6)
    assert np.all(np.diff(k) >= 1) and k[-1] == n - 1
    assert k[100] == 101 and k[4998] == 4999 and k[4999] == 5002
    assert np.max(np.abs(t - t[0] - tu)) < 3e-4
    with pytest.raises(ValueError, match="at least 16 samples"):
        uniform_time(t[:5])
    with pytest.raises(ValueError, match="two samples fall in one sample slot"):
        uniform_time(np.concatenate([t[:100], t[50:60] + 1e-5]))


def test_free_decay_truth_without_hydraulics_is_the_linear_model() -> None:
    rig = load_rig("uts-half-car", {"hydraulics.arrangement": "none"})
    rows = free_decay_truth(rig, "bounce", [0.005, 0.001], 1.0)
    bounce = next(m for m in find_modes(rig, f_max_hz=30.0) if m.name == "bounce")
    assert [r["f_n_hz"] for r in rows] == [pytest.approx(bounce.f_n_hz)] * 2
    assert all(r["zeta"] == pytest.approx(bounce.zeta) for r in rows)
    with pytest.raises(ValueError, match="mode="):
        free_decay_truth(rig, "pitch", [0.001], 1.0)


def test_free_decay_truth_follows_the_valve_amplitude_dependence() -> None:
    rig = load_rig("uts-half-car", {"hydraulics.mean_pressure": 10e5})
    big, small = free_decay_truth(rig, "bounce", [0.005, 0.0015], 1.0)
    assert big["converged"] and small["converged"]
    # the quadratic valves: larger flow, larger effective coefficient
    assert big["cylinder"] > 1.5 * small["cylinder"]
    assert 0.05 < small["zeta"] < 0.6 and 0.05 < big["zeta"] < 0.6 and big["zeta"] != small["zeta"]


def test_forced_truth_group_range_brackets_the_energy_weighted_coefficient() -> None:
    rig = load_rig("uts-half-car")
    t = forced_truth(rig, kind="random", parameters={"f_start_hz": 0.5, "f_end_hz": 20.0}, pad_rms_m=0.0013,
                     pad_amplitude_m=0.005)
    for key in ("hydraulics.valves.cylinder", "hydraulics.valves.accumulator"):
        lo, hi = t["group_range"][key]
        assert lo <= t[key] * (1 + 1e-9) and t[key] <= hi * (1 + 1e-9)
        assert math.isfinite(lo) and lo > 0
    assert set(t["per_valve"]["r_eq"]) >= {"left_top", "left_bottom", "right_top", "right_bottom"}
    sine = forced_truth(rig, kind="sine", parameters={"frequency_hz": 2.0}, pad_rms_m=0.0, pad_amplitude_m=0.004)
    assert sine["hydraulics.valves.cylinder"] > 0
