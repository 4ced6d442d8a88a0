"""Modal parameters (natural frequency, damping ratio) from free-decay records.

The main entry point, :func:`fit_free_decay`, follows docs/identification.md §2:

1. an eigensystem realisation (ERA, Juang & Pappa 1985) with a *large* Hankel matrix (not the
   2r x 2r default of python-control, which is biased or fails on noisy decays at 1-2 Hz and
   zeta 0.25-0.35) gives seed poles and a stabilisation table across model orders;
2. a nonlinear least-squares fit (``scipy.optimize.least_squares``) of a sum of damped modes with
   poles common to all channels, per-channel cosine/sine amplitudes and a per-channel offset
   refines them and gives a covariance, hence standard errors and 95 % intervals (Student t);
   zeta >= 0 is the only damping bound, so an undamped mode (a rig without its hydraulic system)
   is reachable: at the bound the interval is the bounded profile-likelihood one and
   ``ModeEstimate.at_bound`` is set;
3. the per-half-cycle decrement on a modally filtered channel gives the amplitude-dependent
   damping zeta(A) with its valid amplitude range (above 10 noise sigma) and a standard error
   and 95 % interval per point; each mode's single zeta comes with ``amplitude_range`` and
   ``amplitude_ref``, the amplitude it represents;
4. named warnings (:mod:`hisrig.identification.caveats`) flag the known failure modes.

Log decrement (:func:`log_decrement`) and the Hilbert envelope (:func:`hilbert_damping`) are
provided as anchors: they see one blended "mode" when bounce and roll share a channel.

Accuracy: :mod:`hisrig.identification.bounds` gives the Cramér-Rao lower bound of any record, and
``benchmarks/bench_identification.py`` sets the fit's RMS errors on the reference scenario S2
beside it (docs/identification.md §2.4, §2.5).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy import signal, stats

from hisrig._typing import ComplexArray, FloatArray
from hisrig.errors import FitDidNotConvergeError, InsufficientDataError
from hisrig.identification import caveats
from hisrig.identification.caveats import emit
from hisrig.identification.damped import MAX_ZETA as _MAX_ZETA
from hisrig.identification.damped import DampedModesModel, fit_damped_modes

__all__ = [
    "AmplitudeDamping",
    "DecayEstimate",
    "FreeDecayFit",
    "ModeEstimate",
    "StabilisationRow",
    "estimate_noise_std",
    "fit_free_decay",
    "half_cycle_damping",
    "hilbert_damping",
    "log_decrement",
]

_ERA_MIN_ZETA = -0.01    # ERA seeds may scatter slightly unstable around an undamped mode


# ============================================================================ result types


@dataclass(frozen=True, slots=True)
class AmplitudeDamping:
    """Amplitude-dependent damping ratio from per-half-cycle decrements.

    Attributes
    ----------
    channel : str
        The (modally filtered) channel analysed, e.g. ``"bounce"`` or ``"body_disp_left"``.
    t_s : FloatArray
        Time of each estimate [s], shape (n,): midway between the two extrema.
    amplitude : FloatArray
        Geometric-mean amplitude sqrt(A_i A_{i+1}) [signal units], shape (n,).
    zeta : FloatArray
        zeta_i = d/sqrt(pi^2 + d^2) with d = ln(A_i/A_{i+1}) [-], shape (n,).
    f_d_hz : FloatArray
        Damped frequency from the extremum spacing, 1/(2 dt) [Hz], shape (n,).
    valid : numpy.ndarray of bool
        Both extrema above ``min_snr`` noise standard deviations, shape (n,).
    valid_range : tuple of float
        (lowest, highest) amplitude of the valid estimates [signal units]; (nan, nan) if none.
    noise_std : float
        Noise standard deviation used for validity [signal units].
    min_snr : float
        Validity threshold in noise standard deviations.
    zeta_std : FloatArray
        Standard error of each zeta [-], shape (n): first-order propagation of the two extrema's
        amplitude errors (noise sigma times the leverage of the parabolic peak fit; the lobes are
        disjoint, so the two are independent).  Neighbouring points share an extremum and are
        correlated (about -0.5).  Meaningful where ``valid`` (peak-picking bias below ~10 sigma).
        Noise only: the error of subtracting the other fitted modes (model error on a valve-damped
        rig) is not included.
    zeta_ci95 : FloatArray
        95 % interval of each zeta (normal, zeta +- 1.96 zeta_std), shape (n, 2); not clipped at 0
        (a point of an undamped decay may be negative).
    amplitude_std : FloatArray
        Standard error of each ``amplitude`` [signal units], shape (n,).
    """

    channel: str
    t_s: FloatArray
    amplitude: FloatArray
    zeta: FloatArray
    f_d_hz: FloatArray
    valid: np.ndarray
    valid_range: tuple[float, float]
    noise_std: float
    min_snr: float
    zeta_std: FloatArray = field(default_factory=lambda: np.zeros(0))
    zeta_ci95: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    amplitude_std: FloatArray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True, slots=True)
class DecayEstimate:
    """One-mode damping estimate of an anchor method (log decrement, Hilbert).

    Attributes
    ----------
    method : str
        ``"log_decrement_first_two"``, ``"log_decrement_regression"`` or ``"hilbert"``.
    f_n_hz : float
        Undamped natural frequency [Hz].
    zeta : float
        Damping ratio [-].
    amplitude_range : tuple of float
        Amplitudes (lowest, highest) of the data used [signal units].
    n_points : int
        Extrema (log decrement) or samples (Hilbert) used.
    """

    method: str
    f_n_hz: float
    zeta: float
    amplitude_range: tuple[float, float]
    n_points: int


@dataclass(frozen=True, slots=True)
class ModeEstimate:
    """One identified mode.

    Attributes
    ----------
    name : str
        ``"bounce"`` / ``"roll"`` when a left/right body pair was fitted and the mode shape says
        so, else ``"mode1"``, ``"mode2"``, ... (ascending frequency).
    f_n_hz, f_d_hz : float
        Undamped and damped natural frequency [Hz].
    zeta : float
        Viscous damping ratio [-] of the linear model over the fit window.
    f_n_std, zeta_std : float
        Standard errors (covariance of the NLS fit, scaled by the residual variance and corrected
        for residual autocorrelation) [Hz], [-].
    f_n_ci95, zeta_ci95 : tuple of float
        95 % confidence intervals [Hz], [-]: Student t, except that the zeta interval near its
        bound 0 is the bounded profile-likelihood one (``zeta_interval``); never below 0.
    amplitudes : ComplexArray
        Complex modal amplitude per channel at ``t_start`` (y_r(t) = Re(A e^{s (t - t_start)})),
        shape (n_ch,) [signal units].
    amplitude_range : tuple of float
        Modal amplitude (envelope, on ``amplitude_channel``) at the start of the fit window and
        where it falls to 3 noise sigma or the window ends [signal units]: the amplitudes that
        zeta applies to.
    amplitude_channel : str
        The channel of ``amplitude_range`` (where this mode is largest).
    phase_lr_deg : float or None
        Phase of the right channel relative to the left [deg] when a left/right pair was given.
    at_bound : bool
        zeta sits on its lower bound 0: the unconstrained optimum is <= 0, i.e. the data are
        consistent with an undamped mode (an ``at_bound`` warning is issued too).
    zeta_unconstrained : float
        The optimum of zeta without the bound zeta >= 0 (equal to ``zeta`` unless ``at_bound``;
        negative values mean a slightly growing fit) [-].
    zeta_interval : str
        How ``zeta_ci95`` was formed: ``"student_t"`` (zeta +- t sd, the interval is clear of 0) or
        ``"profile_bounded"`` (likelihood-ratio interval restricted to zeta >= 0, from the quadratic
        profile around ``zeta_unconstrained``: [max(0, z - q sd), z + q sd] for z >= 0, and
        [0, z + sqrt(q^2 sd^2 + z^2)] for z < 0; covers the truth >= 95 %, 97.5 % at zeta = 0).
    amplitude_ref : float
        The amplitude the single ``zeta`` is most representative of [signal units, on
        ``amplitude_channel``]: the fitted envelope A(tau) averaged with the kernel by which a
        linear fit averages the local decay rate, K(tau) = int_tau^T A(s)^2 (s - s_bar) ds
        (s_bar the A^2-weighted mean time): 4/9 of the start amplitude for a fully decayed
        record, the start amplitude for an undamped one.  For zeta(A) linear in A (a quadratic
        valve), zeta = zeta(A_ref); compare zeta with a zeta(A) truth at this amplitude
        (``amplitude_range`` is the spread it averages over).
    """

    name: str
    f_n_hz: float
    f_d_hz: float
    zeta: float
    f_n_std: float
    zeta_std: float
    f_n_ci95: tuple[float, float]
    zeta_ci95: tuple[float, float]
    amplitudes: ComplexArray
    amplitude_range: tuple[float, float]
    amplitude_channel: str
    phase_lr_deg: float | None = None
    at_bound: bool = False
    zeta_unconstrained: float = math.nan
    zeta_interval: str = "student_t"
    amplitude_ref: float = math.nan

    @property
    def pole(self) -> complex:
        """Continuous-time pole s = -zeta w_n + j w_d [rad/s]."""
        wn = 2.0 * math.pi * self.f_n_hz
        return complex(-self.zeta * wn, wn * math.sqrt(max(0.0, 1.0 - self.zeta**2)))


@dataclass(frozen=True, slots=True)
class StabilisationRow:
    """Physical poles of the ERA realisation at one model order.

    Attributes
    ----------
    order : int
        State dimension of the realisation.
    f_n_hz, zeta : tuple of float
        Natural frequencies [Hz] and damping ratios [-] of the oscillatory poles in the band,
        ascending in frequency.
    stable : tuple of bool
        True where the previous order has a pole within 1 % in f_n and 5 % (at least 0.001) in zeta.
    """

    order: int
    f_n_hz: tuple[float, ...]
    zeta: tuple[float, ...]
    stable: tuple[bool, ...]


@dataclass(frozen=True, slots=True)
class FreeDecayFit:
    """Result of :func:`fit_free_decay`.

    Attributes
    ----------
    modes : tuple of ModeEstimate
        Identified modes, ascending in frequency.
    channel_names : tuple of str
        Names of the fitted channels.
    t_start, t_end : float
        Fit window [s] (times of the input ``t``).
    fs_hz : float
        Sampling rate [Hz].
    offsets : FloatArray
        Fitted per-channel offset, shape (n_ch,) [signal units].
    amplitude_range : tuple of float
        (lowest extremum above 3 noise sigma, highest extremum) of the data in the fit window,
        over all channels after offset removal [signal units].
    noise_std : FloatArray
        Noise standard deviation per channel (from the residual of the decayed tail when the
        record has one, else from third differences) [signal units], shape (n_ch,).
    residual_rms : FloatArray
        Residual RMS per channel where the response exceeds 3 noise sigma [signal units].
    residual_to_noise : float
        max over channels of residual_rms / noise_std; about 1 when the model explains the data.
    covariance : FloatArray
        Parameter covariance of the NLS fit as used for the standard errors, (p, p).
    parameter_names : tuple of str
        Names of the covariance rows (``f_n[k]``, ``zeta[k]``, ``a[c,k]``, ``b[c,k]``, ``offset[c]``).
    covariance_inflation : float
        Variance factor applied for coloured residuals (residual PSD in the modal band over its
        mean; 1 for white residuals).
    dof : int
        Residual degrees of freedom.
    stabilisation : tuple of StabilisationRow
        ERA poles across model orders.
    zeta_vs_amplitude : Mapping[str, AmplitudeDamping]
        Half-cycle backbone per mode name (on a modally filtered channel).
    warnings : tuple of str
        ``"name: message"`` of every warning raised during the fit.
    method : str
        Description of the method and its settings (ERA order, Hankel shape, decimation).
    era_order : int
        ERA model order that seeded the NLS.
    hankel_shape : tuple of int
        Shape of the ERA Hankel matrix.
    cycles_above_10_sigma : float
        Number of cycles (half the number of extrema) above 10 noise sigma on the dominant channel.
    filtered : bool
        True when a low-pass filter was applied (or the input was declared filtered).
    """

    modes: tuple[ModeEstimate, ...]
    channel_names: tuple[str, ...]
    t_start: float
    t_end: float
    fs_hz: float
    offsets: FloatArray
    amplitude_range: tuple[float, float]
    noise_std: FloatArray
    residual_rms: FloatArray
    residual_to_noise: float
    covariance: FloatArray
    parameter_names: tuple[str, ...]
    covariance_inflation: float
    dof: int
    stabilisation: tuple[StabilisationRow, ...]
    zeta_vs_amplitude: Mapping[str, AmplitudeDamping]
    warnings: tuple[str, ...]
    method: str
    era_order: int
    hankel_shape: tuple[int, int]
    cycles_above_10_sigma: float
    filtered: bool = False
    _cos: FloatArray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    _sin: FloatArray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)

    def mode(self, name: str) -> ModeEstimate:
        """The mode called ``name``.

        Raises
        ------
        KeyError
            If no mode has that name.
        """
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(f"{name=} is not one of {[m.name for m in self.modes]}")

    def reconstruct(self, t: ArrayLike, *, modes: Sequence[int] | None = None,
                    include_offset: bool = True) -> FloatArray:
        """Evaluate the fitted model.

        Parameters
        ----------
        t : array_like
            Times [s], shape (n_t,), on the same clock as the fitted record.
        modes : sequence of int, optional
            Indices of the modes to include (default all).
        include_offset : bool
            Add the fitted per-channel offsets.

        Returns
        -------
        FloatArray
            Model response, shape (n_ch, n_t) [signal units].
        """
        tt = np.asarray(t, dtype=float)
        tau = tt - self.t_start
        idx = range(len(self.modes)) if modes is None else modes
        out = np.zeros((len(self.channel_names), tt.size))
        if include_offset:
            out += self.offsets[:, None]
        for k in idx:
            m = self.modes[k]
            s = m.pole
            e = np.exp(s.real * tau)
            out += e * (self._cos[:, k, None] * np.cos(s.imag * tau)
                        + self._sin[:, k, None] * np.sin(s.imag * tau))
        return out


# ============================================================================ helpers


def estimate_noise_std(y: ArrayLike) -> float:
    """Robust white-noise standard deviation from third differences.

    sigma = 1.4826 MAD(diff(y, 3)) / sqrt(20): insensitive to a smooth (oversampled) signal.
    Underestimates the noise when it was low-pass filtered.

    Parameters
    ----------
    y : array_like
        Samples, shape (n,), n >= 8.

    Returns
    -------
    float
        Noise standard deviation [units of y].
    """
    arr = np.asarray(y, dtype=float)
    if arr.ndim != 1 or arr.size < 8:
        raise ValueError(f"y must be 1-D with at least 8 samples, got shape {arr.shape}")
    d3 = np.diff(arr, 3)
    mad = float(np.median(np.abs(d3 - np.median(d3))))
    return 1.4826 * mad / math.sqrt(20.0)


def _check_time(t: ArrayLike, n: int, name: str = "t") -> tuple[FloatArray, float]:
    tt = np.asarray(t, dtype=float)
    if tt.ndim != 1 or tt.size != n:
        raise ValueError(f"{name} must be 1-D with {n} samples (the last axis of y), got shape {tt.shape}")
    if not np.all(np.isfinite(tt)):
        raise ValueError(f"{name} contains non-finite values")
    dt = np.diff(tt)
    if np.any(dt <= 0):
        raise ValueError(f"{name} must be strictly increasing")
    dt_med = float(np.median(dt))
    if np.max(np.abs(dt - dt_med)) > 0.01 * dt_med:
        raise ValueError(f"{name} is not uniformly sampled (resample onto a uniform grid first)")
    return tt, 1.0 / dt_med


def _lobes(y0: FloatArray, hysteresis: float) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) of half-cycle lobes beyond +-hysteresis, alternating in sign."""
    state = np.zeros(y0.size, dtype=np.int8)
    state[y0 > hysteresis] = 1
    state[y0 < -hysteresis] = -1
    nz = np.flatnonzero(state)
    if nz.size == 0:
        return []
    s = state[nz]
    change = np.flatnonzero(np.diff(s) != 0) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [nz.size]))
    return [(int(nz[a]), int(nz[b - 1]) + 1) for a, b in zip(starts, ends, strict=True)]


