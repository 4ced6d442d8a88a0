"""Analysis of a campaign: every test identified, the valve fit across tests, the checks.

The steps live in one module each:

* :mod:`~hisrig.campaign.records`: a recording on a uniform time base (:class:`TestRecord`);
* :mod:`~hisrig.campaign.identify`: the identification of one test (free decay or forced), in
  parallel worker processes (:func:`analyse_test`, :class:`TestAnalysis`);
* :mod:`~hisrig.campaign.valve_fit`: the valve fit of the forced tests per arrangement (and line
  diameter / mass configuration) jointly over the mean pressures, and per test (per pressure,
  thesis Table 7.7); the model's modes for every fitted rig;
* :mod:`~hisrig.campaign.checks`: identified against true values (simulated campaigns);
* :mod:`hisrig.sim.truth`: the simulator's truth.  The simulator's quadratic valves are replaced
  by their harmonic-balance equivalent linear rig at the test amplitude: for a random test the
  statistical linearisation under the measured pad RMS; for a free decay the describing function
  of a free oscillation in the bounce or roll pattern whose strut deflection matches the decay's
  amplitude.  A decay spans a range of amplitudes, so its truth is the range of zeta_true(A) over
  the fit's amplitude range.

:func:`analyse_campaign` runs them over a campaign folder.  Nothing here plots; recordings are
read only by :func:`~hisrig.campaign.records.load_test_record`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hisrig.campaign.checks import campaign_checks
from hisrig.campaign.identify import TestAnalysis, analyse_test, model_modes, rig_of
from hisrig.campaign.records import TestRecord, load_test_record, uniform_time
from hisrig.campaign.valve_fit import fit_valve_groups, fitted_modes
from hisrig.model.params import load_rig
from hisrig.sim.truth import free_decay_truth, truth_model

__all__ = [
    "CampaignAnalysis",
    "TestAnalysis",
    "TestRecord",
    "analyse_campaign",
    "analyse_test",
    "free_decay_truth",
    "load_test_record",
    "uniform_time",
]


@dataclass(frozen=True, slots=True)
class CampaignAnalysis:
    """Everything the report shows.

    Attributes
    ----------
    doc : dict
        The JSON document (``campaign``, ``free_decay``, ``transmissibility``, ``valve_fit``,
        ``modes``, ``checks``, ``warnings``, ``timing``).
    plots : Mapping[str, Any]
        Arrays for the figures: ``free_decay`` per test, ``frf`` per test (FrfEstimate),
        ``bla`` per multisine test (PeriodicFrf), ``valve_fits`` (ValveFit per group), ``rigs``
        (per test).
    """

    doc: dict[str, Any]
    plots: Mapping[str, Any]

def analyse_campaign(
    out_dir: str | Path,
    *,
    jobs: int = 1,
    progress: Callable[[str, int, int], None] | None = None,
    map_tests: Callable[[Callable[[dict[str, Any]], TestAnalysis], list[dict[str, Any]]], list[TestAnalysis]]
    | None = None,
) -> CampaignAnalysis:
    """Analyse every complete test of a campaign folder.

    Parameters
    ----------
    out_dir : path
        Campaign folder (with ``campaign.json``).
    jobs : int
        Worker processes for the per-test identification.
    progress : callable, optional
        ``progress(stage, done, total)``.
    map_tests : callable, optional
        ``map_tests(analyse_test, jobs)``: runs the per-test analyses elsewhere (a Dask cluster)
        and returns their results in order; replaces the local worker processes (``jobs``).

    Raises
    ------
    ValueError
        No campaign index, or no complete test.
    """
    from hisrig.campaign.index import CampaignIndex

    t_start = time.perf_counter()
    folder = Path(out_dir)
    index = CampaignIndex.load(folder)
    if index is None:
        raise ValueError(f"{folder}: no campaign index ({folder / 'campaign.json'}); run the campaign first")
    simulated = bool(index.doc["simulated"])
    entries = [e for e in index.tests if e["status"] == "complete" and e.get("file")]
    missing = [e["name"] for e in index.tests if e not in entries]
    if not entries:
        raise ValueError(f"{folder}: no complete test to analyse (run or resume the campaign)")
    jobs_list = [{"path": str(folder / e["file"]), "entry": e, "rig": index.doc["rig"], "simulated": simulated}
                 for e in entries]
    results: list[TestAnalysis] = []
    if map_tests is not None:
        results = list(map_tests(analyse_test, jobs_list))
        if progress is not None:
            progress("identify", len(jobs_list), len(jobs_list))
    elif jobs > 1 and len(jobs_list) > 1:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            for i, r in enumerate(pool.map(analyse_test, jobs_list)):
                results.append(r)
                if progress is not None:
                    progress("identify", i + 1, len(jobs_list))
    else:
        for i, j in enumerate(jobs_list):
            results.append(analyse_test(j))
            if progress is not None:
                progress("identify", i + 1, len(jobs_list))
    t_ident = time.perf_counter() - t_start
    free_decay, forced, errors = [], [], []
    plots: dict[str, Any] = {"free_decay": {}, "frf": {}, "bla": {}, "rigs": {}, "valve_fits": {}}
    reruns: dict[str, Any] = {}
    for r in results:
        if r.error is not None or r.doc is None:
            errors.append({"test": r.name, "error": r.error})
            continue
        d = r.doc
        if d["kind"] == "free-decay":
            free_decay.append(d)
            plots["free_decay"][d["test"]] = r.plot
        elif r.frf is not None:
            forced.append(d)
            plots["frf"][d["test"]] = r.frf
            if r.plot is not None:                       # a multisine's best linear approximation
                plots["bla"][d["test"]] = r.plot
            if r.frf_rerun is not None:
                reruns[d["test"]] = r.frf_rerun
    overrides = {e["name"]: e["spec"]["overrides"] for e in entries}
    rigs = {d["test"]: rig_of(index.doc["rig"], overrides[d["test"]]) for d in forced}
    plots["rigs"] = rigs
    if progress is not None:
        progress("valve fit", 0, 1)
    t_fit0 = time.perf_counter()
    valve_doc, fits = fit_valve_groups(forced, rigs, plots["frf"], reruns) if forced else ({"groups": {}}, {})
    plots["valve_fits"] = fits
    t_fit = time.perf_counter() - t_fit0
    if progress is not None:
        progress("valve fit", 1, 1)
    # the truth model responses (simulated): equivalent linear rig per forced test
    if simulated:
        for d in forced:
            t = d.get("truth", {})
            if t.get("windows"):
                with contextlib.suppress(Exception):
                    plots["rigs"][d["test"] + "#truth"] = truth_model(rigs[d["test"]], t["windows"][len(t["windows"]) // 2])
    warnings_all = []
    for d in free_decay + forced:
        warnings_all += [{"test": d["test"], "warning": w} for w in d.get("warnings", [])]
    for g, gd in valve_doc["groups"].items():
        for mode in ("joint", "per_test"):
            for w in gd.get(mode, {}).get("warnings", []):
                warnings_all.append({"test": f"valve fit {g} ({mode})", "warning": w})
    doc: dict[str, Any] = {
        "campaign": {
            "dir": str(folder), "plan": index.doc["plan"]["name"], "plan_source": index.doc["plan"]["source"],
            "description": index.doc["plan"].get("description", ""),
            "simulated": simulated, "seed": index.doc["seed"], "rig": index.doc["rig"],
            "tests": [{"name": e["name"], "kind": e["kind"], "file": e.get("file"), "status": e["status"],
                       "conditions": e["spec"].get("conditions", {})} for e in index.tests],
            "not_analysed": missing,
        },
        "free_decay": free_decay,
        "transmissibility": forced,
        "valve_fit": valve_doc,
        "modes": {"nominal": model_modes(load_rig(index.doc["rig"], {})), "fitted": fitted_modes(fits)},
        "errors": errors,
        "warnings": warnings_all,
        "timing": {"identify_s": t_ident, "valve_fit_s": t_fit,
                   "per_test_s": {r.name: r.wall_s for r in results}},
    }
    doc["checks"] = campaign_checks(doc) if simulated else []
    doc["timing"]["total_s"] = time.perf_counter() - t_start
    return CampaignAnalysis(doc, plots)
