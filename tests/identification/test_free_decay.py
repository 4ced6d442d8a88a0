"""Free-decay identification against synthetic truth (docs/identification.md §2.4 scenarios).

The truth generator is independent of the code under test: closed-form damped cosines released
from rest, white Gaussian noise from a seeded generator, SNR as defined in docs/identification.md §1
(noise sigma = rms(clean, whole record) / 10^(SNR/20)).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hisrig.errors import InsufficientDataError
from hisrig.identification import caveats
from hisrig.identification.free_decay import (
    fit_free_decay,
    half_cycle_damping,
    hilbert_damping,
    log_decrement,
)

FS = 200.0
T = np.arange(0.0, 10.0, 1.0 / FS)


def released_mode(t: np.ndarray, f_n: float, zeta: float, amp: float) -> np.ndarray:
    """x(t) = A e^{-s t}(cos w_d t + s/w_d sin w_d t): a mode released from rest at t = 0."""
    wn = 2 * math.pi * f_n
    s = zeta * wn
    wd = wn * math.sqrt(1 - zeta**2)
    return amp * np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))


def noise_sigma(clean: np.ndarray, snr_db: float = 30.0) -> float:
    return float(np.sqrt(np.mean(clean**2)) / 10 ** (snr_db / 20))


S2 = released_mode(T, 1.2, 0.25, 1.0) + released_mode(T, 1.6, 0.35, 0.6)
S2_TRUTH = ((1.2, 0.25), (1.6, 0.35))


def _fit_quiet(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.FewCyclesWarning)
        return fit_free_decay(*args, **kwargs)


def test_two_modes_one_channel_accuracy_and_coverage() -> None:
    """S2: 100 noise draws; NLS seeded by ERA against log decrement and Hilbert anchors."""
    rng = np.random.default_rng(20261212)
    sig = noise_sigma(S2)
    n_draws = 100
    err = np.empty((n_draws, 4))
    cover = np.empty((n_draws, 4), dtype=bool)
    anchors = {"log_decrement_first_two": [], "log_decrement_regression": [], "hilbert": []}
    for i in range(n_draws):
        y = S2 + rng.normal(0.0, sig, T.size)
        fit = _fit_quiet(T, y, n_modes=2)
        assert len(fit.modes) == 2
        for j, (mode, (f0, z0)) in enumerate(zip(fit.modes, S2_TRUTH, strict=True)):
            err[i, 2 * j] = mode.f_n_hz / f0 - 1
            err[i, 2 * j + 1] = mode.zeta / z0 - 1
            cover[i, 2 * j] = mode.f_n_ci95[0] <= f0 <= mode.f_n_ci95[1]
            cover[i, 2 * j + 1] = mode.zeta_ci95[0] <= z0 <= mode.zeta_ci95[1]
        for est in (log_decrement(T, y), log_decrement(T, y, method="regression"), hilbert_damping(T, y)):
            anchors[est.method].append(est.zeta / 0.25 - 1)   # against mode 1, as in docs/identification.md §2.4
    rms = np.sqrt(np.mean(err**2, axis=0)) * 100
    coverage = cover.mean(axis=0)
    anchor_rms = {k: float(np.sqrt(np.mean(np.square(v))) * 100) for k, v in anchors.items()}
    print(f"\nS2 NLS rms % (f1, z1, f2, z2): {np.round(rms, 2)}; coverage {coverage}")
    print(f"S2 anchors zeta1 rms %: {anchor_rms}")
    # docs/identification.md §2.4 reference: 0.34 / 1.0 / 0.82 / 3.1 %.  The Cramér-Rao bound of this
    # scenario is 0.341 / 1.03 / 0.840 / 3.06 % (test_crlb.py): 0.5 % for f2 is below the bound of
    # any unbiased estimator, so f2 is held to 1.0 % (bound + sampling scatter), f1 to 0.5 %.
    assert rms[0] < 0.5
    assert rms[2] < 1.0
    assert rms[1] < 4.0 and rms[3] < 4.0
    assert np.all(coverage >= 0.88) and np.all(coverage <= 0.99 + 1e-9)
    for v in anchor_rms.values():
        assert v > 3 * rms[1]   # the anchors see a blended mode: clearly worse


def test_single_mode_intervals_calibrated() -> None:
    """S1: one mode; reported std matches the empirical scatter."""
    rng = np.random.default_rng(7)
    clean = released_mode(T, 1.2, 0.25, 1.0)
    sig = noise_sigma(clean)
    z = []
    sd = []
    for _ in range(40):
        fit = _fit_quiet(T, clean + rng.normal(0, sig, T.size), n_modes=1)
        z.append(fit.modes[0].zeta)
        sd.append(fit.modes[0].zeta_std)
        assert 0.8 < fit.residual_to_noise < 1.2
    assert abs(np.mean(z) / 0.25 - 1) < 0.003
    assert np.std(z) / np.mean(sd) == pytest.approx(1.0, abs=0.3)


def test_left_right_pair_named_bounce_and_roll() -> None:
    rng = np.random.default_rng(11)
    bounce = released_mode(T, 1.2, 0.25, 0.010)
    roll = released_mode(T, 1.6, 0.35, 0.006)
    left, right = bounce + roll, bounce - roll
    sig = noise_sigma(left)
    y = np.vstack([left + rng.normal(0, sig, T.size), right + rng.normal(0, sig, T.size)])
    fit = _fit_quiet(T, y, n_modes=2, channel_names=["body_disp_left", "body_disp_right"])
    names = [m.name for m in fit.modes]
    assert names == ["bounce", "roll"]
    assert fit.mode("bounce").f_n_hz == pytest.approx(1.2, rel=0.01)
    assert fit.mode("roll").zeta == pytest.approx(0.35, rel=0.08)
    assert abs(fit.mode("roll").phase_lr_deg) > 150
    # zeta(A) on the modally filtered channels: valid points near the linear truth
    zb = fit.zeta_vs_amplitude["bounce"]
    assert zb.channel == "bounce" and zb.valid.sum() >= 2
    assert np.all(np.abs(zb.zeta[zb.valid] - 0.25) < 0.03)
    assert fit.mode("bounce").amplitude_range[1] == pytest.approx(0.010, rel=0.05)
    recon = fit.reconstruct(T)
    assert recon.shape == (2, T.size)
    assert np.sqrt(np.mean((recon - y) ** 2)) < 1.2 * sig
    assert fit.stabilisation[1].order == 4 and len(fit.stabilisation[1].f_n_hz) == 2


def _quadratic_decay(x0: float, f: float = 1.2) -> tuple[np.ndarray, np.ndarray]:
    """S4: x'' + 2 (0.1) w x' + 20 |x'| x' + w^2 x = 0 from rest at x0 (truth by solve_ivp)."""
    w = 2 * math.pi * f

    def rhs(_t: float, s: np.ndarray) -> list[float]:
        x, v = s
        return [v, -2 * 0.1 * w * v - 20 * abs(v) * v - w**2 * x]

    sol = solve_ivp(rhs, (0, T[-1]), [x0, 0.0], t_eval=T, rtol=1e-10, atol=1e-12)
    return sol.y[0], w * np.ones(1)


