"""Plots of identification results (needs the ``[plot]`` extra: matplotlib, imported lazily, Agg).

Each function consumes result objects of :mod:`hisrig.identification` and writes one PNG;
:class:`ReportFigures` saves the figures of an HTML report (campaign, optimisation) and embeds
them.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from hisrig._typing import PathLike

if TYPE_CHECKING:  # pragma: no cover
    from hisrig.identification.free_decay import FreeDecayFit
    from hisrig.identification.frf import FrfEstimate
    from hisrig.identification.periodic import PeriodicFrf
    from hisrig.identification.valves import ValveFit


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("plotting needs matplotlib: pip install 'hisrig[plot]'") from err
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_free_decay(fit: FreeDecayFit, t: ArrayLike, y: ArrayLike, path: PathLike, *,
                    title: str | None = None) -> None:
    """Reconstruction over the data, and the zeta(A) backbones with the NLS zeta per mode.

    Parameters
    ----------
    fit : FreeDecayFit
        The result of :func:`~hisrig.identification.free_decay.fit_free_decay`.
    t : array_like
        Times of the record [s], shape (n,).
    y : array_like
        The fitted channels, shape (n,) or (n_ch, n).
    path : path
        Output PNG.
    title : str, optional
        Figure title.
    """
    plt = _pyplot()
    tt = np.asarray(t, dtype=float)
    yy = np.atleast_2d(np.asarray(y, dtype=float))
    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(9, 10))
    win = (tt >= fit.t_start) & (tt <= fit.t_end)
    model = fit.reconstruct(tt[win])
    for c, name in enumerate(fit.channel_names):
        (line,) = ax0.plot(tt, yy[c], lw=0.7, alpha=0.6, label=f"{name} (data)")
        ax0.plot(tt[win], model[c], lw=1.4, color=line.get_color(), ls="--", label=f"{name} (fit)")
        ax1.plot(tt[win], yy[c, win] - model[c], lw=0.6, color=line.get_color(), label=name)
    ax0.axvline(fit.t_start, color="k", lw=0.6, ls=":")
    ax0.set_ylabel("response")
    ax0.legend(fontsize=7, ncol=2)
    ax0.set_title(title or "free decay: " + ", ".join(
        f"{m.name} {m.f_n_hz:.3f} Hz, zeta {m.zeta:.3f}±{1.96 * m.zeta_std:.3f}" for m in fit.modes),
        fontsize=9)
    ax1.set_ylabel(f"residual (rms/noise {fit.residual_to_noise:.2f})")
    ax1.set_xlabel("t [s]")
    for mode in fit.modes:
        bb = fit.zeta_vs_amplitude.get(mode.name)
        if bb is None or bb.amplitude.size == 0:
            continue
        (pts,) = ax2.plot(bb.amplitude[bb.valid], bb.zeta[bb.valid], "o", label=f"{bb.channel} half-cycle")
        ax2.plot(bb.amplitude[~bb.valid], bb.zeta[~bb.valid], "x", color=pts.get_color(), alpha=0.4)
        lo, hi = mode.amplitude_range
        ax2.hlines(mode.zeta, lo, hi, color=pts.get_color(), lw=2, label=f"{mode.name} NLS")
    ax2.set_xscale("log")
    ax2.set_xlabel("amplitude")
    ax2.set_ylabel("zeta")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_transmissibility(est: FrfEstimate, path: PathLike, *, title: str | None = None) -> None:
    """|T| with +-2 sigma bands, phase and coherence of every output.

    Parameters
    ----------
    est : FrfEstimate
        The estimate.
    path : path
        Output PNG.
    title : str, optional
        Figure title.
    """
    plt = _pyplot()
    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for i, name in enumerate(est.outputs):
        ok = est.valid[i]
        mag = np.abs(est.h[i])
        mag_ok = np.where(ok, mag, np.nan)
        (line,) = ax0.loglog(est.f_hz, mag_ok, lw=1.0, label=name)
        err = np.nan_to_num(est.mag_err[i])
        ax0.fill_between(est.f_hz, np.maximum(mag - 2 * err, mag * 1e-3), mag + 2 * err,
                         where=ok, color=line.get_color(), alpha=0.2)
        ax0.plot(est.f_hz[~ok], mag[~ok], ".", ms=2, color=line.get_color(), alpha=0.25)
        phase = np.degrees(np.angle(est.h[i]))
        if ok.any():
            phase = np.where(ok, np.degrees(np.unwrap(np.where(ok, np.angle(est.h[i]), 0.0))), np.nan)
        ax1.semilogx(est.f_hz, phase, lw=1.0)
        ax2.semilogx(est.f_hz, est.coherence[i], lw=1.0)
    if est.valid.any():
        fv = est.f_hz[est.valid.any(axis=0)]
        for ax in (ax0, ax1, ax2):
            ax.set_xlim(fv.min() / 1.2, fv.max() * 1.2)
    ax2.axhline(est.coherence_threshold, color="k", ls=":", lw=0.8)
    ax0.set_ylabel(f"|T| per {est.input}")
    ax0.legend(fontsize=8)
    ax1.set_ylabel("phase [deg]")
    ax2.set_ylabel("coherence")
    ax2.set_xlabel("f [Hz]")
    ax0.set_title(title or f"{est.estimator}, {est.excitation}, nperseg {est.nperseg}, "
                  f"n_eff {est.n_eff:.1f} (bands: ±2σ; dots: below coherence {est.coherence_threshold:g})",
                  fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_bla_distortion(res: PeriodicFrf, path: PathLike, *, title: str | None = None,
                        others: Sequence[tuple[str, PeriodicFrf]] = ()) -> None:
    """:func:`bla_distortion_figure` saved as a PNG at ``path``."""
    fig = bla_distortion_figure(res, title=title, others=others)
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)


def bla_distortion_figure(res: PeriodicFrf, *, title: str | None = None,
                          others: Sequence[tuple[str, PeriodicFrf]] = ()) -> Any:
    """Best linear approximation with its noise and nonlinear-distortion levels, per output.

    Top row: |G_BLA| with its noise and distortion standard deviations (same units).  Bottom
    row: output amplitude at the excited lines, at the odd and even non-excited lines, and the
    noise level (Pintelon & Schoukens' picture).

    Parameters
    ----------
    res : PeriodicFrf
        The estimate.
    title : str, optional
        Label of ``res``'s columns.
    others : sequence of (label, PeriodicFrf)
        More estimates drawn as further columns of the same outputs (e.g. another valve law).

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    items = [(title or "", res), *others]
    outs = list(res.estimate.outputs)
    fig, axes = plt.subplots(2, len(outs) * len(items), figsize=(4.5 * len(outs) * len(items), 7),
                             squeeze=False, sharex=True)
    for c, (label, r) in enumerate(items):
        est, ne = r.estimate, r.nonexcited
        for i, o in enumerate(outs):
            col = c * len(outs) + i
            j = est.index(o)
            a0, a1 = axes[0, col], axes[1, col]
            a0.loglog(est.f_hz, np.abs(est.h[j]), "k", lw=1.0, label="|G_BLA|")
            if est.noise_std is not None:
                a0.loglog(est.f_hz, est.noise_std[j], "g.", ms=3, label="noise std")
            if est.distortion_std is not None and not np.all(np.isnan(est.distortion_std[j])):
                a0.loglog(est.f_hz, np.where(est.distortion_std[j] > 0, est.distortion_std[j], np.nan),
                          "r.", ms=3, label="distortion std")
            a0.set_title(f"{label} {o}".strip(), fontsize=9)
            a1.loglog(ne.f_excited_hz, ne.excited[j], "k.", ms=3, label="excited")
            if ne.f_odd_hz.size:
                a1.loglog(ne.f_odd_hz, ne.odd[j], "r^", ms=3, label="odd non-excited")
            if ne.f_even_hz.size:
                a1.loglog(ne.f_even_hz, ne.even[j], "bs", ms=2.5, label="even non-excited")
            a1.loglog(ne.f_excited_hz, ne.noise_excited[j], "g.", ms=2, label="noise")
            a1.set_xlabel("f [Hz]")
            if col == 0:
                a0.set_ylabel(f"per {est.input}")
                a1.set_ylabel("output amplitude")
                a0.legend(fontsize=7)
                a1.legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_valve_fit(fit: ValveFit, path: PathLike, *, signals: Sequence[str] | None = None) -> None:
    """Measured vs fitted |T| and phase with ±2σ bands: one column per test, two rows per signal.

    Parameters
    ----------
    fit : ValveFit
        The result of :func:`~hisrig.identification.valves.fit_valve_coefficients`.
    path : path
        Output PNG.
    signals : sequence of str, optional
        Signals to draw (default all).
    """
    plt = _pyplot()
    sigs = list(signals) if signals is not None else sorted({s for m in fit.measured for s in m})
    n_t = len(fit.tests)
    fig, axes = plt.subplots(2 * len(sigs), n_t, figsize=(4.2 * n_t, 3.2 * len(sigs) + 0.6),
                             squeeze=False, sharex=True)
    for j, label in enumerate(fit.tests):
        for i, s in enumerate(sigs):
            am, ap = axes[2 * i, j], axes[2 * i + 1, j]
            if s not in fit.measured[j]:
                am.set_visible(False)
                ap.set_visible(False)
                continue
            meas, mod, sg = fit.measured[j][s], fit.modelled[j][s], fit.sigma[j][s]
            ff = fit.f_signal[j][s]
            mag = np.abs(meas)
            am.fill_between(ff, np.maximum(mag - 2 * sg, 1e-3 * mag), mag + 2 * sg, alpha=0.25,
                            color="C0", lw=0)
            am.loglog(ff, mag, ".", ms=2, color="C0", label="measured")
            am.loglog(ff, np.abs(mod), "-", color="C3", lw=1.2, label="fitted model")
            dph = 2 * np.degrees(sg / np.maximum(mag, 1e-300))   # phase std ~ eps [rad]
            ph = np.degrees(np.angle(meas))
            ap.fill_between(ff, ph - dph, ph + dph, alpha=0.25, color="C0", lw=0)
            ap.semilogx(ff, ph, ".", ms=2, color="C0")
            ap.semilogx(ff, np.degrees(np.angle(mod)), "-", color="C3", lw=1.2)
            fp = fit.fit_percent_by_test.get(label, {}).get(s, math.nan)
            am.set_title(f"{label}: {s} (fit {fp:.1f} %)", fontsize=8)
            if j == 0:
                am.set_ylabel("|T|")
                ap.set_ylabel("phase [deg]")
            if i == len(sigs) - 1:
                ap.set_xlabel("f [Hz]")
    axes[0, 0].legend(fontsize=7)
    vals = ", ".join(f"{p.name.split('.')[-1]} = {p.value:.3g} ± {p.std:.2g}" for p in fit.parameters)
    fig.suptitle(f"{vals}; reduced χ² {fit.reduced_chi2:.3g}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class ReportFigures:
    """Saves the figures of an HTML report as PNG files in ``out_dir`` and keeps them for embedding.

    Parameters
    ----------
    out_dir : Path
        Folder of the PNG files (``NAME.png``), each written atomically and replaced whole.

    Attributes
    ----------
    plt : module
        ``matplotlib.pyplot`` with the Agg backend.
    files : dict of str to str
        Base64 of every saved PNG, by name, in the order saved.
    """

    def __init__(self, out_dir: Path) -> None:
        self.plt = _pyplot()
        self.out_dir = out_dir
        self.files: dict[str, str] = {}

    def save(self, fig: Any, name: str, *, tight: bool = True) -> str:
        """Write ``fig`` as ``NAME.png`` (90 dpi, tight bounding box unless ``tight=False``), close
        it and return ``name``."""
        from hisrig.atomic import replace_file

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90, bbox_inches="tight" if tight else None)
        self.plt.close(fig)
        png = buf.getvalue()
        replace_file(self.out_dir / f"{name}.png", png)
        self.files[name] = base64.b64encode(png).decode("ascii")
        return name

    def img(self, name: str, alt: str) -> str:
        """The ``<img>`` element of a saved figure, the PNG embedded as base64."""
        return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{self.files[name]}'>"
