"""The optimisation report: ``optimise.json``, CSVs, PNG figures and one self-contained HTML page.

``write_report(doc, out_dir)`` writes::

    out_dir/optimise.json          the document of ``hisrig optimise --json``
    out_dir/pareto_SET.csv         per set: one Pareto design per row (dotted keys, objectives)
    out_dir/sensitivity.csv        d ln J / d ln p per base point, parameter and objective
    out_dir/fig_*.png              objective space (Figs 8.1-8.2), design space (Figs 8.3-8.5),
                                   sensitivity sweeps (Figs 8.8-8.13)
    out_dir/report.html            figures embedded, every table

Every file is written atomically.  matplotlib is imported lazily with the Agg backend.
"""

from __future__ import annotations

import csv
import html
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from hisrig.atomic import replace_file
from hisrig.design.objectives import OBJECTIVE_UNITS
from hisrig.htmlpage import PAGE_CSS, cell, page_head, table
from hisrig.jsondoc import dumps
from hisrig.plotting import ReportFigures

__all__ = ["write_report"]

_CSS = PAGE_CSS + """.verdict{font-size:1.1em;background:#f4f8f4;border-left:4px solid #4a4;padding:.6em 1em}
"""
_MARKERS = {"his-15bar": "o", "his-20bar": "+", "his-25bar": "^", "conventional": "*"}
_BASE_MARKERS = {"J1_min": "o", "J2_min": "s", "J3_min": "D", "N_min": "^"}


def _csv_bytes(header: list[str], rows: list[list[Any]]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue().encode("utf-8")


def _label(name: str) -> str:
    return f"{name} [{OBJECTIVE_UNITS.get(name, '')}]"


def _fig_objectives(figs: ReportFigures, doc: dict[str, Any]) -> str:
    names = doc["objectives"]
    pairs = [(i, j) for i in range(len(names)) for j in range(i + 1, len(names))]
    fig, axes = figs.plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4.2))
    axes = np.atleast_1d(axes)
    for s in doc["sets"]:
        f = np.array([[p["objectives"][n] for n in names] for p in s["pareto"]])
        if f.size == 0:
            continue
        comp = doc["comparison"]["sets"].get(s["name"], {}).get("point")
        for ax, (i, j) in zip(axes, pairs, strict=True):
            ax.scatter(f[:, i], f[:, j], s=10, marker=_MARKERS.get(s["name"], "."), alpha=0.6, label=s["name"])
            if comp:
                ax.scatter([comp["objectives"][names[i]]], [comp["objectives"][names[j]]], s=90, marker="x", color="k")
    for ax, (i, j) in zip(axes, pairs, strict=True):
        ax.set_xlabel(_label(names[i]))
        ax.set_ylabel(_label(names[j]))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Pareto sets in the objective space (x: compromise on the common scale); Figs 8.1-8.2 analogue", fontsize=10)
    return figs.save(fig, "fig_objective_space")


def _fig_designs(figs: ReportFigures, doc: dict[str, Any], conventional: bool) -> str | None:
    sets = [s for s in doc["sets"] if (s["fixed"].get("hydraulics.arrangement") == "none") == conventional and s["pareto"]]
    if not sets:
        return None
    keys = [v["key"] for v in sets[0]["variables"]]
    log = {v["key"]: v["scale"] == "log" for v in sets[0]["variables"]}
    pairs = [(keys[i], keys[i + 1]) for i in range(0, len(keys) - 1, 2)] or [(keys[0], keys[0])]
    fig, axes = figs.plt.subplots(1, len(pairs), figsize=(5 * len(pairs), 4.2))
    axes = np.atleast_1d(axes)
    for s in sets:
        for ax, (a, b) in zip(axes, pairs, strict=True):
            x = [p["design"][a] for p in s["pareto"]]
            y = [p["design"][b] for p in s["pareto"]]
            ax.scatter(x, y, s=10, marker=_MARKERS.get(s["name"], "."), alpha=0.6, label=s["name"])
    for ax, (a, b) in zip(axes, pairs, strict=True):
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        if log.get(a):
            ax.set_xscale("log")
        if log.get(b):
            ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    what = "conventional vehicle (Fig. 8.5 analogue)" if conventional else "HIS vehicle (Figs 8.3-8.4 analogue)"
    fig.suptitle(f"Pareto sets in the design space: {what}", fontsize=10)
    return figs.save(fig, "fig_design_space_" + ("conventional" if conventional else "his"))