def test_amplitude_dependent_damping_backbone() -> None:
    clean, _ = _quadratic_decay(0.030)
    sig = noise_sigma(clean)
    rng = np.random.default_rng(3)
    y = clean + rng.normal(0, sig, T.size)
    bb = half_cycle_damping(T, y, noise_std=sig)
    truth = 0.10 + 4 / (3 * math.pi) * 20 * bb.amplitude
    good = bb.valid & (bb.amplitude > 20 * sig)
    assert good.sum() >= 3
    assert np.all(np.abs(bb.zeta[good] / truth[good] - 1) < 0.1)
    assert bb.valid_range[1] > 0.015
    # the linear NLS fit cannot represent a 3:1 variation of zeta: residual >> noise
    with pytest.warns(caveats.ModelErrorWarning, match="does not explain"):
        fit = _fit_quiet(T, y, n_modes=1)
    assert fit.residual_to_noise > 2
    assert "mode1" in fit.zeta_vs_amplitude


def test_few_cycles_warning_on_the_s2_record() -> None:
    y = S2 + np.random.default_rng(0).normal(0, noise_sigma(S2), T.size)
    with pytest.warns(caveats.FewCyclesWarning, match="cycles above 10 noise sigma"):
        fit = fit_free_decay(T, y, n_modes=2)
    assert any(w.startswith("few_cycles:") for w in fit.warnings)
    assert fit.cycles_above_10_sigma < 3


