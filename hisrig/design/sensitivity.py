"""Sensitivity of the objectives to every design and mechanical parameter (thesis §8.6).

From each base point (``J1_min``, ``J2_min``, ``J3_min``, ``N_min``):

* single-parameter perturbations: each parameter times each factor, all others at the base
  point (Figs 8.8-8.13);
* local normalised sensitivities ``d ln J / d ln p`` from exact forward derivatives
  (:mod:`~hisrig.design.dual`), the signed summary of Table 8.6.

Pure: numpy only, no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hisrig.design.batch import PAIR_KEYS, RideSettings, evaluate_designs
from hisrig.design.objectives import objective_values
from hisrig.model.params import RigParams

__all__ = ["local_sensitivities", "perturbation_sweeps", "sensitivity_analysis", "signed_summary"]


def _base_value(rig: RigParams, base: Mapping[str, float], key: str) -> float:
    if key in base:
        return float(base[key])
    v = rig.get(key)
    if key in PAIR_KEYS:
        if v[0] != v[1]:
            raise ValueError(f"{key}: left and right differ ({v[0]!r}, {v[1]!r}); a sensitivity scales one value")
        v = v[0]
    return float(v)


def _columns(rig: RigParams, base: Mapping[str, float], keys: Sequence[str], n: int) -> dict[str, np.ndarray]:
    cols = {k: np.full(n, float(v)) for k, v in base.items()}
    for k in keys:
        cols.setdefault(k, np.full(n, _base_value(rig, base, k)))
    return cols


def local_sensitivities(
    rig: RigParams, base: Mapping[str, float], keys: Sequence[str], objectives: Sequence[str], ride: RideSettings
) -> dict[str, dict[str, float]]:
    """``{key: {objective: d ln J / d ln p}}`` at one base point, exact (forward derivatives).

    One batch of ``len(keys)`` rows; row ``k`` carries the derivative along ``ln p_k`` (seed
    ``p_k``).
    """
    n = len(keys)
    cols = _columns(rig, base, keys, n)
    seeds = {}
    for i, k in enumerate(keys):
        seed = np.zeros(n)
        seed[i] = cols[k][i]
        seeds[k] = seed
    res = evaluate_designs(rig, cols, ride, tangents=seeds)
    f, df = objective_values(res, objectives)
    assert df is not None
    return {k: {o: float(df[i, j] / f[i, j]) for j, o in enumerate(objectives)} for i, k in enumerate(keys)}


def perturbation_sweeps(
    rig: RigParams,
    base: Mapping[str, float],
    keys: Sequence[str],
    factors: Sequence[float],
    objectives: Sequence[str],
    ride: RideSettings,
) -> dict[str, dict[str, Any]]:
    """``{key: {"values": [...], "factors": [...], "objectives": {name: [...]}}}`` at one base point.

    Every key times every factor, the others at the base point: one batch of
    ``len(keys) * len(factors)`` designs.
    """
    fac = np.asarray(factors, dtype=float)
    n = len(keys) * fac.size
    cols = _columns(rig, base, keys, n)
    for i, k in enumerate(keys):
        sl = slice(i * fac.size, (i + 1) * fac.size)
        cols[k][sl] = cols[k][sl] * fac
    f, _ = objective_values(evaluate_designs(rig, cols, ride), objectives)
    out: dict[str, dict[str, Any]] = {}
    for i, k in enumerate(keys):
        sl = slice(i * fac.size, (i + 1) * fac.size)
        out[k] = {
            "factors": fac.tolist(),
            "values": cols[k][sl].tolist(),
            "objectives": {o: f[sl, j].tolist() for j, o in enumerate(objectives)},
        }
    return out


def signed_summary(local: Mapping[str, Mapping[str, Mapping[str, float]]], threshold: float = 0.02) -> dict[str, dict[str, str]]:
    """Table 8.6: the effect on each objective of increasing each parameter, over all base points.

    ``"+"`` (every base point: ``d ln J / d ln p > threshold``), ``"-"`` (all below
    ``-threshold``), ``"0"`` (all within), ``"+/-"`` (the sign depends on the base point).
    """
    out: dict[str, dict[str, str]] = {}
    points = list(local)
    if not points:
        return out
    for key in local[points[0]]:
        out[key] = {}
        for obj in local[points[0]][key]:
            vals = np.array([local[p][key][obj] for p in points])
            if np.all(vals > threshold):
                sym = "+"
            elif np.all(vals < -threshold):
                sym = "-"
            elif np.all(np.abs(vals) <= threshold):
                sym = "0"
            else:
                sym = "+/-"
            out[key][obj] = sym
    return out


def sensitivity_analysis(
    rig: RigParams,
    bases: Mapping[str, Mapping[str, float]],
    keys: Sequence[str],
    factors: Sequence[float],
    objectives: Sequence[str],
    ride: RideSettings,
) -> dict[str, Any]:
    """Sweeps and local sensitivities from every base point, and the signed summary.

    Returns
    -------
    dict
        ``{"keys", "factors", "base_points": {NAME: {"design", "sweeps", "local"}}, "summary"}``.
    """
    points: dict[str, Any] = {}
    local: dict[str, Any] = {}
    for name, base in bases.items():
        loc = local_sensitivities(rig, base, keys, objectives, ride)
        local[name] = loc
        points[name] = {
            "design": dict(base),
            "sweeps": perturbation_sweeps(rig, base, keys, factors, objectives, ride),
            "local": loc,
        }
    return {"keys": list(keys), "factors": list(factors), "base_points": points, "summary": signed_summary(local)}
