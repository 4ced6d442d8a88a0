"""Cramér–Rao bound of free-decay modal parameters: closed forms, and our estimator's efficiency.

Closed forms (real sinusoid in real white noise of variance sigma^2, n = 0..N-1 samples):

* undamped tone, amplitude/phase unknown (Rife & Boorstyn 1974; Kay, *Fundamentals of Statistical
  Signal Processing I*, eq. 3.41): var(f [cycles/sample]) >= 12 / ((2 pi)^2 eta N (N^2 - 1)),
  eta = A^2 / (2 sigma^2);
* damped tone b e^{-alpha n} cos(w n + phi) with many cycles (double-frequency terms neglected):
  the (alpha, b) and (w, phi) blocks decouple and var(w) = var(alpha) = 2 sigma^2 / (b^2 (S2 - S1^2/S0)),
  S_k = sum n^k e^{-2 alpha n}; then var(w_n) = var(w) and var(zeta) = var(w) w_d^2 / w_n^4.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from hisrig.identification import caveats
from hisrig.identification.bounds import free_decay_crlb, noise_std_for_snr, released_decay
from hisrig.identification.free_decay import fit_free_decay

FS = 200.0
T = np.arange(0.0, 10.0, 1.0 / FS)


def _truth(t: np.ndarray, f: float, z: float, a: float) -> np.ndarray:
    # written out again here (not bounds.released_decay) so the generator is independent
    wn = 2 * math.pi * f
    s = z * wn
    wd = wn * math.sqrt(1 - z * z)
    return a * np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))


def test_undamped_tone_matches_rife_boorstyn() -> None:
    n, f0, amp, sig = T.size, 13.7, 1.0, 0.1
    crlb = free_decay_crlb(T, [f0], [0.0], [amp], noise_std=sig, phase_rad=[0.3], offset=False)
    eta = amp**2 / (2 * sig**2)
    var_cyc = 12.0 / ((2 * math.pi) ** 2 * eta * n * (n**2 - 1))
    assert crlb.f_n_std[0] == pytest.approx(math.sqrt(var_cyc) * FS, rel=5e-3)


@pytest.mark.parametrize("zeta", [0.002, 0.02])
def test_damped_tone_matches_closed_form(zeta: float) -> None:
    f0, b, sig = 10.0, 1.0, 0.05
    wn = 2 * math.pi * f0
    sd = zeta * wn
    wd = wn * math.sqrt(1 - zeta**2)
    crlb = free_decay_crlb(T, [f0], [zeta], [b], noise_std=sig, phase_rad=[0.0], offset=False)
    alpha = sd / FS
    n = np.arange(T.size)
    zpow = np.exp(-2 * alpha * n)
    s0, s1, s2 = zpow.sum(), (n * zpow).sum(), (n**2 * zpow).sum()
    var_w = 2 * sig**2 / (b**2 * (s2 - s1**2 / s0)) * FS**2        # [rad/s]^2
    assert crlb.f_n_std[0] == pytest.approx(math.sqrt(var_w) / (2 * math.pi), rel=0.01)
    assert crlb.zeta_std[0] == pytest.approx(math.sqrt(var_w) * wd / wn**2, rel=0.01)


def test_bound_scales_and_channels_add_information() -> None:
    clean = _truth(T, 1.2, 0.25, 1.0)
    sig = noise_std_for_snr(clean, 30.0)
    one = free_decay_crlb(T, [1.2], [0.25], [1.0], noise_std=sig)
    assert np.allclose(released_decay(T, 1.2, 0.25, 1.0), clean)
    twice = free_decay_crlb(T, [1.2], [0.25], [1.0], noise_std=2 * sig)
    assert twice.f_n_std[0] == pytest.approx(2 * one.f_n_std[0], rel=1e-9)
    # two identical channels with independent noise = one channel with sigma/sqrt(2), except that
    # each channel has its own amplitude/phase/offset nuisance, which costs a little
    two = free_decay_crlb(T, [1.2], [0.25], [[1.0], [1.0]], noise_std=[sig, sig], nuisance="none",
                          offset=False)
    ref = free_decay_crlb(T, [1.2], [0.25], [1.0], noise_std=sig / math.sqrt(2), nuisance="none",
                          offset=False)
    assert two.f_n_std[0] == pytest.approx(ref.f_n_std[0], rel=1e-9)
    # knowing more never loosens the bound
    amp_only = free_decay_crlb(T, [1.2], [0.25], [1.0], noise_std=sig, nuisance="amplitude")
    assert amp_only.f_n_std[0] <= one.f_n_std[0] and amp_only.zeta_std[0] <= one.zeta_std[0]
    with pytest.raises(ValueError, match="nuisance"):
        free_decay_crlb(T, [1.2], [0.25], [1.0], noise_std=sig, nuisance="phase")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="noise_std"):
        free_decay_crlb(T, [1.2], [0.25], [1.0], noise_std=0.0)


def test_half_percent_f2_target_is_below_the_bound() -> None:
    """A 0.5 % RMS target for f2 is infeasible for any unbiased estimator (S2, 30 dB)."""
    clean = _truth(T, 1.2, 0.25, 1.0) + _truth(T, 1.6, 0.35, 0.6)
    sig = noise_std_for_snr(clean, 30.0)
    full = free_decay_crlb(T, [1.2, 1.6], [0.25, 0.35], [1.0, 0.6], noise_std=sig)
    assert full.f_n_rel[1] == pytest.approx(0.0084, abs=0.0002)
    # even knowing the released-from-rest phases and that there is no offset
    known_phase = free_decay_crlb(T, [1.2, 1.6], [0.25, 0.35], [1.0, 0.6], noise_std=sig,
                                  nuisance="amplitude", offset=False)
    assert known_phase.f_n_rel[1] > 0.006


def _mc_rms(truth: tuple[tuple[float, float, float], ...], n_draws: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    clean = sum(_truth(T, f, z, a) for f, z, a in truth)
    sig = noise_std_for_snr(clean, 30.0)
    rng = np.random.default_rng(seed)
    err = np.empty((n_draws, 2 * len(truth)))
    for i in range(n_draws):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", caveats.FewCyclesWarning)
            fit = fit_free_decay(T, clean + rng.normal(0.0, sig, T.size), n_modes=len(truth))
        for k, (m, (f, z, _)) in enumerate(zip(fit.modes, truth, strict=True)):
            err[i, 2 * k] = m.f_n_hz - f
            err[i, 2 * k + 1] = m.zeta - z
    crlb = free_decay_crlb(T, [f for f, _, _ in truth], [z for _, z, _ in truth],
                           [a for _, _, a in truth], noise_std=sig)
    bound = np.ravel(np.column_stack([crlb.f_n_std, crlb.zeta_std]))
    return np.sqrt(np.mean(err**2, axis=0)), bound


def test_estimator_is_efficient_one_mode() -> None:
    rms, bound = _mc_rms(((1.2, 0.25, 1.0),), 60, seed=101)
    # 60 draws: the RMS itself scatters by ~1/sqrt(120) = 9 %
    assert np.all(rms / bound > 0.75) and np.all(rms / bound < 1.3), rms / bound


def test_estimator_is_efficient_two_modes_one_channel() -> None:
    """S2: RMS/CRLB of (f1, zeta1, f2, zeta2) near 1; 1000 draws in the benchmark give 0.98-1.03."""
    rms, bound = _mc_rms(((1.2, 0.25, 1.0), (1.6, 0.35, 0.6)), 60, seed=202)
    assert np.all(rms / bound > 0.75) and np.all(rms / bound < 1.3), rms / bound
