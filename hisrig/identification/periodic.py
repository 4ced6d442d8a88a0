"""Transmissibility from periodic (multisine) excitation: period averaging and the BLA.

A periodic input in steady state has no leakage: the DFT of one period puts the excitation on
exact lines, and the spread from period to period is the noise.  With ``M >= 2`` realisations
(new random phases each) the spread from realisation to realisation adds the stochastic
nonlinear distortion, which gives the best linear approximation (BLA) of a nonlinear system with
its noise and distortion variances: the robust method of Pintelon & Schoukens (System
Identification, 2nd ed., 2012, ch. 3-4).

* :func:`estimate_frf_periodic`: cut the records into periods, drop transient periods (given or
  detected), DFT each period, average; G, its noise and distortion standard deviations per
  excited line (an :class:`~hisrig.identification.frf.FrfEstimate`, estimator ``"BLA"``), and
  the output levels at non-excited odd and even lines (:class:`NonExcitedLines`).
* :func:`bla_from_spectra`: the same from period spectra already at the excited lines.
* :func:`detect_period`: the period of a record's input from its autocorrelation.

Per realisation m (P periods, spectra U_mp, Y_mp at line k)::

    G_m = mean_p Y_mp / mean_p U_mp
    var_n(G_m) = (s2_Y + |G_m|^2 s2_U - 2 Re(conj(G_m) s_YU)) / |mean_p U_mp|^2

with s2 the sample (co)variances of the period means (divisor P (P - 1)).  Then
``G_BLA = mean_m G_m``, ``var_n(G_BLA) = sum_m var_n(G_m) / M^2`` and, for M >= 2,
``var_total(G_BLA) = sum_m |G_m - G_BLA|^2 / (M (M - 1))`` and the distortion part
``var_s = max(var_total - var_n, 0)``.  Variances are complex (E|dG|^2); the reported standard
deviations are of |G| (and of Re G, Im G): sqrt(var / 2).  A sample variance at one line has
only 2 M (P - 1) (noise) or 2 (M - 1) (total) real degrees of freedom, too few to weight a fit
with, so variances are averaged over ``2 smooth_lines + 1`` neighbouring excited lines.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from hisrig._typing import ComplexArray, FloatArray
from hisrig.errors import InsufficientDataError
from hisrig.identification import caveats
from hisrig.identification.caveats import emit
from hisrig.identification.frf import FrfEstimate, _input_output, circle_radius95

__all__ = [
    "BlaSpectra",
    "NonExcitedLines",
    "PeriodicFrf",
    "bla_from_spectra",
    "detect_period",
    "estimate_frf_periodic",
    "period_layout",
    "transient_periods",
]

NONLINEAR_LEVEL = 10.0
"""Mean power of the non-excited lines over the noise's above which one realisation draws a warning
(its error bars hold the noise only, not the nonlinear distortion that these lines reveal), when
that power is also above -60 dB of the excited lines'."""

EXCITED_THRESHOLD = 0.1
"""Automatic excited-line detection: lines whose mean input amplitude is at least this fraction of
the largest one (-20 dB)."""


@dataclass(frozen=True, slots=True)
class BlaSpectra:
    """The BLA at the excited lines, from :func:`bla_from_spectra`.

    Shapes: ``g``, ``var_noise``, ``var_total``, ``var_distortion`` (n_out, n_f); complex
    variances E|dG|^2 of the averaged estimate [(output unit / input unit)^2].

    Attributes
    ----------
    g : ComplexArray
        Best linear approximation (the period average for one realisation).
    var_noise : FloatArray
        Noise variance of ``g``.
    var_total : FloatArray
        Total variance of ``g`` from the realisation spread (NaN for one realisation).
    var_distortion : FloatArray
        ``max(var_total - var_noise, 0)``: the stochastic nonlinear distortion's share (NaN for
        one realisation).
    dof_noise, dof_total : float
        Real degrees of freedom of the (smoothed) noise and total variance estimates.
    coherence : FloatArray
        |sum conj(U) Y|^2 / (sum |U|^2 sum |Y|^2) over all periods and realisations.
    u_mean : ComplexArray
        Period-averaged input spectrum per realisation, (M, n_f).
    """

    g: ComplexArray
    var_noise: FloatArray
    var_total: FloatArray
    var_distortion: FloatArray
    dof_noise: float
    dof_total: float
    coherence: FloatArray
    u_mean: ComplexArray


