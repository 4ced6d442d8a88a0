"""Local Polynomial Method: leakage-free on a lightly damped mode, calibrated variance."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import signal

from hisrig.identification.frf import estimate_frf
from hisrig.identification.lpm import estimate_frf_lpm

FS = 50.0


def _mode(f0: float = 2.0, zeta: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    w = 2 * np.pi * f0
    b, a, _ = signal.cont2discrete(([w**2], [1, 2 * zeta * w, w**2]), 1 / FS, method="zoh")
    return np.ravel(b), np.ravel(a)


def _record(seed: int, noise: float, n: int = 10000) -> tuple[np.ndarray, np.ndarray]:
    b, a = _mode()
    rng = np.random.default_rng(seed)
    u = rng.normal(size=n)
    y = signal.lfilter(b, a, u)            # from rest, ends mid-response: transient + leakage
    return u, y + noise * y.std() * rng.normal(size=n)


def test_lpm_removes_the_leakage_bias_that_welch_has_at_a_lightly_damped_mode() -> None:
    b, a = _mode()
    u, y = _record(0, 0.0)
    lpm = estimate_frf_lpm(u, y, FS, f_max_hz=10.0)
    near = np.abs(lpm.f_hz - 2.0) <= 0.5
    h0 = signal.freqz(b, a, worN=lpm.f_hz, fs=FS)[1]
    err_lpm = np.abs(lpm.h[0] - h0) / np.abs(h0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        welch = estimate_frf(u, y, FS, nperseg=1024, f_max_hz=10.0)
    near_w = np.abs(welch.f_hz - 2.0) <= 0.5
    h0w = signal.freqz(b, a, worN=welch.f_hz, fs=FS)[1]
    err_w = np.abs(welch.h[0] - h0w) / np.abs(h0w)
    assert np.max(err_w[near_w]) > 0.1              # Welch: >10 % at the peak
    # the local quadratic over 11 lines (0.055 Hz) of a 0.08 Hz half-power band leaves ~3 % at the
    # very peak; Welch's 0.049 Hz Hann window leaves ~24 %
    assert np.max(err_lpm[near]) < 0.2 * np.max(err_w[near_w]) and np.median(err_lpm[near]) < 2e-3
    assert lpm.estimator == "LPM" and lpm.noise_std is not None and lpm.nperseg == u.size
    assert lpm.f_hz[1] - lpm.f_hz[0] == pytest.approx(FS / u.size)


def test_lpm_variance_is_calibrated() -> None:
    b, a = _mode()
    d2, s2, inside = [], [], []
    for seed in range(8):
        u, y = _record(seed, 0.2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # far above the mode the SNR is low: honest warning
            est = estimate_frf_lpm(u, y, FS, f_max_hz=10.0)
        h0 = signal.freqz(b, a, worN=est.f_hz, fs=FS)[1]
        band = (est.f_hz > 0.3) & (est.f_hz < 8)
        d2.append(np.abs(est.h[0, band] - h0[band]) ** 2)
        s2.append(2 * est.mag_err[0, band] ** 2)
        inside.append(np.abs(est.h[0, band] - h0[band]) <= est.circle_radius95[0, band])
    ratio = float(np.mean(d2) / np.mean(s2))
    assert 0.85 < ratio < 1.15
    assert 0.93 < float(np.mean(inside)) < 0.97


def test_lpm_bad_arguments() -> None:
    u, y = _record(0, 0.1, n=200)
    with pytest.raises(ValueError, match="degrees of freedom"):
        estimate_frf_lpm(u, y, FS, degree=2, half_width=2)
    with pytest.raises(ValueError, match="too short"):
        estimate_frf_lpm(u[:16], y[:16], FS)
    with pytest.raises(ValueError, match="output names"):
        estimate_frf_lpm(u, y, FS, output_names=["a", "b"])
