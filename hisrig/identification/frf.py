"""Transmissibility (FRF) estimation with coherence and Bendat & Piersol error bounds.

* :func:`estimate_frf`: H1, H2 or Hv from Welch-averaged auto and cross spectra (random or
  periodic excitation; sweeps are accepted but flagged: the random-error formulas do not apply).
* :func:`estimate_frf_stepped_sine` / :func:`fit_sine_dwell`: least-squares sine fits of each dwell
  of a stepped-sine test, over an integer number of periods after the settle time (fundamental
  and harmonics), giving T per line, the harmonic distortion per line and an error from the
  residual; :func:`sine_dwell_windows` is the one rule for where each dwell is analysed (the
  simulator's truth of a stepped sine uses the same windows).
* :func:`body_modal_signals`: bounce and roll from the left/right body signals.

Error model (docs/identification.md §3.2, Bendat & Piersol 2010 ch. 9), with n_d = n_eff averages:

    eps = sqrt(1 - g^2) / (|g| sqrt(2 n_d))              (random error of |T|, phase std ~ eps rad)
    |T - T^|^2 <= F_{2, 2 n_d - 2; 0.95} / (n_d - 1) (1 - g^2)/g^2 |T^|^2   (95 % circle, nu = 2 n_d)

with n_eff = n_seg / (1 + 2 sum_k (1 - k/n_seg) rho_k^2) for overlapping windows (rho_k the window
overlap correlation; Hann with 50 % overlap gives n_eff ~ 0.95 n_seg).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike
from scipy import signal, stats

from hisrig._typing import ComplexArray, FloatArray
from hisrig.errors import InsufficientDataError
from hisrig.identification import caveats
from hisrig.identification.caveats import emit

__all__ = [
    "FrfEstimate",
    "SineDwellLine",
    "body_modal_signals",
    "circle_radius95",
    "effective_averages",
    "estimate_frf",
    "estimate_frf_stepped_sine",
    "estimate_rig_transmissibility",
    "fit_sine_dwell",
    "resolution_check",
    "sine_dwell_windows",
    "stack_estimates",
    "whole_periods",
    "window_samples",
]

Estimator = Literal["H1", "H2", "Hv"]
Excitation = Literal["random", "periodic", "sweep"]
_ESTIMATORS = ("H1", "H2", "Hv")
_EXCITATIONS = ("random", "periodic", "sweep")


@dataclass(frozen=True, slots=True)
class FrfEstimate:
    """A transmissibility estimate from one input to one or more outputs.

    Shapes: ``f_hz`` (n_f,); ``h``, ``coherence``, ``mag_err``, ``rel_err``, ``circle_radius95``
    and ``valid`` (n_out, n_f).

    Attributes
    ----------
    f_hz : FloatArray
        Frequency lines [Hz].
    h : ComplexArray
        Transmissibility output/input [output unit / input unit]; e^{+j w t} convention (a
        positive phase leads the input).
    coherence : FloatArray
        Ordinary coherence gamma^2 [-] (stepped sine: fraction of the output variance explained
        by the fundamental).
    mag_err : FloatArray
        One standard deviation of |T| [output unit / input unit] (NaN where the error model does
        not apply, e.g. a sweep).
    rel_err : FloatArray
        Normalised random error eps of |T| [-]; also the phase std [rad].
    circle_radius95 : FloatArray
        Radius of the 95 % confidence circle around T [output unit / input unit], nu = 2 n_eff.
    valid : numpy.ndarray of bool
        Coherence at or above ``coherence_threshold`` and finite error.
    outputs : tuple of str
        Output signal names.
    input : str
        Input signal name.
    estimator : str
        ``H1``, ``H2``, ``Hv`` or ``sine-fit``.
    excitation : str
        ``random``, ``periodic``, ``sweep`` or ``stepped-sine``.
    window : str
        Window name.
    nperseg : int
        Samples per segment (0 for stepped sine).
    overlap : float
        Fractional segment overlap.
    n_seg : int
        Number of averaged segments.
    n_eff : float
        Effective number of independent averages used in the error formulas.
    fs_hz : float
        Sampling rate [Hz].
    coherence_threshold : float
        Lines below this coherence are marked invalid.
    input_psd : FloatArray
        One-sided input autospectrum G_uu [input unit^2/Hz] (stepped sine: squared input
        amplitude / 2 per line, [input unit^2]).
    harmonic_distortion : FloatArray or None
        Stepped sine: output harmonics RMS / fundamental per line, (n_out, n_f).
    input_amplitude : FloatArray or None
        Stepped sine: input fundamental amplitude per line [input unit].
    noise_std : FloatArray or None
        Estimators whose error is measured rather than inferred from coherence (periodic BLA,
        LPM): the standard deviation of |T| (and of Re T, Im T) due to noise, (n_out, n_f)
        [output unit / input unit].  ``mag_err`` is then sqrt(noise_std^2 + distortion_std^2).
    distortion_std : FloatArray or None
        Periodic BLA with two or more realisations: the standard deviation of |T| due to the
        stochastic nonlinear distortion, (n_out, n_f) [output unit / input unit]; NaN where it
        cannot be told from noise (one realisation).
    warnings : tuple of str
        ``"name: message"`` of warnings raised.
    """

    f_hz: FloatArray
    h: ComplexArray
    coherence: FloatArray
    mag_err: FloatArray
    rel_err: FloatArray
    circle_radius95: FloatArray
    valid: np.ndarray
    outputs: tuple[str, ...]
    input: str
    estimator: str
    excitation: str
    window: str
    nperseg: int
    overlap: float
    n_seg: int
    n_eff: float
    fs_hz: float
    coherence_threshold: float
    input_psd: FloatArray
    harmonic_distortion: FloatArray | None = None
    input_amplitude: FloatArray | None = None
    noise_std: FloatArray | None = None
    distortion_std: FloatArray | None = None
    warnings: tuple[str, ...] = field(default=())

    def index(self, output: str) -> int:
        """Row of ``output`` in the arrays.

        Raises
        ------
        KeyError
            If ``output`` was not estimated.
        """
        try:
            return self.outputs.index(output)
        except ValueError:
            raise KeyError(f"{output=} is not one of {list(self.outputs)}") from None

    def get(self, output: str) -> ComplexArray:
        """Transmissibility of one output, shape (n_f,)."""
        return self.h[self.index(output)]

    def band(self, f_min: float, f_max: float) -> FrfEstimate:
        """A copy restricted to lines with f_min <= f <= f_max [Hz]."""
        keep = (self.f_hz >= f_min) & (self.f_hz <= f_max)
        return replace(
            self, f_hz=self.f_hz[keep], h=self.h[:, keep], coherence=self.coherence[:, keep],
            mag_err=self.mag_err[:, keep], rel_err=self.rel_err[:, keep],
            circle_radius95=self.circle_radius95[:, keep], valid=self.valid[:, keep],
            input_psd=self.input_psd[keep],
            harmonic_distortion=None if self.harmonic_distortion is None
            else self.harmonic_distortion[:, keep],
            input_amplitude=None if self.input_amplitude is None else self.input_amplitude[keep],
            noise_std=None if self.noise_std is None else self.noise_std[:, keep],
            distortion_std=None if self.distortion_std is None else self.distortion_std[:, keep])


# ============================================================================ helpers


def effective_averages(window: ArrayLike, step: int, n_seg: int) -> float:
    """Effective number of independent averages of a Welch estimate with overlapping segments.

    Parameters
    ----------
    window : array_like
        Window samples, shape (nperseg,).
    step : int
        Hop between segment starts [samples].
    n_seg : int
        Number of segments.

    Returns
    -------
    float
        n_seg / (1 + 2 sum_{k>=1} (1 - k/n_seg) rho_k^2), rho_k = sum w[i] w[i+k step] / sum w^2.
    """
    w = np.asarray(window, dtype=float)
    den = float(np.dot(w, w))
    acc = 0.0
    k = 1
    while k < n_seg and k * step < w.size:
        rho = float(np.dot(w[: w.size - k * step], w[k * step:])) / den
        acc += (1.0 - k / n_seg) * rho**2
        k += 1
    return n_seg / (1.0 + 2.0 * acc)


def _error_bars(h: ComplexArray, coh: FloatArray, n_eff: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    g2 = np.clip(coh, 1e-12, 1.0)
    rel = np.sqrt(1.0 - g2) / (np.sqrt(g2) * math.sqrt(2.0 * n_eff))
    if n_eff > 1:
        fq = float(stats.f.ppf(0.95, 2, 2 * n_eff - 2))
        rad = np.sqrt(fq / (n_eff - 1) * (1 - g2) / g2) * np.abs(h)
    else:
        rad = np.full(h.shape, np.inf)
    return rel * np.abs(h), rel, rad


def circle_radius95(std: ArrayLike, dof: float = math.inf) -> FloatArray:
    """Radius of the 95 % confidence circle of a complex estimate with a measured error.

    Parameters
    ----------
    std : array_like
        Standard deviation of each of Re T and Im T (= that of |T| for a circular error).
    dof : float
        Real degrees of freedom of the variance estimate behind ``std`` (inf: known variance).

    Returns
    -------
    FloatArray
        ``std sqrt(2 F_{2, dof; 0.95})``; with known variance ``std sqrt(-2 ln 0.05)``.
    """
    s = np.asarray(std, dtype=float)
    if not math.isfinite(dof):
        return np.sqrt(-2.0 * math.log(0.05)) * s
    if dof <= 0:
        return np.full(s.shape, np.inf)
    return np.sqrt(2.0 * float(stats.f.ppf(0.95, 2, dof))) * s


def _as_outputs(y: ArrayLike, n: int) -> FloatArray:
    yy = np.asarray(y, dtype=float)
    if yy.ndim == 1:
        yy = yy[None, :]
    if yy.ndim != 2 or yy.shape[1] != n:
        raise ValueError(f"y must have shape (n_t,) or (n_out, n_t) with n_t = {n} (len(x)), got {np.shape(y)}")
    if not np.all(np.isfinite(yy)):
        raise ValueError("y contains non-finite values (NaN or inf)")
    return yy


def _output_names(output_names: Sequence[str] | None, n_out: int) -> tuple[str, ...]:
    """The names of ``n_out`` outputs: ``output_names`` (one per output) or ``y0, y1, ...``."""
    names = tuple(output_names) if output_names is not None else tuple(f"y{i}" for i in range(n_out))
    if len(names) != n_out:
        raise ValueError(f"{len(names)=} output names for {n_out} outputs")
    return names


def _input_output(
    x: ArrayLike, y: ArrayLike, fs: float, output_names: Sequence[str] | None
) -> tuple[FloatArray, FloatArray, tuple[str, ...]]:
    """The records of a one-input estimator, checked.

    Returns
    -------
    x : FloatArray, shape (n_t,)
        Input, 1-D and finite.
    y : FloatArray, shape (n_out, n_t)
        Outputs, finite.
    names : tuple of str
        One per output (:func:`_output_names`).

    Raises
    ------
    ValueError
        Bad shapes, non-finite values, ``fs`` [Hz] not > 0, or a wrong number of names.
    """
    xx = np.asarray(x, dtype=float)
    if xx.ndim != 1 or not np.all(np.isfinite(xx)):
        raise ValueError(f"x must be 1-D and finite, got shape {xx.shape}")
    yy = _as_outputs(y, xx.size)
    if not fs > 0:
        raise ValueError(f"{fs=} must be > 0")
    return xx, yy, _output_names(output_names, yy.shape[0])


def body_modal_signals(
    left: ArrayLike, right: ArrayLike, half_track: tuple[float, float]
) -> tuple[FloatArray, FloatArray]:
    """Bounce and roll of the sprung mass from the left/right body signals.

    Parameters
    ----------
    left, right : array_like
        Body displacement [m] (or acceleration [m/s^2]) at the left / right strut, shape (n,).
    half_track : tuple of float
        (b1, b2), mass centre to the left / right strut [m].

    Returns
    -------
    bounce : FloatArray
        Centre displacement (b2 L + b1 R)/(b1 + b2) [m] (= (L + R)/2 for a symmetric car).
    roll : FloatArray
        Roll angle (L - R)/(b1 + b2) [rad] (+ left side up), or roll acceleration [rad/s^2].
    """
    b1, b2 = float(half_track[0]), float(half_track[1])
    if b1 <= 0 or b2 <= 0:
        raise ValueError(f"{half_track=} must be two positive distances [m]")
    lv = np.asarray(left, dtype=float)
    rv = np.asarray(right, dtype=float)
    if lv.shape != rv.shape:
        raise ValueError(f"left and right must have the same shape, got {lv.shape} and {rv.shape}")
    return (b2 * lv + b1 * rv) / (b1 + b2), (lv - rv) / (b1 + b2)


def estimate_rig_transmissibility(
    signals: Mapping[str, ArrayLike],
    fs: float,
    *,
    half_track: tuple[float, float],
    input_name: str = "road_left",
    outputs: Sequence[str] | None = None,
    **options: object,
) -> FrfEstimate:
    """Transmissibilities of the rig's body signals per a pad input (Welch).

    Parameters
    ----------
    signals : Mapping[str, array_like]
        Canonical signals sampled together (``road_left``, ``body_disp_left`` ...), each (n,).
    fs : float
        Sampling rate [Hz].
    half_track : tuple of float
        (b1, b2) [m], for bounce and roll.
    input_name : str
        The input signal (``road_left``).
    outputs : sequence of str, optional
        Default: each body signal present plus the derived ``bounce``/``roll`` (from
        ``body_disp_*``) and ``bounce_acc``/``roll_acc`` (from ``body_acc_*``).
    **options
        Passed to :func:`estimate_frf` (``estimator``, ``nperseg``, ``window``, ...).

    Returns
    -------
    FrfEstimate
    """
    sig = {k: np.asarray(v, dtype=float) for k, v in signals.items()}
    derived: dict[str, FloatArray] = {}
    for kind, (nb, nr) in (("disp", ("bounce", "roll")), ("acc", ("bounce_acc", "roll_acc"))):
        left, right = sig.get(f"body_{kind}_left"), sig.get(f"body_{kind}_right")
        if left is not None and right is not None:
            derived[nb], derived[nr] = body_modal_signals(left, right, half_track)
    avail = {**sig, **derived}
    if outputs is None:
        outputs = [k for k in ("body_disp_left", "body_disp_right", "bounce", "roll", "body_acc_left",
                               "body_acc_right", "bounce_acc", "roll_acc") if k in avail]
    missing = [o for o in [input_name, *outputs] if o not in avail]
    if missing:
        raise ValueError(f"signals {missing} are missing (available: {sorted(avail)})")
    if not outputs:
        raise ValueError("no body signal among the signals: give outputs")
    y = np.vstack([avail[o] for o in outputs])
    return estimate_frf(avail[input_name], y, fs, input_name=input_name, output_names=list(outputs),
                        **options)  # type: ignore[arg-type]


# ============================================================================ Welch estimate


def estimate_frf(
    x: ArrayLike,
    y: ArrayLike,
    fs: float,
    *,
    estimator: Estimator = "H1",
    nperseg: int = 2048,
    window: str = "hann",
    overlap: float = 0.5,
    excitation: Excitation = "random",
    period_s: float | None = None,
    coherence_threshold: float = 0.5,
    f_max_hz: float | None = None,
    input_name: str = "road_left",
    output_names: Sequence[str] | None = None,
) -> FrfEstimate:
    """Estimate transmissibilities from an input record to one or more output records.

    Parameters
    ----------
    x : array_like
        Input (e.g. ``road_left`` pad displacement), shape (n_t,).
    y : array_like
        Outputs, shape (n_t,) or (n_out, n_t), sampled with ``x``.
    fs : float
        Sampling rate [Hz].
    estimator : {"H1", "H2", "Hv"}
        H1 = G_uy/G_uu (unbiased under output noise), H2 = G_yy/G_yu (unbiased under input noise),
        Hv = total least squares between them (depends on units).
    nperseg : int
        Samples per Welch segment (frequency resolution fs/nperseg).
    window : str
        A ``scipy.signal.get_window`` name; ``boxcar`` for periodic excitation.
    overlap : float
        Fractional overlap of segments, in [0, 1).
    excitation : {"random", "periodic", "sweep"}
        ``periodic``: segments are an integer number of periods of ``period_s`` (boxcar window,
        no overlap: no leakage); ``sweep``: the estimate is computed but the random-error bars do
        not apply (``mag_err`` is NaN, with a warning).
    period_s : float, optional
        Period of a periodic excitation [s] (required for ``periodic``).
    coherence_threshold : float
        Lines with coherence below it are marked invalid (``valid``).
    f_max_hz : float, optional
        Highest line returned [Hz] (default fs/2).
    input_name : str
        Name of the input signal.
    output_names : sequence of str, optional
        Names of the outputs (default ``y0``, ``y1``, ...).

    Returns
    -------
    FrfEstimate

    Raises
    ------
    ValueError
        Bad shapes or options.
    InsufficientDataError
        Fewer than two segments fit in the record.

    Warns
    -----
    LowCoherenceWarning
        More than half of the excited lines fall below the coherence threshold.
    ErrorModelWarning
        For a sweep.

    Notes
    -----
    Spectra: one-sided, segments detrended (mean) and windowed, G_uy = mean(conj(U) Y) (the
    ``scipy.signal.csd`` convention), so H1 = G_uy / G_uu.  The random-error formulas are those of
    H1 (Bendat & Piersol); for H2 and Hv they are used as an approximation.  ``n_eff`` replaces the
    number of segments in every error formula (nu = 2 n_eff for the confidence circle).
    """
    xx = np.asarray(x, dtype=float)
    if xx.ndim != 1 or xx.size < 16:
        raise ValueError(f"x must be 1-D with at least 16 samples, got shape {xx.shape}")
    if not np.all(np.isfinite(xx)):
        raise ValueError("x contains non-finite values (NaN or inf)")
    yy = _as_outputs(y, xx.size)
    if not fs > 0:
        raise ValueError(f"{fs=} must be > 0")
    if estimator not in _ESTIMATORS:
        raise ValueError(f"{estimator=} must be one of {list(_ESTIMATORS)}")
    if excitation not in _EXCITATIONS:
        raise ValueError(f"{excitation=} must be one of {list(_EXCITATIONS)}")
    if not 0 <= overlap < 1:
        raise ValueError(f"{overlap=} must lie in [0, 1)")
    if not 0 <= coherence_threshold <= 1:
        raise ValueError(f"{coherence_threshold=} must lie in [0, 1]")
    names = _output_names(output_names, yy.shape[0])
    warn: list[str] = []
    if excitation == "periodic":
        if period_s is None or period_s <= 0:
            raise ValueError("excitation='periodic' needs period_s > 0 [s]")
        p = period_s * fs
        if abs(p - round(p)) > 1e-6 * max(p, 1.0):
            raise ValueError(f"{period_s=} is not an integer number of samples at {fs=} Hz: leakage")
        per = round(p)
        nperseg = per * max(1, int(nperseg) // per)
        window = "boxcar"
        overlap = 0.0
    nperseg = int(nperseg)
    if nperseg < 8:
        raise ValueError(f"{nperseg=} must be >= 8")
    if nperseg > xx.size // 2:
        raise InsufficientDataError(
            f"{nperseg=} leaves fewer than 2 segments in {xx.size} samples; lower nperseg")
    step = max(1, round(nperseg * (1 - overlap)))
    n_seg = (xx.size - nperseg) // step + 1
    win = signal.get_window(window, nperseg)

    def segs(v: FloatArray) -> ComplexArray:
        w = np.lib.stride_tricks.sliding_window_view(v, nperseg)[::step][:n_seg]
        w = w - w.mean(axis=1, keepdims=True)
        return np.fft.rfft(w * win, axis=1)

    scale = 2.0 / (fs * float(np.dot(win, win)))
    fx = segs(xx)
    f = np.fft.rfftfreq(nperseg, 1.0 / fs)
    guu = scale * np.mean(np.abs(fx) ** 2, axis=0)
    n_out = yy.shape[0]
    h = np.empty((n_out, f.size), dtype=complex)
    coh = np.empty((n_out, f.size))
    for i in range(n_out):
        fy = segs(yy[i])
        guy = scale * np.mean(np.conj(fx) * fy, axis=0)
        gyy = scale * np.mean(np.abs(fy) ** 2, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            if estimator == "H1":
                hi = guy / guu
            elif estimator == "H2":
                hi = gyy / np.conj(guy)
            else:
                hi = (gyy - guu + np.sqrt((guu - gyy) ** 2 + 4 * np.abs(guy) ** 2)) / (2 * np.conj(guy))
            ci = np.abs(guy) ** 2 / (guu * gyy)
        h[i] = np.nan_to_num(hi)
        coh[i] = np.clip(np.nan_to_num(ci), 0.0, 1.0)
    n_eff = float(n_seg) if (window == "boxcar" and overlap == 0) else effective_averages(win, step, n_seg)
    keep = f > 0
    if f_max_hz is not None:
        keep &= f <= f_max_hz
    f, h, coh, guu = f[keep], h[:, keep], coh[:, keep], guu[keep]
    mag_err, rel, rad = _error_bars(h, coh, n_eff)
    if excitation == "sweep":
        mag_err = np.full_like(mag_err, np.nan)
        rel = np.full_like(rel, np.nan)
        rad = np.full_like(rad, np.nan)
        emit(warn, caveats.ErrorModelWarning,
             "swept-sine excitation: the Welch coherence and the Bendat & Piersol error bars do not "
             "apply, so mag_err is NaN; use random or stepped-sine excitation for error bounds")
    valid = (coh >= coherence_threshold) & np.isfinite(rel) if excitation != "sweep" else (
        coh >= coherence_threshold)
    excited = guu >= 1e-3 * float(np.max(guu)) if guu.size else np.zeros(0, dtype=bool)
    if excited.any():
        frac = float(np.mean(~valid[:, excited]))
        if frac > 0.5:
            emit(warn, caveats.LowCoherenceWarning,
                 f"{100 * frac:.0f} % of the excited lines are below coherence {coherence_threshold:g}: "
                 "more excitation, less sensor noise or a longer record")
    return FrfEstimate(
        f_hz=f, h=h, coherence=coh, mag_err=mag_err, rel_err=rel, circle_radius95=rad, valid=valid,
        outputs=names, input=input_name, estimator=estimator, excitation=excitation,
        window=str(window), nperseg=nperseg, overlap=float(overlap), n_seg=int(n_seg),
        n_eff=float(n_eff), fs_hz=float(fs), coherence_threshold=float(coherence_threshold),
        input_psd=guu, warnings=tuple(warn))


def resolution_check(
    x: ArrayLike,
    y: ArrayLike,
    fs: float,
    *,
    nperseg: int,
    **options: object,
) -> dict[str, FloatArray]:
    """Leakage/resolution bias check: compare the estimate at ``nperseg`` with ``2 nperseg``.

    The lines of the coarse estimate are every other line of the fine one, so they are compared
    directly.  For an unbiased estimate the differences are random: their size relative to the
    combined B&P standard deviation is about 1; values well above 1 mean resolution (leakage) bias
    at that segment length (docs/identification.md §3.3, §4.6).

    Parameters
    ----------
    x, y, fs
        As for :func:`estimate_frf`.
    nperseg : int
        The segment length to check (the record must hold 2 segments of 2 nperseg).
    **options
        Passed to :func:`estimate_frf` (``estimator``, ``window``, ``overlap``, ...).

    Returns
    -------
    dict
        ``ratio``: per output, median over lines valid in both of |H_n - H_2n| / sqrt(s_n^2 + s_2n^2);
        ``max_rel_diff``: per output, the largest |H_n - H_2n| / |H_2n| over those lines.
    """
    coarse = estimate_frf(x, y, fs, nperseg=nperseg, **options)  # type: ignore[arg-type]
    fine = estimate_frf(x, y, fs, nperseg=2 * nperseg, **options)  # type: ignore[arg-type]
    idx = np.searchsorted(fine.f_hz, coarse.f_hz)
    ok_idx = (idx < fine.f_hz.size)
    idx = np.clip(idx, 0, fine.f_hz.size - 1)
    match = ok_idx & np.isclose(fine.f_hz[idx], coarse.f_hz)
    n_out = coarse.h.shape[0]
    ratio = np.full(n_out, np.nan)
    max_rel = np.full(n_out, np.nan)
    for i in range(n_out):
        both = match & coarse.valid[i] & fine.valid[i, idx]
        if not both.any():
            continue
        d = np.abs(coarse.h[i, both] - fine.h[i, idx[both]])
        s = np.hypot(coarse.mag_err[i, both], fine.mag_err[i, idx[both]])
        ratio[i] = float(np.median(d / np.maximum(s, 1e-300)))
        max_rel[i] = float(np.max(d / np.maximum(np.abs(fine.h[i, idx[both]]), 1e-300)))
    return {"ratio": ratio, "max_rel_diff": max_rel}


# ============================================================================ stepped sine


@dataclass(frozen=True, slots=True)
class SineDwellLine:
    """Least-squares sine fit of one dwell of a stepped-sine test.

    Attributes
    ----------
    f_hz : float
        Excitation frequency [Hz].
    t_start, t_end : float
        Analysed window (after the settle time, an integer number of periods) [s].
    n_periods : int
        Periods analysed.
    input_amplitude : float
        Amplitude of the input fundamental [input unit].
    h : ComplexArray
        Y1/X1 per output, shape (n_out,).
    mag_err : FloatArray
        One standard deviation of |T| from the fit residuals, shape (n_out,).
    rel_err : FloatArray
        mag_err / |T|, shape (n_out,).
    harmonic_distortion : FloatArray
        sqrt(sum_k>=2 |Y_k|^2) / |Y_1| per output, shape (n_out,).
    explained : FloatArray
        Fraction of the output variance explained by the fundamental, shape (n_out,).
    """

    f_hz: float
    t_start: float
    t_end: float
    n_periods: int
    input_amplitude: float
    h: ComplexArray
    mag_err: FloatArray
    rel_err: FloatArray
    harmonic_distortion: FloatArray
    explained: FloatArray


def _sine_ls(t: FloatArray, v: FloatArray, f: float, n_harm: int) -> tuple[ComplexArray, FloatArray, float]:
    """Fit v = c0 + c1 t + sum_k a_k cos + b_k sin; returns phasors (a - j b), their radial std, explained."""
    w = 2 * math.pi * f
    cols = [np.ones_like(t), t - t.mean()]
    for k in range(1, n_harm + 1):
        cols += [np.cos(k * w * t), np.sin(k * w * t)]
    basis = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(basis, v, rcond=None)
    resid = v - basis @ coef
    dof = max(1, t.size - basis.shape[1])
    s2 = float(np.dot(resid, resid)) / dof
    cov = s2 * np.linalg.pinv(basis.T @ basis)
    ph = np.empty(n_harm, dtype=complex)
    sd = np.empty(n_harm)
    for k in range(n_harm):
        i = 2 + 2 * k
        ph[k] = coef[i] - 1j * coef[i + 1]
        sd[k] = math.sqrt(0.5 * (cov[i, i] + cov[i + 1, i + 1]))
    var_v = float(np.var(v))
    fund = 0.5 * abs(ph[0]) ** 2
    return ph, sd, (min(1.0, fund / var_v) if var_v > 0 else 0.0)


def whole_periods(t_a: float, t_b: float, f_hz: float) -> tuple[float, float, int]:
    """The last whole number of periods of ``f_hz`` in ``[t_a, t_b]``.

    Parameters
    ----------
    t_a, t_b : float
        Available span [s].
    f_hz : float
        Frequency [Hz].

    Returns
    -------
    t0, t_b : float
        The window [s]: ``t0 = t_b - n / f_hz``.
    n : int
        Whole periods in it (0 when the span is shorter than one period).
    """
    n = max(0, math.floor((t_b - t_a) * f_hz + 1e-9))
    return t_b - n / f_hz, t_b, n


def window_samples(t: FloatArray, t_a: float, t_b: float) -> npt.NDArray[np.bool_]:
    """The samples of a uniform time base ``t`` [s] that cover the window ``[t_a, t_b)`` [s].

    Sample i covers ``[t_i, t_i + dt)``; a sample is in when its start is within half a sample
    of the window (so a window given in continuous time gets ``round((t_b - t_a) / dt)`` samples,
    whatever the rounding of the times).
    """
    half = 0.5 * float(t[1] - t[0]) if t.size > 1 else 0.0
    return (t >= t_a - half) & (t < t_b - half)


def sine_dwell_windows(
    dwells: Sequence[tuple[float, float]],
    t_end_s: float,
    *,
    ramp_s: float,
    settle_s: float | None = None,
) -> list[tuple[float, float, float]]:
    """Analysed window of each dwell of a stepped sine: whole periods of its steady part.

    The one rule for the estimate (:func:`estimate_frf_stepped_sine`) and for the simulator's
    truth of a stepped-sine test: dwell i (started at ``t_i``, ramped in and out over ``ramp_s``)
    is analysed over the last whole number of periods (:func:`whole_periods`) in
    ``[t_i + ramp_s + settle_s, t_{i+1} - ramp_s]``, ``t_{n}`` = ``t_end_s``.

    Parameters
    ----------
    dwells : sequence of (t_start, f_hz)
        Start [s] and frequency [Hz] of each dwell, in time order.
    t_end_s : float
        End of the last dwell (the excitation's end) [s].
    ramp_s : float
        Ramp in and out of each dwell [s].
    settle_s : float, optional
        Time skipped after the ramp in for the transient [s]; by default a third of the dwell
        from its start, at most 1 s (ramp included), shortened to leave one period where the
        steady part holds one.

    Returns
    -------
    list of (t_a, t_b, f_hz)
        One window per dwell [s, s, Hz]; ``t_a = t_b`` when not one period remains.
    """
    out: list[tuple[float, float, float]] = []
    for i, (t0, f) in enumerate(dwells):
        t_next = dwells[i + 1][0] if i + 1 < len(dwells) else t_end_s
        t_b = float(t_next) - ramp_s
        if settle_s is None:      # never so long that a steady dwell of a whole period loses it
            settle = max(0.0, min(min(1.0, (t_next - t0) / 3) - ramp_s, t_b - t0 - ramp_s - 1.0 / f))
        else:
            settle = settle_s
        t_a, t_b, _ = whole_periods(min(float(t0) + ramp_s + settle, t_b), t_b, float(f))
        out.append((t_a, t_b, float(f)))
    return out


def fit_sine_dwell(
    t: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    f_hz: float,
    *,
    settle_s: float = 0.0,
    n_harmonics: int = 3,
) -> SineDwellLine:
    """Transmissibility of one sine dwell by least squares (fundamental + harmonics + drift).

    Parameters
    ----------
    t : array_like
        Times of the dwell [s], shape (n,).
    x : array_like
        Input, shape (n,).
    y : array_like
        Outputs, shape (n,) or (n_out, n).
    f_hz : float
        Excitation frequency [Hz].
    settle_s : float
        Time skipped at the start of the dwell (transient) [s].
    n_harmonics : int
        Harmonics fitted (>= 1); harmonics 2.. give the distortion.

    Returns
    -------
    SineDwellLine

    Raises
    ------
    InsufficientDataError
        Less than one full period remains after the settle time.

    Notes
    -----
    The analysed window is the last integer number of periods of the dwell after ``settle_s``, so
    the sine basis is orthogonal (no leakage).  The error of T combines the radial standard errors
    of the input and output phasors: (sd|T|/|T|)^2 = (sd_Y/|Y|)^2 + (sd_X/|X|)^2.
    """
    tt = np.asarray(t, dtype=float)
    xx = np.asarray(x, dtype=float)
    if tt.ndim != 1 or xx.shape != tt.shape:
        raise ValueError(f"t and x must be 1-D of equal length, got {tt.shape} and {xx.shape}")
    yy = _as_outputs(y, tt.size)
    if not f_hz > 0:
        raise ValueError(f"{f_hz=} must be > 0")
    if n_harmonics < 1:
        raise ValueError(f"{n_harmonics=} must be >= 1")
    dt = float(tt[1] - tt[0]) if tt.size > 1 else 0.0
    t_end = float(tt[-1]) + dt
    avail = t_end - (float(tt[0]) + settle_s)
    # a window of whole periods given in continuous time (sine_dwell_windows) holds one sample
    # less or more than n / f_hz once sampled: up to one sample short still counts n periods
    t0, _, n_per = whole_periods(t_end - avail - 0.999 * dt, t_end, f_hz)
    if n_per < 1:
        raise InsufficientDataError(
            f"dwell at {f_hz:g} Hz: {avail:.3g} s after settling is less than one period")
    sel = tt >= t0 - 1e-12
    if sel.sum() < 2 * n_harmonics + 4:
        raise InsufficientDataError(f"dwell at {f_hz:g} Hz has too few samples after settling")
    ts = tt[sel]
    px, sx, _ = _sine_ls(ts, xx[sel], f_hz, n_harmonics)
    if abs(px[0]) == 0:
        raise InsufficientDataError(f"dwell at {f_hz:g} Hz: no input motion at the excitation frequency")
    n_out = yy.shape[0]
    h = np.empty(n_out, dtype=complex)
    err = np.empty(n_out)
    thd = np.empty(n_out)
    expl = np.empty(n_out)
    for i in range(n_out):
        py, sy, ex = _sine_ls(ts, yy[i, sel], f_hz, n_harmonics)
        h[i] = py[0] / px[0]
        ry = sy[0] / abs(py[0]) if abs(py[0]) > 0 else math.inf
        rx = sx[0] / abs(px[0])
        err[i] = abs(h[i]) * math.hypot(ry, rx)
        thd[i] = float(np.sqrt(np.sum(np.abs(py[1:]) ** 2)) / abs(py[0])) if abs(py[0]) > 0 else math.inf
        expl[i] = ex
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(np.abs(h) > 0, err / np.abs(h), np.inf)
    return SineDwellLine(f_hz=float(f_hz), t_start=float(ts[0]), t_end=t_end, n_periods=n_per,
                         input_amplitude=float(abs(px[0])), h=h, mag_err=err, rel_err=rel,
                         harmonic_distortion=thd, explained=expl)


def estimate_frf_stepped_sine(
    t: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    steps: Sequence[tuple[float, float, float]],
    *,
    settle_s: float = 1.0,
    n_harmonics: int = 3,
    coherence_threshold: float = 0.5,
    input_name: str = "road_left",
    output_names: Sequence[str] | None = None,
) -> FrfEstimate:
    """Transmissibility from a stepped-sine (sine-dwell) test, one line per dwell.

    Parameters
    ----------
    t : array_like
        Times [s], shape (n_t,).
    x : array_like
        Input, shape (n_t,).
    y : array_like
        Outputs, shape (n_t,) or (n_out, n_t).
    steps : sequence of (t_start, t_end, f_hz)
        The dwells [s, s, Hz] (e.g. from the recording's step events).
    settle_s : float
        Settle time skipped at the start of each dwell [s].
    n_harmonics : int
        Harmonics fitted per dwell.
    coherence_threshold : float
        Lines whose fundamental explains less of the output variance are invalid.
    input_name : str
        Name of the input.
    output_names : sequence of str, optional
        Names of the outputs.

    Returns
    -------
    FrfEstimate
        ``estimator = "sine-fit"``, ``excitation = "stepped-sine"``; ``coherence`` is the
        explained-variance fraction, ``n_eff`` the mean number of periods per dwell,
        ``harmonic_distortion`` and ``input_amplitude`` per line.
    """
    tt = np.asarray(t, dtype=float)
    xx = np.asarray(x, dtype=float)
    yy = _as_outputs(y, tt.size)
    if xx.shape != tt.shape:
        raise ValueError(f"x must have the shape of t {tt.shape}, got {xx.shape}")
    if len(steps) == 0:
        raise ValueError("steps is empty: give (t_start, t_end, f_hz) for each dwell")
    names = _output_names(output_names, yy.shape[0])
    lines: list[SineDwellLine] = []
    for t0, t1, fq in steps:
        sel = window_samples(tt, t0, t1)
        lines.append(fit_sine_dwell(tt[sel], xx[sel], yy[:, sel], fq, settle_s=settle_s,
                                    n_harmonics=n_harmonics))
    order = np.argsort([ln.f_hz for ln in lines])
    lines = [lines[i] for i in order]
    f = np.array([ln.f_hz for ln in lines])
    h = np.array([ln.h for ln in lines]).T
    mag = np.array([ln.mag_err for ln in lines]).T
    rel = np.array([ln.rel_err for ln in lines]).T
    expl = np.array([ln.explained for ln in lines]).T
    thd = np.array([ln.harmonic_distortion for ln in lines]).T
    amp = np.array([ln.input_amplitude for ln in lines])
    rad = circle_radius95(mag)   # 95 % circle of a circular complex Gaussian
    valid = (expl >= coherence_threshold) & np.isfinite(mag)
    return FrfEstimate(
        f_hz=f, h=h, coherence=expl, mag_err=mag, rel_err=rel, circle_radius95=rad, valid=valid,
        outputs=names, input=input_name, estimator="sine-fit", excitation="stepped-sine",
        window="boxcar", nperseg=0, overlap=0.0, n_seg=len(lines),
        n_eff=float(np.mean([ln.n_periods for ln in lines])),
        fs_hz=1.0 / float(np.median(np.diff(tt))), coherence_threshold=float(coherence_threshold),
        input_psd=0.5 * amp**2, harmonic_distortion=thd, input_amplitude=amp)


def stack_estimates(estimates: Mapping[str, FrfEstimate]) -> FrfEstimate:
    """Combine single-output estimates (same lines and input) into one multi-output estimate.

    Parameters
    ----------
    estimates : Mapping[str, FrfEstimate]
        Output name -> estimate with one output.

    Returns
    -------
    FrfEstimate
    """
    items = list(estimates.items())
    if not items:
        raise ValueError("estimates is empty")
    first = items[0][1]
    for name, e in items:
        if e.h.shape[0] != 1 or e.f_hz.shape != first.f_hz.shape or not np.allclose(e.f_hz, first.f_hz):
            raise ValueError(f"estimate {name!r} has other lines or more than one output")
    cat = np.concatenate
    return replace(
        first, outputs=tuple(n for n, _ in items), h=cat([e.h for _, e in items]),
        coherence=cat([e.coherence for _, e in items]), mag_err=cat([e.mag_err for _, e in items]),
        rel_err=cat([e.rel_err for _, e in items]),
        circle_radius95=cat([e.circle_radius95 for _, e in items]),
        valid=cat([e.valid for _, e in items]),
        harmonic_distortion=None if any(e.harmonic_distortion is None for _, e in items)
        else cat([e.harmonic_distortion for _, e in items if e.harmonic_distortion is not None]),
        noise_std=None if any(e.noise_std is None for _, e in items)
        else cat([e.noise_std for _, e in items if e.noise_std is not None]),
        distortion_std=None if any(e.distortion_std is None for _, e in items)
        else cat([e.distortion_std for _, e in items if e.distortion_std is not None]))
