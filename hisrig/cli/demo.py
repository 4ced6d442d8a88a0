"""``hisrig demo``: the embedded default campaign on the simulated rig, recorded, analysed, reported.

The default plan (``hisrig campaign show default``) mirrors the thesis' chapter 7: free decays
at 10 bar without the hydraulic system, with it but without damper valves and with valves;
random-input transmissibility tests of the anti-oppositional and the anti-synchronous
arrangement at 15, 20 and 25 bar.  Every test runs on a simulated CAN bus (``hisrig_sim``, virtual
time, two worker processes), is recorded to MCAP, identified, and the valve coefficients are
fitted; the report (HTML with embedded plots, JSON, PNG) goes to ``OUT/report``.

``--check`` exits with status 1 when an identified value disagrees with the simulator's truth
beyond its 95 % interval (widened by ``--check-tolerance``, a fraction of the identified value).
``--examples DIR`` instead records the small example recordings of ``recordings/examples`` (fixed
seed and start time).
"""

from __future__ import annotations

import argparse
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hisrig.cli._common import add_json_argument, print_json

EXAMPLES_START_TIME = 1767225600.0
"""2026-01-01T00:00:00Z: start time of the example recordings (regenerable names and times)."""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``demo``."""
    p = subparsers.add_parser("demo", help="run the whole simulated test campaign of the default rig, with a report",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", metavar="DIR", help="output folder [./hisrig-demo-YYYYMMDD-HHMMSS]")
    p.add_argument("--plan", default="default", help="plan to run [default]")
    p.add_argument("--seed", type=int, default=0, help="campaign seed [0]")
    p.add_argument("--jobs", type=int, default=None, help="worker processes [min(2, CPUs)]")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if identified values disagree with the simulator's truth beyond their intervals")
    p.add_argument("--check-tolerance", type=float, default=0.2, metavar="FRACTION",
                   help="widen every interval by this fraction of the identified value (zeta: at least 0.005) for --check [0.2]; 0 is strict")
    p.add_argument("--examples", metavar="DIR", help="record the example recordings into DIR instead")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    add_json_argument(p)
    p.set_defaults(func=_demo)


ZETA_FLOOR = 0.005
"""Absolute widening of damping-ratio intervals for ``--check`` (undamped modes have zeta ~ 0)."""


def check_failures(doc: dict[str, Any], tolerance: float) -> list[dict[str, Any]]:
    """Checks whose truth lies outside the 95 % interval widened by ``tolerance`` x |identified|.

    Damping ratios are widened by at least :data:`ZETA_FLOOR` when ``tolerance`` > 0.
    """
    bad = []
    for c in doc.get("checks", []):
        if c["pass"]:
            continue
        if c.get("truth") is None or c.get("ci95") is None:   # a truth that could not be computed fails
            bad.append(c)
            continue
        lo, hi = c["ci95"]
        slack = abs(tolerance * float(c["identified"]))
        if tolerance > 0 and c["what"].endswith("zeta"):
            slack = max(slack, ZETA_FLOOR)
        truth = c["truth"]
        t_lo, t_hi = (truth[0], truth[1]) if isinstance(truth, list) else (truth, truth)
        if t_hi >= lo - slack and t_lo <= hi + slack:
            continue
        bad.append(c)
    return bad


def _examples(args: argparse.Namespace) -> int:
    from hisrig.campaign import load_plan
    from hisrig.cli.campaign import run_plan

    out = Path(args.examples)
    plan = load_plan("examples")
    ns = argparse.Namespace(jobs=1, seed=0, start_time=EXAMPLES_START_TIME, yes=True, no_progress=args.no_progress)
    result = run_plan(ns, plan, out, simulated=True)
    files = sorted(p.name for p in out.glob("*.mcap"))
    if args.json:
        print_json({"out": str(out), "files": files, "recorded": list(result.recorded)})
    else:
        print(f"example recordings in {out}: {', '.join(files)}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from hisrig.campaign import load_plan
    from hisrig.cli.campaign import analyse_folder, default_jobs, run_plan, summary_text

    if args.examples:
        return _examples(args)
    t0 = time.perf_counter()
    out = Path(args.out) if args.out else Path(f"hisrig-demo-{datetime.now(UTC).strftime('%Y%m%d-%H%M%S')}")
    plan = load_plan(args.plan)
    print(f"hisrig demo: plan {plan.name} ({len(plan.tests)} tests, {plan.planned_duration_s:.0f} s of rig time) "
          f"on the simulated rig into {out}", file=sys.stderr)
    ns = argparse.Namespace(jobs=args.jobs, seed=args.seed, start_time=None, yes=True, no_progress=args.no_progress)
    result = run_plan(ns, plan, out, simulated=True)
    t_rec = time.perf_counter() - t0
    print(f"recorded in {t_rec:.1f} s; analysing", file=sys.stderr)
    jobs = args.jobs if args.jobs is not None else default_jobs()
    analysis, files = analyse_folder(out, out / "report", jobs=jobs, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    doc = analysis.doc
    failures = check_failures(doc, args.check_tolerance)
    if args.json:
        print_json({"out": str(out), "report": files, "recorded": list(result.recorded),
                    "skipped": list(result.skipped), "wall_s": wall, "record_s": t_rec,
                    "checks": doc.get("checks", []), "check_failures": failures, "warnings": doc["warnings"]})
    else:
        print(summary_text(doc))
        print(f"\nreport: {files['html']}")
        print(f"demo wall time {wall:.1f} s (recording {t_rec:.1f} s, analysis {wall - t_rec:.1f} s)")
    if args.check and failures:
        for c in failures:
            print(f"check failed: {c['what']}: identified {c['identified']:.4g} CI {c['ci95']} truth {c['truth']}",
                  file=sys.stderr)
        return 1
    return 0
