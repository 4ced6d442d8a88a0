"""The valve fit across the forced tests of a campaign, per group and per test, with its truth.

Groups are the tests of one arrangement, line diameter, mass configuration and further rig
overrides (``set``); each group is
fitted jointly over its mean pressures and per test (per pressure, thesis Table 7.7)
(:func:`~hisrig.identification.valves.fit_valve_coefficients`), with the band sensitivity as a
diagnostic.  :func:`held_out_validation` predicts forced tests that a fit did not see (a left-out
pressure, the other line diameter) and compares each prediction with its band.  For a simulated campaign the truth (:func:`hisrig.sim.truth.project_truth`) and the
pseudo-truth (the same fit on noise-free re-runs) are attached to every parameter.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hisrig.campaign.identify import collect_warnings, model_modes
from hisrig.model.params import RigParams
from hisrig.sim.truth import project_truth, truth_model_response

__all__ = ["FIT_BAND_HZ", "SENSITIVITY_BANDS_HZ", "TRUTH_KIND_VALVES", "fit_valve_groups", "fitted_modes",
           "held_out_validation"]

FIT_BAND_HZ = (0.5, 8.0)
"""Band of the valve fit [Hz]: the body modes and wheel hop, where the coherence is high."""

def _param_doc(p: Any, truth: float | None = None, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    d = {"value": p.value, "std": p.std, "ci95": [float(p.ci95[0]), float(p.ci95[1])], "at_bound": bool(p.at_bound),
         "bounds": list(p.bounds), "equivalent_damping": p.equivalent_damping, "std_unscaled": p.std_unscaled,
         "std_scaled": p.std_scaled}
    if truth is not None:
        d["truth"] = truth
        d["truth_in_ci95"] = bool(p.ci95[0] <= truth <= p.ci95[1])
        d["error_percent"] = 100.0 * (p.value / truth - 1.0) if truth else math.nan
        d["error_sigma"] = (p.value - truth) / p.std if p.std > 0 else math.nan
    if extra:
        d.update(extra)
    return d

def _fit_doc(fit: Any) -> dict[str, Any]:
    return {
        "sse": fit.sse, "chi2": fit.chi2, "dof": fit.dof, "reduced_chi2": fit.reduced_chi2,
        "reduced_chi2_range": list(fit.reduced_chi2_range), "fit_percent": dict(fit.fit_percent),
        "fit_percent_by_test": {k: dict(v) for k, v in fit.fit_percent_by_test.items()},
        "correlation": np.asarray(fit.correlation).tolist(), "condition_number": fit.condition_number,
        "covariance_basis": fit.covariance_basis,
        "runs_total": {"runs": fit.runs_total.runs, "expected": fit.runs_total.expected, "z": fit.runs_total.z},
        "worst_lines": [list(w) for w in fit.worst_lines],
        "flow_levels": [dict(x) for x in fit.flow_levels],
        "settings": json.loads(json.dumps(fit.settings, default=str)),
        "n_evaluations": fit.n_evaluations,
        "warnings": list(fit.warnings),
    }

def _group_key(doc: Mapping[str, Any]) -> str:
    c = doc["config"]
    key = f"{c['arrangement']} d{c['line_diameter_m'] * 1e3:g}mm"
    mass = doc.get("conditions", {}).get("mass")
    key = f"{key} {mass}" if mass else key
    extra = doc.get("conditions", {}).get("set") or []     # other rig overrides: another configuration
    return f"{key} [{', '.join(extra)}]" if extra else key

def _fit_group(ref: RigParams, tests: Sequence[Any], per_test: bool) -> tuple[Any, list[str]]:
    from hisrig.identification.valves import fit_valve_coefficients

    return collect_warnings(lambda: fit_valve_coefficients(ref, tests, band_hz=FIT_BAND_HZ, per_test=per_test))

SENSITIVITY_BANDS_HZ = ((0.5, 3.0), FIT_BAND_HZ, (0.5, 15.0))
"""Fit bands of the band-sensitivity diagnostic [Hz]: body modes only, the default, up to 15 Hz."""

def _band_sensitivity(tests: Sequence[Any], members: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per-test fits over several bands: effective coefficients of a nonlinear rig depend on the band."""
    out: dict[str, Any] = {}
    for test, d in zip(tests, members, strict=True):
        rows: list[dict[str, Any]] = []
        for band in SENSITIVITY_BANDS_HZ:
            try:
                fit = _fit_band(test, band)
            except Exception as err:  # noqa: BLE001 - a diagnostic; reported
                rows.append({"band_hz": list(band), "error": f"{type(err).__name__}: {err}"})
                continue
            rows.append({"band_hz": list(band), "reduced_chi2": fit.reduced_chi2,
                         "parameters": {p.key: {"value": p.value, "std": p.std, "ci95": list(p.ci95)}
                                        for p in fit.parameters}})
        out[d["test"]] = rows
    return out

def _fit_band(test: Any, band: tuple[float, float]) -> Any:
    from hisrig.identification.valves import fit_valve_coefficients

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the warnings of the main fit are reported; these are diagnostics
        return fit_valve_coefficients(test.rig, [test], band_hz=band)

