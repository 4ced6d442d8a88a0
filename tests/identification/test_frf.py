"""Transmissibility estimation against Monte-Carlo truth (docs/identification.md §3.5 set-up).

Truth: a roll-plane body (m = 400 kg, a = 0.75 m, I = 0.5625 m a^2, k = 11 370 N/m per corner,
bounce 1.2 Hz / zeta 0.25, roll 1.6 Hz / zeta 0.35) driven at the left pad, discretised with the
bilinear transform and simulated with ``scipy.signal.lfilter``; the exact FRF of the discrete
system (``freqz``) is the truth.  Output-sensor noise 10 % rms.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import signal

from hisrig.errors import InsufficientDataError
from hisrig.identification import caveats
from hisrig.identification.frf import (
    body_modal_signals,
    effective_averages,
    estimate_frf,
    estimate_frf_stepped_sine,
    estimate_rig_transmissibility,
    fit_sine_dwell,
    resolution_check,
)

FS = 200.0
M, A = 400.0, 0.75
I_ROLL = 0.5625 * M * A**2
K, CB, CR = 11370.0, 754.0, 792.0
B_Y, A_Y = signal.bilinear([CB, K], [M, 2 * CB, 2 * K], FS)
B_T, A_T = signal.bilinear([A * CR, A * K], [I_ROLL, 2 * CR * A**2, 2 * K * A**2], FS)
BAND_B, BAND_A = signal.butter(4, [0.1, 10.0], btype="band", fs=FS)


def simulate(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = signal.lfilter(B_Y, A_Y, u)
    th = signal.lfilter(B_T, A_T, u)
    return y + A * th, y - A * th


def truth(f: np.ndarray) -> np.ndarray:
    w = 2 * np.pi * f / FS
    _, hy = signal.freqz(B_Y, A_Y, worN=w)
    _, ht = signal.freqz(B_T, A_T, worN=w)
    return np.vstack([hy + A * ht, hy - A * ht])


def random_input(rng: np.random.Generator, n: int) -> np.ndarray:
    u = signal.lfilter(BAND_B, BAND_A, rng.normal(size=n + 2000))[2000:]
    return u * 0.005 / u.std()


def test_h1_error_bars_and_circle_coverage_monte_carlo() -> None:
    rng = np.random.default_rng(42)
    n = int(120 * FS)
    hs, eps, rad, coh = [], [], [], []
    for _ in range(40):
        u = random_input(rng, n)
        zl, zr = simulate(u)
        zl = zl + 0.1 * zl.std() * rng.normal(size=n)
        zr = zr + 0.1 * zr.std() * rng.normal(size=n)
        est = estimate_frf(u, np.vstack([zl, zr]), FS, nperseg=2048, f_max_hz=8.0,
                           output_names=["body_disp_left", "body_disp_right"])
        hs.append(est.h)
        eps.append(est.rel_err)
        rad.append(est.circle_radius95)
        coh.append(est.coherence)
    assert est.n_seg == 22
    assert est.n_eff == pytest.approx(22 / (1 + 2 * (1 - 1 / 22) * (1 / 6) ** 2), rel=0.01)
    f = est.f_hz
    h_true = truth(f)
    hs_a, eps_a, rad_a, coh_a = map(np.asarray, (hs, eps, rad, coh))
    band = (f >= 0.3) & (f <= 8.0)
    g = coh_a.mean(axis=0)
    emp = np.std(np.abs(hs_a), axis=0) / np.abs(h_true)
    pred = eps_a.mean(axis=0)
    ratios = []
    for lo, hi in ((0.8, 0.95), (0.95, 0.98), (0.98, 0.99), (0.99, 1.0)):
        sel = (g >= lo) & (g < hi) & band[None, :]
        if sel.sum() >= 5:
            ratios.append(float(np.sqrt(np.mean(emp[sel] ** 2) / np.mean(pred[sel] ** 2))))
    coverage = float(np.mean(np.abs(hs_a - h_true[None]) <= rad_a, axis=0)[:, band].mean())
    print(f"\nempirical std |H1| / B&P per coherence band: {np.round(ratios, 3)}; "
          f"95 % circle coverage {coverage:.3f}")
    assert len(ratios) >= 3
    assert all(0.85 <= r <= 1.15 for r in ratios)
    assert 0.93 <= coverage <= 0.975


def test_input_noise_bias_h1_low_h2_unbiased() -> None:
    rng = np.random.default_rng(1)
    n = int(320 * FS)
    u = random_input(rng, n)
    zl, _ = simulate(u)
    u_meas = u + 1.0 * u.std() * rng.normal(size=n)   # about -10 dB in band (docs/identification.md §3.3)
    ests = {e: estimate_frf(u_meas, zl, FS, estimator=e, nperseg=1024, f_max_hz=5.0)
            for e in ("H1", "H2", "Hv")}
    f = ests["H1"].f_hz
    sel = (f > 0.5) & (f < 3.0)
    ht = truth(f)[0, sel]
    bias = {e: float(np.median(np.abs(est.h[0, sel]) / np.abs(ht) - 1)) for e, est in ests.items()}
    assert bias["H1"] < -0.03
    assert abs(bias["H2"]) < 0.02
    assert bias["H1"] < bias["Hv"] < bias["H2"] + 1e-9


def test_effective_averages_hann_half_overlap() -> None:
    win = signal.get_window("hann", 1024)
    assert effective_averages(win, 512, 100) == pytest.approx(100 / (1 + 2 * 0.99 * 0.1667**2), rel=2e-3)
    assert effective_averages(signal.get_window("boxcar", 64), 64, 10) == 10


def test_periodic_excitation_without_leakage() -> None:
    period = 10.0
    n_per = int(period * FS)
    rng = np.random.default_rng(3)
    k = np.arange(1, 80)
    phases = rng.uniform(0, 2 * np.pi, k.size)
    t = np.arange(8 * n_per) / FS
    u = np.sum(np.cos(2 * np.pi * np.outer(t, k / period) + phases), axis=1) * 1e-3
    zl, zr = simulate(u)
    skip = 2 * n_per  # drop the start-up transient: steady-state periodic response
    est = estimate_frf(u[skip:], np.vstack([zl, zr])[:, skip:], FS, excitation="periodic",
                       period_s=period, f_max_hz=7.9)
    assert est.window == "boxcar" and est.n_eff == est.n_seg == 6
    h_true = truth(est.f_hz)
    assert np.max(np.abs(est.h - h_true) / np.abs(h_true)) < 1e-6
    with pytest.raises(ValueError, match="integer number of samples"):
        estimate_frf(u, zl, FS, excitation="periodic", period_s=0.0123)


def test_sweep_flags_error_model() -> None:
    t = np.arange(0, 60, 1 / FS)
    u = 0.005 * signal.chirp(t, 0.2, t[-1], 10.0, method="logarithmic")
    zl, _ = simulate(u)
    with pytest.warns(caveats.ErrorModelWarning, match="swept-sine"):
        est = estimate_frf(u, zl, FS, excitation="sweep", nperseg=1024)
    assert np.all(np.isnan(est.mag_err))
    assert est.warnings and est.warnings[0].startswith("error_model:")


def test_stepped_sine_lines_distortion_and_errors() -> None:
    rng = np.random.default_rng(5)
    freqs = [0.5, 1.0, 1.2, 1.6, 2.5, 4.0]
    settle, dwell = 3.0, 5.0
    chunks_t, chunks_u, chunks_y, steps = [], [], [], []
    t0 = 0.0
    noise = 2e-5
    for fq in freqs:
        t = t0 + np.arange(0, settle + dwell, 1 / FS)
        u = 0.005 * np.sin(2 * np.pi * fq * (t - t0))
        zl, _ = simulate(u)    # each dwell starts from rest: the settle time removes the transient
        y = zl + 20.0 * zl**2 + noise * rng.normal(size=t.size)   # a quadratic sensor: harmonics
        chunks_t.append(t)
        chunks_u.append(u)
        chunks_y.append(y)
        steps.append((t0, t0 + settle + dwell, fq))
        t0 += settle + dwell
    t_all, u_all, y_all = map(np.concatenate, (chunks_t, chunks_u, chunks_y))
    est = estimate_frf_stepped_sine(t_all, u_all, y_all, steps, settle_s=settle,
                                    output_names=["body_disp_left"])
    h_true = truth(np.asarray(freqs))[0]
    rel = np.abs(est.h[0] / h_true - 1)
    assert np.all(rel < 6 * est.rel_err[0] + 2e-3)
    assert est.harmonic_distortion is not None and np.all(est.harmonic_distortion[0] > 1e-3)
    assert est.input_amplitude == pytest.approx(np.full(len(freqs), 0.005), rel=1e-6)
    # the residual-based error matches the scatter of repeated dwells
    line = [fit_sine_dwell(chunks_t[2], chunks_u[2],
                           chunks_y[2] + noise * rng.normal(size=chunks_t[2].size),
                           1.2, settle_s=settle) for _ in range(30)]
    mags = np.array([abs(ln.h[0]) for ln in line])
    assert np.std(mags) / np.mean([ln.mag_err[0] for ln in line]) == pytest.approx(1.0, abs=0.45)
    assert line[0].n_periods == 6


def test_body_modal_signals() -> None:
    left = np.array([1.0, 2.0])
    right = np.array([1.0, 0.0])
    bounce, roll = body_modal_signals(left, right, (0.75, 0.75))
    assert bounce == pytest.approx([1.0, 1.0])
    assert roll == pytest.approx([0.0, 2.0 / 1.5])
    b2, _ = body_modal_signals(left, right, (0.5, 1.0))
    assert b2 == pytest.approx((1.0 * left + 0.5 * right) / 1.5)
    with pytest.raises(ValueError, match="half_track"):
        body_modal_signals(left, right, (0.0, 1.0))


def test_bad_inputs_and_low_coherence() -> None:
    rng = np.random.default_rng(0)
    u = rng.normal(size=4000)
    with pytest.raises(ValueError, match="estimator"):
        estimate_frf(u, u, FS, estimator="H9")  # type: ignore[arg-type]
    with pytest.raises(InsufficientDataError, match="nperseg"):
        estimate_frf(u, u, FS, nperseg=4000)
    with pytest.raises(ValueError, match="shape"):
        estimate_frf(u, u[:-1], FS)
    with pytest.warns(caveats.LowCoherenceWarning):
        est = estimate_frf(u, rng.normal(size=4000), FS, nperseg=256)
    assert est.valid.mean() < 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = estimate_frf(u, 2 * u + 0.01 * rng.normal(size=4000), FS, nperseg=256)
    assert est.valid.all()
    assert math.isclose(float(np.median(np.abs(est.h))), 2.0, rel_tol=1e-3)


def test_rig_transmissibility_bounce_and_roll() -> None:
    rng = np.random.default_rng(12)
    n = int(120 * FS)
    u = random_input(rng, n)
    zl, zr = simulate(u)
    est = estimate_rig_transmissibility({"road_left": u, "body_disp_left": zl, "body_disp_right": zr},
                                        FS, half_track=(A, A), nperseg=4096, f_max_hz=5.0)
    assert est.outputs == ("body_disp_left", "body_disp_right", "bounce", "roll")
    f = est.f_hz
    w = 2 * np.pi * f / FS
    _, hy = signal.freqz(B_Y, A_Y, worN=w)
    _, ht = signal.freqz(B_T, A_T, worN=w)
    direct = estimate_frf(u, np.vstack([(zl + zr) / 2, (zl - zr) / (2 * A)]), FS, nperseg=4096, f_max_hz=5.0)
    assert np.allclose(est.get("bounce"), direct.h[0]) and np.allclose(est.get("roll"), direct.h[1])
    sel = (f > 0.8) & (f < 3.0)   # up to the leakage error of short segments (tau/T), the modal FRFs
    assert np.max(np.abs(est.get("bounce")[sel] / hy[sel] - 1)) < 0.08
    assert np.max(np.abs(est.get("roll")[sel] / ht[sel] - 1)) < 0.08
    with pytest.raises(ValueError, match="missing"):
        estimate_rig_transmissibility({"road_left": u}, FS, half_track=(A, A), outputs=["roll"])


def test_resolution_check_flags_short_segments() -> None:
    rng = np.random.default_rng(21)
    n = int(600 * FS)
    u = random_input(rng, n)
    zl, _ = simulate(u)
    zl = zl + 0.05 * zl.std() * rng.normal(size=n)
    short = resolution_check(u, zl, FS, nperseg=256, f_max_hz=5.0)     # 1.3 s segments: biased
    long_ = resolution_check(u, zl, FS, nperseg=4096, f_max_hz=5.0)    # 20 s segments
    assert short["ratio"][0] > 2.0
    assert long_["ratio"][0] < 1.5
    assert long_["max_rel_diff"][0] < short["max_rel_diff"][0]
