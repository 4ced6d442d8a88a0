"""Cramér–Rao lower bounds for modal parameters of a free decay in white Gaussian noise.

The bound answers "how well can *any* unbiased estimator do on this record?", so a measured RMS
error can be judged as efficient (RMS/CRLB near 1) or improvable, and an accuracy target as
feasible or not.  It is written independently of :mod:`hisrig.identification.free_decay`: the
signal model is evaluated here from its closed form and differentiated by the complex-step method
(Squire & Trapp 1998; derivatives exact to rounding), the Fisher information is
F = J^T diag(1/sigma_c^2) J and the bound is the diagonal of F^-1.

Signal model, per channel c and mode k (tau = t - t[0])::

    y_c(t) = o_c + sum_k R_ck exp(-zeta_k w_k tau) cos(w_dk tau + phi_ck),   w_dk = w_k sqrt(1 - zeta_k^2)

Released from rest (docs/identification.md §2.4) means R_ck cos(phi_ck) = A_ck and
R_ck sin(phi_ck) = -A_ck zeta_k w_k / w_dk, i.e. A_ck e^{-s tau}(cos w_d tau + s/w_d sin w_d tau).

The nuisance parameters decide which estimator class the bound applies to:

* ``"amplitude_phase"``: every R_ck, phi_ck unknown (a general free decay; what
  :func:`~hisrig.identification.free_decay.fit_free_decay` estimates, with ``offset=True``);
* ``"amplitude"``: the released-from-rest phase relation is known, only the A_ck are unknown;
* ``"none"``: amplitudes and phases known (only f_n, zeta), an unreachable floor.

Used by ``benchmarks/bench_identification.py`` (the fit against the bound on the reference
scenario S2 of docs/identification.md §2.4); checked by ``tests/identification/test_crlb.py``
against closed forms and Monte-Carlo.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from hisrig._typing import ComplexArray, FloatArray

__all__ = ["ModalCrlb", "free_decay_crlb", "noise_std_for_snr", "released_decay"]

Nuisance = Literal["amplitude_phase", "amplitude", "none"]
_NUISANCES: tuple[str, ...] = ("amplitude_phase", "amplitude", "none")
_H = 1e-30   # complex step


@dataclass(frozen=True, slots=True)
class ModalCrlb:
    """Cramér–Rao lower bound of the modal parameters of one free-decay scenario.

    Attributes
    ----------
    f_n_hz, zeta : FloatArray
        The true natural frequencies [Hz] and damping ratios [-] the bound is evaluated at,
        shape (n_modes,).
    f_n_std : FloatArray
        Lower bound of the standard deviation of any unbiased f_n estimator [Hz], (n_modes,).
    zeta_std : FloatArray
        Lower bound of the standard deviation of any unbiased zeta estimator [-], (n_modes,).
    covariance : FloatArray
        Inverse Fisher information of every parameter, (p, p).
    parameter_names : tuple of str
        Names of the covariance rows (``f_n[k]``, ``zeta[k]``, then the nuisance parameters).
    nuisance : str
        Which parameters were unknown besides f_n and zeta (see the module docstring).
    offset : bool
        Whether a per-channel offset was unknown.
    noise_std : FloatArray
        White-noise standard deviation per channel [signal units], (n_ch,).
    """

    f_n_hz: FloatArray
    zeta: FloatArray
    f_n_std: FloatArray
    zeta_std: FloatArray
    covariance: FloatArray
    parameter_names: tuple[str, ...]
    nuisance: str
    offset: bool
    noise_std: FloatArray

    @property
    def f_n_rel(self) -> FloatArray:
        """Relative bound std(f_n)/f_n [-], shape (n_modes,)."""
        return np.asarray(self.f_n_std / self.f_n_hz, dtype=float)

    @property
    def zeta_rel(self) -> FloatArray:
        """Relative bound std(zeta)/zeta [-] (inf where zeta = 0), shape (n_modes,)."""
        with np.errstate(divide="ignore"):
            return np.asarray(self.zeta_std / np.abs(self.zeta), dtype=float)


def released_decay(t: ArrayLike, f_n_hz: float, zeta: float, amplitude: float = 1.0) -> FloatArray:
    """One mode released from rest: A e^{-s tau}(cos w_d tau + s/w_d sin w_d tau), tau = t - t[0].

    Parameters
    ----------
    t : array_like
        Times [s], shape (n,).
    f_n_hz : float
        Undamped natural frequency [Hz].
    zeta : float
        Damping ratio [-], 0 <= zeta < 1.
    amplitude : float
        Initial displacement A [signal units].

    Returns
    -------
    FloatArray
        The response, shape (n,).
    """
    tt = np.asarray(t, dtype=float)
    if not 0.0 <= zeta < 1.0:
        raise ValueError(f"{zeta=} must lie in [0, 1)")
    if not f_n_hz > 0:
        raise ValueError(f"{f_n_hz=} must be positive")
    return np.asarray(_mode(tt - tt[0], f_n_hz, zeta, amplitude, None).real, dtype=float)


def noise_std_for_snr(clean: ArrayLike, snr_db: float) -> float:
    """Noise standard deviation of docs/identification.md §1: rms(clean, whole record) / 10^(SNR/20).

    Parameters
    ----------
    clean : array_like
        Noise-free record (one channel).
    snr_db : float
        Signal-to-noise ratio [dB].

    Returns
    -------
    float
        Noise standard deviation [signal units].
    """
    x = np.asarray(clean, dtype=float)
    return float(np.sqrt(np.mean(x**2)) / 10 ** (snr_db / 20.0))


def _mode(tau: FloatArray, f: complex, z: complex, amp: complex,
          phase: complex | None) -> ComplexArray:
    """Complex-step-safe mode; ``phase=None`` means released from rest (amp = A)."""
    wn = 2.0 * np.pi * f
    s = z * wn
    wd = wn * np.sqrt(1.0 - z * z)
    e = np.exp(-s * tau)
    if phase is None:
        return np.asarray(amp * e * (np.cos(wd * tau) + s / wd * np.sin(wd * tau)))
    return np.asarray(amp * e * np.cos(wd * tau + phase))


def free_decay_crlb(
    t: ArrayLike,
    f_n_hz: ArrayLike,
    zeta: ArrayLike,
    amplitude: ArrayLike,
    *,
    noise_std: ArrayLike,
    phase_rad: ArrayLike | None = None,
    nuisance: Nuisance = "amplitude_phase",
    offset: bool = True,
) -> ModalCrlb:
    """Cramér–Rao lower bound of (f_n, zeta) of every mode of a free decay in white Gaussian noise.

    Parameters
    ----------
    t : array_like
        Sample times [s], shape (n_t,) (need not be uniform; tau = t - t[0]).
    f_n_hz, zeta : array_like
        True natural frequencies [Hz] and damping ratios [-] (0 <= zeta < 1), shape (n_modes,).
    amplitude : array_like
        Per-mode amplitudes, shape (n_modes,) for one channel or (n_ch, n_modes): the initial
        displacement A of a mode released from rest (``phase_rad=None``), else the cosine amplitude R.
    noise_std : array_like
        White-noise standard deviation, scalar or per channel (n_ch,) [signal units].
    phase_rad : array_like, optional
        Phases phi (same shape as ``amplitude``) of R cos(w_d tau + phi) [rad]; default: released
        from rest.
    nuisance : {"amplitude_phase", "amplitude", "none"}
        Unknown parameters besides f_n and zeta (module docstring).  ``"amplitude"`` needs
        ``phase_rad=None`` (the from-rest phase relation is what is "known").
    offset : bool
        Add an unknown offset per channel.

    Returns
    -------
    ModalCrlb

    Raises
    ------
    ValueError
        Inconsistent shapes, non-positive noise, zeta outside [0, 1), or a singular Fisher matrix
        (an unidentifiable parameterisation, e.g. a zero amplitude with its phase unknown).
    """
    tt = np.asarray(t, dtype=float)
    if tt.ndim != 1 or tt.size < 4 or not np.all(np.isfinite(tt)):
        raise ValueError(f"t must be a finite 1-D array of at least 4 samples, got shape {tt.shape}")
    tau = tt - tt[0]
    fn = np.atleast_1d(np.asarray(f_n_hz, dtype=float))
    zz = np.atleast_1d(np.asarray(zeta, dtype=float))
    if fn.ndim != 1 or zz.shape != fn.shape:
        raise ValueError(f"f_n_hz and zeta must have one shape (n_modes,), got {fn.shape} and {zz.shape}")
    if np.any(fn <= 0) or np.any((zz < 0) | (zz >= 1)):
        raise ValueError(f"need f_n_hz > 0 and 0 <= zeta < 1, got {fn=} {zz=}")
    n_modes = fn.size
    amp = np.asarray(amplitude, dtype=float)
    amp = amp[None, :] if amp.ndim == 1 else amp
    if amp.ndim != 2 or amp.shape[1] != n_modes:
        raise ValueError(f"amplitude must have shape (n_modes,) or (n_ch, n_modes={n_modes}), got {np.shape(amplitude)}")
    n_ch = amp.shape[0]
    sig = np.broadcast_to(np.asarray(noise_std, dtype=float), (n_ch,)).astype(float)
    if np.any(~(sig > 0)):
        raise ValueError(f"{noise_std=} must be positive")
    if nuisance not in _NUISANCES:
        raise ValueError(f"{nuisance=} must be one of {list(_NUISANCES)}")
    if phase_rad is None:
        ph = None
        if nuisance == "amplitude_phase":
            # convert the released-from-rest amplitudes to R cos(w_d tau + phi)
            r_over_a = np.sqrt(1.0 + zz**2 / (1.0 - zz**2))          # |1 - j s/w_d|
            ph = np.broadcast_to(np.arctan2(-zz / np.sqrt(1.0 - zz**2), 1.0), amp.shape).copy()
            amp = amp * r_over_a[None, :]
    else:
        if nuisance == "amplitude":
            raise ValueError("nuisance='amplitude' means the released-from-rest phases are known: "
                             "pass phase_rad=None")
        ph = np.broadcast_to(np.asarray(phase_rad, dtype=float), amp.shape).copy()

    # parameter vector and names
    names = [f"f_n[{k}]" for k in range(n_modes)] + [f"zeta[{k}]" for k in range(n_modes)]
    p0 = list(fn) + list(zz)
    free_amp = nuisance in ("amplitude_phase", "amplitude")
    free_ph = nuisance == "amplitude_phase"
    if free_amp:
        names += [f"amp[{c},{k}]" for c in range(n_ch) for k in range(n_modes)]
        p0 += list(amp.ravel())
    if free_ph:
        assert ph is not None
        names += [f"phase[{c},{k}]" for c in range(n_ch) for k in range(n_modes)]
        p0 += list(ph.ravel())
    if offset:
        names += [f"offset[{c}]" for c in range(n_ch)]
        p0 += [0.0] * n_ch
    pv = np.asarray(p0, dtype=complex)

    def model(p: ComplexArray) -> ComplexArray:
        f_, z_ = p[:n_modes], p[n_modes:2 * n_modes]
        i = 2 * n_modes
        a_: ComplexArray = amp.astype(complex)
        if free_amp:
            a_ = p[i:i + n_ch * n_modes].reshape(n_ch, n_modes)
            i += n_ch * n_modes
        ph_: ComplexArray | None = None if ph is None else ph.astype(complex)
        if free_ph:
            ph_ = p[i:i + n_ch * n_modes].reshape(n_ch, n_modes)
            i += n_ch * n_modes
        out = np.zeros((n_ch, tau.size), dtype=complex)
        for c in range(n_ch):
            for k in range(n_modes):
                out[c] += _mode(tau, f_[k], z_[k], a_[c, k], None if ph_ is None else ph_[c, k])
            if offset:
                out[c] += p[i + c]
        return out

    jac = np.empty((n_ch, tau.size, pv.size))
    for j in range(pv.size):
        pp = pv.copy()
        pp[j] += 1j * _H
        jac[:, :, j] = model(pp).imag / _H
    jw = (jac / sig[:, None, None]).reshape(n_ch * tau.size, pv.size)
    fisher = jw.T @ jw
    # scale to unit diagonal before inverting (parameters span many orders of magnitude)
    d = np.sqrt(np.diag(fisher))
    if np.any(d <= 0):
        raise ValueError(f"parameter(s) {[names[i] for i in np.flatnonzero(d <= 0)]} do not affect the signal")
    fs_ = fisher / np.outer(d, d)
    cond = float(np.linalg.cond(fs_))
    if not cond < 1e14:
        raise ValueError(f"Fisher information is singular (condition {cond:.3g}): unidentifiable parameters")
    cov = np.linalg.inv(fs_) / np.outer(d, d)
    sd = np.sqrt(np.diag(cov))
    return ModalCrlb(f_n_hz=fn, zeta=zz, f_n_std=sd[:n_modes], zeta_std=sd[n_modes:2 * n_modes],
                     covariance=cov, parameter_names=tuple(names), nuisance=nuisance,
                     offset=bool(offset), noise_std=sig)

