"""``hisrig campaign``: run a test campaign from a plan, and analyse it into a report.

``hisrig campaign run PLAN --out DIR (--simulated | -i IFACE -c CHANNEL) [--yes] [--seed N]``
    Runs the plan's tests in order (one MCAP each plus ``DIR/campaign.json``); resumes an
    interrupted campaign in the same folder.  On the real rig the operator is asked to set each
    test's conditions and confirm (``--yes`` skips the question); on the simulated rig the
    conditions are applied to the simulator as rig overrides.  Before the first test the
    pre-test check of ``hisrig check`` runs on the rig of the plan's first test (on the
    simulated rig: a simulated bus of that rig); a no-go stops the campaign with an error
    naming every problem, before anything is recorded.
``hisrig campaign analyse DIR [--jobs N | --scheduler ADDR] [--json]``
    Identification of every test, the valve fit and the report (``DIR/report/``).
``hisrig campaign show PLAN [--json]``
    The validated test matrix of a plan.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from hisrig.cli._common import add_command_group, add_json_argument, format_table, print_json
from hisrig.cli._progress import Progress


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``campaign run|analyse|show``."""
    sub = add_command_group(subparsers, "campaign", metavar="ACTION", help="run and analyse test campaigns",
                            description="Run a test campaign from a plan (TOML), and analyse it into a report.")

    r = sub.add_parser("run", help="run (or resume) a campaign", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("plan", help="plan file (TOML) or embedded plan name ('default')")
    r.add_argument("--out", required=True, metavar="DIR", help="campaign folder (created; resumed if it exists)")
    r.add_argument("--simulated", action="store_true", help="run on the simulated rig (hisrig_sim)")
    r.add_argument("--yes", action="store_true", help="do not ask the operator to confirm each test's conditions")
    r.add_argument("--seed", type=int, default=0, help="campaign seed; test i uses seed + i [0]")
    r.add_argument("--jobs", type=int, default=None, help="parallel tests on the simulated rig [min(2, CPUs)]")
    r.add_argument("--start-time", type=float, default=None, metavar="EPOCH_S",
                   help="campaign start [s since 1970 UTC]: file names and simulated clock [now]")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="rig override for every test (repeatable)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    import can.cli

    can.cli.add_bus_arguments(r)
    add_json_argument(r)
    r.set_defaults(func=_run)

    for name in ("analyse", "analyze"):
        a = sub.add_parser(name, help="identify every test, fit the valves, write the report" if name == "analyse"
                           else argparse.SUPPRESS)
        a.add_argument("dir", metavar="DIR", help="campaign folder")
        where = a.add_mutually_exclusive_group()
        where.add_argument("--jobs", type=int, default=None, help="worker processes [min(2, CPUs)]")
        where.add_argument("--scheduler", metavar="ADDR", default=None,
                           help="run the per-test analyses on a Dask scheduler, e.g. tcp://127.0.0.1:8786 "
                                "(the workers must see DIR)")
        a.add_argument("--report", metavar="DIR", default=None, help="report folder [DIR/report]")
        a.add_argument("--no-progress", action="store_true", help="no progress on stderr")
        add_json_argument(a)
        a.set_defaults(func=_analyse)

    s = sub.add_parser("show", help="the validated test matrix of a plan")
    s.add_argument("plan", help="plan file (TOML) or embedded plan name ('default')")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    add_json_argument(s)
    s.set_defaults(func=_show)


def default_jobs() -> int:
    """min(2, CPU count)."""
    return max(1, min(2, os.cpu_count() or 1))


class CampaignProgress:
    """One bar on stderr over the planned seconds of the tests being recorded
    (:class:`~hisrig.cli._progress.Progress`; not on a terminal, a plain line every 10 s)."""

    def __init__(self, total_s: float, *, enabled: bool, desc: str = "campaign") -> None:
        self._done: dict[str, float] = {}
        self._lock = threading.Lock()
        self._last = 0.0
        self._totals: dict[str, float] = {}
        self._progress = Progress(round(total_s, 1), desc=desc, unit="rig-s", enabled=enabled, long_enough=total_s > 0,
                                  plain_every_s=10.0, leave=True, mininterval=0.5,
                                  bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} rig-s [{elapsed}<{remaining}]{postfix}")

    def __call__(self, name: str, elapsed: float, total: float) -> None:
        """Progress of test ``name``: ``elapsed`` of ``total`` seconds of rig time."""
        with self._lock:
            self._done[name] = min(elapsed, total)
            self._totals[name] = total
            now = time.monotonic()
            if now - self._last < 0.25:
                return
            self._last = now
            running = ", ".join(k for k, v in self._done.items() if v < self._totals.get(k, 1e99)) or name
            self._progress.set(round(sum(self._done.values()), 1), postfix=running)

    def note(self, name: str, status: str) -> None:
        """Mark test ``name`` done and print its ``status`` line above the bar."""
        with self._lock:
            if name in self._totals:
                self._done[name] = self._totals[name]
            self._progress.write(f"  {name}: {status}")

    def close(self) -> None:
        """Close the bar."""
        with self._lock:
            self._progress.close()


def _confirm_factory(yes: bool, simulated: bool) -> Any:
    if yes:
        return None
    if simulated and not sys.stdin.isatty():
        return None  # conditions are applied to the simulator; nothing to set by hand

    def confirm(test: Any) -> bool:
        cond = ", ".join(f"{k}={v}" for k, v in test.conditions.items()) or "as before"
        print(f"\nnext test {test.name!r} ({test.kind}): set the rig to {cond}", file=sys.stderr)
        print(f"  rig configuration {test.config_label}; overrides {dict(test.overrides)}", file=sys.stderr)
        if not sys.stdin.isatty():
            raise ValueError("cannot ask the operator to confirm the conditions without a terminal: pass --yes")
        answer = input("press Enter when ready (q to stop): ").strip().lower()
        return answer not in ("q", "quit", "n", "no")

    return confirm


def run_plan(args: argparse.Namespace, plan: Any, out: Path, *, simulated: bool, bus: Any = None) -> Any:
    """Run a plan with progress on stderr (shared by ``campaign run`` and ``demo``)."""
    from hisrig.campaign.runner import CampaignIndex, run_campaign

    jobs = args.jobs if args.jobs is not None else default_jobs()
    index = CampaignIndex.load(out)
    done = set()
    if index is not None:
        done = {e["name"] for e in index.tests if e["status"] == "complete"}
    total = sum(t.planned_duration_s for t in plan.tests if t.name not in done)
    bar = CampaignProgress(total, enabled=not getattr(args, "no_progress", False), desc=f"campaign {plan.name}")
    try:
        return run_campaign(
            plan, out, simulated=simulated, bus=bus, seed=args.seed, jobs=jobs,
            start_time=getattr(args, "start_time", None), confirm=_confirm_factory(args.yes, simulated),
            progress=bar, on_test_done=bar.note,
        )
    finally:
        bar.close()


def _run(args: argparse.Namespace) -> int:
    from hisrig.campaign import load_plan

    plan = load_plan(args.plan, rig_overrides=args.overrides)
    out = Path(args.out)
    bus = None
    if args.simulated:
        if "interface" in args or "channel" in args:
            raise ValueError("--simulated and -i/-c are exclusive: give one bus")
    else:
        if "interface" not in args or "channel" not in args:
            raise ValueError("give a bus: --simulated, or -i IFACE -c CHANNEL [-b BITRATE]")
        import can.cli

        try:
            bus = can.cli.create_bus_from_namespace(args)
        except argparse.ArgumentError as err:
            raise ValueError(f"cannot open the bus: {err.__cause__ or err}") from err
    try:
        _pre_test_check(plan, bus, seed=args.seed, bitrate=getattr(args, "bitrate", None))
        result = run_plan(args, plan, out, simulated=args.simulated, bus=bus)
    finally:
        if bus is not None:
            bus.shutdown()
    doc = {"out": str(result.out_dir), "index": str(result.index), "recorded": list(result.recorded),
           "skipped": list(result.skipped), "wall_s": result.wall_s}
    if args.json:
        print_json(doc)
    else:
        print(f"campaign {plan.name}: {len(result.recorded)} recorded, {len(result.skipped)} kept, "
              f"{result.wall_s:.1f} s; index {result.index}")
    return 0


def _pre_test_check(plan: Any, bus: Any, *, seed: int, bitrate: float | None = None) -> None:
    """``hisrig check`` before the first test, on ``bus`` (at ``bitrate`` [bit/s], default the
    rig's) or (None) on a simulated bus of the rig of the plan's first test.

    Raises
    ------
    HisrigError
        A no-go: every problem named.
    """
    import can

    from hisrig.cli.check import DEFAULT_DURATION_S, check_rig
    from hisrig.errors import HisrigError
    from hisrig.model.params import load_rig

    rig = load_rig(plan.rig_name, dict(plan.tests[0].overrides)) if plan.tests else load_rig(plan.rig_name)
    own = bus is None
    check_bus = can.Bus(interface="hisrig_sim", channel="rig0", rig=rig, seed=seed) if own else bus
    try:
        report = check_rig(check_bus, rig, duration_s=DEFAULT_DURATION_S, virtual=own, bitrate=bitrate)
    finally:
        if own:
            check_bus.shutdown()
    if not report.go:
        raise HisrigError(f"pre-test check: NO-GO, no test was run ({len(report.problems)} problem(s)): "
                          f"{'; '.join(report.problems)} (hisrig check shows the details)")


class _AnalyseProgress:
    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.enabled:
            print(f"  {stage}: {done}/{total}", file=sys.stderr)


def analyse_folder(
    folder: Path, report_dir: Path, *, jobs: int, progress: bool, scheduler: str | None = None
) -> tuple[Any, dict[str, Any]]:
    """Analyse a campaign folder and write the report (shared by ``campaign analyse`` and ``demo``)."""
    from hisrig.campaign.analysis import analyse_campaign
    from hisrig.campaign.report import write_report

    if scheduler:
        from hisrig.design.executor import DaskExecutor

        ex = DaskExecutor(scheduler)
        try:
            analysis = analyse_campaign(folder, jobs=jobs, progress=_AnalyseProgress(progress),
                                        map_tests=lambda fn, items: ex.map(fn, [(i,) for i in items]))
        finally:
            ex.close()
    else:
        analysis = analyse_campaign(folder, jobs=jobs, progress=_AnalyseProgress(progress))
    files = write_report(analysis, report_dir)
    return analysis, files


def _analyse(args: argparse.Namespace) -> int:
    folder = Path(args.dir)
    report = Path(args.report) if args.report else folder / "report"
    jobs = args.jobs if args.jobs is not None else default_jobs()
    analysis, files = analyse_folder(folder, report, jobs=jobs, progress=not args.no_progress, scheduler=args.scheduler)
    if args.json:
        doc = dict(analysis.doc)
        doc["report"] = files
        print_json(doc)
        return 0
    print(summary_text(analysis.doc))
    print(f"report: {files['html']}")
    return 0


def _inside(ci: list[float], truth: float | None) -> str:
    return "" if truth is None else ("yes" if ci[0] <= truth <= ci[1] else "NO")


def summary_text(doc: dict[str, Any]) -> str:
    """A short table of the identified values (against the truth on the simulated rig).

    ``truth``: the simulator's equivalent linearisation (valves: per-valve statistical
    linearisation projected on the fitted parameters; decays: describing functions along the
    decay); ``re-run``: what the same fit finds on a noise-free re-run of the test (pseudo-true).
    """
    rows: list[list[Any]] = []

    def fmt(v: float | None) -> str:
        return f"{v:.4g}" if v is not None else "-"

    for fd in doc["free_decay"]:
        for m in fd["modes"]:
            ref = ((fd.get("truth") or {}).get(m["name"]) or {}).get("at_reference") or {}
            pt = (fd.get("pseudo_truth") or {}).get(m["name"]) or {}
            for q, val, ci, key in (("zeta", m["zeta"], m["zeta_ci95"], "zeta"),
                                    ("f_n [Hz]", m["f_n_hz"], m["f_n_ci95"], "f_n_hz")):
                rows.append([fd["test"], f"{m['name']} {q}", val, f"[{ci[0]:.4g}, {ci[1]:.4g}]", fmt(ref.get(key)),
                             _inside(ci, ref.get(key)), fmt(pt.get(key)), _inside(ci, pt.get(key))])
    for g, gd in doc["valve_fit"]["groups"].items():
        for mode in ("per_test", "joint"):
            for name, p in gd.get(mode, {}).get("parameters", {}).items():
                key, _, test = name.partition("@")
                rows.append([test if mode == "per_test" else f"{g} (joint)", key.replace("hydraulics.valves.", "R_"),
                             p["value"], f"[{p['ci95'][0]:.4g}, {p['ci95'][1]:.4g}]", fmt(p.get("truth")),
                             _inside(p["ci95"], p.get("truth")), fmt(p.get("pseudo_truth")),
                             _inside(p["ci95"], p.get("pseudo_truth"))])
    text = format_table(["test", "quantity", "identified", "95 % CI", "truth", "in CI", "re-run", "in CI"], rows)
    checks = doc.get("checks") or []
    if checks:
        phys = [c for c in checks if c.get("check", "linearisation") == "linearisation"]
        pseudo = [c for c in checks if c.get("check") == "pseudo-true"]
        text += (f"\n{sum(c['pass'] for c in phys)}/{len(phys)} identified values agree with the simulator's "
                 "equivalent linearisation within their 95 % intervals")
        if pseudo:
            text += (f"\n{sum(c['pass'] for c in pseudo)}/{len(pseudo)} intervals cover the value the same fit "
                     "finds on a noise-free re-run of the test")
    return text


def _show(args: argparse.Namespace) -> int:
    from hisrig.campaign import load_plan

    plan = load_plan(args.plan, rig_overrides=args.overrides)
    if args.json:
        print_json({"name": plan.name, "description": plan.description, "source": plan.source, "digest": plan.digest,
                    "planned_duration_s": plan.planned_duration_s, "tests": [t.to_dict() for t in plan.tests]})
        return 0
    rows = [[t.index, t.name, t.kind, t.config_label, round(t.planned_duration_s, 1),
             ", ".join(f"{k}={v}" for k, v in t.conditions.items())] for t in plan.tests]
    print(f"plan {plan.name} ({plan.source}): {len(plan.tests)} tests, {plan.planned_duration_s:.0f} s of rig time")
    print(format_table(["#", "test", "kind", "rig config", "s", "conditions"], rows))
    return 0
