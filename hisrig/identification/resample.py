"""Recorded signals onto one uniform time grid: the input of every identification.

The rig's sensors are sampled on a fixed cycle and their frames arrive with a small, varying bus
delay (and now and then not at all).  Identification needs uniform samples, so the rule, for
``hisrig identify`` and the campaign analysis alike, is:

1. rows are taken in time order; a row whose time stamp repeats the previous one is dropped;
2. each row goes into its sample slot ``k = round((t - t_0) / T)``, ``T`` the sample interval
   refined by a straight-line fit of time on slot number (:func:`uniform_time`): the time stamps'
   jitter is removed, not interpolated across;
3. each signal is interpolated linearly over the slots where it has no finite value (dropped
   frames, gaps of any length: counted per signal) and is NaN before its first and after its last
   finite sample (nothing is extrapolated).

At least 16 rows are needed; two rows in one slot mean the rows are not periodic samples, which
is an error.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from hisrig._typing import FloatArray

__all__ = ["MIN_SAMPLES", "UniformSignals", "uniform_signals", "uniform_time"]

MIN_SAMPLES = 16
"""Fewest rows a record needs (the interval refinement fits a line to at least this many)."""


def uniform_time(timestamps: npt.ArrayLike) -> tuple[FloatArray, FloatArray, float]:
    """Snap increasing sample time stamps to their nominal sample slots.

    Each row is put in slot ``round((t - t[0]) / T)``; ``T`` starts as the median interval and is
    refined by a straight-line fit of ``t`` on the slot number over windows that grow eightfold,
    so that the rounding never drifts (a median of float differences of epoch times is only good
    to ~1e-7 s).

    Parameters
    ----------
    timestamps : array_like
        Sample times [s], increasing, shape (n,).

    Returns
    -------
    slots : FloatArray
        Slot index of each row (float, integral values), shape (n,).
    t_uniform : FloatArray
        ``slots * T``, shape (n,) [s] from the first row.
    period : float
        T [s].

    Raises
    ------
    ValueError
        Fewer than :data:`MIN_SAMPLES` rows, or two rows in one slot (the rows are not periodic).
    """
    tb = np.asarray(timestamps, dtype=float)
    if tb.size < MIN_SAMPLES:
        raise ValueError(f"a record needs at least {MIN_SAMPLES} samples, got {tb.size}")
    rel = tb - tb[0]
    period = float(np.median(np.diff(tb)))
    if not period > 0:
        raise ValueError(f"the sample interval {period=} must be > 0")
    n = min(tb.size, 512)
    while True:
        k = np.round(rel[:n] / period)
        if n >= MIN_SAMPLES and k[-1] > 0:
            period = float(np.polyfit(k, rel[:n], 1)[0])
        if n == tb.size:
            break
        n = min(tb.size, n * 8)
    k = np.round(rel / period)
    if np.any(np.diff(k) < 1):
        raise ValueError("two samples fall in one sample slot: the samples are not periodic")
    return k, k * period, period


@dataclass(frozen=True)
class UniformSignals:
    """Signals on one uniform grid (:func:`uniform_signals`).

    Attributes
    ----------
    t : FloatArray
        Grid times [s] from the first row, ``k * period``, shape (n,).
    t0 : float
        Time stamp of the first row [s] (the grid's origin in the source's time base).
    period : float
        Sample interval [s].
    signals : dict of str to FloatArray
        Every signal with at least one finite value, shape (n,) each (NaN outside its span).
    max_jitter_s : float
        Largest distance of a row's time stamp from its slot [s].
    filled : dict of str to int
        Per signal, the slots inside its span that had no finite value and were interpolated.
    dropped_repeats : int
        Rows dropped because their time stamp repeated the previous row's.
    """

    t: FloatArray
    t0: float
    period: float
    signals: dict[str, FloatArray]
    max_jitter_s: float
    filled: dict[str, int] = field(default_factory=dict)
    dropped_repeats: int = 0

    @property
    def fs_hz(self) -> float:
        """Sampling rate [Hz]."""
        return 1.0 / self.period

    def notes(self) -> list[str]:
        """What was done to the data, one line each (the grid, the repeats, the gaps filled)."""
        grid = (f"resampled onto a uniform {self.fs_hz:.6g} Hz grid by sample slot (time-stamp jitter up "
                f"to {self.max_jitter_s / self.period * 100:.2g} % of the interval)")
        out = [grid]
        if self.dropped_repeats:
            out.append(f"dropped {self.dropped_repeats} samples with repeated time stamps")
        for name, k in self.filled.items():
            if k:
                span = int(np.sum(np.isfinite(self.signals[name])))
                out.append(f"{name}: {k} missing samples ({100 * k / span:.2g} %) interpolated")
        return out


def uniform_signals(timestamps: npt.ArrayLike, columns: Mapping[str, npt.ArrayLike]) -> UniformSignals:
    """Put recorded rows onto one uniform grid by the rule of this module.

    Parameters
    ----------
    timestamps : array_like
        Row times [s], shape (m,) (any order).
    columns : Mapping
        Signal name to values, shape (m,) each; NaN where a row does not carry the signal.

    Returns
    -------
    UniformSignals

    Raises
    ------
    ValueError
        Fewer than :data:`MIN_SAMPLES` distinct rows, or rows that are not periodic samples.
    """
    tb = np.asarray(timestamps, dtype=float)
    cols = {str(k): np.asarray(v, dtype=float) for k, v in columns.items()}
    if tb.size > 1 and np.any(np.diff(tb) < 0):
        order = np.argsort(tb, kind="stable")
        tb = tb[order]
        cols = {k: v[order] for k, v in cols.items()}
    dropped = 0
    if tb.size > 1 and np.any(np.diff(tb) == 0):
        keep = np.concatenate(([True], np.diff(tb) > 0))
        dropped = int((~keep).sum())
        tb = tb[keep]
        cols = {k: v[keep] for k, v in cols.items()}
    k, tu, period = uniform_time(tb)
    t = np.arange(int(k[-1]) + 1) * period
    slots = k.astype(np.int64)
    signals: dict[str, FloatArray] = {}
    filled: dict[str, int] = {}
    for name, v in cols.items():
        ok = np.isfinite(v)
        if not np.any(ok):
            continue
        y = np.interp(t, tu[ok], v[ok])
        first, last = slots[ok][0], slots[ok][-1]
        y[:first] = np.nan
        y[last + 1:] = np.nan
        signals[name] = y
        filled[name] = int(last - first + 1 - np.count_nonzero(ok))
    return UniformSignals(t=t, t0=float(tb[0]), period=period, signals=signals,
                          max_jitter_s=float(np.max(np.abs(tb - tb[0] - tu))), filled=filled,
                          dropped_repeats=dropped)