def test_merged_modes_warning() -> None:
    clean = released_mode(T, 1.2, 0.25, 1.0) + released_mode(T, 1.21, 0.25, 0.8)
    y = clean + np.random.default_rng(1).normal(0, noise_sigma(clean), T.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.FewCyclesWarning)
        with pytest.warns(caveats.ModesMergedWarning):
            fit = fit_free_decay(T, y, n_modes=2)
    assert any(w.startswith("modes_merged:") for w in fit.warnings)


def test_clipped_sensor_warning() -> None:
    y = S2 + np.random.default_rng(2).normal(0, noise_sigma(S2), T.size)
    y = np.clip(y, -0.4, None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.FewCyclesWarning)
        warnings.simplefilter("ignore", caveats.ModesMergedWarning)
        warnings.simplefilter("ignore", caveats.ModelErrorWarning)
        with pytest.warns(caveats.ClippedSignalWarning, match="flat tops"):
            fit_free_decay(T, y, n_modes=2)


def test_filter_transient_and_short_record_warnings() -> None:
    y = S2 + np.random.default_rng(4).normal(0, noise_sigma(S2), T.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.FewCyclesWarning)
        with pytest.warns(caveats.FilterTransientWarning):
            fit = fit_free_decay(T, y, n_modes=2, lowpass_hz=10.0)
    assert fit.filtered
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.FewCyclesWarning)
        warnings.simplefilter("ignore", caveats.ModesMergedWarning)
        warnings.simplefilter("ignore", caveats.AtBoundWarning)   # a spurious second mode
        with pytest.warns(caveats.ShortRecordWarning):
            fit_free_decay(T[:90], y[:90], n_modes=2)
    with pytest.raises(InsufficientDataError, match="fit window has"):
        fit_free_decay(T[:20], y[:20], n_modes=2)


def test_release_after_hold_starts_at_release() -> None:
    th = np.arange(-2.0, 10.0, 1 / FS)
    n_hold = int((th < 0).sum())
    clean = np.concatenate([np.full(n_hold, 1.6), S2[: th.size - n_hold]])
    y = clean + np.random.default_rng(5).normal(0, noise_sigma(S2), th.size)
    fit = _fit_quiet(th, y, n_modes=2)
    assert 0.0 <= fit.t_start < 0.1
    assert fit.modes[0].f_n_hz == pytest.approx(1.2, rel=0.01)


def test_coloured_noise_inflates_intervals() -> None:
    """Low-pass filtered noise: the covariance is inflated and intervals still cover."""
    from scipy import signal

    rng = np.random.default_rng(9)
    clean = released_mode(T, 1.2, 0.25, 1.0)
    sos = signal.butter(4, 8.0, fs=FS, output="sos")
    cover = []
    for _ in range(30):
        n = signal.sosfilt(sos, rng.normal(size=T.size + 400))[400:]
        n *= noise_sigma(clean) / n.std()
        fit = _fit_quiet(T, clean + n, n_modes=1)
        assert fit.covariance_inflation > 3
        m = fit.modes[0]
        cover.append(m.zeta_ci95[0] <= 0.25 <= m.zeta_ci95[1])
    assert np.mean(cover) >= 0.8


def test_bad_input_messages() -> None:
    with pytest.raises(ValueError, match="not uniformly sampled"):
        fit_free_decay(np.r_[T[:-1], T[-1] + 1.0], S2)
    bad = S2.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        fit_free_decay(T, bad)
    with pytest.raises(ValueError, match="n_modes"):
        fit_free_decay(T, S2, n_modes=0)
    with pytest.raises(ValueError, match="channel names"):
        fit_free_decay(T, np.vstack([S2, S2]), channel_names=["a"])