def _fig_sensitivity(figs: ReportFigures, doc: dict[str, Any], objective: str) -> str | None:
    pts = doc["sensitivity"]
    if not pts:
        return None
    keys = list(pts[0]["sweeps"])
    ncol = 4
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = figs.plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.0 * nrow), squeeze=False)
    for k, ax in zip(keys, axes.ravel(), strict=False):
        for p in pts:
            sw = p["sweeps"][k]
            ax.plot(sw["factors"], sw["objectives"][objective], marker=_BASE_MARKERS.get(p["base_point"], "."), ms=4,
                    label=p["base_point"])
        ax.set_title(k, fontsize=8)
        ax.set_xlabel("factor on the base value", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(keys):]:
        ax.axis("off")
    axes[0, 0].set_ylabel(_label(objective))
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{objective}: single-parameter perturbations from the base points (Figs 8.8-8.13 analogue)", fontsize=10)
    fig.subplots_adjust(hspace=0.55, wspace=0.3, top=0.92)
    return figs.save(fig, f"fig_sensitivity_{objective}", tight=False)


def _verdict(doc: dict[str, Any]) -> str:
    c = doc["comparison"]
    if c.get("his_improves") is None:
        return "No conventional set in this plan: no HIS-versus-conventional verdict."
    sets = c["sets"]
    conv = next((s["name"] for s in doc["sets"] if s["fixed"].get("hydraulics.arrangement") == "none"), None)
    best = c["best_his"]
    d_conv, d_best = sets[conv]["distance"], sets[best]["distance"]
    ranking = ", ".join(f"{k} {v['distance']:.3f}" for k, v in sorted(sets.items(), key=lambda kv: kv[1]["distance"]))
    yes = c["his_improves"]
    return (
        f"<p class='verdict'><b>Does HIS improve the compromise at equal roll stiffness? {'Yes' if yes else 'No'}.</b> "
        f"Every set is held to the same static roll stiffness (at least {cell(doc['roll_stiffness_min'])} N m/rad, the "
        f"conventional reference vehicle's). On the common scale the best compromise of {html.escape(str(best))} lies "
        f"{d_best:.3f} from the utopia point against {d_conv:.3f} for the conventional suspension "
        f"({'closer' if yes else 'not closer'}); distances: {html.escape(ranking)}. "
        f"The {html.escape(str(best))} Pareto set dominates "
        f"{100 * sets[best].get('dominates_conventional', 0.0):.0f} % of the conventional Pareto designs. "
        f"Its compromise against the conventional one: {_changes(sets[best]['point']['objectives'], sets[conv]['point']['objectives'])}; "
        f"its utopia point against the conventional one: {_changes(sets[best]['utopia'], sets[conv]['utopia'])}.</p>"
    )


def _changes(a: dict[str, float], b: dict[str, float]) -> str:
    """``J1 -5.1 %, J2 ...``: the relative change of each objective from ``b`` to ``a``."""
    return ", ".join(f"{html.escape(k)} {100 * (a[k] / b[k] - 1):+.1f} %" for k in a if b.get(k))


