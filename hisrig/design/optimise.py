"""Multi-objective design optimisation of each design set (thesis §8.4-§8.5), with checkpoints.

Two methods, both on pymoo (the ``[optimise]`` extra):

``nsga2``
    pymoo's NSGA-II on the unit cube for the whole budget.
``hisrig``
    NSGA-II for a fifth of the budget, then gradient refinement for a tenth: points spread over the
    current front are each moved onto the Pareto front by a Pascoletti-Serafini scalarisation
    (minimise ``t`` subject to ``(f_i(u) - f_i(u_0)) / range_i <= w_i t`` and the roll-stiffness
    constraint; ``w = 1``; from the extreme point of objective ``i``, that objective alone is
    minimised), solved by SLSQP with the exact Jacobians of :meth:`SetProblem.jacobian`.  The
    refined designs
    join NSGA-II's population, which evolves for the rest of the budget.  A Jacobian row costs
    :data:`TANGENT_COST` evaluations in the budget.

Every evaluation is kept in an archive; the Pareto set is the non-dominated feasible part of
the archive.  A checkpoint (one pickle per set, written atomically) after every generation and
every refined point lets ``resume=True`` continue a killed run to the same result.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hisrig.atomic import replace_file
from hisrig.design.executor import Executor, InlineExecutor
from hisrig.design.pareto import base_points, nondominated, spread_indices, utopia
from hisrig.design.problem import SetProblem, evaluate_chunk, split_rows
from hisrig.errors import HisrigError

__all__ = ["TANGENT_COST", "Archive", "SetResult", "optimise_set"]

TANGENT_COST = 3
"""Budget charged per derivative row (a dual row costs about three plain rows; the benchmark
prints the measured ratio)."""

GA_FRACTION = 0.2
"""Share of the budget the ``hisrig`` method gives NSGA-II before refining (early: the refined
points then take part in most of NSGA-II's run; benchmarks/bench_optimise.py compares)."""

REFINE_FRACTION = 0.1
"""Share of the budget for the gradient refinement; NSGA-II then continues with the refined
designs in its population."""

REFINE_ITERATIONS = 8
"""SLSQP iterations per refined point."""

CHECKPOINT_VERSION = 1

Progress = Callable[[int, int], None]


@dataclass
class Archive:
    """Every evaluated design of a set: unit coordinates, objectives, constraints."""

    u: np.ndarray
    f: np.ndarray
    g: np.ndarray
    evaluations: int = 0

    @classmethod
    def empty(cls, n_var: int, n_obj: int, n_constr: int) -> Archive:
        """An archive with no designs."""
        return cls(np.zeros((0, n_var)), np.zeros((0, n_obj)), np.zeros((0, n_constr)))

    def add(self, u: np.ndarray, f: np.ndarray, g: np.ndarray, cost: int | None = None) -> None:
        """Append designs; ``cost`` evaluations are charged (default: one per design)."""
        self.u = np.vstack([self.u, u])
        self.f = np.vstack([self.f, f])
        self.g = np.vstack([self.g, g])
        self.evaluations += int(u.shape[0] if cost is None else cost)

    def feasible(self) -> np.ndarray:
        """Rows that satisfy every constraint."""
        return np.all(self.g <= 0.0, axis=1) if self.g.shape[1] else np.ones(self.u.shape[0], dtype=bool)

    def front(self) -> np.ndarray:
        """Indices of the non-dominated feasible rows."""
        return nondominated(self.f, self.feasible())


@dataclass
class SetResult:
    """The outcome for one design set."""

    name: str
    problem: SetProblem
    archive: Archive
    method: str
    budget: int
    seed: int
    executor: str = ""
    pareto: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def __post_init__(self) -> None:
        self.pareto = self.archive.front()

    @property
    def pareto_f(self) -> np.ndarray:
        """Objectives of the Pareto set, shape (n_pareto, n_obj)."""
        return self.archive.f[self.pareto]

    @property
    def pareto_u(self) -> np.ndarray:
        """Unit designs of the Pareto set."""
        return self.archive.u[self.pareto]

    def point(self, row: int) -> dict[str, Any]:
        """``{"design", "objectives"}`` of Pareto row ``row``."""
        u = self.pareto_u[row]
        design = self.problem.design_dicts(u[None])[0]
        return {"design": design, "objectives": dict(zip(self.problem.objectives, self.pareto_f[row].tolist(), strict=True))}

    def to_dict(self) -> dict[str, Any]:
        """The JSON document of the set (``--json`` shape)."""
        names = self.problem.objectives
        doc: dict[str, Any] = {
            "name": self.name,
            "fixed": dict(self.problem.dset.fixed),
            "method": self.method,
            "seed": self.seed,
            "budget": self.budget,
            "evaluations": self.archive.evaluations,
            "roll_stiffness_min": self.problem.roll_stiffness_min,
            "pareto": [self.point(i) for i in range(len(self.pareto))],
        }
        if len(self.pareto):
            f = self.pareto_f
            doc["utopia"] = dict(zip(names, utopia(f).tolist(), strict=True))
            bp = base_points(f, names)
            doc["compromise"] = self.point(bp["N_min"])
            doc["base_points"] = {k: self.point(v) for k, v in bp.items()}
        else:
            doc["utopia"] = None
            doc["compromise"] = None
            doc["base_points"] = {}
        return doc


# ----------------------------------------------------------------------------- checkpoints


def run_key(problem: SetProblem, method: str, budget: int, population: int, seed: int, batch_size: int) -> str:
    """A digest of everything that determines a set's run (a checkpoint must match it)."""
    doc = {
        "rig": problem.rig_dict, "set": problem.dset.name, "fixed": dict(problem.dset.fixed),
        "variables": [v.to_dict() for v in problem.dset.variables], "objectives": list(problem.objectives),
        "ride": problem.ride.to_dict(), "k_ref": problem.roll_stiffness_min, "method": method, "budget": budget,
        "population": population, "seed": seed, "batch_size": batch_size, "version": CHECKPOINT_VERSION,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _save(path: Path | None, state: dict[str, Any]) -> None:
    if path is not None:
        replace_file(path, pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL))


def _load(path: Path, key: str) -> dict[str, Any]:
    try:
        state = pickle.loads(path.read_bytes())
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError) as err:
        raise HisrigError(f"{path}: not a readable checkpoint: {err}") from err
    if not isinstance(state, dict) or state.get("key") != key:
        raise HisrigError(
            f"{path}: the checkpoint belongs to a different run (plan, rig, budget, seed or batch size changed); "
            "use another --out or remove it"
        )
    return state


