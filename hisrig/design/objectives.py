"""The objectives of the design problem (thesis ch. 8) from the ride indices of a batch.

* ``J1_ride``: RMS ISO 2631-1 W_k-weighted vertical body acceleration (``bounce_acc_weighted``) [m/s^2];
* ``J2_working_space``: the larger RMS suspension deflection of the two sides [m];
* ``J3_road_holding``: the larger RMS dynamic tyre force of the two sides [N];
* ``J4_roll_compliance``: ``1 / roll_stiffness`` [rad/(N m)], when handling is an objective.

All are minimised.  Handling is otherwise a constraint: the static roll stiffness must be at least
that of a reference (``roll_stiffness >= k_ref``), written ``g = 1 - k_roll / k_ref <= 0``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hisrig.design import dual
from hisrig.design.batch import BatchResult
from hisrig.design.dual import Dual

__all__ = ["OBJECTIVES", "OBJECTIVE_UNITS", "constraint_values", "objective_values"]

OBJECTIVES = ("J1_ride", "J2_working_space", "J3_road_holding", "J4_roll_compliance")
"""Every objective name."""

OBJECTIVE_UNITS = {
    "J1_ride": "m/s^2",
    "J2_working_space": "m",
    "J3_road_holding": "N",
    "J4_roll_compliance": "rad/(N m)",
}


def _duals(res: BatchResult) -> Mapping[str, Dual]:
    der = res.derivatives
    return {k: Dual(v, None if der is None else der[k]) for k, v in res.indices.items()}


def _objective(name: str, ind: Mapping[str, Dual]) -> Dual:
    if name == "J1_ride":
        return ind["bounce_acc_weighted"]
    if name == "J2_working_space":
        return dual.maximum(ind["susp_defl_left"], ind["susp_defl_right"])
    if name == "J3_road_holding":
        return dual.maximum(ind["tyre_force_left"], ind["tyre_force_right"])
    if name == "J4_roll_compliance":
        return 1.0 / ind["roll_stiffness"]
    raise ValueError(f"unknown objective {name!r} (known: {', '.join(OBJECTIVES)})")


def objective_values(res: BatchResult, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Objectives of every design, shape ``(n_designs, len(names))``, and their derivatives.

    The derivatives (same shape) exist when the batch was evaluated with tangents.
    """
    ind = _duals(res)
    cols = [_objective(n, ind) for n in names]
    values = np.stack([np.asarray(c.v, dtype=float) for c in cols], axis=-1)
    if res.derivatives is None:
        return values, None
    ders = np.stack([np.asarray(c.d if c.d is not None else np.zeros_like(c.v), dtype=float) for c in cols], axis=-1)
    return values, ders


def constraint_values(res: BatchResult, roll_stiffness_min: float) -> tuple[np.ndarray, np.ndarray | None]:
    """``g = 1 - k_roll / k_ref`` (feasible where ``g <= 0``), shape ``(n_designs,)``, and its derivative."""
    k = _duals(res)["roll_stiffness"]
    g = 1.0 - k / roll_stiffness_min
    return np.asarray(g.v, dtype=float), None if g.d is None else np.asarray(g.d, dtype=float)