@dataclass(frozen=True, slots=True)
class NonExcitedLines:
    """Output levels at the lines a multisine leaves out (nonlinear distortion detection).

    For an odd multisine (only odd lines excited) even-order nonlinearities show at the even
    lines and odd-order ones at the odd lines left out (detection lines); a linear system shows
    noise only.  Levels are sinusoid amplitudes of the period-averaged output, RMS over
    realisations [output unit]; ``noise_*`` the RMS amplitude noise alone gives in that average
    (from the period-to-period spread), so level / noise is about 1 without distortion.

    Attributes
    ----------
    odd_multisine : bool
        Only odd lines are excited (else ``f_even_hz`` is empty and ``f_odd_hz`` holds every
        non-excited line).
    f_excited_hz, f_odd_hz, f_even_hz : FloatArray
        Lines [Hz] (non-excited lines between the lowest and highest excited line).
    excited, odd, even : FloatArray
        Output amplitude per output and line, (n_out, n_lines).
    noise_excited, noise_odd, noise_even : FloatArray
        Noise amplitude at those lines (NaN with one steady period).
    """

    odd_multisine: bool
    f_excited_hz: FloatArray
    f_odd_hz: FloatArray
    f_even_hz: FloatArray
    excited: FloatArray
    odd: FloatArray
    even: FloatArray
    noise_excited: FloatArray
    noise_odd: FloatArray
    noise_even: FloatArray

    def ratio_to_noise(self, which: Literal["odd", "even"]) -> FloatArray:
        """Mean level^2 / noise^2 per output over the ``which`` lines (about 1: no distortion)."""
        lv, nz = (self.odd, self.noise_odd) if which == "odd" else (self.even, self.noise_even)
        if lv.shape[1] == 0:
            return np.full(lv.shape[0], np.nan)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.asarray(np.mean(lv**2, axis=1) / np.mean(nz**2, axis=1))


@dataclass(frozen=True, slots=True)
class PeriodicFrf:
    """Result of :func:`estimate_frf_periodic`.

    Attributes
    ----------
    estimate : FrfEstimate
        At the excited lines: ``h`` the BLA, ``noise_std``, ``distortion_std`` and ``mag_err``
        (their root sum of squares), ``estimator="BLA"``, ``excitation="periodic"``,
        ``nperseg`` the period [samples], ``n_seg`` the periods averaged, ``n_eff`` half the
        degrees of freedom of the variance used.
    nonexcited : NonExcitedLines
    period_s : float
        Period [s].
    n_realisations : int
    n_periods : tuple of int
        Steady-state periods used per realisation.
    transient_periods : tuple of int
        Leading periods dropped per realisation.
    excited_lines : numpy.ndarray of int
        DFT line numbers k (f = k / period) of the excited lines.
    warnings : tuple of str
    """

    estimate: FrfEstimate
    nonexcited: NonExcitedLines
    period_s: float
    n_realisations: int
    n_periods: tuple[int, ...]
    transient_periods: tuple[int, ...]
    excited_lines: np.ndarray
    warnings: tuple[str, ...] = field(default=())


# ============================================================================ helpers


def _smooth(v: FloatArray, half: int) -> FloatArray:
    """Moving mean over ``2 half + 1`` neighbours along the last axis (shorter at the ends)."""
    if half <= 0 or v.shape[-1] < 2:
        return v
    n = v.shape[-1]
    c = np.cumsum(np.concatenate([np.zeros((*v.shape[:-1], 1)), v], axis=-1), axis=-1)
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    return np.asarray((c[..., hi] - c[..., lo]) / (hi - lo))