def test_a_lone_anti_phase_mode_is_named_roll():
    # regression: with n_modes=1 the single mode could be named bounce but never roll
    import warnings

    from hisrig.identification import fit_free_decay

    fs, f, z = 200.0, 1.6, 0.3
    t = np.arange(0, 6, 1 / fs)
    wd = 2 * np.pi * f * np.sqrt(1 - z**2)
    x = np.exp(-z * 2 * np.pi * f * t) * np.cos(wd * t)
    rng = np.random.default_rng(3)
    y = np.vstack([x, -x]) * 1e-3 + 1e-6 * rng.standard_normal((2, t.size))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_free_decay(t, y, n_modes=1, channel_names=["body_disp_left", "body_disp_right"], t_start=0.0)
    assert [m.name for m in fit.modes] == ["roll"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit_b = fit_free_decay(t, np.vstack([x, x]) * 1e-3 + 1e-6 * rng.standard_normal((2, t.size)), n_modes=1,
                               channel_names=["body_disp_left", "body_disp_right"], t_start=0.0)
    assert [m.name for m in fit_b.modes] == ["bounce"]


# ------------------------------------------------------------------ zero damping is a valid truth


@pytest.mark.parametrize("zeta0", [0.0, 2e-4])
def test_undamped_and_lightly_damped_intervals_cover(zeta0: float) -> None:
    """An undamped rig (no hydraulics) has zeta = 0: the fit reaches it and its interval covers."""
    rng = np.random.default_rng(31 if zeta0 == 0 else 32)
    clean = released_mode(T, 1.2, zeta0, 1.0)
    sig = noise_sigma(clean)
    n_draws = 50
    cover, at_bound = [], []
    for _ in range(n_draws):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", caveats.AtBoundWarning)
            fit = fit_free_decay(T, clean + rng.normal(0.0, sig, T.size), n_modes=1)
        m = fit.modes[0]
        assert m.zeta >= 0.0 and m.zeta_ci95[0] >= 0.0 and m.zeta_ci95[1] > m.zeta_ci95[0]
        assert fit.t_start < 0.05          # the whole record, not a later peak of equal height
        if m.at_bound:
            assert m.zeta == 0.0 and m.zeta_unconstrained <= 0.0 and m.zeta_interval == "profile_bounded"
            assert m.zeta_ci95[0] == 0.0
        cover.append(m.zeta_ci95[0] <= zeta0 <= m.zeta_ci95[1])
        at_bound.append(m.at_bound)
    coverage = float(np.mean(cover))
    print(f"\nzeta0={zeta0}: coverage {coverage:.2f}, at bound {np.mean(at_bound):.2f}")
    assert 0.88 <= coverage <= 1.0
    if zeta0 == 0.0:
        assert 0.3 < np.mean(at_bound) < 0.7      # the unconstrained optimum is < 0 half the time
    else:
        assert not any(at_bound)                   # 2e-4 is ~6 standard errors from the bound


def test_at_bound_flag_and_warning() -> None:
    clean = released_mode(T, 1.2, 0.0, 1.0)
    sig = noise_sigma(clean)
    for seed in range(20):
        y = clean + np.random.default_rng(seed).normal(0.0, sig, T.size)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fit = fit_free_decay(T, y, n_modes=1)
        m = fit.modes[0]
        if m.at_bound:
            break
    else:
        pytest.fail("no draw put zeta on its bound")
    assert any(issubclass(w.category, caveats.AtBoundWarning) for w in caught)
    assert any(w.startswith("at_bound:") for w in fit.warnings)
    assert m.zeta == 0.0 and m.zeta_unconstrained < 0.0
    lo, hi = m.zeta_ci95
    assert lo == 0.0 and hi == pytest.approx(
        m.zeta_unconstrained + math.sqrt((1.96 * m.zeta_std) ** 2 + m.zeta_unconstrained**2), rel=0.01)
    assert m.amplitude_ref == pytest.approx(m.amplitude_range[1], rel=0.01)   # undamped: no decay
    # an ordinary damped fit keeps the Student-t interval
    fit2 = _fit_quiet(T, S2 + np.random.default_rng(0).normal(0, noise_sigma(S2), T.size), n_modes=2)
    for m2 in fit2.modes:
        assert not m2.at_bound and m2.zeta_interval == "student_t" and m2.zeta_unconstrained == m2.zeta


# ------------------------------------------------------------------ never a single zeta without its amplitude


@pytest.mark.parametrize("x0", [0.010, 0.030])
def test_amplitude_ref_is_where_the_single_zeta_applies(x0: float) -> None:
    """S4 (quadratic damping): the linear fit's zeta equals zeta_eq(A) at amplitude_ref."""
    clean, _ = _quadratic_decay(x0)
    y = clean + np.random.default_rng(8).normal(0.0, noise_sigma(clean), T.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.ModelErrorWarning)
        fit = _fit_quiet(T, y, n_modes=1)
    m = fit.modes[0]
    zeta_eq = 0.10 + 4 / (3 * math.pi) * 20 * m.amplitude_ref
    assert zeta_eq == pytest.approx(m.zeta, rel=0.03)
    # the start amplitude alone would be far off: zeta_eq(x0) is 25-70 % larger
    assert 0.10 + 4 / (3 * math.pi) * 20 * m.amplitude_range[1] > 1.2 * m.zeta
    assert m.amplitude_range[0] < m.amplitude_ref < m.amplitude_range[1]


def test_amplitude_ref_of_a_linear_decay() -> None:
    y = released_mode(T, 1.2, 0.25, 1.0) + np.random.default_rng(4).normal(0, 0.005, T.size)
    m = _fit_quiet(T, y, n_modes=1).modes[0]
    assert m.amplitude_ref / m.amplitude_range[1] == pytest.approx(4 / 9, abs=0.01)


def test_backbone_points_carry_calibrated_standard_errors() -> None:
    """zeta(A) points: the 95 % intervals cover a linear truth ~95 % of the time."""
    rng = np.random.default_rng(41)
    clean = released_mode(T, 1.2, 0.05, 1.0)
    sig = noise_sigma(clean)
    cover, z5, sd5 = [], [], []
    for _ in range(60):
        bb = half_cycle_damping(T, clean + rng.normal(0.0, sig, T.size), noise_std=sig)
        v = bb.valid
        assert bb.zeta_std.shape == bb.zeta.shape == bb.amplitude_std.shape
        assert bb.zeta_ci95.shape == (bb.zeta.size, 2)
        assert np.all(bb.zeta_ci95[:, 0] < bb.zeta) and np.all(bb.zeta < bb.zeta_ci95[:, 1])
        cover.extend((bb.zeta_ci95[v, 0] <= 0.05) & (0.05 <= bb.zeta_ci95[v, 1]))
        z5.append(bb.zeta[4])
        sd5.append(bb.zeta_std[4])
    assert 0.90 <= np.mean(cover) <= 0.99
    assert np.std(z5) / np.mean(sd5) == pytest.approx(1.0, abs=0.3)
    # the fit's backbones carry them too
    fit = _fit_quiet(T, clean + rng.normal(0.0, sig, T.size), n_modes=1)
    bb = fit.zeta_vs_amplitude["mode1"]
    assert bb.zeta_ci95.shape == (bb.zeta.size, 2) and np.all(bb.zeta_std[bb.valid] > 0)


def test_two_undamped_modes_that_beat_are_fitted_from_the_release() -> None:
    """Rig without hydraulics: undamped bounce and roll beat, so the largest excursion comes late."""
    t = np.arange(0.0, 12.0, 1.0 / FS)
    b = 0.010 * np.cos(2 * math.pi * 1.02 * t)
    r = 0.0075 * np.cos(2 * math.pi * 1.20 * t)
    rng = np.random.default_rng(12)
    y = np.vstack([b + r, b - r]) + 2e-6 * rng.standard_normal((2, t.size))
    # the tail (last 10 %) is mid-beat, so its level is off zero and the largest deviation from it
    # comes at 8.3 s: a window starting at the largest excursion would drop two thirds of the record
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", caveats.AtBoundWarning)
        fit = fit_free_decay(t, y, n_modes=2, channel_names=["body_disp_left", "body_disp_right"])
    assert fit.t_start == t[0]
    assert [m.name for m in fit.modes] == ["bounce", "roll"]
    for m, f0 in zip(fit.modes, (1.02, 1.20), strict=True):
        assert m.f_n_hz == pytest.approx(f0, rel=1e-5)
        assert m.zeta_ci95[0] == 0.0 <= m.zeta < m.zeta_ci95[1] < 1e-5
        assert m.amplitude_ref == pytest.approx(m.amplitude_range[1], rel=1e-3)
    assert 0.8 < fit.residual_to_noise < 1.2
