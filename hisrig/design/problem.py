"""One design set as an optimisation problem on the unit cube: objectives, constraint, Jacobians.

A :class:`SetProblem` is small and picklable (the rig travels as its nested mapping), so the
evaluation of a chunk of designs can run in another process or on a Dask worker:
:func:`evaluate_chunk` is the unit of work.  Designs are rows of unit coordinates ``u`` in
``[0, 1]^n_var`` (see :class:`~hisrig.design.plan.Variable`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from hisrig.design.batch import BatchResult, RideSettings, evaluate_designs
from hisrig.design.objectives import constraint_values, objective_values
from hisrig.design.plan import DesignSet, Plan
from hisrig.model.params import RigParams, default_rig

__all__ = ["SetProblem", "evaluate_chunk", "reference_roll_stiffness", "rig_from_dict"]


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


@lru_cache(maxsize=16)
def _rig_from_items(items: tuple[tuple[str, Any], ...]) -> RigParams:
    return default_rig().with_values(dict(items))


def rig_from_dict(d: Mapping[str, Any]) -> RigParams:
    """Rebuild (and validate) a rig from :meth:`RigParams.to_dict` (cached per process)."""
    flat = _flatten(d)
    return _rig_from_items(tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in sorted(flat.items())))


def reference_roll_stiffness(rig: RigParams, reference: Mapping[str, Any], settings: RideSettings) -> float:
    """Static roll stiffness of the reference vehicle (the rig with the reference values) [N m/rad]."""
    res = evaluate_designs(rig.with_values(dict(reference)), {}, settings)
    return float(res.indices["roll_stiffness"][0])


@dataclass(frozen=True)
class SetProblem:
    """The optimisation problem of one design set.

    Attributes
    ----------
    rig_dict : mapping
        The set's rig (base rig with the set's fixed values), as :meth:`RigParams.to_dict`.
    dset : DesignSet
    objectives : tuple of str
    ride : RideSettings
    roll_stiffness_min : float or None
        Constraint threshold [N m/rad] (None: unconstrained).
    """

    rig_dict: Mapping[str, Any]
    dset: DesignSet
    objectives: tuple[str, ...]
    ride: RideSettings
    roll_stiffness_min: float | None

    @classmethod
    def from_plan(cls, plan: Plan, base: RigParams, dset: DesignSet) -> SetProblem:
        """The problem of ``dset`` in ``plan`` on rig ``base``."""
        k_ref = None
        if plan.roll_mode == "constraint":
            k_ref = reference_roll_stiffness(base, plan.reference, plan.ride)
        return cls(dset.rig(base).to_dict(), dset, plan.objectives, plan.ride, k_ref)

    @property
    def n_var(self) -> int:
        """Number of design variables."""
        return len(self.dset.variables)

    @property
    def n_obj(self) -> int:
        """Number of objectives."""
        return len(self.objectives)

    @property
    def n_constr(self) -> int:
        """Number of inequality constraints (0 or 1)."""
        return 0 if self.roll_stiffness_min is None else 1

    def rig(self) -> RigParams:
        """The set's rig."""
        return rig_from_dict(self.rig_dict)

    def batch(self, u: np.ndarray, tangents: Mapping[str, np.ndarray] | None = None) -> BatchResult:
        """The batch evaluation of unit designs ``u``, shape ``(n, n_var)``."""
        return evaluate_designs(self.rig(), self.dset.designs(u), self.ride, tangents=tangents)

    def evaluate(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Objectives ``F`` (n, n_obj) and constraints ``G`` (n, n_constr; feasible where <= 0)."""
        u = np.atleast_2d(np.asarray(u, dtype=float))
        res = self.batch(u)
        f, _ = objective_values(res, self.objectives)
        g = np.zeros((u.shape[0], 0))
        if self.roll_stiffness_min is not None:
            g = constraint_values(res, self.roll_stiffness_min)[0][:, None]
        return f, g

    def jacobian(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``F, G`` and their exact derivatives with respect to ``u``: ``dF`` (n, n_obj, n_var), ``dG``.

        One batch of ``n * n_var`` rows, each carrying the derivative along one unit coordinate.
        """
        u = np.atleast_2d(np.asarray(u, dtype=float))
        n, m = u.shape
        rows = np.repeat(u, m, axis=0)  # design i, direction j at row i*m + j
        x = self.dset.designs(rows)
        seeds = {}
        for j, v in enumerate(self.dset.variables):
            seed = np.zeros(n * m)
            seed[j::m] = v.dvalue_du(x[v.key][j::m])
            seeds[v.key] = seed
        res = evaluate_designs(self.rig(), x, self.ride, tangents=seeds)
        f, df = objective_values(res, self.objectives)
        assert df is not None
        f0 = f[::m]
        jac_f = df.reshape(n, m, -1).transpose(0, 2, 1)
        g0 = np.zeros((n, 0))
        jac_g = np.zeros((n, 0, m))
        if self.roll_stiffness_min is not None:
            g, dg = constraint_values(res, self.roll_stiffness_min)
            assert dg is not None
            g0 = g[::m][:, None]
            jac_g = dg.reshape(n, 1, m)
        return f0, g0, jac_f, jac_g

    def design_dicts(self, u: np.ndarray) -> list[dict[str, float]]:
        """Each unit design as ``{dotted key: value}``."""
        cols = self.dset.designs(np.atleast_2d(u))
        n = np.atleast_2d(u).shape[0]
        return [{k: float(v[i]) for k, v in cols.items()} for i in range(n)]


def evaluate_chunk(problem: SetProblem, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The unit of distributed work: ``problem.evaluate(u)`` (module level, so it pickles)."""
    return problem.evaluate(u)


def split_rows(u: np.ndarray, batch_size: int) -> Sequence[np.ndarray]:
    """Rows of ``u`` in consecutive chunks of ``batch_size`` (the last may be shorter)."""
    return [u[i : i + batch_size] for i in range(0, u.shape[0], batch_size)]