def bla_from_spectra(u: ArrayLike, y: ArrayLike, *, smooth_lines: int = 3) -> BlaSpectra:
    """Best linear approximation and its variances from period spectra at the excited lines.

    Parameters
    ----------
    u : array_like
        Input spectra, shape (M, P, n_f): M realisations, P steady-state periods.
    y : array_like
        Output spectra, shape (M, P, n_out, n_f).
    smooth_lines : int
        Variances are averaged over ``2 smooth_lines + 1`` neighbouring lines (0: per line).

    Returns
    -------
    BlaSpectra

    Raises
    ------
    ValueError
        Bad shapes, or neither two periods nor two realisations.
    """
    uu = np.asarray(u, dtype=complex)
    yy = np.asarray(y, dtype=complex)
    if uu.ndim != 3 or yy.ndim != 4 or yy.shape[:2] != uu.shape[:2] or yy.shape[3] != uu.shape[2]:
        raise ValueError(f"u must be (M, P, n_f) and y (M, P, n_out, n_f), got {uu.shape} and {yy.shape}")
    m, p, n_f = uu.shape
    if p < 2 and m < 2:
        raise ValueError("need at least two periods or two realisations for a variance")
    if smooth_lines < 0:
        raise ValueError(f"{smooth_lines=} must be >= 0")
    um = uu.mean(axis=1)                                  # (M, F)
    ym = yy.mean(axis=1)                                  # (M, O, F)
    if np.any(np.abs(um) == 0):
        raise ValueError("an excited line has no input in some realisation")
    gm = ym / um[:, None, :]                              # (M, O, F)
    w = 2 * smooth_lines + 1
    if p >= 2:
        du = uu - um[:, None, :]
        dy = yy - ym[:, None, :, :]
        den = p * (p - 1)
        s2u = np.sum(np.abs(du) ** 2, axis=1) / den       # (M, F)
        s2y = np.sum(np.abs(dy) ** 2, axis=1) / den       # (M, O, F)
        syu = np.sum(dy * np.conj(du)[:, :, None, :], axis=1) / den
        var_m = (s2y + np.abs(gm) ** 2 * s2u[:, None, :]
                 - 2.0 * np.real(np.conj(gm) * syu)) / np.abs(um[:, None, :]) ** 2
        var_n = _smooth(np.maximum(var_m.sum(axis=0), 0.0) / m**2, smooth_lines)
        dof_n = float(2 * m * (p - 1) * min(w, n_f))
    else:
        var_n = np.full(gm.shape[1:], np.nan)
        dof_n = 0.0
    g = gm.mean(axis=0)
    if m >= 2:
        var_t = _smooth(np.sum(np.abs(gm - g[None]) ** 2, axis=0) / (m * (m - 1)), smooth_lines)
        var_s = np.maximum(var_t - var_n, 0.0) if p >= 2 else np.full(var_t.shape, np.nan)
        dof_t = float(2 * (m - 1) * min(w, n_f))
    else:
        var_t = np.full(g.shape, np.nan)
        var_s = np.full(g.shape, np.nan)
        dof_t = 0.0
    suy = np.sum(np.conj(uu)[:, :, None, :] * yy, axis=(0, 1))
    suu = np.sum(np.abs(uu) ** 2, axis=(0, 1))
    syy = np.sum(np.abs(yy) ** 2, axis=(0, 1))
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.clip(np.nan_to_num(np.abs(suy) ** 2 / (suu[None, :] * syy)), 0.0, 1.0)
    return BlaSpectra(g=g, var_noise=var_n, var_total=var_t, var_distortion=var_s, dof_noise=dof_n,
                      dof_total=dof_t, coherence=coh, u_mean=um)