def _html(doc: dict[str, Any], figs: ReportFigures, names: dict[str, str | None]) -> str:
    objs = doc["objectives"]
    parts = [page_head(f"hisrig optimise: {doc['plan']}", _CSS)]
    parts.append(f"<h1>Design optimisation and sensitivity: {html.escape(doc['plan'])} on {html.escape(doc['rig'])}</h1>")
    ride = doc["ride"]
    parts.append(
        f"<p class='small'>Road ISO 8608 class {ride['road_class']} at {ride['speed_m_s']:g} m/s, track coherence "
        f"{ride['coherence']:g}, band {ride['f_min_hz']:g}-{ride['f_max_hz']:g} Hz ({ride['n']} points); method "
        f"{html.escape(doc['method'])}, {html.escape(doc['executor'])}. Road, bounds and the reference vehicle of the "
        "embedded plan are assumed values (the thesis' are not available); see the plan file.</p>"
    )
    parts.append("<h2>HIS versus conventional</h2>" + _verdict(doc))
    rows = []
    for s in doc["sets"]:
        c = doc["comparison"]["sets"].get(s["name"])
        if not c:
            rows.append([html.escape(s["name"]), cell(s["evaluations"]), "0"] + ["–"] * (2 * len(objs) + 3))
            continue
        rows.append([html.escape(s["name"]), cell(s["evaluations"]), cell(len(s["pareto"]))]
                    + [cell(s["utopia"][o]) for o in objs] + [cell(c["point"]["objectives"][o]) for o in objs]
                    + [cell(c["point"]["roll_stiffness"]), cell(c["distance"], ".3f"), cell(s["hypervolume"], ".4f")])
    parts.append(table(["set", "evaluations", "Pareto designs", *[f"utopia {o}" for o in objs],
                         *[f"compromise {o}" for o in objs], "compromise roll stiffness [N m/rad]",
                         "distance to utopia (common scale)", "hypervolume"], rows))
    parts.append(f"<p class='small'>{html.escape(doc['hypervolume_note'])}.</p>")
    parts.append("<h2>Pareto sets</h2>" + figs.img(names["objectives"] or "", "objective space"))
    for key in ("design_his", "design_conventional"):
        if names.get(key):
            parts.append(figs.img(names[key] or "", key))
    parts.append("<h2>Compromise solutions and base points (Table 8.4 analogue)</h2>")
    for s in doc["sets"]:
        if not s["base_points"]:
            continue
        keys = [v["key"] for v in s["variables"]]
        rows = [[k, *[cell(p["design"][v]) for v in keys], *[cell(p["objectives"][o]) for o in objs]]
                for k, p in s["base_points"].items()]
        parts.append(f"<h3>{html.escape(s['name'])}</h3>" + table(["point", *keys, *objs], rows))
    if doc["sensitivity"]:
        parts.append(f"<h2>Sensitivity from the base points of {html.escape(doc['sensitivity'][0]['set'])}</h2>")
        summ = doc["sensitivity_summary"]
        sobjs = [o for o in objs if o != "J4_roll_compliance"]
        parts.append("<p>Effect on each objective of increasing each parameter (Table 8.6 analogue): + increases, "
                     "− decreases, 0 no effect (|d ln J/d ln p| ≤ 0.02), +/− depends on the base point.</p>")
        parts.append(table(["parameter", *sobjs], [[k, *[html.escape(v[o]) for o in sobjs]] for k, v in summ.items()]))
        parts.append("<p>Local normalised sensitivities d ln J / d ln p (exact forward derivatives):</p>")
        rows = []
        for p in doc["sensitivity"]:
            for k, v in p["local"].items():
                rows.append([p["base_point"], k, *[cell(v[o], "+.3f") for o in sobjs]])
        parts.append(table(["base point", "parameter", *sobjs], rows, left=2))
        for o in sobjs:
            if names.get(f"sens_{o}"):
                parts.append(figs.img(names[f"sens_{o}"] or "", f"sensitivity {o}"))
    parts.append("</body></html>")
    return "".join(parts)


def write_report(doc: dict[str, Any], out_dir: str | Path) -> dict[str, str]:
    """Write every output of an optimisation study to ``out_dir``; returns ``{what: file name}``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    for s in doc["sets"]:
        keys = [v["key"] for v in s["variables"]]
        objs = doc["objectives"]
        rows = [[*[p["design"][k] for k in keys], *[p["objectives"][o] for o in objs]] for p in s["pareto"]]
        name = f"pareto_{s['name']}.csv"
        replace_file(out / name, _csv_bytes([*keys, *objs], rows))
        files[f"pareto_{s['name']}"] = name
    if doc["sensitivity"]:
        sobjs = list(next(iter(doc["sensitivity"][0]["local"].values())))
        rows = [[p["set"], p["base_point"], k, *[v[o] for o in sobjs]] for p in doc["sensitivity"] for k, v in p["local"].items()]
        replace_file(out / "sensitivity.csv", _csv_bytes(["set", "base_point", "parameter", *[f"dlnJ_dlnp_{o}" for o in sobjs]], rows))
        files["sensitivity"] = "sensitivity.csv"
    figs = ReportFigures(out)
    names: dict[str, str | None] = {
        "objectives": _fig_objectives(figs, doc),
        "design_his": _fig_designs(figs, doc, conventional=False),
        "design_conventional": _fig_designs(figs, doc, conventional=True),
    }
    for o in doc["objectives"]:
        if o != "J4_roll_compliance":
            names[f"sens_{o}"] = _fig_sensitivity(figs, doc, o)
    files.update({k: f"{v}.png" for k, v in names.items() if v})
    files["report"] = "report.html"
    files["json"] = "optimise.json"
    replace_file(out / "report.html", _html(doc, figs, names).encode("utf-8"))
    replace_file(out / "optimise.json", (dumps({**doc, "files": files}, indent=1) + "\n").encode())
    return files
