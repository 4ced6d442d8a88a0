"""Transmissibility of non-periodic excitation by the Local Polynomial Method (LPM).

The DFT of a finite record of a linear system obeys exactly ``Y(k) = G(k) U(k) + T(k) + V(k)``
with ``T`` the leakage/transient term (initial and final conditions), smooth in frequency, and
``V`` the noise.  Around each line k both G and T are polynomials of degree R in the line offset
r, fitted by least squares to the 2n + 1 lines k - n .. k + n (Pintelon, Schoukens, Vandersteen &
Barbé, "Estimation of nonparametric noise and FRF models for multivariable systems", MSSP 24,
2010; Pintelon & Schoukens, System Identification, 2nd ed., 2012, ch. 7).  The estimate has the
frequency resolution of the whole record and no leakage bias of order O(1/N) (Welch windows have
one of order the window's resolution); the residual gives the noise variance with
q = 2n + 1 - 2(R + 1) complex degrees of freedom, and var(G) = sigma_V^2 [(K^H K)^-1]_00.

* :func:`estimate_frf_lpm`: H and its standard deviation per DFT line of the record.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from hisrig.identification import caveats
from hisrig.identification.caveats import emit
from hisrig.identification.frf import FrfEstimate, _input_output, circle_radius95

__all__ = ["estimate_frf_lpm"]


def estimate_frf_lpm(
    x: ArrayLike,
    y: ArrayLike,
    fs: float,
    *,
    degree: int = 2,
    half_width: int | None = None,
    coherence_threshold: float = 0.5,
    f_max_hz: float | None = None,
    input_name: str = "road_left",
    output_names: Sequence[str] | None = None,
) -> FrfEstimate:
    """Transmissibility by the Local Polynomial Method, with its noise standard deviation.

    Parameters
    ----------
    x : array_like
        Input record, shape (n_t,).
    y : array_like
        Outputs, shape (n_t,) or (n_out, n_t).
    fs : float
        Sampling rate [Hz].
    degree : int
        Polynomial degree R of G and T in the line offset (2 is the usual choice).
    half_width : int, optional
        n: 2n + 1 lines per local fit (default R + 3, which leaves q = 5 complex degrees of
        freedom for the noise).
    coherence_threshold : float
        Lines below it are marked invalid.
    f_max_hz : float, optional
        Highest line returned [Hz] (default fs/2).
    input_name : str
    output_names : sequence of str, optional

    Returns
    -------
    FrfEstimate
        ``estimator="LPM"``, lines at k fs / n_t (k >= 1), ``noise_std`` = ``mag_err`` the
        standard deviation of |T| (of Re T and of Im T), ``n_eff`` = q (the 95 % circle uses
        2q real degrees of freedom), ``coherence`` the fraction of the local output power
        explained by G U, ``nperseg`` = n_t.

    Raises
    ------
    ValueError
        Bad shapes or options, or a record shorter than one local window.

    Notes
    -----
    Estimates at lines closer than 2n + 1 share data and are correlated; lines 2n + 1 apart are
    independent.  The offsets are scaled by 1/n for conditioning; windows at the ends of the
    band are shifted inwards (same width).
    """
    xx, yy, names = _input_output(x, y, fs, output_names)
    if degree < 0:
        raise ValueError(f"{degree=} must be >= 0")
    p = 2 * (degree + 1)
    n_half = half_width if half_width is not None else degree + 3
    width = 2 * n_half + 1
    q = width - p
    if q < 1:
        raise ValueError(f"{half_width=} leaves no degrees of freedom: 2n + 1 must exceed 2(R + 1) = {p}")
    n_t = xx.size
    u_f = np.fft.rfft(xx - xx.mean())
    y_f = np.fft.rfft(yy - yy.mean(axis=1, keepdims=True), axis=1)
    n_lines = u_f.size
    lines = np.arange(1, n_lines)
    if f_max_hz is not None:
        lines = lines[lines * fs / n_t <= f_max_hz]
    if lines.size == 0 or n_lines - 1 < width:
        raise ValueError(f"the record ({n_t} samples) is too short for {width}-line local fits")
    start = np.clip(lines - n_half, 1, n_lines - width)
    idx = start[:, None] + np.arange(width)[None, :]                  # (L, W)
    r = (idx - lines[:, None]) / n_half                               # scaled offsets
    powers = r[:, :, None] ** np.arange(degree + 1)[None, None, :]    # (L, W, R+1)
    u_w = u_f[idx]                                                    # (L, W)
    k_mat = np.concatenate([u_w[:, :, None] * powers, powers.astype(complex)], axis=2)   # (L, W, p)
    kh = np.conj(np.swapaxes(k_mat, 1, 2))                           # (L, p, W)
    gram = kh @ k_mat
    cond = np.linalg.cond(gram)
    bad = ~np.isfinite(cond) | (cond > 1e12)
    gram[bad] = np.eye(p)
    inv = np.linalg.inv(gram)                                         # (L, p, p)
    y_w = np.moveaxis(y_f[:, idx], 0, 2)                              # (L, W, O)
    theta = inv @ (kh @ y_w)                                          # (L, p, O)
    resid = y_w - k_mat @ theta
    s2v = np.sum(np.abs(resid) ** 2, axis=1) / q                      # (L, O) E|V|^2
    g = theta[:, 0, :]                                                # (L, O)
    var_g = s2v * np.real(inv[:, 0, 0])[:, None]                      # E|dG|^2
    std = np.sqrt(var_g / 2.0)
    explained = np.sum(np.abs(u_w[:, :, None] * g[:, None, :]) ** 2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.clip(np.nan_to_num(explained / (explained + width * s2v)), 0.0, 1.0)
        rel = np.where(np.abs(g) > 0, std / np.abs(g), np.inf)
    g[bad] = np.nan
    std[bad] = np.nan
    h = g.T
    std_t = std.T
    valid = (coh.T >= coherence_threshold) & np.isfinite(std_t) & (std_t > 0)
    f = lines * fs / n_t
    psd = 2.0 * np.mean(np.abs(u_w) ** 2, axis=1) / (fs * n_t)
    warn: list[str] = []
    excited = psd >= 1e-3 * float(np.max(psd))
    if excited.any() and float(np.mean(~valid[:, excited])) > 0.5:
        emit(warn, caveats.LowCoherenceWarning,
             f"{100 * float(np.mean(~valid[:, excited])):.0f} % of the excited lines are below coherence "
             f"{coherence_threshold:g}: more excitation, less sensor noise or a longer record")
    return FrfEstimate(
        f_hz=f, h=np.nan_to_num(h), coherence=coh.T, mag_err=std_t, rel_err=rel.T,
        circle_radius95=circle_radius95(std_t, 2.0 * q), valid=valid, outputs=names, input=input_name,
        estimator="LPM", excitation="random", window="none", nperseg=int(n_t), overlap=0.0, n_seg=1,
        n_eff=float(q), fs_hz=float(fs), coherence_threshold=float(coherence_threshold), input_psd=psd,
        noise_std=std_t, warnings=tuple(warn))