TRUTH_KIND_VALVES = (
    "the simulator's equivalent linearisation at the test amplitude: per valve E[Q dp(Q)]/E[Q^2] over the "
    "test's steady window (noise-free re-run of its program), seal friction likewise; projected onto the rig "
    "file's group coefficients by the same fit to that per-valve model's noise-free transmissibilities")

def _projections(members: Sequence[Mapping[str, Any]], tests: Sequence[Any],
                 rigs: Mapping[str, RigParams]) -> dict[str, Any]:
    """The truth of the valve fits of one group: ``{"joint": ValveFit, "per_test": ValveFit}``."""
    if not all("windows" in d.get("truth", {}) for d in members):
        return {}
    try:
        truth_h = [truth_model_response(rigs[d["test"]], d["truth"]["windows"], t.frf.f_hz, t.frf.outputs)
                   for d, t in zip(members, tests, strict=True)]
        return {"joint": project_truth(tests, truth_h, per_test=False, band_hz=FIT_BAND_HZ),
                "per_test": project_truth(tests, truth_h, per_test=True, band_hz=FIT_BAND_HZ)}
    except Exception as err:  # noqa: BLE001 - the truth is optional in the report
        return {"error": f"{type(err).__name__}: {err}"}

def fit_valve_groups(forced: Sequence[Mapping[str, Any]], rigs: Mapping[str, RigParams],
                     frfs: Mapping[str, Any],
                     reruns: Mapping[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The valve fit per group (arrangement, line, mass) jointly over pressures, and per test.

    Returns
    -------
    docs : dict
        ``groups``: {group: {"tests", "joint": {...}, "per_test": {test: {...}}}}.
    fits : dict
        The ValveFit objects: ``{group: {"joint": fit, "per_test": fit}}``.
    """
    from hisrig.identification.valves import ValveTest

    groups: dict[str, list[Mapping[str, Any]]] = {}
    for d in forced:
        if d["config"]["arrangement"] == "none" or d["config"]["valves_cylinder"] <= 0:
            continue
        groups.setdefault(_group_key(d), []).append(d)
    docs: dict[str, Any] = {}
    fits: dict[str, Any] = {}
    for g, members in groups.items():
        members = sorted(members, key=lambda d: d["config"]["mean_pressure_pa"])
        tests = [ValveTest(rigs[d["test"]], frfs[d["test"]], d["test"]) for d in members]
        ref = rigs[members[0]["test"]]
        gdoc: dict[str, Any] = {"tests": [d["test"] for d in members],
                                "mean_pressure_pa": [d["config"]["mean_pressure_pa"] for d in members]}
        gfit: dict[str, Any] = {}
        projections = _projections(members, tests, rigs)
        if "error" in projections:
            gdoc["truth_error"] = projections.pop("error")
        pseudo: dict[str, Any] = {}
        if reruns and all(d["test"] in reruns for d in members):
            rt = [ValveTest(rigs[d["test"]], reruns[d["test"]], d["test"]) for d in members]
            for mode_, per_test_ in (("joint", False), ("per_test", True)):
                try:
                    pseudo[mode_] = _fit_group(ref, rt, per_test_)[0]
                except Exception as err:  # noqa: BLE001 - reported as failed checks
                    gdoc["pseudo_truth_error"] = f"{type(err).__name__}: {err}"
        for mode, per_test in (("joint", False), ("per_test", True)):
            try:
                fit, warns = _fit_group(ref, tests, per_test)
            except Exception as err:  # noqa: BLE001 - reported in the document, the other group goes on
                gdoc[mode] = {"error": f"{type(err).__name__}: {err}"}
                continue
            gfit[mode] = fit
            fdoc = _fit_doc(fit)
            fdoc["warnings"] = sorted(set(fdoc["warnings"]) | set(warns))
            params: dict[str, Any] = {}
            proj = projections.get(mode)
            for p in fit.parameters:
                truth = None
                extra: dict[str, Any] = {}
                if proj is not None:
                    truth = proj.value(p.key, p.test)
                    extra["truth_kind"] = TRUTH_KIND_VALVES
                    tests_of = [p.test] if p.test is not None else [d["test"] for d in members]
                    ts = [next(d for d in members if d["test"] == t).get("truth", {}) for t in tests_of]
                    ew = [t.get(p.key) for t in ts if t.get(p.key) is not None]
                    gs = [t.get("gaussian", {}).get(p.key) for t in ts if t.get("gaussian", {}).get(p.key) is not None]
                    if ew:
                        extra["truth_energy_weighted"] = ew[0] if len(ew) == 1 else [min(ew), max(ew)]
                    if gs:
                        extra["truth_gaussian_balance"] = gs[0] if len(gs) == 1 else [min(gs), max(gs)]
                if mode in pseudo:
                    pv = pseudo[mode].value(p.key, p.test)
                    extra["pseudo_truth"] = pv
                    extra["pseudo_truth_in_ci95"] = bool(p.ci95[0] <= pv <= p.ci95[1])
                params[p.name] = _param_doc(p, truth, extra)
            fdoc["parameters"] = params
            gdoc[mode] = fdoc
        gdoc["band_sensitivity"] = _band_sensitivity(tests, members)
        docs[g] = gdoc
        fits[g] = gfit
    return {"groups": docs, "held_out": held_out_validation(groups, rigs, frfs, fits)}, fits


def _validation_doc(v: Any, fitted_on: Sequence[str], what: str) -> dict[str, Any]:
    return {"test": v.test, "fitted_on": list(fitted_on), "held_out": what,
            "fit_percent": dict(v.fit_percent), "reduced_chi2": v.reduced_chi2, "lines": v.lines,
            "band_coverage": v.band_coverage, "band_reduced_chi2": v.band_reduced_chi2,
            "band_rel": v.band_rel, "error_rel": v.error_rel}


def held_out_validation(groups: Mapping[str, Sequence[Mapping[str, Any]]], rigs: Mapping[str, RigParams],
                        frfs: Mapping[str, Any], fits: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Forced tests predicted by valve fits that did not see them, against the prediction's band.

    Two hold-outs per arrangement (and mass configuration): every test of a group of three or more
    tests, predicted by the joint fit of the group's other tests (``held_out = "pressure"``, or
    ``"test"`` when another test at its pressure was fitted);
    and every test of another line diameter, predicted by each group's joint fit
    (``"line_diameter"``).  A prediction is the impedance model with the fitted coefficients at
    the held-out test's conditions (:func:`~hisrig.identification.valves.validate_valve_fit`):
    fit % per output, and the share of lines whose measurement lies within the 95 % circle of
    the prediction's band (parameter covariance) combined with the measurement's error.

    Parameters
    ----------
    groups : Mapping
        Group name -> the forced-test documents of the group, by mean pressure.
    rigs, frfs : Mapping
        Per test: its rig and its FrfEstimate.
    fits : Mapping
        Group name -> ``{"joint": ValveFit, ...}`` (:func:`fit_valve_groups`).

    Returns
    -------
    list of dict
        One entry per prediction (``test``, ``fitted_on``, ``held_out``, ``fit_percent``,
        ``band_coverage``, ``band_reduced_chi2``, ``band_rel``, ``error_rel``, ``reduced_chi2``,
        ``lines``), or ``error``.
    """
    from hisrig.identification.valves import ValveTest, validate_valve_fit

    def vt(d: Mapping[str, Any]) -> Any:
        return ValveTest(rigs[d["test"]], frfs[d["test"]], d["test"])

    def family(d: Mapping[str, Any]) -> tuple[str, Any]:
        return d["config"]["arrangement"], d.get("conditions", {}).get("mass")

    def attempt(fitted_on: Sequence[str], what: str, test: str, run: Any) -> dict[str, Any]:
        try:
            v, warns = collect_warnings(run)
            return {**_validation_doc(v, fitted_on, what), "warnings": sorted(set(warns))}
        except Exception as err:  # noqa: BLE001 - reported in the document, the others go on
            return {"test": test, "fitted_on": list(fitted_on), "held_out": what,
                    "error": f"{type(err).__name__}: {err}"}

    out: list[dict[str, Any]] = []
    for members in groups.values():
        members = sorted(members, key=lambda d: d["config"]["mean_pressure_pa"])
        if len(members) < 3:
            continue
        for d in members:
            rest = [m for m in members if m is not d]
            names = [m["test"] for m in rest]

            def loo(rest: Sequence[Mapping[str, Any]] = rest, d: Mapping[str, Any] = d) -> Any:
                fit, _ = _fit_group(rigs[rest[0]["test"]], [vt(m) for m in rest], False)
                return validate_valve_fit(fit, vt(d), band_hz=FIT_BAND_HZ)

            seen = {m["config"]["mean_pressure_pa"] for m in rest}
            what = "test" if d["config"]["mean_pressure_pa"] in seen else "pressure"
            out.append(attempt(names, what, d["test"], loo))
    for g, members in groups.items():
        joint = fits.get(g, {}).get("joint")
        if joint is None:
            continue
        names = [d["test"] for d in members]
        others = [d for h, ms in groups.items() if h != g for d in ms if family(d) == family(members[0])]
        for d in sorted(others, key=lambda d: (d["config"]["line_diameter_m"], d["config"]["mean_pressure_pa"])):
            if d["config"]["line_diameter_m"] == members[0]["config"]["line_diameter_m"]:
                continue
            out.append(attempt(names, "line_diameter", d["test"],
                               lambda d=d, joint=joint: validate_valve_fit(joint, vt(d), band_hz=FIT_BAND_HZ)))
    return out

def fitted_modes(fits: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for g, gf in fits.items():
        fit = gf.get("per_test")
        if fit is None:
            continue
        for label, rig in zip(fit.tests, fit.fitted_rigs, strict=True):
            out[label] = {"group": g, "modes": model_modes(rig)}
    return out
