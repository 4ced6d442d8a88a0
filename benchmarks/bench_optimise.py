"""Design optimisation (issue 13): evaluation throughput and hisrig's optimiser against pymoo's NSGA-II.

1. Batch evaluation: design evaluations per second of the ride objectives (the plan's 200-point
   band) against the scalar reference model ``ride_indices`` one design at a time (the anchor),
   how the cost grows with designs per batch and with frequencies, two local processes, and the
   cost of a derivative row.  Goal: >= 500 designs/s on the 2-core machine.
2. Optimiser: hisrig's method (NSGA-II + gradient refinement) and pymoo's default NSGA-II
   (population 100) and NSGA-II with hisrig's population, at the same budget and seeds; the
   hypervolume ratio (goal > 1) and each against a reference front from 20x the budget (goal:
   within 1 %).  Hypervolumes use objectives scaled to [0, 1] over the reference front, reference
   point 1.1.

    python benchmarks/bench_optimise.py [--budget N] [--seeds 1,2,3] [--set his-20bar] [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from hisrig.design.executor import ProcessExecutor
from hisrig.design.optimise import TANGENT_COST, optimise_set
from hisrig.design.pareto import hypervolume, nondominated, spread_indices
from hisrig.design.plan import load_plan
from hisrig.design.problem import SetProblem, evaluate_chunk, split_rows
from hisrig.model.ride import ride_indices


def best_of(fn, repeat: int = 3) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def throughput(plan, pr: SetProblem) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    u = rng.random((1024, pr.n_var))
    pr.evaluate(u[:8])
    print(f"batch evaluation, set {pr.dset.name} ({pr.n_var} variables), band {plan.ride.n} frequencies, load {os.getloadavg()[0]:.1f}")
    t_ref = best_of(lambda: [ride_indices(pr.rig().with_values(d), n=plan.ride.n) for d in pr.design_dicts(u[:20])], 2) / 20
    print(f"  anchor: scalar model ride_indices, one design at a time : {1 / t_ref:8.0f} designs/s")
    for n in (1, 8, 64, 256, 1024):
        t = best_of(lambda n=n: pr.evaluate(u[:n]))
        print(f"  batch of {n:5d} designs                                 : {n / t:8.0f} designs/s  ({t_ref * n / t:5.1f} x anchor)")
    print("  cost per design against frequencies (batch of 256):")
    from dataclasses import replace

    base = None
    for nf in (50, 100, 200, 400, 800):
        pr_f = replace(pr, ride=replace(pr.ride, n=nf))
        t = best_of(lambda p=pr_f: p.evaluate(u[:256])) / 256
        base = base or t / nf
        print(f"    {nf:4d} frequencies: {t * 1e6:8.1f} us/design  ({t / nf / base:4.2f} x the per-frequency cost at 50)")
    chunks = split_rows(u, plan.batch_size)
    t1 = best_of(lambda: [evaluate_chunk(pr, c) for c in chunks], 2)
    ex = ProcessExecutor(2)
    try:
        ex.map(evaluate_chunk, [(pr, chunks[0])] * 2)  # start both workers
        t2 = best_of(lambda: ex.map(evaluate_chunk, [(pr, c) for c in chunks]), 2)
    finally:
        ex.close()
    print(f"  1024 designs in chunks of {plan.batch_size}, in process          : {1024 / t1:8.0f} designs/s")
    print(f"  same on 2 local processes (--jobs 2)                   : {1024 / t2:8.0f} designs/s  (goal >= 500)")
    tj = best_of(lambda: pr.jacobian(u[:64])) / (64 * pr.n_var)
    tv = best_of(lambda: pr.evaluate(u[:64])) / 64
    print(f"  a derivative row costs {tj / tv:.2f} plain rows (the optimiser charges {TANGENT_COST})")


def optimiser(plan, pr: SetProblem, budget: int, seeds: list[int]) -> None:  # type: ignore[no-untyped-def]
    print(f"\noptimiser, set {pr.dset.name}, budget {budget} evaluations, seeds {seeds}, load {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    big = [optimise_set(pr, method=m, budget=20 * budget, population=p, seed=99)
           for m, p in (("nsga2", None), ("hisrig", plan.population))]
    ref = np.vstack([r.pareto_f for r in big])
    ref = ref[nondominated(ref)]
    lo, hi = ref.min(axis=0), ref.max(axis=0)

    def hv(f: np.ndarray) -> float:
        return hypervolume((f - lo) / (hi - lo), np.full(f.shape[1], 1.1))

    hv_ref = hv(ref)
    print(f"  reference front: {len(ref)} designs from NSGA-II and hisrig at {20 * budget} evaluations each "
          f"({time.perf_counter() - t0:.0f} s)")
    runs = {"pymoo NSGA-II (defaults, pop 100)": ("nsga2", None),
            f"pymoo NSGA-II (pop {plan.population})": ("nsga2", plan.population),
            f"hisrig (NSGA-II pop {plan.population} + gradient refinement)": ("hisrig", plan.population)}
    table: dict[str, list[float]] = {}
    sizes: list[int] = []
    for label, (m, p) in runs.items():
        vals = []
        for s in seeds:
            t = time.perf_counter()
            r = optimise_set(pr, method=m, budget=budget, population=p, seed=s)
            assert r.archive.evaluations <= budget
            vals.append(hv(r.pareto_f))
            sizes.append(len(r.pareto))
            print(f"    {label:58s} seed {s}: HV {vals[-1]:.4f} = {vals[-1] / hv_ref:.4f} of the reference, "
                  f"{r.archive.evaluations} evaluations, {time.perf_counter() - t:.1f} s")
        table[label] = vals
    keys = list(table)
    hisrig, default, same_pop = (np.array(table[k]) for k in (keys[2], keys[0], keys[1]))
    print(f"  hypervolume ratio hisrig / pymoo NSGA-II defaults : {np.mean(hisrig / default):.4f} "
          f"(per seed {', '.join(f'{x:.4f}' for x in hisrig / default)})  goal > 1")
    print(f"  hypervolume ratio hisrig / NSGA-II same population : {np.mean(hisrig / same_pop):.4f} "
          f"(per seed {', '.join(f'{x:.4f}' for x in hisrig / same_pop)})")
    for k, v in table.items():
        gap = 1 - np.mean(v) / hv_ref
        print(f"  {k:58s}: {100 * gap:5.2f} % below the reference front (goal within 1 %)")
    n = int(np.mean(sizes))
    sub = hv(ref[spread_indices(ref, n)])
    print(f"  bound from the number of points: {n} well-spread designs of the reference front itself are "
          f"{100 * (1 - sub / hv_ref):.2f} % below it (the runs' fronts hold {min(sizes)}-{max(sizes)} designs)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=int, default=1500)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--set", default="his-20bar")
    ap.add_argument("--quick", action="store_true", help="budget 500, seeds 1,2")
    args = ap.parse_args()
    if args.quick:
        args.budget, args.seeds = 500, "1,2"
    plan = load_plan("thesis-ch8")
    dset = next(s for s in plan.sets if s.name == args.set)
    pr = SetProblem.from_plan(plan, plan.base_rig(), dset)
    throughput(plan, pr)
    optimiser(plan, pr, args.budget, [int(s) for s in args.seeds.split(",")])


if __name__ == "__main__":
    main()
