"""Pareto sets, the utopia point, the compromise solution, base points and the hypervolume (§8.3).

All objectives are minimised.  The utopia point holds the best value of each objective over the
Pareto set; the compromise solution ``N_min`` is the Pareto point nearest the utopia point once
each objective is scaled to [0, 1] over the Pareto set (thesis §8.3.3); the base points
``J1_min``, ``J2_min``, ``J3_min`` are the Pareto points that minimise one objective each
(Table 8.4).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["base_points", "compromise_index", "hypervolume", "hypervolume_slicing", "nondominated", "spread_indices", "utopia"]


def nondominated(f: np.ndarray, feasible: np.ndarray | None = None) -> np.ndarray:
    """Indices of the non-dominated rows of ``f`` (n, m) among the feasible ones, duplicates removed.

    Row ``a`` dominates ``b`` when it is no worse in every objective and better in one.
    """
    f = np.asarray(f, dtype=float)
    ok = np.all(np.isfinite(f), axis=1)
    if feasible is not None:
        ok &= np.asarray(feasible, dtype=bool)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return idx
    _, first = np.unique(f[idx], axis=0, return_index=True)
    idx = idx[np.sort(first)]
    pts = f[idx]
    order = np.lexsort(pts.T[::-1])  # sort by the first objective (ties by the next)
    pts, idx = pts[order], idx[order]
    keep = np.ones(len(idx), dtype=bool)
    for i in range(len(idx)):
        if not keep[i]:
            continue
        dominated = np.all(pts[i] <= pts, axis=1) & np.any(pts[i] < pts, axis=1)
        keep &= ~dominated
    return np.sort(idx[keep])


def utopia(f: np.ndarray) -> np.ndarray:
    """Best value of each objective over the rows of ``f`` (a Pareto set)."""
    return np.min(np.asarray(f, dtype=float), axis=0)


def _scaled(f: np.ndarray) -> np.ndarray:
    f = np.asarray(f, dtype=float)
    lo, hi = f.min(axis=0), f.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    return (f - lo) / span


def compromise_index(f: np.ndarray) -> int:
    """Row of the Pareto set ``f`` nearest the utopia point in objectives scaled to [0, 1]."""
    return int(np.argmin(np.linalg.norm(_scaled(f), axis=1)))


def base_points(f: np.ndarray, names: Sequence[str]) -> dict[str, int]:
    """``{"J1_min": row, ..., "N_min": row}`` of the Pareto set ``f`` (Table 8.4)."""
    out = {f"{n.split('_')[0]}_min": int(np.argmin(f[:, i])) for i, n in enumerate(names)}
    out["N_min"] = compromise_index(f)
    return out


def spread_indices(f: np.ndarray, k: int, first: Sequence[int] = ()) -> list[int]:
    """``k`` rows of ``f`` spread over the set: the extremes first, then farthest-point sampling."""
    f = _scaled(f)
    n = f.shape[0]
    chosen: list[int] = []
    for i in [*first, *np.argmin(f, axis=0).tolist()]:
        if int(i) not in chosen and len(chosen) < k:
            chosen.append(int(i))
    if not chosen and n:
        chosen.append(0)
    d = np.min(np.linalg.norm(f[:, None, :] - f[None, chosen, :], axis=2), axis=1) if chosen else np.full(n, np.inf)
    while len(chosen) < min(k, n):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(f - f[i], axis=1))
    return chosen


def hypervolume(f: np.ndarray, ref: np.ndarray) -> float:
    """Exact hypervolume dominated by the rows of ``f`` and bounded by the reference point ``ref``.

    Points not strictly better than ``ref`` in every objective contribute nothing.  Uses
    moocore's exact algorithm when it is installed (it comes with pymoo), else :func:`hypervolume_slicing`.
    """
    f = np.asarray(f, dtype=float)
    ref = np.asarray(ref, dtype=float)
    f = f[np.all(f < ref, axis=1)]
    if f.size == 0:
        return 0.0
    try:
        import moocore
    except ImportError:
        return hypervolume_slicing(f, ref)
    return float(moocore.hypervolume(f, ref=ref))


def hypervolume_slicing(f: np.ndarray, ref: np.ndarray) -> float:
    """Exact hypervolume by recursive slicing along the last objective down to a 2-D sweep (small sets)."""
    f = np.asarray(f, dtype=float)
    ref = np.asarray(ref, dtype=float)
    f = f[np.all(f < ref, axis=1)]
    if f.size == 0:
        return 0.0
    return float(_hv(f[nondominated(f)], ref))


def _hv(f: np.ndarray, ref: np.ndarray) -> float:
    m = f.shape[1]
    if m == 1:
        return float(ref[0] - f[:, 0].min())
    if m == 2:
        p = f[np.argsort(f[:, 0])]
        best = np.minimum.accumulate(p[:, 1])
        x_next = np.append(p[1:, 0], ref[0])
        return float(np.sum((x_next - p[:, 0]) * (ref[1] - best)))
    p = f[np.argsort(f[:, -1])]
    total = 0.0
    for i in range(len(p)):
        z_hi = p[i + 1, -1] if i + 1 < len(p) else ref[-1]
        if z_hi <= p[i, -1]:
            continue
        sub = p[: i + 1, :-1]
        total += _hv(sub[nondominated(sub)], ref[:-1]) * (z_hi - p[i, -1])
    return total
