"""Damped sinusoids with common poles: the one model and least-squares fit behind every modal fit.

:class:`DampedModesModel` (several channels, shared poles, per-channel weights) with its analytic
Jacobian, fitted by :func:`fit_damped_modes` (Levenberg-Marquardt, then bounded trust region
where LM leaves the physical region).  :func:`~hisrig.identification.free_decay.fit_free_decay`
builds on it for recordings (seeds, windows, noise model, intervals);
:func:`fit_damped_sinusoids` is the plain fit from given pole guesses (the simulator's step
comparison, the truth's one-DOF surrogate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from hisrig._typing import FloatArray

__all__ = ["MAX_ZETA", "MIN_ZETA", "DampedFit", "DampedMode", "DampedModesModel", "fit_damped_modes",
           "fit_damped_sinusoids"]

MAX_ZETA = 0.99
"""Largest damping ratio a fit admits."""
MIN_ZETA = 0.0
"""Smallest damping ratio a fit admits: an undamped mode is a valid truth (rig without hydraulics)."""


class DampedModesModel:
    """Sum of damped modes with common poles on several channels, weighted per channel.

    ``y_c(tau) = off_c + sum_k exp(-zeta_k w_k tau) (a_ck cos w_dk tau + b_ck sin w_dk tau)``
    with ``w_k = 2 pi f_n,k`` and ``w_dk = w_k sqrt(1 - zeta_k^2)``; the parameter vector is
    ``[f_n (n), zeta (n), a (n_ch x n), b (n_ch x n), off (n_ch)]``.

    Parameters
    ----------
    tau : FloatArray
        Time from the start of the fitted record [s], shape (n_t,).
    y : FloatArray
        Signals, shape (n_ch, n_t).
    w : FloatArray
        Weight per channel (1 / noise standard deviation), shape (n_ch,).
    n_modes : int
        Number of modes.
    """

    def __init__(self, tau: FloatArray, y: FloatArray, w: FloatArray, n_modes: int) -> None:
        self.tau = tau
        self.y = y
        self.w = w  # 1/sigma per channel
        self.n = n_modes
        self.n_ch = y.shape[0]

    @property
    def n_par(self) -> int:
        """Number of parameters."""
        return 2 * self.n + 2 * self.n_ch * self.n + self.n_ch

    def unpack(self, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(f_n, zeta, a, b, off)`` of a parameter vector."""
        n, nc = self.n, self.n_ch
        fn = p[:n]
        z = p[n:2 * n]
        a = p[2 * n:2 * n + nc * n].reshape(nc, n)
        b = p[2 * n + nc * n:2 * n + 2 * nc * n].reshape(nc, n)
        off = p[2 * n + 2 * nc * n:]
        return fn, z, a, b, off

    def _basis(self, fn: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        wn = 2 * math.pi * fn
        sig = z * wn
        wd = wn * np.sqrt(np.maximum(1 - z**2, 1e-12))
        e = np.exp(np.minimum(-np.outer(sig, self.tau), 700.0))   # LM may try zeta < 0
        ph = np.outer(wd, self.tau)
        return e * np.cos(ph), e * np.sin(ph), sig, wd

    def predict(self, p: FloatArray) -> FloatArray:
        """The model's signals, shape (n_ch, n_t)."""
        fn, z, a, b, off = self.unpack(p)
        ec, es, _, _ = self._basis(fn, z)
        return off[:, None] + a @ ec + b @ es

    def residual(self, p: FloatArray) -> FloatArray:
        """Weighted residuals, flattened channel by channel."""
        return ((self.predict(p) - self.y) * self.w[:, None]).ravel()

    def jacobian(self, p: FloatArray) -> FloatArray:
        """Analytic Jacobian of :meth:`residual`, shape (n_ch n_t, n_par)."""
        fn, z, a, b, _ = self.unpack(p)
        n, nc, nt = self.n, self.n_ch, self.tau.size
        ec, es, _, wd = self._basis(fn, z)
        wn = 2 * math.pi * fn
        sq = np.sqrt(np.maximum(1 - z**2, 1e-12))
        jac = np.zeros((nc, nt, self.n_par))
        tau = self.tau
        for k in range(n):
            yk = a[:, k, None] * ec[k] + b[:, k, None] * es[k]            # (nc, nt)
            dy_dsig = -tau * yk
            dy_dwd = tau * (-a[:, k, None] * es[k] + b[:, k, None] * ec[k])
            jac[:, :, k] = dy_dsig * (2 * math.pi * z[k]) + dy_dwd * (2 * math.pi * sq[k])
            jac[:, :, n + k] = dy_dsig * wn[k] + dy_dwd * (-wn[k] * z[k] / sq[k])
            for c in range(nc):
                jac[c, :, 2 * n + c * n + k] = ec[k]
                jac[c, :, 2 * n + nc * n + c * n + k] = es[k]
        for c in range(nc):
            jac[c, :, 2 * n + 2 * nc * n + c] = 1.0
        _ = wd
        return (jac * self.w[:, None, None]).reshape(nc * nt, self.n_par)

    def linear_seed(self, fn: FloatArray, z: FloatArray) -> FloatArray:
        """Least-squares amplitudes and offsets for given poles."""
        ec, es, _, _ = self._basis(fn, z)
        basis = np.vstack([ec, es, np.ones((1, self.tau.size))]).T
        coef, *_ = np.linalg.lstsq(basis, self.y.T, rcond=None)
        a = coef[: self.n].T
        b = coef[self.n: 2 * self.n].T
        off = coef[2 * self.n]
        return np.concatenate([fn, z, a.ravel(), b.ravel(), off])


def fit_damped_modes(model: DampedModesModel, p0: FloatArray, f_max: float) -> optimize.OptimizeResult:
    """Least squares of a :class:`DampedModesModel` from ``p0``, ``f_n`` below ``f_max`` [Hz].

    Returns the ``scipy.optimize.least_squares`` result (``x`` the parameters, ``fun`` the
    weighted residuals).
    """
    n = model.n
    lo = np.full(model.n_par, -np.inf)
    hi = np.full(model.n_par, np.inf)
    lo[:n], hi[:n] = 1e-6, f_max
    lo[n:2 * n], hi[n:2 * n] = MIN_ZETA, MAX_ZETA
    p0 = p0.copy()
    p0[:n] = np.clip(p0[:n], 2e-6, f_max * (1 - 1e-9))
    p0[n:2 * n] = np.clip(p0[n:2 * n], 1e-6, 0.98)
    # Levenberg-Marquardt (MINPACK) first: fast and robust from ERA seeds; the bounded trf solver
    # only when LM leaves the physical region (zeta outside [0, 1) or f_n outside the band).  An
    # undamped truth puts the unconstrained optimum at zeta < 0 half of the time: trf then starts
    # from the LM solution with zeta on its bound 0.
    res = optimize.least_squares(model.residual, p0, jac=model.jacobian, method="lm",
                                 x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-10, max_nfev=400)
    f_ok = bool(np.all((res.x[:n] > lo[:n]) & (res.x[:n] < hi[:n])))
    ok = f_ok and np.all((res.x[n:2 * n] >= lo[n:2 * n]) & (res.x[n:2 * n] < hi[n:2 * n]))
    if ok and res.status > 0:
        return res
    start = p0
    if f_ok and res.status > 0 and np.all(np.isfinite(res.x)) and np.all(res.x[n:2 * n] > -0.05):
        start = res.x.copy()
        start[n:2 * n] = np.clip(start[n:2 * n], 0.0, 0.98)
    return optimize.least_squares(model.residual, start, jac=model.jacobian, bounds=(lo, hi),
                                  method="trf", x_scale="jac", xtol=1e-12, ftol=1e-12,
                                  gtol=1e-10, max_nfev=400)


@dataclass(frozen=True, slots=True)
class DampedMode:
    """One fitted pole pair.

    Attributes
    ----------
    f_n_hz : float
        Undamped natural frequency [Hz].
    f_d_hz : float
        Damped frequency [Hz].
    zeta : float
        Damping ratio [-].
    f_n_std, zeta_std : float
        One-standard-deviation uncertainties from the fit Jacobian [Hz], [-].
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
    """Result of :func:`fit_damped_sinusoids`: modes in the order of the guesses.

    Attributes
    ----------
    modes : tuple of DampedMode
    rms_residual : float
        RMS of the residuals over all signals (signal unit).
    fit_percent : float
        ``100 (1 - |residual| / |y - mean(y)|)`` [%].
    """

    modes: tuple[DampedMode, ...]
    rms_residual: float
    fit_percent: float


def fit_damped_sinusoids(
    t: FloatArray,
    y: FloatArray,
    guesses: Sequence[tuple[float, float]],
) -> DampedFit:
    """Fit damped sinusoids with shared poles to one or more free-response signals.

    Each signal is scaled by its standard deviation; the amplitudes and offsets are seeded by
    linear least squares at the guessed poles and everything is refined by :func:`fit_damped_modes`.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times of the free response [s].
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
    scale = np.maximum(np.std(y2, axis=0), 1e-300)
    model = DampedModesModel(t - t[0], (y2 / scale).T, np.ones(y2.shape[1]), n_modes)
    fn0 = np.array([float(f) for f, _ in guesses])
    z0 = np.array([min(max(float(z), 1e-4), 0.95) for _, z in guesses])
    res = fit_damped_modes(model, model.linear_seed(fn0, z0), math.inf)
    p = res.x
    dof = max(res.fun.size - model.n_par, 1)
    jac = model.jacobian(p)
    cov = np.linalg.pinv(jac.T @ jac) * (float(res.fun @ res.fun) / dof)
    fn, zeta, a, b, _off = model.unpack(p)
    modes = []
    for k in range(n_modes):
        amp = float(np.max(np.hypot(a[:, k], b[:, k]) * scale))
        modes.append(DampedMode(
            f_n_hz=float(fn[k]), f_d_hz=float(fn[k] * math.sqrt(max(1.0 - zeta[k] ** 2, 0.0))), zeta=float(zeta[k]),
            f_n_std=float(math.sqrt(max(cov[k, k], 0.0))),
            zeta_std=float(math.sqrt(max(cov[n_modes + k, n_modes + k], 0.0))), amplitude=amp))
    resid = (model.predict(p) - model.y).T * scale
    rms = float(np.sqrt(np.mean(resid**2)))
    ref = np.linalg.norm(y2 - y2.mean(axis=0))
    fit = 100.0 * (1.0 - np.linalg.norm(resid) / ref) if ref > 0 else 0.0
    return DampedFit(tuple(modes), rms, float(fit))
