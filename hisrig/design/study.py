"""The whole ch. 8 study of a plan: every design set, the HIS-versus-conventional comparison and
the sensitivity analysis, as one JSON-ready document.

The comparison answers the thesis' question at equal roll stiffness (every set is held to the
same roll-stiffness threshold): the objectives of all sets are scaled to [0, 1] over the union of
their Pareto sets; per set, the compromise is its Pareto point nearest the common utopia point
in that scaling, and its distance measures how good a compromise the suspension allows.  HIS
improves the compromise when an HIS set's distance is below the conventional set's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hisrig.design.batch import evaluate_designs
from hisrig.design.executor import Executor, InlineExecutor
from hisrig.design.optimise import SetResult, optimise_set
from hisrig.design.pareto import hypervolume, nondominated
from hisrig.design.plan import Plan
from hisrig.design.problem import SetProblem
from hisrig.design.sensitivity import sensitivity_analysis

__all__ = ["compare_sets", "run_study"]


def _roll_stiffness(res: SetResult, design: Mapping[str, float]) -> float:
    cols = {k: np.array([v]) for k, v in design.items()}
    return float(evaluate_designs(res.problem.rig(), cols, res.problem.ride).indices["roll_stiffness"][0])


def compare_sets(results: list[SetResult]) -> dict[str, Any]:
    """The common-scale comparison of the sets (see the module docstring).

    Returns
    -------
    dict
        ``{"scale": {"lower", "upper"}, "sets": {NAME: {"distance", "point", "hypervolume",
        "dominates_conventional"}}, "best": NAME, "his_improves": bool | None, "best_his": NAME}``.
    """
    fronts = {r.name: r.pareto_f for r in results if len(r.pareto)}
    if not fronts:
        return {"sets": {}, "best": None, "his_improves": None, "best_his": None}
    names = results[0].problem.objectives
    union = np.vstack(list(fronts.values()))
    union = union[nondominated(union)]
    lo, hi = union.min(axis=0), union.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    conv = next((r for r in results if r.problem.rig().hydraulics.arrangement == "none"), None)
    out: dict[str, Any] = {"scale": {"lower": dict(zip(names, lo.tolist(), strict=True)),
                                     "upper": dict(zip(names, hi.tolist(), strict=True))}, "sets": {}}
    for r in results:
        if not len(r.pareto):
            continue
        z = (r.pareto_f - lo) / span
        d = np.linalg.norm(z, axis=1)
        i = int(np.argmin(d))
        point = r.point(i)
        point["roll_stiffness"] = _roll_stiffness(r, point["design"])
        entry: dict[str, Any] = {
            "distance": float(d[i]),
            "point": point,
            "hypervolume": hypervolume(z, np.full(z.shape[1], 1.1)),
            "utopia": dict(zip(names, r.pareto_f.min(axis=0).tolist(), strict=True)),
        }
        if conv is not None and r is not conv and len(conv.pareto):
            cf = conv.pareto_f
            dom = np.array([np.any(np.all(r.pareto_f <= c, axis=1) & np.any(r.pareto_f < c, axis=1)) for c in cf])
            entry["dominates_conventional"] = float(dom.mean())
        out["sets"][r.name] = entry
    dist = {k: v["distance"] for k, v in out["sets"].items()}
    out["best"] = min(dist, key=lambda k: dist[k])
    his = {k: v for k, v in dist.items() if conv is None or k != conv.name}
    out["best_his"] = min(his, key=lambda k: his[k]) if his else None
    out["his_improves"] = None if conv is None or conv.name not in dist or not his else bool(min(his.values()) < dist[conv.name])
    return out


def run_study(
    plan: Plan,
    *,
    budget: int | None = None,
    executor: Executor | None = None,
    checkpoint_dir: Path | None = None,
    resume: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
    sensitivity: bool = True,
) -> tuple[dict[str, Any], list[SetResult]]:
    """Optimise every set of ``plan``, compare them and analyse the sensitivity.

    Parameters
    ----------
    plan : Plan
    budget : int, optional
        Evaluations per set (default: the plan's).
    executor : Executor, optional
        Where the NSGA-II generations run.
    checkpoint_dir : Path, optional
        One checkpoint per set in this folder (``SET.ckpt``).
    resume : bool
        Continue from the checkpoints.
    progress : callable, optional
        ``progress(set_name, evaluations, budget)``.
    sensitivity : bool
        Run the sensitivity analysis from the base points of ``plan.sensitivity_set``.

    Returns
    -------
    (dict, list of SetResult)
        The ``optimise --json`` document and the raw results.
    """
    executor = executor or InlineExecutor()
    base = plan.base_rig()
    n_eval = budget or plan.budget
    results = []
    for dset in plan.sets:
        problem = SetProblem.from_plan(plan, base, dset)
        ckpt = checkpoint_dir / f"{dset.name}.ckpt" if checkpoint_dir is not None else None
        cb = (lambda e, b, name=dset.name: progress(name, e, b)) if progress else None
        results.append(
            optimise_set(
                problem, method=plan.method, budget=n_eval, population=plan.population, seed=plan.seed,
                batch_size=plan.batch_size, executor=executor, checkpoint=ckpt, resume=resume, progress=cb,
            )
        )
    variables: dict[str, dict[str, Any]] = {}  # every key once, bounds the union over the sets (each set has its own)
    for dset in plan.sets:
        for v in dset.variables:
            d = variables.setdefault(v.key, v.to_dict())
            d["lower"], d["upper"] = min(d["lower"], v.lower), max(d["upper"], v.upper)
    comparison = compare_sets(results)
    sets_doc = []
    for r in results:
        d = r.to_dict()
        d["variables"] = [v.to_dict() for v in r.problem.dset.variables]
        d["hypervolume"] = comparison["sets"].get(r.name, {}).get("hypervolume")
        sets_doc.append(d)
    doc: dict[str, Any] = {
        "plan": plan.name,
        "rig": base.name,
        "objectives": list(plan.objectives),
        "roll_stiffness": plan.roll_mode,
        "roll_stiffness_min": results[0].problem.roll_stiffness_min if results else None,
        "ride": plan.ride.to_dict(),
        "method": plan.method,
        "executor": executor.description,
        "variables": list(variables.values()),
        "sets": sets_doc,
        "comparison": comparison,
        "hypervolume_note": "hypervolume of each Pareto set with the objectives scaled to [0, 1] over the union "
                            "of all sets' Pareto sets, reference point 1.1 in every objective",
        "sensitivity": [],
        "sensitivity_summary": {},
    }
    if sensitivity and plan.sensitivity_set:
        r = next(x for x in results if x.name == plan.sensitivity_set)
        if len(r.pareto):
            bp = r.to_dict()["base_points"]
            keys = [v.key for v in r.problem.dset.variables] + list(plan.sensitivity_mechanical)
            objs = [o for o in plan.objectives if o != "J4_roll_compliance"]
            sa = sensitivity_analysis(r.problem.rig(), {k: v["design"] for k, v in bp.items()}, keys,
                                      plan.sensitivity_factors, objs, plan.ride)
            doc["sensitivity"] = [
                {"set": r.name, "base_point": name, "design": bp[name]["design"], "objectives": bp[name]["objectives"],
                 "local": p["local"], "sweeps": p["sweeps"]}
                for name, p in sa["base_points"].items()
            ]
            doc["sensitivity_summary"] = sa["summary"]
    return doc, results
