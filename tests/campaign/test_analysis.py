"""Pure pieces of the campaign analysis: uniform time base, truth from the equivalent linear rig."""

from __future__ import annotations

import numpy as np
import pytest

from hisrig.campaign.records import uniform_time
from hisrig.drivers.trajectories import rebuild_program
from hisrig.model.modes import find_modes
from hisrig.model.params import load_rig
from hisrig.sim.truth import forced_truth, free_decay_truth, free_decay_truth_pair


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


def test_forced_truth_linearises_the_simulated_valve_flows() -> None:
    rig = load_rig("uts-half-car")
    params = {"amplitude_m": 0.005, "f_start_hz": 0.5, "f_end_hz": 20.0, "duration_s": 6.0, "seed": 3,
              "ramp_s": 0.5, "settle_s": 0.5}
    t = forced_truth(rig, rebuild_program("random", params), pad_rms_m=0.0013, pad_amplitude_m=0.005)
    (w,) = t["windows"]
    assert set(w["r_eq"]) == {"left_top", "left_bottom", "right_top", "right_bottom", "accumulator_a",
                              "accumulator_b"}
    # left pad driven: the left valves carry more flow, so (quadratic law) their coefficients are higher
    assert w["flow_rms"]["left_bottom"] > 2 * w["flow_rms"]["right_bottom"]
    assert w["r_eq"]["left_bottom"] > 1.5 * w["r_eq"]["right_bottom"]
    # the energy-weighted group value lies among its valves
    cyl = [w["r_eq"][v] for v in ("left_top", "left_bottom", "right_top", "right_bottom")]
    assert min(cyl) < t["hydraulics.valves.cylinder"] < max(cyl)
    # quadratic damping compresses the flow peaks (platykurtic flows): a Gaussian flow of the same
    # RMS would give a higher R_eq
    from hisrig.sim.valves import valve_laws

    law_c, _ = valve_laws(rig)
    for v in ("left_top", "left_bottom"):
        assert w["r_eq"][v] < 0.97 * float(law_c.random_equivalent_resistance(w["flow_rms"][v]))
    assert all(c > 0 for c in w["seal_damping"])


def test_record_linearisation_matches_the_describing_functions() -> None:
    from hisrig.sim.valves import ValveLaw, record_equivalent_resistance

    law = ValveLaw.from_linear(5e8, q_ref=1e-4, q_t=2e-5)
    ph = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    # a sine record: the first-harmonic describing function
    assert record_equivalent_resistance(law, 7e-5 * np.sin(ph)) == pytest.approx(
        float(law.equivalent_resistance(7e-5)), rel=1e-6)
    # a Gaussian record: the statistical linearisation
    q = np.random.default_rng(1).normal(scale=5e-5, size=400_000)
    assert record_equivalent_resistance(law, q) == pytest.approx(float(law.random_equivalent_resistance(5e-5)),
                                                                 rel=5e-3)
    with pytest.raises(ValueError, match="finite"):
        record_equivalent_resistance(law, np.array([1e-5, np.nan, 2e-5]))


def test_dual_input_truth_reduces_to_the_single_mode_truth() -> None:
    rig = load_rig("uts-half-car", {"hydraulics.mean_pressure": 10e5})
    single = free_decay_truth(rig, "bounce", [0.003], 1.0)[0]
    pair = free_decay_truth_pair(rig, {"bounce": 0.003, "roll": 1e-9}, {"bounce": 1.0, "roll": 1.6})
    assert pair["bounce"]["zeta"] == pytest.approx(single["zeta"], rel=0.03)
    # a ringing roll mode adds valve flow: the quadratic valves damp bounce harder
    both = free_decay_truth_pair(rig, {"bounce": 0.003, "roll": 0.002}, {"bounce": 1.0, "roll": 1.6})
    assert both["bounce"]["zeta"] > pair["bounce"]["zeta"]


def test_valve_fit_on_simulated_rig_recovers_the_equivalent_linearisation() -> None:
    """The issue's check: a fit to a simulated random test finds the simulator's own linearisation."""
    import warnings

    from hisrig.campaign.valve_fit import FIT_BAND_HZ
    from hisrig.drivers.programs import random_program
    from hisrig.identification import body_modal_signals, estimate_frf
    from hisrig.identification.valves import ValveTest, fit_valve_coefficients
    from hisrig.sim.experiments import simulate_setpoints
    from hisrig.sim.truth import project_truth, truth_model_response

    rig = load_rig("uts-half-car", {"hydraulics.mean_pressure": 20e5, "hydraulics.line.diameter": 0.0133})
    prog = random_program(0.005, 0.5, 20.0, 16.0, seed=5)
    truth = forced_truth(rig, prog, pad_rms_m=0.0013, pad_amplitude_m=0.005)
    (w,) = truth["windows"]
    rec = simulate_setpoints(rig, prog.setpoints, prog.dt, signals=["road_left", "body_disp_left", "body_disp_right"],
                             window_s=tuple(w["window_s"]))
    rng = np.random.default_rng(2)
    noisy = {k: v + rng.normal(scale=2e-6, size=v.size) for k, v in rec.items() if k != "t"}
    b, r = body_modal_signals(noisy["body_disp_left"], noisy["body_disp_right"], rig.vehicle.half_track)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        frf = estimate_frf(noisy["road_left"], np.vstack([b, r]), 1 / prog.dt, nperseg=2048, excitation="random",
                           f_max_hz=25.0, output_names=["bounce", "roll"])
        test = ValveTest(rig, frf, "t")
        fit = fit_valve_coefficients(rig, [test], band_hz=FIT_BAND_HZ)
    proj = project_truth([test], [truth_model_response(rig, truth["windows"], frf.f_hz, frf.outputs)], per_test=False,
                         band_hz=FIT_BAND_HZ)
    for p in fit.parameters:
        t = proj.value(p.key)
        assert p.ci95[0] <= t <= p.ci95[1], (p.key, p.value, p.ci95, t)
        assert abs(p.value / t - 1) < 0.04
    # and the nominal (reference-flow) coefficients are not what the fit finds: the amplitude matters
    assert abs(fit.value("hydraulics.valves.cylinder") / rig.hydraulics.valves.cylinder - 1) > 0.08


