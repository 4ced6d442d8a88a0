"""A small, robust least-squares fit of damped sinusoids to free responses.

Model, for each signal j sharing the poles s_k = −σ_k ± jω_k::

    y_j(t) = c_j + Σ_k e^{−σ_k t} (a_jk cos ω_k t + b_jk sin ω_k t)

Variable projection: the amplitudes and offsets enter linearly and are solved by linear least
squares for every trial of the poles; the poles are found by ``scipy.optimize.least_squares``
(trust-region reflective, bounded σ >= 0, ω > 0).  Standard errors come from the Jacobian at the
solution.  This is the simulator's own tool for ``hisrig sim compare``; the identification
toolbox (:mod:`hisrig.identification`) provides the full one for recordings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from hisrig._typing import FloatArray


@dataclass(frozen=True, slots=True)
class DampedMode:
    """One fitted pole pair.

    Attributes
    ----------
    f_n_hz : float
        Undamped natural frequency |s|/(2π) [Hz].
    f_d_hz : float
        Damped frequency ω/(2π) [Hz].
    zeta : float
        Damping ratio σ/|s| [-].
    f_n_std, zeta_std : float
        One-standard-deviation uncertainties from the fit Jacobian.
    amplitude : float
        Largest initial amplitude over the signals (same unit as the signal).
    """

    f_n_hz: float
    f_d_hz: float
    zeta: float
    f_n_std: float
    zeta_std: float
    amplitude: float


@dataclass(frozen=True, slots=True)
class DampedFit:
    """Result of :func:`fit_damped_sinusoids`: modes in the order of the guesses."""

    modes: tuple[DampedMode, ...]
    rms_residual: float
    fit_percent: float


def _basis(t: FloatArray, theta: FloatArray, n_modes: int) -> FloatArray:
    cols = [np.ones_like(t)]
    for k in range(n_modes):
        sig, om = theta[2 * k], theta[2 * k + 1]
        e = np.exp(-sig * t)
        cols.append(e * np.cos(om * t))
        cols.append(e * np.sin(om * t))
    return np.column_stack(cols)


def fit_damped_sinusoids(
    t: FloatArray,
    y: FloatArray,
    guesses: Sequence[tuple[float, float]],
) -> DampedFit:
    """Fit damped sinusoids with shared poles to one or more free-response signals.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Time from the start of the free response [s].
    y : ndarray, shape (n,) or (n, n_signals)
        Signals.
    guesses : sequence of (f_n_hz, zeta)
        Initial pole guesses, one per mode.

    Returns
    -------
    DampedFit

    Raises
    ------
    ValueError
        For mismatched shapes or no guesses.
    """
    t = np.asarray(t, dtype=float)
    y2 = np.asarray(y, dtype=float)
    if y2.ndim == 1:
        y2 = y2[:, None]
    if y2.shape[0] != t.size or t.size < 8:
        raise ValueError(f"{t.shape=} and {y2.shape=} must agree and hold >= 8 samples")
    if not guesses:
        raise ValueError(f"{guesses=} must name at least one mode")
    n_modes = len(guesses)
    t0 = t - t[0]
    scale = np.maximum(np.std(y2, axis=0), 1e-300)
    ys = y2 / scale

    theta0 = []
    for f, z in guesses:
        w = 2 * math.pi * f
        z = min(max(z, 1e-4), 0.95)
        theta0 += [z * w, w * math.sqrt(1 - z * z)]
    theta0_arr = np.array(theta0)

    def residual(theta: FloatArray) -> FloatArray:
        a = _basis(t0, theta, n_modes)
        coef, *_ = np.linalg.lstsq(a, ys, rcond=None)
        return np.asarray((ys - a @ coef).ravel(order="F"))

    lower = np.tile([0.0, 1e-3], n_modes)
    upper = np.tile([np.inf, np.inf], n_modes)
    sol = scipy.optimize.least_squares(
        residual, theta0_arr, bounds=(lower, upper), x_scale="jac", xtol=1e-12, ftol=1e-12, max_nfev=2000
    )
    theta = sol.x
    res = sol.fun
    dof = max(res.size - theta.size - (1 + 2 * n_modes) * ys.shape[1], 1)
    s2 = float(res @ res) / dof
    try:
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
    except np.linalg.LinAlgError:  # pragma: no cover
        cov = np.full((theta.size, theta.size), np.nan)
    a = _basis(t0, theta, n_modes)
    coef, *_ = np.linalg.lstsq(a, ys, rcond=None)
    modes = []
    for k in range(n_modes):
        sig, om = theta[2 * k], theta[2 * k + 1]
        mag = math.hypot(sig, om)
        # gradients of f_n and zeta with respect to (sigma, omega)
        g_f = np.array([sig, om]) / (mag * 2 * math.pi)
        g_z = np.array([om * om, -sig * om]) / mag**3
        c = cov[2 * k : 2 * k + 2, 2 * k : 2 * k + 2]
        amp = float(np.max(np.hypot(coef[1 + 2 * k], coef[2 + 2 * k]) * scale))
        modes.append(
            DampedMode(
                f_n_hz=mag / (2 * math.pi),
                f_d_hz=om / (2 * math.pi),
                zeta=sig / mag,
                f_n_std=float(math.sqrt(max(g_f @ c @ g_f, 0.0))),
                zeta_std=float(math.sqrt(max(g_z @ c @ g_z, 0.0))),
                amplitude=amp,
            )
        )
    resid_full = (res.reshape(ys.shape, order="F")) * scale
    rms = float(np.sqrt(np.mean(resid_full**2)))
    ref = np.linalg.norm(y2 - y2.mean(axis=0))
    fit = 100.0 * (1.0 - np.linalg.norm(resid_full) / ref) if ref > 0 else 0.0
    return DampedFit(tuple(modes), rms, float(fit))
