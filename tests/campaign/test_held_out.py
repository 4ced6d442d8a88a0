"""Held-out validation of the campaign's valve fits on synthetic tests with known coefficients."""

from __future__ import annotations

import warnings

import numpy as np

from hisrig.campaign.valve_fit import held_out_validation
from hisrig.identification import caveats
from hisrig.identification.frf import FrfEstimate
from hisrig.identification.valves import ACCUMULATOR_KEY, CYLINDER_KEY, ValveTest, fit_valve_coefficients
from hisrig.model import frequency_response, load_rig

RIG = load_rig("uts-half-car")
TRUE = {CYLINDER_KEY: 4.2e8, ACCUMULATOR_KEY: 2.5e8}
OUTS = ("body_disp_left", "body_disp_right")
CASES = (("15bar", 15e5, 0.0133), ("20bar", 20e5, 0.0133), ("25bar", 25e5, 0.0133), ("20bar-d16.5", 20e5, 0.0165))


def _estimate(rig, rng: np.random.Generator, n_eff: float = 20.0) -> FrfEstimate:  # type: ignore[no-untyped-def]
    f = np.arange(0.2, 10.0, 200 / 8192)
    h = frequency_response(rig, f, outputs=OUTS).h[:, 0, :]
    g2 = np.clip(0.99 - 0.3 * (f / 10.0) ** 2, 0.5, 0.99)[None, :].repeat(2, axis=0)
    eps = np.sqrt(1 - g2) / (np.sqrt(g2) * np.sqrt(2 * n_eff))
    hm = h + np.abs(h) * eps * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape))
    return FrfEstimate(
        f_hz=f, h=hm, coherence=g2, mag_err=np.abs(hm) * eps, rel_err=eps,
        circle_radius95=np.abs(hm) * eps * 2.45, valid=g2 >= 0.5, outputs=OUTS, input="road_left",
        estimator="H1", excitation="random", window="hann", nperseg=8192, overlap=0.5, n_seg=21,
        n_eff=n_eff, fs_hz=200.0, coherence_threshold=0.5, input_psd=np.full(f.size, 1e-6))


def test_held_out_pressures_and_line_diameter_are_predicted_within_their_band() -> None:
    rng = np.random.default_rng(14)
    rigs, frfs, docs = {}, {}, []
    for name, p, d in CASES:
        rig = RIG.with_values({"hydraulics.mean_pressure": p, "hydraulics.line.diameter": d})
        rigs[name], frfs[name] = rig, _estimate(rig.with_values(TRUE), rng)
        docs.append({"test": name, "conditions": {}, "config": {
            "arrangement": "anti-oppositional", "mean_pressure_pa": p, "line_diameter_m": d}})
    groups = {"ao d13.3mm": docs[:3], "ao d16.5mm": docs[3:]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.IdentificationWarning)
        fits = {g: {"joint": fit_valve_coefficients(rigs[ms[0]["test"]],
                                                    [ValveTest(rigs[m["test"]], frfs[m["test"]], m["test"]) for m in ms])}
                for g, ms in groups.items()}
        out = held_out_validation(groups, rigs, frfs, fits)
    kinds = [(v["test"], v["held_out"], tuple(v["fitted_on"])) for v in out]
    assert kinds == [("15bar", "pressure", ("20bar", "25bar")), ("20bar", "pressure", ("15bar", "25bar")),
                     ("25bar", "pressure", ("15bar", "20bar")),
                     ("20bar-d16.5", "line_diameter", ("15bar", "20bar", "25bar")),
                     ("15bar", "line_diameter", ("20bar-d16.5",)), ("20bar", "line_diameter", ("20bar-d16.5",)),
                     ("25bar", "line_diameter", ("20bar-d16.5",))]
    for v in out:
        assert "error" not in v, v
        # a right model with right errors: ~95 % of the lines within the combined band, chi2 ~ 1
        assert 0.88 < v["band_coverage"] <= 1.0, v
        assert 0.7 < v["band_reduced_chi2"] < 1.4, v
        assert all(x > 90 for x in v["fit_percent"].values())
    # the band of a one-test fit predicting three pressures is wider than that of a three-test fit
    by = {(v["test"], v["held_out"]): v for v in out}
    assert by[("20bar", "line_diameter")]["band_rel"] > by[("20bar-d16.5", "line_diameter")]["band_rel"]
    # a wrong prediction (valves 30 % off) is outside its band
    rigs_wrong = dict(rigs)
    frfs_wrong = dict(frfs)
    frfs_wrong["20bar-d16.5"] = _estimate(rigs["20bar-d16.5"].with_values(
        {CYLINDER_KEY: 1.3 * TRUE[CYLINDER_KEY], ACCUMULATOR_KEY: TRUE[ACCUMULATOR_KEY]}), rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.IdentificationWarning)
        bad = held_out_validation({"ao d13.3mm": docs[:3][:2], "ao d16.5mm": docs[3:]}, rigs_wrong, frfs_wrong,
                                  {"ao d13.3mm": fits["ao d13.3mm"]})
    (b,) = bad
    assert b["test"] == "20bar-d16.5" and b["band_coverage"] < 0.6 and b["band_reduced_chi2"] > 3