def test_a_truth_that_cannot_be_computed_is_a_failed_check_not_a_missing_one() -> None:
    from hisrig.campaign.checks import campaign_checks as _checks
    from hisrig.cli.demo import check_failures

    mode = {"name": "bounce", "zeta": 0.2, "zeta_ci95": [0.19, 0.21], "f_n_hz": 1.0, "f_n_ci95": [0.99, 1.01],
            "amplitude_range_m": [0.001, 0.005], "amplitude_channel": "body_disp_left"}
    doc = {"free_decay": [{"test": "fd", "modes": [mode], "truth": {"error": "ValueError: boom"}}],
           "transmissibility": [{"test": "ao", "truth": {}}],
           "valve_fit": {"groups": {"g": {"tests": ["ao"], "truth_error": "ValueError: no flows",
                                          "per_test": {"parameters": {"hydraulics.valves.cylinder@ao": {
                                              "value": 5e8, "ci95": [4e8, 6e8]}}}}}}}
    checks = _checks(doc)
    assert len(checks) == 3 and not any(c["pass"] for c in checks)
    assert all(c["truth_kind"].startswith("truth unavailable") for c in checks)
    assert "boom" in checks[0]["truth_kind"] and "no flows" in checks[2]["truth_kind"]
    assert len(check_failures({"checks": checks}, 0.2)) == 3
    # a real (not simulated) campaign has no truth and no checks
    assert _checks({"free_decay": [{"test": "fd", "modes": [mode]}], "transmissibility": [{"test": "ao"}],
                    "valve_fit": {"groups": {}}}) == []


def test_pseudo_true_decay_rerun_reproduces_the_program() -> None:
    """The noise-free re-run of a recorded free-decay program: the pulse fires, both modes ring."""
    from hisrig.sim.truth import pseudo_true_free_decay

    rig = load_rig("uts-half-car", {"hydraulics.mean_pressure": 10e5})
    pt = pseudo_true_free_decay(rig, rebuild_program("free-decay", {
        "duration_s": 4.0, "method": "pulse", "settle_s": 0.5, "offset_m": 0.0, "force_n": 1000.0, "pulse_s": 0.05,
        "roll_arm_m": 0.25}))
    assert {"bounce", "roll"} <= set(pt)
    assert 0.05 < pt["bounce"]["zeta"] < 0.6 and 0.8 < pt["bounce"]["f_n_hz"] < 1.3
    with pytest.raises(ValueError, match="lack"):
        rebuild_program("free-decay", {"force_n": 1000.0})


def test_a_program_missing_its_seed_is_not_silently_rebuilt() -> None:
    params = {"amplitude_m": 0.005, "f_start_hz": 0.5, "f_end_hz": 20.0, "duration_s": 4.0}
    with pytest.raises(ValueError, match="seed"):
        rebuild_program("random", params)
    assert rebuild_program("random", {**params, "seed": 3}).parameters["seed"] == 3


def test_identify_and_campaign_analyse_give_the_same_numbers_on_one_file(
        tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    """One resampling rule and one decay window: the CLI and the campaign agree on a recording."""
    import json

    pytest.importorskip("mcap")
    from hisrig.campaign.identify import analyse_free_decay
    from hisrig.campaign.records import load_test_record
    from hisrig.cli import main
    from hisrig.cli._sources import load_source

    path = tmp_path / "fd.mcap"
    assert main(["record", "--out", str(path), "--simulated", "--test", "free-decay", "--duration", "4",
                 "--no-progress"]) == 0
    capsys.readouterr()
    src = load_source(str(path))
    rec = load_test_record(path, {"name": "fd", "kind": "free-decay", "spec": {}}, simulated=False)
    for name in ("body_disp_left", "body_disp_right", "road_left"):
        np.testing.assert_array_equal(src.signals[name], rec.signals[name])
    np.testing.assert_allclose(src.t - src.t[0], rec.t, rtol=0, atol=1e-6)
    assert main(["identify", "free-decay", str(path), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)["modes"]
    campaign = analyse_free_decay(rec, load_rig("uts-half-car"))["doc"]["modes"]
    assert [m["name"] for m in cli] == [m["name"] for m in campaign] == ["bounce", "roll"]
    for a, b in zip(cli, campaign, strict=True):
        for key in ("f_n_hz", "zeta"):
            assert a[key] == pytest.approx(b[key], rel=1e-7, abs=1e-12), key
        for key in ("f_n_ci95", "zeta_ci95"):
            assert a[key] == pytest.approx(b[key], rel=1e-7, abs=1e-12), key
