"""``hisrig optimise``: Pareto-optimal designs and sensitivities of a plan (thesis ch. 8)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hisrig.cli._common import add_json_argument, add_rig_arguments, format_table, print_json
from hisrig.cli._progress import Progress
from hisrig.errors import HisrigError

_OUTPUTS = ("optimise.json", "report.html")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``optimise``."""
    p = subparsers.add_parser(
        "optimise",
        help="Pareto-optimal HIS and conventional designs, compromise and sensitivities (thesis ch. 8)",
        description="Optimise every design set of a plan (default: the embedded thesis-ch8) for ride comfort, "
        "working space and road holding at equal roll stiffness, then analyse the sensitivities.",
    )
    p.add_argument("plan", nargs="?", default="thesis-ch8", help="plan TOML file or embedded plan name [thesis-ch8]")
    add_rig_arguments(p)
    p.set_defaults(rig=None)
    p.add_argument("--budget", type=int, help="model evaluations per design set (default: the plan's)")
    p.add_argument("--seed", type=int, help="optimiser seed (default: the plan's)")
    p.add_argument("--method", choices=["hisrig", "nsga2"], help="hisrig (NSGA-II + gradient refinement) or nsga2")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=1, help="local worker processes for the evaluations (1)")
    where.add_argument("--scheduler", metavar="ADDR", help="run the evaluations on a Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--out", metavar="DIR", help="write optimise.json, CSVs, plots, report.html and checkpoints to DIR")
    p.add_argument("--resume", action="store_true", help="continue the run whose checkpoints are in --out DIR")
    p.add_argument("--quick", action="store_true", help="the plan's quick budget (a short run)")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the sensitivity analysis")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hisrig.design.plan import load_plan

    plan = load_plan(args.plan, args.rig, args.overrides)
    opts: dict[str, Any] = {}
    if args.seed is not None:
        opts["seed"] = args.seed
    if args.method:
        opts["method"] = args.method
    if opts:
        plan = plan.with_options(**opts)
    budget = args.budget if args.budget is not None else (plan.quick_budget if args.quick else plan.budget)
    if budget < 10:
        raise HisrigError(f"--budget must be at least 10 evaluations, got {budget}")
    out = Path(args.out) if args.out else None
    ckpt_dir = None
    if out is not None:
        ckpt_dir = out / "checkpoints"
        if not args.resume and ((ckpt_dir.exists() and any(ckpt_dir.iterdir())) or any((out / f).exists() for f in _OUTPUTS)):
            raise HisrigError(f"{out}: holds an earlier run; add --resume to continue it, or choose another --out")
        if args.resume and not ckpt_dir.exists():
            raise HisrigError(f"{out}: no checkpoints to resume from ({ckpt_dir} does not exist)")
        ckpt_dir.mkdir(parents=True, exist_ok=True)
    elif args.resume:
        raise HisrigError("--resume needs --out DIR (the folder of the run to continue)")
    from hisrig.design.executor import make_executor
    from hisrig.design.study import run_study

    executor = make_executor(args.jobs, args.scheduler)
    bar = _Bar(len(plan.sets) * budget, enabled=not args.no_progress)
    try:
        doc, _ = run_study(plan, budget=budget, executor=executor, checkpoint_dir=ckpt_dir, resume=args.resume,
                           progress=bar.update, sensitivity=not args.no_sensitivity)
    finally:
        bar.close()
        executor.close()
    if out is not None:
        from hisrig.design.report import write_report

        doc["files"] = write_report(doc, out)
    if args.json:
        print_json(doc)
        return 0
    _print_summary(doc, out)
    return 0


class _Bar:
    """One bar over all sets (evaluations), on stderr (:class:`~hisrig.cli._progress.Progress`)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._done: dict[str, int] = {}
        self._progress = Progress(total, desc="optimise", unit="eval", enabled=enabled)

    def update(self, name: str, evaluations: int, budget: int) -> None:
        """``evaluations`` of set ``name`` are done (``budget`` its share)."""
        prev = self._done.get(name, 0)
        self._done[name] = evaluations
        self._progress.advance(evaluations - prev, postfix=name)

    def close(self) -> None:
        """Close the bar."""
        self._progress.close()


def _print_summary(doc: dict[str, Any], out: Path | None) -> None:
    names = doc["objectives"]
    print(f"{doc['plan']} on {doc['rig']}: {doc['method']}, {doc['executor']}; roll stiffness >= "
          f"{doc['roll_stiffness_min'] or 0:.4g} N m/rad" if doc["roll_stiffness_min"] else f"{doc['plan']} on {doc['rig']}")
    rows = []
    comp = doc["comparison"]["sets"]
    for s in doc["sets"]:
        c = comp.get(s["name"])
        rows.append([s["name"], s["evaluations"], len(s["pareto"]),
                     *([c["point"]["objectives"][n] for n in names] if c else ["-"] * len(names)),
                     c["distance"] if c else "-", s["hypervolume"] if s["hypervolume"] is not None else "-"])
    print(format_table(["set", "evals", "pareto", *[f"{n} (compromise)" for n in names], "distance", "HV"], rows))
    c = doc["comparison"]
    if c.get("his_improves") is not None:
        verdict = "improves" if c["his_improves"] else "does not improve"
        print(f"\nAt equal roll stiffness HIS {verdict} the compromise; best HIS set: {c['best_his']}")
    if doc["sensitivity_summary"]:
        print("\nEffect of increasing each parameter (Table 8.6 analogue):")
        objs = [o for o in names if o != "J4_roll_compliance"]
        print(format_table(["parameter", *objs], [[k, *[v[o] for o in objs]] for k, v in doc["sensitivity_summary"].items()]))
    if out is not None:
        print(f"\nreport: {out / 'report.html'}")