def detect_period(x: ArrayLike, fs: float, *, min_period_s: float = 0.5, threshold: float = 0.98,
                  min_periods: int = 2) -> int | None:
    """The period of a record from its normalised autocorrelation, or None if not periodic.

    Parameters
    ----------
    x : array_like
        The record (e.g. the pad input), shape (n,).
    fs : float
        Sampling rate [Hz].
    min_period_s : float
        Shortest period considered [s].
    threshold : float
        Autocorrelation (normalised, over the overlap) a lag must reach to count as a period.
    min_periods : int
        The record must hold this many periods.

    Returns
    -------
    int or None
        The period [samples]: the first lag beyond the first zero crossing whose correlation
        reaches ``threshold`` (refined to its local maximum).
    """
    xx = np.asarray(x, dtype=float)
    if xx.ndim != 1 or xx.size < 16 or not np.all(np.isfinite(xx)):
        return None
    v = xx - xx.mean()
    n = v.size
    spec = np.fft.rfft(v, 2 * n)
    r = np.fft.irfft(np.abs(spec) ** 2, 2 * n)[:n]
    if r[0] <= 0:
        return None
    e = np.cumsum(v**2)
    lag = np.arange(n)
    # energy of the two overlapping parts: sum_{i<n-L} v_i^2 and sum_{i>=L} v_i^2
    e_head = e[n - 1 - lag]
    e_tail = e[-1] - np.concatenate([[0.0], e[:-1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = r / np.sqrt(e_head * e_tail)
    max_lag = n // min_periods
    lo = max(1, math.ceil(min_period_s * fs))
    neg = np.nonzero(rho[:max_lag + 1] <= 0)[0]
    if neg.size == 0:
        return None
    lo = max(lo, int(neg[0]))
    cand = np.nonzero(rho[lo:max_lag + 1] >= threshold)[0]
    if cand.size == 0:
        return None
    k = lo + int(cand[0])
    while k + 1 <= max_lag and rho[k + 1] > rho[k]:
        k += 1
    return int(k)


def transient_periods(y: ArrayLike, *, z_max: float = 6.0) -> int:
    """Leading periods of one realisation that differ from the later ones beyond the noise.

    Parameters
    ----------
    y : array_like
        Output spectra of consecutive periods, shape (P, n_out, n_f) (complex).
    z_max : float
        A period is transient while sum |Y_p - mean_later|^2 / (s2 (1 + 1/n_later)) exceeds its
        expectation n by more than ``z_max`` sqrt(n) (s2 per line from the later periods).

    Returns
    -------
    int
        Periods to drop (at most P - 3: three periods are kept to test against).
    """
    yy = np.asarray(y, dtype=complex)
    p = yy.shape[0]
    drop = 0
    while p - drop - 1 >= 2:
        rest = yy[drop + 1:]
        n_rest = rest.shape[0]
        mean = rest.mean(axis=0)
        s2 = np.sum(np.abs(rest - mean) ** 2, axis=0) / (n_rest - 1)
        s2 = np.maximum(_smooth(s2, 3), 1e-300)
        d = np.abs(yy[drop] - mean) ** 2 / (s2 * (1.0 + 1.0 / n_rest))
        n = d.size
        if (float(d.sum()) - n) / math.sqrt(n) <= z_max * max(1.0, math.sqrt(2.0 / max(n_rest - 1, 1))):
            break
        drop += 1
    return drop


# ============================================================================ main estimate


def estimate_frf_periodic(
    x: ArrayLike,
    y: ArrayLike,
    fs: float,
    period_s: float,
    *,
    realisations: Sequence[tuple[int, int]] | None = None,
    transient: int | Literal["auto"] = "auto",
    excited: ArrayLike | None = None,
    smooth_lines: int = 3,
    coherence_threshold: float = 0.5,
    f_max_hz: float | None = None,
    input_name: str = "road_left",
    output_names: Sequence[str] | None = None,
) -> PeriodicFrf:
    """Transmissibility (BLA) of a periodic excitation, with noise and distortion variances.

    Parameters
    ----------
    x : array_like
        Input record, shape (n_t,).
    y : array_like
        Outputs, shape (n_t,) or (n_out, n_t).
    fs : float
        Sampling rate [Hz].
    period_s : float
        Period of the excitation [s]; an integer number of samples.
    realisations : sequence of (start, n_periods), optional
        Per realisation, its first sample and its number of periods (transient ones included).
        Default: one realisation of every whole period from sample 0.
    transient : int or "auto"
        Leading periods dropped in each realisation; ``"auto"``: detected by
        :func:`transient_periods` after dropping none.
    excited : array_like of int, optional
        Excited DFT lines k (f = k / period_s); default: the lines whose mean input amplitude is
        at least :data:`EXCITED_THRESHOLD` of the largest.
    smooth_lines : int
        Variance averaging half-width in excited lines (see the module notes).
    coherence_threshold : float
        Lines with a lower coherence are marked invalid.
    f_max_hz : float, optional
        Highest excited line used [Hz].
    input_name : str
    output_names : sequence of str, optional

    Returns
    -------
    PeriodicFrf

    Raises
    ------
    ValueError
        Bad shapes or options, a period that is not an integer number of samples, a realisation
        beyond the record.
    InsufficientDataError
        Fewer than two steady periods and two realisations, or no excited line.

    Warns
    -----
    ShortRecordWarning
        Transient periods detected in every realisation up to the limit (no steady state).
    LowCoherenceWarning
        More than half of the excited lines below the coherence threshold.
    """
    xx, yy, names = _input_output(x, y, fs, output_names)
    if not period_s > 0:
        raise ValueError(f"{period_s=} must be > 0 [s]")
    nper = period_s * fs
    if abs(nper - round(nper)) > 1e-6 * max(nper, 1.0):
        raise ValueError(f"{period_s=} is not an integer number of samples at {fs=} Hz")
    big_n = round(nper)
    if big_n < 8:
        raise ValueError(f"{period_s=} is fewer than 8 samples")
    if realisations is None:
        realisations = [(0, xx.size // big_n)]
    blocks = [(int(s), int(k)) for s, k in realisations]
    for s, k in blocks:
        if s < 0 or k < 1 or s + k * big_n > xx.size:
            raise ValueError(f"realisation (start {s}, {k} periods) does not fit in {xx.size} samples "
                             f"of {big_n}-sample periods")
    warn: list[str] = []

    def spectra(v: FloatArray, s: int, k: int) -> ComplexArray:
        seg = v[..., s:s + k * big_n].reshape(*v.shape[:-1], k, big_n)
        return np.fft.rfft(seg, axis=-1) * (2.0 / big_n)      # sinusoid amplitudes

    us = [spectra(xx, s, k) for s, k in blocks]                              # (P, K)
    ys = [np.moveaxis(spectra(yy, s, k), 1, 0) for s, k in blocks]           # (P, O, K)
    n_lines = big_n // 2 + 1
    if excited is None:
        amp = np.mean([np.abs(u.mean(axis=0)) for u in us], axis=0)
        amp[0] = 0.0
        exc = np.nonzero(amp >= EXCITED_THRESHOLD * float(np.max(amp)))[0] if np.max(amp) > 0 else np.zeros(0, int)
    else:
        exc = np.unique(np.asarray(excited, dtype=int))
        if exc.size and (exc.min() < 1 or exc.max() >= n_lines):
            raise ValueError(f"excited lines must lie in 1..{n_lines - 1}")
    f_all = np.arange(n_lines) / period_s
    if f_max_hz is not None:
        exc = exc[f_all[exc] <= f_max_hz]
    if exc.size == 0:
        raise InsufficientDataError("no excited line: the input has no periodic content in the band")
    # transient periods
    drops = []
    for i, (_s, k) in enumerate(blocks):
        if transient == "auto":
            d = transient_periods(ys[i][:, :, exc])
            if d > 0 and d == k - 3:
                emit(warn, caveats.ShortRecordWarning,
                     f"realisation {i}: {d} of {k} periods are still transient; the steady state may "
                     "not be reached (longer settling or more periods)")
        else:
            d = int(transient)
            if d < 0:
                raise ValueError(f"{transient=} must be >= 0 or 'auto'")
        drops.append(min(d, k - 1))
    steady = [k - d for (_s, k), d in zip(blocks, drops, strict=True)]
    p_use = min(steady)
    m = len(blocks)
    if p_use < 2 and m < 2:
        raise InsufficientDataError(
            f"{p_use} steady period(s) in one realisation: need two periods (noise) or two realisations")
    # equal period counts per realisation (the last p_use steady periods of each)
    u_e = np.stack([u[u.shape[0] - p_use:, exc] for u in us])                # (M, P, F)
    y_e = np.stack([yv[yv.shape[0] - p_use:][:, :, exc] for yv in ys])       # (M, P, O, F)
    bla = bla_from_spectra(u_e, y_e, smooth_lines=smooth_lines)
    noise_std = np.sqrt(bla.var_noise / 2.0)
    dist_std = np.sqrt(bla.var_distortion / 2.0)
    if m >= 2:
        total = bla.var_noise + bla.var_distortion if p_use >= 2 else bla.var_total
        dof = bla.dof_total
    else:
        total = bla.var_noise
        dof = bla.dof_noise
    mag = np.sqrt(total / 2.0)
    g = bla.g
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(np.abs(g) > 0, mag / np.abs(g), np.inf)
    rad = circle_radius95(mag, dof)
    valid = (bla.coherence >= coherence_threshold) & np.isfinite(mag) & (mag > 0)
    f = f_all[exc]
    # equivalent one-sided PSD: line power (A^2 / 2) over the spacing of the excited lines
    power = 0.5 * np.mean(np.abs(bla.u_mean) ** 2, axis=0)
    psd = power / np.gradient(f) if f.size > 1 else power * period_s
    if f.size and float(np.mean(~valid)) > 0.5:
        emit(warn, caveats.LowCoherenceWarning,
             f"{100 * float(np.mean(~valid)):.0f} % of the excited lines are below coherence "
             f"{coherence_threshold:g} or have no error estimate: more excitation or more periods")
    nonexc = _nonexcited(ys, p_use, exc, f_all)
    if m == 1:
        worst = np.nanmax(np.concatenate([nonexc.ratio_to_noise("odd"), nonexc.ratio_to_noise("even"), [0.0]]))
        level = max([float(np.mean(v**2)) for v in (nonexc.odd, nonexc.even) if v.size] or [0.0])
        signal = float(np.mean(nonexc.excited**2)) if nonexc.excited.size else 0.0
        # distortion that matters: above the noise and above -60 dB of the excited output power
        if worst > NONLINEAR_LEVEL and level > 1e-6 * signal:
            emit(warn, caveats.ErrorModelWarning,
                 f"one realisation, and the non-excited lines carry {worst:.3g} x the noise power: the system "
                 "distorts, but its distortion is not in the error bars (noise only); record realisations >= 2")
    est = FrfEstimate(
        f_hz=f, h=g, coherence=bla.coherence, mag_err=mag, rel_err=rel, circle_radius95=rad, valid=valid,
        outputs=names, input=input_name, estimator="BLA", excitation="periodic", window="boxcar",
        nperseg=int(big_n), overlap=0.0, n_seg=int(m * p_use), n_eff=float(dof / 2.0), fs_hz=float(fs),
        coherence_threshold=float(coherence_threshold), input_psd=psd, noise_std=noise_std,
        distortion_std=dist_std, warnings=tuple(warn))
    return PeriodicFrf(estimate=est, nonexcited=nonexc, period_s=float(period_s), n_realisations=m,
                       n_periods=tuple(steady), transient_periods=tuple(drops), excited_lines=exc,
                       warnings=tuple(warn))


def _nonexcited(ys: Sequence[ComplexArray], p_use: int, exc: np.ndarray, f_all: FloatArray) -> NonExcitedLines:
    """Output amplitude and its noise at excited, odd and even non-excited lines."""
    k_all = np.arange(exc.min(), exc.max() + 1)
    others = np.setdiff1d(k_all, exc)
    odd_ms = bool(np.all(exc % 2 == 1))
    odd_k = others[others % 2 == 1] if odd_ms else others
    even_k = others[others % 2 == 0] if odd_ms else np.zeros(0, dtype=int)
    ym = np.stack([yv[yv.shape[0] - p_use:].mean(axis=0) for yv in ys])     # (M, O, K)
    if p_use >= 2:
        # E|d|^2 of the period mean (np.var of complex values is the mean of |d|^2)
        s2 = np.stack([np.var(yv[yv.shape[0] - p_use:], axis=0, ddof=1) / p_use for yv in ys])
        noise = np.sqrt(np.mean(s2, axis=0))
    else:
        noise = np.full(ym.shape[1:], np.nan)
    level = np.sqrt(np.mean(np.abs(ym) ** 2, axis=0))                        # (O, K)

    def take(a: np.ndarray, k: np.ndarray) -> FloatArray:
        return np.asarray(a[:, k])

    return NonExcitedLines(
        odd_multisine=odd_ms, f_excited_hz=f_all[exc], f_odd_hz=f_all[odd_k], f_even_hz=f_all[even_k],
        excited=take(level, exc), odd=take(level, odd_k), even=take(level, even_k),
        noise_excited=take(noise, exc), noise_odd=take(noise, odd_k), noise_even=take(noise, even_k))


def period_layout(
    t: FloatArray,
    fs_hz: float,
    events: Sequence[Mapping[str, Any]],
    period_s: float,
    *,
    time_key: str = "timestamp_s",
) -> tuple[int, list[tuple[int, int]], list[int] | None]:
    """Samples per period, (start sample, periods) per realisation, and the excited lines, from
    the events of a recorded multisine.

    A ``multisine`` program marks each period (``period`` events with ``realisation`` and
    ``transient``) and its excited lines (``excitation_start``); each realisation starts at its
    first steady period.  Without period events the whole record is one realisation from its first
    sample.

    Parameters
    ----------
    t : FloatArray
        Uniform sample times [s].
    fs_hz : float
        Sampling rate [Hz].
    events : sequence of Mapping
        The recording's events (``name``, ``data`` and the time under ``time_key`` [s]).
    period_s : float
        Period [s].
    time_key : str
        The events' time field.

    Returns
    -------
    n : int
        Samples per period.
    blocks : list of (int, int)
        Start sample and whole steady periods in the record, per realisation.
    lines : list of int or None
        The recorded excited DFT lines, None when not recorded.

    Raises
    ------
    InsufficientDataError
        The period events leave no whole steady period in the record.
    """
    n = round(period_s * fs_hz)
    per = [e for e in events if e.get("name") == "period"]
    lines = None
    for e in events:
        if e.get("name") == "excitation_start" and e.get("data", {}).get("excited_lines"):
            lines = [int(k) for k in e["data"]["excited_lines"]]
    if not per:
        return n, [(0, t.size // n)], lines
    starts: dict[int, list[float]] = {}
    for e in per:
        data = e.get("data", {})
        if not data.get("transient", False):
            starts.setdefault(int(data.get("realisation", 0)), []).append(float(e[time_key]))
    out = []
    for m in sorted(starts):
        start = int(np.searchsorted(t, min(starts[m]) - 0.25 / fs_hz))
        k = min(len(starts[m]), (t.size - start) // n)
        if k >= 1:
            out.append((start, k))
    if not out:
        raise InsufficientDataError("the period events leave no whole steady period in the record")
    return n, out, lines