def _extrema(t: FloatArray, y0: FloatArray, hysteresis: float) -> tuple[FloatArray, FloatArray]:
    """Times and absolute amplitudes of the lobe extrema (parabolic refinement)."""
    tx, ax, _ = _extrema_with_leverage(t, y0, hysteresis)
    return tx, ax


def _extrema_with_leverage(t: FloatArray, y0: FloatArray,
                           hysteresis: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Lobe extrema: times, absolute amplitudes and the amplitude variance per unit noise variance.

    The amplitude is the vertex of a parabola fitted to the samples around the largest one; its
    variance, to first order, is sigma^2 g^T (X^T X)^-1 g with g the gradient of the vertex value
    c0 - c1^2/(4 c2) (1 for an unrefined sample).
    """
    tx: list[float] = []
    ax: list[float] = []
    lev: list[float] = []
    for i0, i1 in _lobes(y0, hysteresis):
        seg = np.abs(y0[i0:i1])
        j = i0 + int(np.argmax(seg))
        w = max(2, (i1 - i0) // 10)
        a, b = max(0, j - w), min(y0.size, j + w + 1)
        if j - a >= 2 and b - j >= 3:
            tt = t[a:b] - t[j]
            c2, c1, c0 = np.polyfit(tt, np.abs(y0[a:b]), 2)
            if c2 < 0:
                tv = -c1 / (2 * c2)
                if tt[0] <= tv <= tt[-1]:
                    x = np.vander(tt, 3)
                    g = np.array([c1**2 / (4 * c2**2), -c1 / (2 * c2), 1.0])
                    tx.append(float(t[j] + tv))
                    ax.append(float(c0 - c1**2 / (4 * c2)))
                    lev.append(float(g @ np.linalg.solve(x.T @ x, g)))
                    continue
        tx.append(float(t[j]))
        ax.append(float(abs(y0[j])))
        lev.append(1.0)
    return np.asarray(tx), np.asarray(ax), np.asarray(lev)


def half_cycle_damping(
    t: ArrayLike,
    y: ArrayLike,
    *,
    noise_std: float | None = None,
    offset: float = 0.0,
    min_snr: float = 10.0,
    channel: str = "y",
) -> AmplitudeDamping:
    """Amplitude-dependent damping zeta(A) from successive extrema (half-cycle decrement).

    Parameters
    ----------
    t : array_like
        Times [s], shape (n,), uniformly sampled.
    y : array_like
        One (modally filtered) channel, shape (n,).
    noise_std : float, optional
        Noise standard deviation [units of y]; default from third differences.
    offset : float
        Static offset subtracted before finding extrema [units of y].
    min_snr : float
        An estimate is valid when both extrema exceed ``min_snr`` noise sigma (default 10).
    channel : str
        Name stored in the result.

    Returns
    -------
    AmplitudeDamping
        zeta_i = d/sqrt(pi^2 + d^2), d = ln(A_i/A_{i+1}), at A = sqrt(A_i A_{i+1}).

    Notes
    -----
    Lobes are delimited with a hysteresis of 3 noise sigma around the offset; each extremum is
    refined by a parabola through the samples around the largest one.  Exact for one linear
    viscous mode; for a valve-damped (amplitude-dependent) rig it traces the backbone.
    """
    yy = np.asarray(y, dtype=float)
    tt, _ = _check_time(t, yy.size)
    sigma = estimate_noise_std(yy) if noise_std is None else float(noise_std)
    y0 = yy - offset
    tx, ax, lev = _extrema_with_leverage(tt, y0, 3.0 * sigma)
    if ax.size >= 2:
        a1, a2 = ax[:-1], ax[1:]
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.log(a1 / a2)
            # extrema come from disjoint lobes: independent errors sigma sqrt(leverage)
            rel2 = sigma**2 * (lev[:-1] / a1**2 + lev[1:] / a2**2)
        zeta = d / np.sqrt(math.pi**2 + d**2)
        zeta_std = math.pi**2 / (math.pi**2 + d**2) ** 1.5 * np.sqrt(rel2)
        amp = np.sqrt(a1 * a2)
        amp_std = 0.5 * amp * np.sqrt(rel2)
        tm = 0.5 * (tx[:-1] + tx[1:])
        fd = 1.0 / (2.0 * np.diff(tx))
        valid = (np.minimum(a1, a2) > min_snr * sigma) & np.isfinite(zeta)
    else:
        zeta = amp = tm = fd = zeta_std = amp_std = np.zeros(0)
        valid = np.zeros(0, dtype=bool)
    q = float(stats.norm.ppf(0.975))
    ci = np.column_stack([zeta - q * zeta_std, zeta + q * zeta_std]) if zeta.size else np.zeros((0, 2))
    rng = (float(amp[valid].min()), float(amp[valid].max())) if valid.any() else (math.nan, math.nan)
    return AmplitudeDamping(channel=channel, t_s=tm, amplitude=amp, zeta=zeta, f_d_hz=fd,
                            valid=valid, valid_range=rng, noise_std=sigma, min_snr=min_snr,
                            zeta_std=zeta_std, zeta_ci95=ci, amplitude_std=amp_std)


def log_decrement(
    t: ArrayLike,
    y: ArrayLike,
    *,
    method: Literal["first_two", "regression"] = "first_two",
    noise_std: float | None = None,
    offset: float | None = None,
    min_snr: float = 4.0,
) -> DecayEstimate:
    """Logarithmic-decrement damping of a (single-mode) free decay: an anchor method.

    Parameters
    ----------
    t, y : array_like
        Times [s] and samples, shape (n,).
    method : {"first_two", "regression"}
        ``first_two``: delta = ln(x_1/x_2) of the first two positive peaks, zeta =
        delta/sqrt(4 pi^2 + delta^2).  ``regression``: slope of ln|extremum| against time over the
        extrema above ``min_snr`` sigma.
    noise_std : float, optional
        Noise standard deviation; default from third differences.
    offset : float, optional
        Static offset; default the median of the last 10 % of the record.
    min_snr : float
        Extrema below this many noise sigma are not used.

    Returns
    -------
    DecayEstimate

    Raises
    ------
    InsufficientDataError
        Fewer than two usable peaks.
    """
    yy = np.asarray(y, dtype=float)
    tt, _ = _check_time(t, yy.size)
    sigma = estimate_noise_std(yy) if noise_std is None else float(noise_std)
    off = float(np.median(yy[-max(8, yy.size // 10):])) if offset is None else float(offset)
    y0 = yy - off
    tx, ax = _extrema(tt, y0, 3.0 * sigma)
    if tx.size:
        sign = np.array([np.sign(y0[np.argmin(np.abs(tt - tk))]) for tk in tx])
    else:
        sign = np.zeros(0)
    keep = ax > min_snr * sigma
    tx, ax, sign = tx[keep], ax[keep], sign[keep]
    if method == "first_two":
        pos = np.flatnonzero(sign > 0)
        if pos.size < 2:
            raise InsufficientDataError("log_decrement: fewer than two positive peaks above the noise")
        i, j = pos[0], pos[1]
        delta = math.log(ax[i] / ax[j])
        zeta = delta / math.sqrt(4 * math.pi**2 + delta**2)
        fd = 1.0 / (tx[j] - tx[i])
        return DecayEstimate("log_decrement_first_two", fd / math.sqrt(1 - zeta**2), zeta,
                             (float(ax[j]), float(ax[i])), 2)
    if method == "regression":
        if tx.size < 3:
            raise InsufficientDataError("log_decrement: fewer than three extrema above the noise")
        slope = float(np.polyfit(tx, np.log(ax), 1)[0])
        wd = math.pi / float(np.mean(np.diff(tx)))
        sig = -slope
        wn = math.hypot(sig, wd)
        return DecayEstimate("log_decrement_regression", wn / (2 * math.pi), sig / wn,
                             (float(ax.min()), float(ax.max())), int(tx.size))
    raise ValueError(f"{method=} must be one of ['first_two', 'regression']")


def hilbert_damping(
    t: ArrayLike,
    y: ArrayLike,
    *,
    noise_std: float | None = None,
    offset: float | None = None,
    min_snr: float = 4.0,
) -> DecayEstimate:
    """Hilbert-envelope damping of a (single-mode) free decay: an anchor method.

    The slope of ln|z| (z the analytic signal) gives -sigma, the slope of the unwrapped phase gives
    omega_d, over the first contiguous run of samples whose envelope exceeds ``min_snr`` noise sigma,
    without its first and last period (end effects).  The record is zero-padded to twice its length
    before the FFT-based transform so that the start does not wrap around onto the end.

    Parameters
    ----------
    t, y : array_like
        Times [s] and samples, shape (n,).
    noise_std : float, optional
        Noise standard deviation; default from third differences.
    offset : float, optional
        Static offset; default the median of the last 10 % of the record.
    min_snr : float
        Envelope threshold in noise sigma.

    Returns
    -------
    DecayEstimate

    Raises
    ------
    InsufficientDataError
        Too few samples above the threshold.
    """
    yy = np.asarray(y, dtype=float)
    tt, fs = _check_time(t, yy.size)
    sigma = estimate_noise_std(yy) if noise_std is None else float(noise_std)
    off = float(np.median(yy[-max(8, yy.size // 10):])) if offset is None else float(offset)
    z = signal.hilbert(np.concatenate([yy - off, np.zeros(yy.size)]))[: yy.size]
    env = np.abs(z)
    ph = np.unwrap(np.angle(z))
    above = np.flatnonzero(env > min_snr * sigma)
    if above.size < 10:
        raise InsufficientDataError("hilbert_damping: fewer than 10 samples above the noise threshold")
    i0 = int(above[0])
    gaps = np.flatnonzero(np.diff(above) > 1)
    i1 = int(above[gaps[0]]) + 1 if gaps.size else int(above[-1]) + 1  # first contiguous run
    wd0 = abs(np.polyfit(tt[i0:i1], ph[i0:i1], 1)[0])
    period = 2 * math.pi / max(wd0, 1e-9)
    j0 = i0 + int(period * fs)
    j1 = i1 - int(period * fs)
    if j1 - j0 < 10:
        j0, j1 = i0, i1
    seg = slice(j0, j1)
    slope = float(np.polyfit(tt[seg], np.log(env[seg]), 1)[0])
    wd = abs(float(np.polyfit(tt[seg], ph[seg], 1)[0]))
    sig = -slope
    wn = math.hypot(sig, wd)
    return DecayEstimate("hilbert", wn / (2 * math.pi), sig / wn,
                         (float(env[seg].min()), float(env[seg].max())), j1 - j0)


# ============================================================================ ERA


def _block_hankel(y: FloatArray, m: int, q: int, shift: int) -> FloatArray:
    n_ch = y.shape[0]
    h = np.empty((m * n_ch, q))
    for c in range(n_ch):
        w = np.lib.stride_tricks.sliding_window_view(y[c], q)
        h[c::n_ch] = w[shift:shift + m]
    return h


@dataclass(frozen=True, slots=True)
class _EraPoles:
    s: ComplexArray          # continuous poles of the physical pairs (Im > 0)
    amp: ComplexArray        # (n_ch, n_poles) complex amplitude at sample 0 (pair counted)
    energy: FloatArray       # (n_poles,) weight for ranking


class _Era:
    """ERA on (already noise-normalised) data, one SVD reused for every order."""

    def __init__(self, y: FloatArray, fs: float, m: int, q: int, rank: int) -> None:
        self.fs = fs
        self.n_ch = y.shape[0]
        self.duration = y.shape[1] / fs
        h0 = _block_hankel(y, m, q, 0)
        self.h1 = _block_hankel(y, m, q, 1)
        self.u, self.sv, self.vt = _truncated_svd(h0, rank)
        self.g = self.u.T @ self.h1 @ self.vt.T       # U^T H1 V, shared by every order
        self.shape = (int(h0.shape[0]), int(h0.shape[1]))

    def poles(self, order: int, f_max: float) -> _EraPoles:
        r = order
        u, sv, vt = self.u[:, :r], self.sv[:r], self.vt[:r]
        if sv[-1] <= 0:
            return _EraPoles(np.zeros(0, complex), np.zeros((self.n_ch, 0), complex), np.zeros(0))
        isq = 1.0 / np.sqrt(sv)
        a = (isq[:, None] * self.g[:r, :r]) * isq[None, :]
        c = u[: self.n_ch] * np.sqrt(sv)[None, :]
        x0 = np.sqrt(sv) * vt[:, 0]
        lam, phi = np.linalg.eig(a)
        try:
            coef = np.linalg.solve(phi, x0.astype(complex))
        except np.linalg.LinAlgError:
            coef = np.linalg.lstsq(phi, x0.astype(complex), rcond=None)[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.log(lam.astype(complex)) * self.fs
        amp = (c @ phi) * coef[None, :]
        wn = np.abs(s)
        zeta = -s.real / np.where(wn > 0, wn, np.inf)
        fn = wn / (2 * math.pi)
        keep = (s.imag > 1e-9) & (zeta > _ERA_MIN_ZETA) & (zeta < _MAX_ZETA) & (fn < f_max) & np.isfinite(s)
        s_k = s[keep]
        amp_k = 2.0 * amp[:, keep]
        # energy of the pole's term over the record, int_0^T e^{-2 sigma t} dt (finite for sigma <= 0)
        x = 2.0 * (-s_k.real) * self.duration
        window = self.duration * np.where(np.abs(x) > 1e-8, -np.expm1(-x) / np.where(x == 0, 1.0, x), 1.0)
        energy = np.sum(np.abs(amp_k) ** 2, axis=0) * window
        order_f = np.argsort(np.abs(s_k))
        return _EraPoles(s_k[order_f], amp_k[:, order_f], energy[order_f])


def _truncated_svd(h: FloatArray, rank: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Leading ``rank`` singular triplets (randomised range finder, fixed seed, 3 power steps).

    Only the leading subspace enters the realisation, so a full SVD of the large Hankel matrix is
    not needed; the fixed seed keeps results deterministic.
    """
    k = min(rank + 10, min(h.shape))
    if k >= min(h.shape) - 1:
        u, sv, vt = np.linalg.svd(h, full_matrices=False)
        return u[:, :rank], sv[:rank], vt[:rank]
    omega = np.random.default_rng(12345).standard_normal((h.shape[1], k))
    qm, _ = np.linalg.qr(h @ omega)
    for _ in range(3):
        qm, _ = np.linalg.qr(h.T @ qm)
        qm, _ = np.linalg.qr(h @ qm)
    ub, sv, vt = np.linalg.svd(qm.T @ h, full_matrices=False)
    return (qm @ ub)[:, :rank], sv[:rank], vt[:rank]


def _zeta_fn(s: ComplexArray) -> tuple[FloatArray, FloatArray]:
    wn = np.abs(s)
    return wn / (2 * math.pi), -s.real / wn


def _stabilisation(era: _Era, orders: Sequence[int], f_max: float) -> tuple[StabilisationRow, ...]:
    rows: list[StabilisationRow] = []
    prev_f: FloatArray = np.zeros(0)
    prev_z: FloatArray = np.zeros(0)
    for order in orders:
        p = era.poles(order, f_max)
        fn, z = _zeta_fn(p.s)
        stable = []
        for fi, zi in zip(fn, z, strict=True):
            ok = bool(np.any((np.abs(prev_f - fi) <= 0.01 * fi) & (np.abs(prev_z - zi) <= max(0.05 * abs(zi), 1e-3))))
            stable.append(ok)
        rows.append(StabilisationRow(order, tuple(float(v) for v in fn), tuple(float(v) for v in z),
                                     tuple(stable)))
        prev_f, prev_z = fn, z
    return tuple(rows)


# ============================================================================ NLS






# ============================================================================ checks


def _clipped(y: FloatArray, offset: float, sigma: float, f_hz: float, fs: float) -> bool:
    span = float(np.ptp(y))
    if span <= 0:
        return False
    tol = 1e-9 * span
    d = np.abs(np.diff(y))
    nz = d[d > tol]
    quantum = float(nz.min()) if nz.size else tol
    for ext in (float(np.max(y)), float(np.min(y))):
        amp = abs(ext - offset)
        if amp <= 10.0 * sigma:
            continue
        at = np.abs(y - ext) <= max(tol, 1e-12)
        run = _longest_run(at)
        natural = fs * math.sqrt(2.0 * max(quantum, tol) / amp) / (2 * math.pi * max(f_hz, 1e-6))
        if run >= max(3, int(3 * natural) + 1):
            return True
    return False


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    padded = np.concatenate(([0], mask.astype(np.int8), [0]))
    edges = np.flatnonzero(np.diff(padded))
    return int(np.max(edges[1::2] - edges[::2]))


def _lr_pair(names: Sequence[str]) -> tuple[int, int] | None:
    for i, a in enumerate(names):
        if a.endswith("_left"):
            base = a[: -len("_left")]
            for j, b in enumerate(names):
                if b == base + "_right":
                    return i, j
    return None


# ============================================================================ main entry


def fit_free_decay(
    t: ArrayLike,
    y: ArrayLike,
    *,
    n_modes: int = 2,
    channel_names: Sequence[str] | None = None,
    t_start: float | None = None,
    t_end: float | None = None,
    lowpass_hz: float | None = None,
    prefiltered: bool = False,
    era_fs_hz: float = 200.0,
    hankel_size: int = 300,
    max_order: int | None = None,
    f_max_hz: float | None = None,
    confidence: float = 0.95,
) -> FreeDecayFit:
    """Fit damped modes to a free decay (one or several channels).

    Parameters
    ----------
    t : array_like
        Sample times [s], shape (n_t,), uniformly sampled.
    y : array_like
        Response, shape (n_t,) or (n_ch, n_t) (e.g. left and right body displacement) [any unit].
    n_modes : int
        Number of oscillatory modes (poles common to all channels).
    channel_names : sequence of str, optional
        Names of the channels.  When a ``*_left``/``*_right`` pair is present, modes are named
        ``bounce`` (left and right in phase) and ``roll`` (anti-phase); otherwise ``mode1``, ...
    t_start : float, optional
        Start of the fit window [s].  Default: the peak of the first lobe that reaches half the
        largest excursion (the peak at a release from rest, the first peak after a pulse; the
        record start when the record begins on that lobe), or the end of a hold plateau.
    t_end : float, optional
        End of the fit window [s]; default the end of the record.
    lowpass_hz : float, optional
        Zero-phase Butterworth low-pass (4th order) applied before fitting [Hz].
    prefiltered : bool
        Declare that the input was already filtered (anti-alias, decimation): the first-extremum
        check is then applied too.
    era_fs_hz : float
        The ERA seed works on block averages at about this rate [Hz] (block averaging keeps the
        poles of exponentials exactly; it only conditions the realisation).
    hankel_size : int
        Maximum number of block rows and columns of the ERA Hankel matrix.
    max_order : int, optional
        Highest order in the stabilisation table (default 2 n_modes + 10).
    f_max_hz : float, optional
        Highest admissible natural frequency [Hz]; default 0.45 of the ERA rate.
    confidence : float
        Level of the reported intervals (``*_ci95`` are at this level; default 0.95).

    Returns
    -------
    FreeDecayFit

    Raises
    ------
    ValueError
        Malformed input (shapes, non-uniform sampling, non-finite values, bad options).
    InsufficientDataError
        The window is too short for the requested model.
    FitDidNotConvergeError
        The nonlinear fit failed.

    Warns
    -----
    FewCyclesWarning, ModesMergedWarning, ShortRecordWarning, ClippedSignalWarning,
    FilterTransientWarning, ModelErrorWarning, AtBoundWarning
        See :mod:`hisrig.identification.caveats`; ``AtBoundWarning`` when a mode's zeta sits on 0.

    Notes
    -----
    Model per channel c: y_c(t) = o_c + sum_k e^{-zeta_k w_k tau} (a_ck cos w_dk tau + b_ck sin w_dk tau),
    tau = t - t_start, w_dk = w_k sqrt(1 - zeta_k^2).  Residuals are weighted by 1/sigma_c (a first fit
    then reweighting by the per-channel residual RMS).  The covariance is s^2 (J^T J)^-1 with s^2 the
    reduced residual variance, multiplied by the ratio of the residual PSD in the modal band to its
    mean when that exceeds 1.5 (coloured noise, e.g. an anti-alias filter).  Intervals are
    Student t; zeta is bounded below by 0 only, and an interval that would reach below 0 is the
    likelihood-ratio interval restricted to zeta >= 0 (``ModeEstimate.zeta_interval``).  The
    default window starts at the first lobe reaching half the largest excursion (at the record
    start if the record begins on it, at the end of a hold plateau after a release).  Calibration against synthetic truth: tests/identification/test_free_decay.py.
    """
    yy, tt, fs, names = _checked_input(t, y, n_modes, channel_names, confidence)
    n_ch, n_t = yy.shape
    warn: list[str] = []
    yy, sigma0, filtered = _noise_and_lowpass(yy, fs, lowpass_hz, prefiltered)
    i0, i1 = _fit_window(yy, tt, fs, sigma0, t_start, t_end)
    n_par = 2 * n_modes + 2 * n_ch * n_modes + n_ch
    n_w = i1 - i0
    if n_w < max(3 * n_par, 30):
        raise InsufficientDataError(
            f"fit window has {n_w} samples, fewer than needed for {n_par} parameters "
            f"(at least {max(3 * n_par, 30)})")
    tw = tt[i0:i1]
    yw = yy[:, i0:i1]
    tau = tw - tw[0]
    seed = _era_seed(yw, sigma0, fs, n_modes, era_fs_hz, hankel_size, max_order, f_max_hz, warn)
    nls = _nls(tau, yw, sigma0, n_modes, seed, fs, confidence)
    noise, res_rms, ratio = _noise_and_residual(nls, tau, sigma0, filtered)
    pair = _lr_pair(names)
    modes = _mode_estimates(nls, tau, names, pair, noise, warn)
    _check_modes(modes, nls, warn)
    if ratio > 2.0:  # model error: residual well above the noise where the response is large
        emit(warn, caveats.ModelErrorWarning,
             f"residual RMS is {ratio:.3g} x the noise where the response exceeds 3 sigma: the linear "
             "modal model does not explain the decay (amplitude-dependent valve damping, clipping, "
             "more modes?); use zeta(A) (zeta_vs_amplitude) rather than one zeta")
    f_low = min(m_.f_d_hz for m_ in modes)
    periods = (tw[-1] - tw[0]) * f_low
    if periods < 2.0 or n_w < 20 * n_par:
        emit(warn, caveats.ShortRecordWarning,
             f"fit window {tw[-1] - tw[0]:.3g} s holds {periods:.2g} periods of the lowest mode and "
             f"{n_w} samples for {n_par} parameters")
    c_dom, cycles, amp_range = _cycles(tw, yw, nls.off, noise, names, warn)
    y_raw = np.asarray(y, dtype=float).reshape(n_ch, n_t)[:, i0:i1]
    for c in range(n_ch):  # clipping (on the unfiltered samples of the window)
        if _clipped(y_raw[c], float(nls.off[c]), float(noise[c]), modes[0].f_d_hz, fs):
            emit(warn, caveats.ClippedSignalWarning,
                 f"{names[c]} has flat tops at its extreme value: a clipped sensor biases damping; "
                 "start the fit after the clipped peaks (--t-start) or use another sensor")
    if filtered:
        _check_filter_transient(tt, yy[c_dom] - nls.off[c_dom], noise[c_dom], tw[0], fs, lowpass_hz, warn)
    backbones = _backbones(modes, nls, tw, yw, names, pair, noise)
    pnames = [f"f_n[{k}]" for k in range(n_modes)] + [f"zeta[{k}]" for k in range(n_modes)]
    pnames += [f"a[{names[c]},{k}]" for c in range(n_ch) for k in range(n_modes)]
    pnames += [f"b[{names[c]},{k}]" for c in range(n_ch) for k in range(n_modes)]
    pnames += [f"offset[{names[c]}]" for c in range(n_ch)]
    method = (f"ERA seed (order {seed.order}, Hankel {seed.era_shape[0]}x{seed.era_shape[1]}, "
              f"block-average x{seed.qd} to {seed.fs_d:g} Hz) + NLS (least_squares LM, bounded TRF fallback, "
              f"analytic Jacobian, {n_modes} modes x {n_ch} channels)")
    return FreeDecayFit(
        modes=tuple(modes), channel_names=names, t_start=float(tw[0]), t_end=float(tw[-1]),
        fs_hz=fs, offsets=nls.off.copy(), amplitude_range=amp_range, noise_std=noise,
        residual_rms=res_rms, residual_to_noise=ratio, covariance=nls.cov,
        parameter_names=tuple(pnames), covariance_inflation=nls.inflation, dof=int(nls.dof),
        stabilisation=seed.stabilisation, zeta_vs_amplitude=backbones, warnings=tuple(warn), method=method,
        era_order=seed.order, hankel_shape=seed.era_shape, cycles_above_10_sigma=cycles,
        filtered=filtered, _cos=nls.a[:, nls.order_idx], _sin=nls.b[:, nls.order_idx])


# ---------------------------------------------------------------- the steps of fit_free_decay


def _checked_input(t: ArrayLike, y: ArrayLike, n_modes: int, channel_names: Sequence[str] | None,
                   confidence: float) -> tuple[FloatArray, FloatArray, float, tuple[str, ...]]:
    """The response as ``(n_ch, n_t)``, the times, the sample rate [Hz] and the channel names."""
    yy = np.asarray(y, dtype=float)
    if yy.ndim == 1:
        yy = yy[None, :]
    if yy.ndim != 2 or yy.shape[1] < 8:
        raise ValueError(f"y must have shape (n_t,) or (n_ch, n_t) with n_t >= 8, got {np.shape(y)}")
    if not np.all(np.isfinite(yy)):
        raise ValueError("y contains non-finite values (NaN or inf); drop or interpolate them first")
    n_ch, n_t = yy.shape
    tt, fs = _check_time(t, n_t)
    if not isinstance(n_modes, int | np.integer) or n_modes < 1:
        raise ValueError(f"{n_modes=} must be a positive integer")
    names = tuple(channel_names) if channel_names is not None else tuple(
        f"ch{i}" for i in range(n_ch)) if n_ch > 1 else ("y",)
    if len(names) != n_ch:
        raise ValueError(f"{len(names)=} channel names given for {n_ch=} channels")
    if not 0 < confidence < 1:
        raise ValueError(f"{confidence=} must lie in (0, 1)")
    return yy, tt, fs, names


def _noise_and_lowpass(yy: FloatArray, fs: float, lowpass_hz: float | None,
                       prefiltered: bool) -> tuple[FloatArray, FloatArray, bool]:
    """Per-channel noise std (of the raw samples, scaled by the filter's band), the response after the
    optional zero-phase low-pass, and whether it counts as filtered."""
    sigma0 = np.array([max(estimate_noise_std(yy[c]), 1e-300) for c in range(yy.shape[0])])
    filtered = prefiltered
    if lowpass_hz is not None:
        if not 0 < lowpass_hz < fs / 2:
            raise ValueError(f"{lowpass_hz=} must lie in (0, fs/2 = {fs / 2:g}) Hz")
        sos = signal.butter(4, lowpass_hz, fs=fs, output="sos")
        yy = signal.sosfiltfilt(sos, yy, axis=1)
        sigma0 = sigma0 * math.sqrt(min(1.0, 2 * lowpass_hz / fs))
        filtered = True
    return yy, sigma0, filtered


def _fit_window(yy: FloatArray, tt: FloatArray, fs: float, sigma0: FloatArray, t_start: float | None,
                t_end: float | None) -> tuple[int, int]:
    """Sample range ``[i0, i1)`` of the fit window (the default start: :func:`_default_start`)."""
    n_t = yy.shape[1]
    if t_start is None:
        i0 = _default_start(yy, tt, fs, sigma0)
    else:
        if not tt[0] <= t_start < tt[-1]:
            raise ValueError(f"{t_start=} lies outside the record [{tt[0]:g}, {tt[-1]:g}] s")
        i0 = int(np.searchsorted(tt, t_start))
    if t_end is None:
        i1 = n_t
    else:
        if not tt[i0] < t_end <= tt[-1] + 0.5 / fs:
            raise ValueError(f"{t_end=} must lie after t_start and within the record")
        i1 = int(np.searchsorted(tt, t_end, side="right"))
    return i0, i1


def _default_start(yy: FloatArray, tt: FloatArray, fs: float, sigma0: FloatArray) -> int:
    """First sample of the default fit window: the peak of the first lobe that reaches half the largest
    excursion (the record start when the record begins on it), or the end of a hold plateau."""
    n_ch, n_t = yy.shape
    tail = yy[:, -max(8, n_t // 10):]
    ref = np.median(tail, axis=1)
    # an undamped decay still oscillates in the tail: its median is biased by the partial cycle
    swinging = np.ptp(tail, axis=1) > 20.0 * sigma0
    ref = np.where(swinging, 0.5 * (tail.max(axis=1) + tail.min(axis=1)), ref)
    z = np.sqrt(np.sum(((yy - ref[:, None]) / sigma0[:, None]) ** 2, axis=0))
    # the first lobe that reaches half the largest excursion (and 8 noise sigma): a lightly
    # damped or undamped decay has many peaks of (almost) equal height, and two undamped modes
    # beat, so the largest excursion may come seconds after the release
    z_top = float(np.max(z))
    top = z >= max(0.5 * z_top, min(8.0 * math.sqrt(n_ch), z_top))
    i_first = int(np.argmax(top))
    i_stop = i_first + int(np.argmin(top[i_first:])) if not top[i_first:].all() else n_t
    i_max = i_first + int(np.argmax(z[i_first:i_stop]))
    below = z < z[i_max] - 6.0 * math.sqrt(n_ch)
    k = 5
    run = np.convolve(below[i_max:].astype(int), np.ones(k, dtype=int), "valid")
    hit = np.flatnonzero(run == k)
    plateau = int(hit[0]) if hit.size else 0
    # a short "plateau" is the rounded top of a peak (release from rest, first peak after a
    # pulse): the free decay starts at the peak.  A long one is a hold: start at its end.
    # the rounded top of a peak stays within 6 sigma of its maximum for about
    # acos(1 - 6 sqrt(n_ch)/z_max)/w each side: wide for a slow, clean, lightly damped decay
    c_dom = int(np.argmax(np.ptp(yy, axis=1) / sigma0))
    f_dom = max(_dominant_frequency(yy[c_dom], fs), 1.0 / (tt[-1] - tt[0]))
    half_top = fs * math.acos(max(-1.0, 1.0 - 6.0 * math.sqrt(n_ch) / max(float(z[i_max]), 1e-300)))
    half_top /= 2 * math.pi * f_dom
    i0 = i_max if plateau <= max(10, round(0.05 * fs), 2 * half_top) else i_max + plateau - 1
    # a record that begins on the top of the largest lobe (release from rest at the first
    # sample): the noisy argmax lands a few samples late, and every sample dropped at the start
    # costs ~3 % in the f2 variance of the S2 scenario (Cramér-Rao bound, bounds.py); fit from t[0]
    if i0 == i_max and i_first == 0:
        i0 = 0
    return i0


@dataclass(frozen=True, slots=True)
class _Seed:
    """The ERA seed of the fit: seed poles, the admissible frequency limit and what the report cites."""

    s: ComplexArray
    """Seed poles [rad/s], one per mode."""
    f_max: float
    """Highest admissible natural frequency [Hz]."""
    order: int
    """Model order the seed poles come from."""
    stabilisation: tuple[StabilisationRow, ...]
    era_shape: tuple[int, int]
    qd: int
    """Block-averaging factor of the realisation."""
    fs_d: float
    """Rate of the block averages [Hz]."""


def _era_seed(yw: FloatArray, sigma0: FloatArray, fs: float, n_modes: int, era_fs_hz: float, hankel_size: int,
              max_order: int | None, f_max_hz: float | None, warn: list[str]) -> _Seed:
    """Seed poles from an ERA on block averages of the window, and the stabilisation table; spreads the
    found frequencies (with a ModesMergedWarning) when fewer oscillatory poles than modes are found."""
    n_ch, n_w = yw.shape
    qd = max(1, round(fs / era_fs_hz))
    nd = n_w // qd
    yd = (yw[:, : nd * qd] / sigma0[:, None]).reshape(n_ch, nd, qd).mean(axis=2)
    fs_d = fs / qd
    f_max = 0.45 * fs_d if f_max_hz is None else float(f_max_hz)
    if not 0 < f_max < fs / 2:
        raise ValueError(f"{f_max_hz=} must lie in (0, fs/2)")
    order_max = max_order if max_order is not None else 2 * n_modes + 10
    m = min(hankel_size, (nd - 1) // 2)
    if m * n_ch < order_max + 2 or m < order_max + 2:
        raise InsufficientDataError(
            f"record too short for an ERA of order {order_max}: {nd} samples at {fs_d:g} Hz")
    era = _Era(yd, fs_d, m, m, order_max)
    orders = list(range(2, order_max + 1, 2))
    stab = _stabilisation(era, orders, f_max)
    seed_order = 2 * n_modes + 2
    seeds = era.poles(seed_order, f_max)
    if seeds.s.size < n_modes:
        for o in range(seed_order + 2, order_max + 1, 2):
            cand = era.poles(o, f_max)
            if cand.s.size >= n_modes:
                seeds, seed_order = cand, o
                break
    if seeds.s.size >= n_modes:
        pick = np.sort(np.argsort(seeds.energy)[::-1][:n_modes])
        s_seed = seeds.s[pick]
    else:
        if seeds.s.size == 0:
            f_guess = np.array([_dominant_frequency(yw[int(np.argmax(np.ptp(yw, axis=1)))], fs)])
            z_guess = np.array([0.1])
        else:
            f_guess, z_guess = _zeta_fn(seeds.s)
        base_f = np.resize(f_guess, n_modes)
        spread = 1.0 + 0.15 * (np.arange(n_modes) - (n_modes - 1) / 2)
        fn_s = np.sort(base_f * spread)
        zs = np.resize(z_guess, n_modes)
        wn = 2 * math.pi * fn_s
        s_seed = -zs * wn + 1j * wn * np.sqrt(1 - zs**2)
        emit(warn, caveats.ModesMergedWarning,
             f"the realisation found {seeds.s.size} oscillatory pole(s) for {n_modes} requested modes; "
             "the extra modes were seeded by spreading the found frequencies")
    return _Seed(s_seed, f_max, seed_order, stab, era.shape, qd, fs_d)


@dataclass(frozen=True, slots=True)
class _NlsFit:
    """The nonlinear least-squares fit of the window: parameters, covariance and residual."""

    p: FloatArray
    cov: FloatArray
    """Parameter covariance, inflated for coloured residuals."""
    inflation: float
    dof: int
    resid: FloatArray
    """Model minus data, shape (n_ch, n_w)."""
    fn: FloatArray
    zeta: FloatArray
    a: FloatArray
    b: FloatArray
    off: FloatArray
    zeta_free: FloatArray
    """zeta, or at the bound 0 the unconstrained optimum one Gauss-Newton step away."""
    order_idx: np.ndarray
    """Modes in order of frequency."""
    tq: float
    """Student t quantile of the requested confidence."""


def _nls(tau: FloatArray, yw: FloatArray, sigma0: FloatArray, n_modes: int, seed: _Seed, fs: float,
         confidence: float) -> _NlsFit:
    """Damped modes fitted from the seed (reweighted by the per-channel residual RMS when there are
    several channels), with the covariance s^2 (J^T J)^-1 times the coloured-noise factor."""
    n_ch, n_w = yw.shape
    fn_seed, z_seed = _zeta_fn(seed.s)
    model = DampedModesModel(tau, yw, 1.0 / sigma0, n_modes)
    p0 = model.linear_seed(fn_seed, z_seed)
    res = fit_damped_modes(model, p0, seed.f_max)
    if n_ch > 1:
        r = res.fun.reshape(n_ch, n_w) / model.w[:, None]
        rms = np.sqrt(np.mean(r**2, axis=1))
        model = DampedModesModel(tau, yw, 1.0 / np.maximum(rms, 1e-300), n_modes)
        res = fit_damped_modes(model, res.x, seed.f_max)
    if not res.success and res.status <= 0:
        raise FitDidNotConvergeError(f"free-decay NLS did not converge: {res.message}")
    p = res.x
    jac = model.jacobian(p)
    dof = n_ch * n_w - model.n_par
    s2 = float(np.sum(res.fun**2)) / dof
    jtj = jac.T @ jac
    try:
        cov = np.linalg.inv(jtj) * s2
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(jtj) * s2
    resid = (model.predict(p) - yw)
    fn, zeta, a, b, off = model.unpack(p)
    inflation = _colour_factor(resid, fs, fn, zeta)
    cov = cov * inflation
    # where zeta sits on its bound 0, the unconstrained optimum (one Gauss-Newton step from the
    # solution, < 0 when the data favour a slightly growing mode) anchors the bounded interval
    step = np.linalg.lstsq(jac, -res.fun, rcond=None)[0]
    zeta_free = np.where(zeta <= 1e-9, zeta + step[n_modes:2 * n_modes], zeta)
    order_idx = np.argsort(fn)
    tq = float(stats.t.ppf(0.5 + confidence / 2, max(dof, 1)))
    return _NlsFit(p, cov, inflation, dof, resid, fn, zeta, a, b, off, zeta_free, order_idx, tq)


def _noise_and_residual(nls: _NlsFit, tau: FloatArray, sigma0: FloatArray,
                        filtered: bool) -> tuple[FloatArray, FloatArray, float]:
    """Per-channel noise std (from the residual where the fitted response has decayed, else the raw
    estimate), the residual RMS where the response exceeds 3 noise sigma, and their largest ratio."""
    n_ch, n_w = nls.resid.shape
    env = np.zeros((n_ch, n_w))
    wn_all = 2 * math.pi * nls.fn
    for k in range(nls.fn.size):
        env += np.hypot(nls.a[:, k], nls.b[:, k])[:, None] * np.exp(-nls.zeta[k] * wn_all[k] * tau)[None, :]
    noise = np.empty(n_ch)
    res_rms = np.empty(n_ch)
    for c in range(n_ch):
        rc = nls.resid[c]
        tail = env[c] < 0.5 * sigma0[c]
        if tail.sum() >= max(50, n_w // 10):
            noise[c] = float(np.sqrt(np.mean(rc[tail] ** 2)))
        else:
            noise[c] = sigma0[c] if not filtered else float(np.sqrt(np.mean(rc**2)))
        active = env[c] >= 3 * noise[c]
        res_rms[c] = float(np.sqrt(np.mean(rc[active] ** 2))) if active.any() else float(
            np.sqrt(np.mean(rc**2)))
    return noise, res_rms, float(np.max(res_rms / np.maximum(noise, 1e-300)))


def _mode_estimates(nls: _NlsFit, tau: FloatArray, names: tuple[str, ...], pair: tuple[int, int] | None,
                    noise: FloatArray, warn: list[str]) -> list[ModeEstimate]:
    """The modes in order of frequency, named (bounce/roll from a left/right pair), with intervals
    honest at the bound zeta >= 0 (an AtBoundWarning per mode on it)."""
    n_modes = nls.fn.size
    cov, fn, zeta, a, b = nls.cov, nls.fn, nls.zeta, nls.a, nls.b
    wn_all = 2 * math.pi * fn
    modes_tmp: list[dict[str, object]] = []
    for rank, k in enumerate(nls.order_idx):
        i_f, i_z = int(k), n_modes + int(k)
        sd_f = math.sqrt(max(cov[i_f, i_f], 0.0))
        sd_z = math.sqrt(max(cov[i_z, i_z], 0.0))
        amps = a[:, k] - 1j * b[:, k]
        ch_best = int(np.argmax(np.abs(amps) / np.maximum(noise, 1e-300)))
        a0 = float(np.abs(amps[ch_best]))
        decay = zeta[k] * wn_all[k]
        floor = 3.0 * noise[ch_best]
        a_end = a0 * math.exp(-decay * tau[-1])
        lo = max(a_end, min(floor, a0))
        phase_lr = None
        if pair is not None:
            phase_lr = float(np.degrees(np.angle(amps[pair[1]] * np.conj(amps[pair[0]]))))
        modes_tmp.append({"rank": rank, "f": float(fn[k]), "z": float(zeta[k]), "sd_f": sd_f, "sd_z": sd_z,
                          "amps": amps, "rng": (lo, a0), "ch": names[ch_best], "phase": phase_lr,
                          "z_free": float(nls.zeta_free[k]),
                          "a_ref": _reference_amplitude(tau, a0, decay)})
    labels = [f"mode{i + 1}" for i in range(n_modes)]
    if pair is not None:
        cosines = [math.cos(math.radians(float(d["phase"]))) for d in modes_tmp]  # type: ignore[arg-type]
        i_b = int(np.argmax(cosines))
        i_r = int(np.argmin(cosines))
        if cosines[i_b] > 0.5:
            labels[i_b] = "bounce"
        if cosines[i_r] < -0.5 and labels[i_r] == f"mode{i_r + 1}":  # a lone anti-phase mode is roll too
            labels[i_r] = "roll"
    tq = nls.tq
    modes: list[ModeEstimate] = []
    for d, lab in zip(modes_tmp, labels, strict=True):
        f, zz, sd_f, sd_z = float(d["f"]), float(d["z"]), float(d["sd_f"]), float(d["sd_z"])  # type: ignore[arg-type]
        fd = f * math.sqrt(max(0.0, 1 - zz**2))
        z_free = float(d["z_free"])  # type: ignore[arg-type]
        at_bound = z_free <= 0.0
        if at_bound:
            zz = 0.0          # trf keeps iterates strictly feasible (~1e-25): report the bound itself
        z_ci, z_method = _zeta_interval(zz, z_free, sd_z, tq)
        if at_bound:
            emit(warn, caveats.AtBoundWarning,
                 f"{lab} ({f:.4g} Hz): zeta is at its lower bound 0 (unconstrained optimum {z_free:.3g}, "
                 f"std {sd_z:.2g}): the data are consistent with an undamped mode; the interval is the "
                 f"bounded profile-likelihood one, [0, {z_ci[1]:.3g}]")
        modes.append(ModeEstimate(
            name=lab, f_n_hz=f, f_d_hz=fd, zeta=zz, f_n_std=sd_f, zeta_std=sd_z,
            f_n_ci95=(f - tq * sd_f, f + tq * sd_f), zeta_ci95=z_ci,
            amplitudes=np.asarray(d["amps"], dtype=complex), amplitude_range=d["rng"],  # type: ignore[arg-type]
            amplitude_channel=str(d["ch"]), phase_lr_deg=d["phase"],  # type: ignore[arg-type]
            at_bound=at_bound, zeta_unconstrained=z_free, zeta_interval=z_method,
            amplitude_ref=float(d["a_ref"])))  # type: ignore[arg-type]
    return modes


def _check_modes(modes: list[ModeEstimate], nls: _NlsFit, warn: list[str]) -> None:
    """ModesMergedWarning for two modes on one pole (or correlated beyond 0.99) and for a mode whose
    amplitudes are not significant (Wald statistic of its cosine and sine amplitudes <= 100)."""
    n_modes = len(modes)
    n_ch = nls.off.size
    cov, order_idx = nls.cov, nls.order_idx
    for i in range(n_modes):
        for j in range(i + 1, n_modes):
            mi, mj = modes[i], modes[j]
            close = abs(mi.pole - mj.pole) < 0.02 * abs(mi.pole)
            ci, cj = int(order_idx[i]), int(order_idx[j])
            corr = cov[ci, cj] / math.sqrt(max(cov[ci, ci] * cov[cj, cj], 1e-300))
            if close or abs(corr) > 0.99:
                emit(warn, caveats.ModesMergedWarning,
                     f"modes {mi.name} ({mi.f_n_hz:.4g} Hz) and {mj.name} ({mj.f_n_hz:.4g} Hz) "
                     f"map to one pole (|corr(f)| = {abs(corr):.3f}); fit fewer modes or use "
                     "both body channels")
    for rank, k in enumerate(order_idx):
        idx = [2 * n_modes + c * n_modes + int(k) for c in range(n_ch)]
        idx += [2 * n_modes + n_ch * n_modes + c * n_modes + int(k) for c in range(n_ch)]
        sub = cov[np.ix_(idx, idx)]
        vec = nls.p[idx]
        try:
            chi2 = float(vec @ np.linalg.solve(sub, vec))
        except np.linalg.LinAlgError:
            chi2 = float(vec @ np.linalg.pinv(sub) @ vec)
        if not chi2 > 100.0:
            emit(warn, caveats.ModesMergedWarning,
                 f"{modes[rank].name} ({modes[rank].f_n_hz:.4g} Hz, zeta {modes[rank].zeta:.3g}) is not "
                 f"significant (amplitude {math.sqrt(max(chi2, 0.0)):.3g} standard errors): the data hold "
                 "fewer modes than requested, or two modes merged into one pole")


def _cycles(tw: FloatArray, yw: FloatArray, off: FloatArray, noise: FloatArray, names: tuple[str, ...],
            warn: list[str]) -> tuple[int, float, tuple[float, float]]:
    """The channel with the largest normalised excursion, its cycles above 10 noise sigma (a
    FewCyclesWarning below 3) and the range of extrema above 3 sigma over all channels."""
    c_dom = int(np.argmax(np.max(np.abs(yw - off[:, None]), axis=1) / noise))
    _, ax = _extrema(tw, yw[c_dom] - off[c_dom], 3.0 * noise[c_dom])
    cycles = 0.5 * float(np.sum(ax > 10.0 * noise[c_dom]))
    if cycles < 3.0:
        emit(warn, caveats.FewCyclesWarning,
             f"only {cycles:g} cycles above 10 noise sigma on {names[c_dom]}: damping rests on few "
             "cycles; a larger release or a less noisy sensor helps")
    all_ext = []
    for c in range(yw.shape[0]):
        _, axc = _extrema(tw, yw[c] - off[c], 3.0 * noise[c])
        all_ext.extend(axc[axc > 3.0 * noise[c]].tolist())
    amp_range = (float(min(all_ext)), float(max(all_ext))) if all_ext else (math.nan, math.nan)
    return c_dom, cycles, amp_range


def _check_filter_transient(tt: FloatArray, y0: FloatArray, noise: float, t0: float, fs: float,
                            lowpass_hz: float | None, warn: list[str]) -> None:
    """FilterTransientWarning when the window (from ``t0`` [s]) starts at or before the first extremum
    of the filtered record ``y0`` (offset removed), or within two periods of the low-pass."""
    tx_all, _ = _extrema(tt, y0, 3.0 * noise)
    settle = 2.0 / lowpass_hz if lowpass_hz is not None else 0.0
    first = float(tx_all[0]) if tx_all.size else tt[0]
    if t0 <= max(first, tt[0] + settle) + 0.5 / fs:
        emit(warn, caveats.FilterTransientWarning,
             f"the fit window starts at {t0:.4g} s, at or before the first extremum after "
             "filtering (start-up transient); start later (t_start) or fit the unfiltered data")


def _backbones(modes: list[ModeEstimate], nls: _NlsFit, tw: FloatArray, yw: FloatArray, names: tuple[str, ...],
               pair: tuple[int, int] | None, noise: FloatArray) -> dict[str, AmplitudeDamping]:
    """zeta(A) per mode from the half-cycle decrements of a modally filtered channel (the other modes'
    fitted response removed; bounce and roll from the half sum and difference of the pair)."""
    n_ch = yw.shape[0]
    n_modes = len(modes)
    tau = tw - tw[0]
    a, b = nls.a, nls.b
    backbones: dict[str, AmplitudeDamping] = {}
    for rank, k in enumerate(nls.order_idx):
        mode = modes[rank]
        others = [int(j) for j in range(n_modes) if j != k]
        if pair is not None and mode.name in ("bounce", "roll"):
            il, ir = pair
            sgn = 1.0 if mode.name == "bounce" else -1.0
            comb = np.zeros(n_ch)
            comb[il], comb[ir] = 0.5, 0.5 * sgn
            label = mode.name
        else:
            comb = np.zeros(n_ch)
            comb[int(np.argmax(np.abs(a[:, k] - 1j * b[:, k]) / noise))] = 1.0
            label = f"{mode.name}@{names[int(np.argmax(comb))]}"
        other = _partial(tau, a, b, nls.fn, nls.zeta, others)
        yc = comb @ (yw - nls.off[:, None] - other)
        sig_c = float(math.sqrt(np.sum((comb * noise) ** 2)))
        backbones[mode.name] = half_cycle_damping(tw, yc, noise_std=sig_c, channel=label)
    return backbones


def _zeta_interval(zeta: float, zeta_free: float, sd: float, q: float) -> tuple[tuple[float, float], str]:
    """Interval of zeta, honest at the bound zeta >= 0 (see ModeEstimate.zeta_interval)."""
    if zeta - q * sd >= 0.0:
        return (zeta - q * sd, zeta + q * sd), "student_t"
    z = zeta_free
    if z >= 0.0:
        return (max(0.0, z - q * sd), z + q * sd), "profile_bounded"
    return (0.0, z + math.sqrt((q * sd) ** 2 + z * z)), "profile_bounded"


def _reference_amplitude(tau: FloatArray, a0: float, decay: float) -> float:
    """The envelope amplitude that a linear fit's single zeta represents on an amplitude-dependent decay.

    With the amplitude free, the decay-rate estimate is a weighted regression of ln A(tau) on tau
    with weights W = A(tau)^2 (the information per sample), whose slope is the average of the
    local decay rate with the kernel K(tau) = int_tau^T W(s) (s - s_bar) ds >= 0 (s_bar the
    W-weighted mean time).  A_ref = int K A / int K: (4/9) A(0) for a fully decayed record, A(0)
    for an undamped one.  For zeta(A) linear in A, zeta_fit = zeta(A_ref).
    """
    env = a0 * np.exp(-decay * tau)
    w = env**2
    if not np.sum(w) > 0 or tau.size < 3:
        return float(a0)
    s_bar = float(np.sum(w * tau) / np.sum(w))
    kern = np.cumsum((w * (tau - s_bar))[::-1])[::-1]
    kern = np.maximum(kern, 0.0)
    if not np.sum(kern) > 0:
        return float(a0)
    return float(np.sum(kern * env) / np.sum(kern))


def _partial(tau: FloatArray, a: FloatArray, b: FloatArray, fn: FloatArray, zeta: FloatArray,
             idx: Sequence[int]) -> FloatArray:
    out = np.zeros((a.shape[0], tau.size))
    for k in idx:
        wn = 2 * math.pi * fn[k]
        wd = wn * math.sqrt(max(0.0, 1 - zeta[k] ** 2))
        e = np.exp(-zeta[k] * wn * tau)
        out += e * (a[:, k, None] * np.cos(wd * tau) + b[:, k, None] * np.sin(wd * tau))
    return out


def _colour_factor(resid: FloatArray, fs: float, fn: FloatArray, zeta: FloatArray) -> float:
    """Variance factor for coloured residuals: residual PSD in the modal band over its mean PSD.

    The white-noise covariance s^2 (J^T J)^-1 assumes a flat noise spectrum; the information of a
    mode comes from the band around its frequency, so noise concentrated there (e.g. low-pass
    filtered sensor noise) inflates the variance by S(f_mode)/mean(S).  Applied only when the ratio
    exceeds 1.5 (a white residual stays at 1); never below 1.
    """
    n = resid.shape[1]
    nper = int(min(256, max(16, n // 4)))
    f, pxx = signal.welch(resid, fs=fs, nperseg=nper, axis=1)
    band = np.zeros(f.size, dtype=bool)
    df = fs / nper
    for fk, zk in zip(fn, zeta, strict=True):
        half = max(2.0 * zk * fk, df)
        band |= (f >= fk - half) & (f <= fk + half)
    if not band.any():
        return 1.0
    ratio = float(np.mean(np.mean(pxx[:, band], axis=1) / np.maximum(np.mean(pxx[:, 1:], axis=1), 1e-300)))
    return ratio if ratio > 1.5 else 1.0


def _dominant_frequency(y: FloatArray, fs: float) -> float:
    spec = np.abs(np.fft.rfft(y - y.mean(), n=4 * y.size))
    f = np.fft.rfftfreq(4 * y.size, 1 / fs)
    return float(f[1 + int(np.argmax(spec[1:]))])