# ----------------------------------------------------------------------------- the optimiser


class _PymooProblem:
    """Problem metadata for pymoo (evaluation happens outside, by ask and tell)."""

    @staticmethod
    def make(n_var: int, n_obj: int, n_constr: int) -> Any:
        from pymoo.core.problem import Problem

        return Problem(n_var=n_var, n_obj=n_obj, n_ieq_constr=n_constr, xl=0.0, xu=1.0)


def _evaluate(problem: SetProblem, u: np.ndarray, executor: Executor, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    chunks = split_rows(u, batch_size)
    results = executor.map(evaluate_chunk, [(problem, c) for c in chunks])
    return np.vstack([r[0] for r in results]), np.vstack([r[1] for r in results])


def _nsga2(population: int | None) -> Any:
    from pymoo.algorithms.moo.nsga2 import NSGA2

    return NSGA2() if population is None else NSGA2(pop_size=population)


def optimise_set(
    problem: SetProblem,
    *,
    method: str = "hisrig",
    budget: int = 4000,
    population: int | None = 40,
    seed: int = 1,
    batch_size: int = 64,
    executor: Executor | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    stop_after: int | None = None,
) -> SetResult:
    """Optimise one design set within ``budget`` model evaluations.

    Parameters
    ----------
    problem : SetProblem
    method : {"hisrig", "nsga2"}
    budget : int
        Model evaluations (a Jacobian row counts :data:`TANGENT_COST`).
    population : int or None
        NSGA-II population (None: pymoo's default).
    seed : int
        Seed of the optimiser's random state.
    batch_size : int
        Designs per evaluation chunk (fixed, so results do not depend on the executor).
    executor : Executor, optional
        Where the NSGA-II generations are evaluated (default: in process).
    checkpoint : Path, optional
        Checkpoint file, rewritten after every generation and refined point.
    resume : bool
        Continue from ``checkpoint`` when it exists (it must belong to the same run).
    progress : callable, optional
        ``progress(evaluations, budget)`` after every step.
    stop_after : int, optional
        Stop (as if killed) once this many steps have run; for tests of ``resume``.
    """
    if method not in ("hisrig", "nsga2"):
        raise ValueError(f"method {method!r} is not one of hisrig, nsga2")
    executor = executor or InlineExecutor()
    key = run_key(problem, method, budget, population or 0, seed, batch_size)
    if method == "nsga2":
        limits = {"ga1": budget}
    else:
        limits = {"ga1": max(1, int(GA_FRACTION * budget)), "refine": int((GA_FRACTION + REFINE_FRACTION) * budget),
                  "ga2": budget}
    state: dict[str, Any]
    if resume and checkpoint is not None and checkpoint.exists():
        state = _load(checkpoint, key)
    else:
        algo = _nsga2(population)
        algo.setup(_PymooProblem.make(problem.n_var, problem.n_obj, problem.n_constr), seed=seed, verbose=False)
        state = {"key": key, "stage": "ga1", "algorithm": algo, "archive": Archive.empty(problem.n_var, problem.n_obj, problem.n_constr),
                 "refine": None}
    archive: Archive = state["archive"]
    steps = 0

    def step_done() -> None:
        nonlocal steps
        _save(checkpoint, state)
        if progress is not None:
            progress(min(archive.evaluations, budget), budget)
        steps += 1
        if stop_after is not None and steps >= stop_after:
            raise _Stopped

    try:
        if state["stage"] == "ga1":
            _generations(problem, state, limits["ga1"], executor, batch_size, step_done)
            state["stage"] = "refine" if method == "hisrig" else "done"
            step_done()
        if state["stage"] == "refine":
            _refine(problem, archive, limits["refine"], state, step_done)
            _inject(state, problem)
            state["stage"] = "ga2"
            step_done()
        if state["stage"] == "ga2":
            _generations(problem, state, limits["ga2"], executor, batch_size, step_done)
            state["stage"] = "done"
            step_done()
    except _Stopped:
        pass
    return SetResult(problem.dset.name, problem, archive, method, budget, seed, executor.description)


def _generations(
    problem: SetProblem, state: dict[str, Any], limit: int, executor: Executor, batch_size: int,
    step_done: Callable[[], None],
) -> None:
    """NSGA-II generations (ask, evaluate, tell) until the archive holds ``limit`` evaluations."""
    algo = state["algorithm"]
    archive: Archive = state["archive"]
    while archive.evaluations < limit:
        pop = algo.ask()
        remaining = limit - archive.evaluations
        if len(pop) > remaining:
            pop = pop[:remaining]
        u = np.clip(pop.get("X"), 0.0, 1.0)
        f, g = _evaluate(problem, u, executor, batch_size)
        pop.set("F", f)
        if problem.n_constr:
            pop.set("G", g)
        algo.tell(infills=pop)
        archive.add(u, f, g)
        step_done()


def _inject(state: dict[str, Any], problem: SetProblem) -> None:
    """Hand the refined designs to NSGA-II as offspring (its survival keeps the good ones)."""
    from pymoo.core.population import Population

    ref = state.get("refine") or {}
    out = ref.get("out", [])
    if not out:
        return
    pop = Population.new("X", np.array([o[0] for o in out]))
    pop.set("F", np.array([o[1] for o in out]))
    if problem.n_constr:
        pop.set("G", np.array([o[2] for o in out]))
    state["algorithm"].tell(infills=pop)


class _Stopped(Exception):
    """Raised by ``stop_after`` to end a run early (tests of resume)."""


class _Budget(Exception):
    """The refinement ran out of budget."""


def _refine(problem: SetProblem, archive: Archive, budget: int, state: dict[str, Any], step_done: Callable[[], None]) -> None:
    """Move points spread over the front onto the Pareto front (Pascoletti-Serafini + SLSQP)."""
    n_var = problem.n_var
    per_jac = 1 + TANGENT_COST * n_var  # a Jacobian with its value
    if state["refine"] is None:
        front = archive.front()
        if front.size == 0:
            return
        f = archive.f[front]
        lo, hi = f.min(axis=0), f.max(axis=0)
        span = np.where(hi > lo, hi - lo, np.abs(lo) + 1e-12)
        n_points = max(problem.n_obj + 1, (budget - archive.evaluations) // (5 * per_jac))
        starts = [int(front[i]) for i in spread_indices(f, min(n_points, front.size))]
        extremes = [int(front[i]) for i in np.argmin(f, axis=0)]
        # extremes: minimise that objective alone (weight inf marks "the others are free")
        weights = [np.where(np.eye(problem.n_obj)[extremes.index(i)] > 0, 1.0, np.inf) if i in extremes
                   else np.ones(problem.n_obj) for i in starts]
        state["refine"] = {"starts": starts, "weights": weights, "done": 0, "span": span, "out": []}
    ref = state["refine"]
    span = ref["span"]
    while archive.evaluations + 3 * per_jac <= budget:
        if ref["done"] >= len(ref["starts"]):  # every start refined and budget left: start from the new front
            front = archive.front()
            fresh = [int(i) for i in front if int(i) not in set(ref["starts"])]
            if not fresh:
                break
            f = archive.f[fresh]
            n_more = max(1, (budget - archive.evaluations) // (5 * per_jac))
            more = [fresh[i] for i in spread_indices(f, min(n_more, len(fresh)))]
            ref["starts"] += more
            ref["weights"] += [np.ones(problem.n_obj)] * len(more)
        i0 = ref["starts"][ref["done"]]
        w = ref["weights"][ref["done"]]
        u0, f0 = archive.u[i0].copy(), archive.f[i0].copy()
        try:
            u_end, f_end, g_end = _refine_one(problem, archive, budget, u0, f0, archive.g[i0].copy(), w, span)
        except _Budget:
            step_done()
            break
        if np.all(g_end <= 0) and (np.all(f_end <= f0) or not np.all(np.isfinite(w))):
            ref["out"].append((u_end, f_end, g_end))
        ref["done"] += 1
        step_done()


def _refine_one(
    problem: SetProblem, archive: Archive, budget: int, u0: np.ndarray, f0: np.ndarray, g0: np.ndarray,
    w: np.ndarray, span: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Pascoletti-Serafini refinement from ``u0`` along ``w`` (raises _Budget when out of budget)."""
    from scipy.optimize import minimize

    n_var = problem.n_var
    per_jac = 1 + TANGENT_COST * n_var  # a Jacobian with its value
    values: dict[bytes, tuple[np.ndarray, np.ndarray]] = {u0.tobytes(): (f0, g0)}
    jacs: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def value_at(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.clip(u, 0.0, 1.0)
        k = u.tobytes()
        if k not in values:
            if archive.evaluations + 1 > budget:
                raise _Budget
            f, g = problem.evaluate(u[None])
            archive.add(u[None], f, g)
            values[k] = (f[0], g[0])
        return values[k]

    def jac_at(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = np.clip(u, 0.0, 1.0)
        k = u.tobytes()
        if k not in jacs:
            known = k in values
            cost = per_jac - 1 if known else per_jac  # the value row of a known design is free
            if archive.evaluations + cost > budget:
                raise _Budget
            f, g, jf, jg = problem.jacobian(u[None])
            if known:
                archive.evaluations += cost
            else:
                archive.add(u[None], f, g, cost=cost)
                values[k] = (f[0], g[0])
            jacs[k] = (jf[0], jg[0])
        return jacs[k]

    on = np.isfinite(w)  # objectives held by the scalarisation (the others are free)
    w_on = w[on]

    def cons(z: np.ndarray) -> np.ndarray:
        f, g = value_at(z[:-1])
        return np.concatenate([w_on * z[-1] - (f[on] - f0[on]) / span[on], -g])

    def cons_jac(z: np.ndarray) -> np.ndarray:
        jf, jg = jac_at(z[:-1])
        top = np.hstack([-jf[on] / span[on, None], w_on[:, None]])
        bottom = np.hstack([-jg, np.zeros((jg.shape[0], 1))])
        return np.vstack([top, bottom])

    z0 = np.append(u0, 0.0)
    bounds = [(0.0, 1.0)] * n_var + [(None, None)]
    sol = minimize(
        lambda z: z[-1], z0, jac=lambda z: np.append(np.zeros(n_var), 1.0), method="SLSQP",
        bounds=bounds, constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
        options={"maxiter": REFINE_ITERATIONS, "ftol": 1e-7},
    )
    u_end = np.clip(sol.x[:-1], 0.0, 1.0)
    f_end, g_end = value_at(u_end)
    return u_end, f_end, g_end
