"""The campaign report: one self-contained HTML file, the results as JSON and the plots as PNG.

``write_report(analysis, out_dir)`` writes::

    out_dir/report.html      plots embedded as base64 PNG, every table and warning
    out_dir/analysis.json    the analysis document (:attr:`CampaignAnalysis.doc`)
    out_dir/*.png            every figure

ReportFigures (thesis numbering): free-decay traces with their fits (Fig. 7.11), zeta(A) backbones
against the truth, transmissibilities per arrangement and pressure (Figs 7.12-7.14), measured
against fitted model responses (Figs 7.15-7.20) and the fitted valve coefficients against
pressure (Table 7.7).  matplotlib is imported lazily with the Agg backend.
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hisrig.campaign.analysis import CampaignAnalysis
from hisrig.htmlpage import PAGE_CSS, cell, page_head, table
from hisrig.jsondoc import dumps
from hisrig.plotting import ReportFigures

__all__ = ["write_report"]

_CSS = PAGE_CSS + """.pass{color:#070}.fail{color:#b00;font-weight:bold}.warn{color:#8a5a00}
code{background:#f6f6f6;padding:0 .2em}
"""


def _ci(ci: Sequence[float] | None, fmt: str = ".4g") -> str:
    if not ci:
        return "–"
    return f"[{cell(ci[0], fmt)}, {cell(ci[1], fmt)}]"


# ----------------------------------------------------------------------------- figures


def _fig_decays(figs: ReportFigures, doc: Mapping[str, Any], plots: Mapping[str, Any]) -> list[str]:
    names = []
    for fd in doc["free_decay"]:
        p = plots["free_decay"].get(fd["test"])
        if p is None:
            continue
        fig, axes = figs.plt.subplots(len(p["channels"]), 1, figsize=(9, 4.5), sharex=True)
        t = np.asarray(p["t"])
        for i, (ax, ch) in enumerate(zip(np.atleast_1d(axes), p["channels"], strict=True)):
            ax.plot(t, 1e3 * np.asarray(p["y"][i]), lw=0.8, label="measured")
            ax.plot(t, 1e3 * np.asarray(p["fit"][i]), lw=1.2, ls="--", label="fit")
            ax.set_ylabel(f"{ch} [mm]")
            ax.grid(alpha=0.3)
        np.atleast_1d(axes)[0].legend(loc="upper right")
        np.atleast_1d(axes)[-1].set_xlabel("time after the pulse [s]")
        modes = ", ".join(f"{m['name']} {m['f_n_hz']:.3f} Hz, ζ={m['zeta']:.3f}" for m in fd["modes"])
        fig.suptitle(f"{fd['test']}: free decay and fit ({modes})", fontsize=10)
        names.append(figs.save(fig, f"decay_{fd['test']}"))
    return names


def _fig_backbones(figs: ReportFigures, doc: Mapping[str, Any]) -> list[str]:
    names = []
    for fd in doc["free_decay"]:
        bbs = fd.get("zeta_vs_amplitude", {})
        if not bbs:
            continue
        fig, ax = figs.plt.subplots(figsize=(7, 3.8))
        for mode, bb in bbs.items():
            a = np.asarray(bb["amplitude"], dtype=float)
            z = np.asarray(bb["zeta"], dtype=float)
            v = np.asarray(bb["valid"], dtype=bool)
            if a.size:
                ax.semilogx(1e3 * a[v], z[v], "o", ms=4, label=f"{mode}: half-cycle ζ(A)")
            truth = (fd.get("truth") or {}).get(mode)
            if truth:
                pts = sorted(truth["points"], key=lambda r: r["amplitude_m"])
                ax.semilogx([1e3 * r["amplitude_m"] for r in pts], [r["zeta"] for r in pts], "-", lw=1.5,
                            label=f"{mode}: truth (equivalent linear rig)")
            m = next((m for m in fd["modes"] if m["name"] == mode), None)
            if m is not None:
                lo, hi = m["amplitude_range_m"]
                ax.hlines(m["zeta"], 1e3 * max(lo, hi / 20), 1e3 * hi, lw=3, alpha=0.4, color="k")
        ax.set_xlabel("amplitude [mm]")
        ax.set_ylabel("ζ [-]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        ax.set_title(f"{fd['test']}: amplitude-dependent damping (bar: NLS ζ over its amplitude range)", fontsize=9)
        names.append(figs.save(fig, f"zeta_amplitude_{fd['test']}"))
    return names


def _by_group(doc: Mapping[str, Any]) -> dict[str, list[Mapping[str, Any]]]:
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for d in doc["transmissibility"]:
        c = d["config"]
        groups.setdefault(f"{c['arrangement']} d{c['line_diameter_m'] * 1e3:g}mm", []).append(d)
    for v in groups.values():
        v.sort(key=lambda d: d["config"]["mean_pressure_pa"])
    return groups


def _fig_transmissibility(figs: ReportFigures, doc: Mapping[str, Any], plots: Mapping[str, Any]) -> list[str]:
    names = []
    for g, members in _by_group(doc).items():
        fig, axes = figs.plt.subplots(2, 2, figsize=(11, 6), sharex=True)
        for d in members:
            frf = plots["frf"][d["test"]]
            lab = f"{d['config']['mean_pressure_pa'] / 1e5:g} bar"
            for j, out in enumerate(frf.outputs[:2]):
                i = frf.index(out)
                f = frf.f_hz
                keep = (f >= 0.3) & (f <= 20)
                mag = np.abs(frf.h[i][keep])
                err = frf.mag_err[i][keep]
                (line,) = axes[0, j].loglog(f[keep], mag, lw=1, label=lab)
                axes[0, j].fill_between(f[keep], np.maximum(mag - 2 * err, 1e-6), mag + 2 * err,
                                        color=line.get_color(), alpha=0.2)
                axes[1, j].semilogx(f[keep], frf.coherence[i][keep], lw=1, color=line.get_color())
                unit = "[m/m]" if out == "bounce" else "[rad/m]"
                axes[0, j].set_title(f"{out} / road_left {unit}", fontsize=9)
        _label_frequency_axes(axes, "|T| (band: ±2ε)", "coherence γ²", legend_fontsize=8)
        fig.suptitle(f"Transmissibilities, {g}, left pad input (Figs 7.12-7.14)", fontsize=10)
        names.append(figs.save(fig, f"transmissibility_{_slug(g)}"))
    return names


def _label_frequency_axes(axes: Any, upper: str, lower: str, *, legend_fontsize: int) -> None:
    """Grid and label a 2 x 2 grid of panels over frequency [Hz]: ``upper`` row, ``lower`` row.

    The legend goes in the upper left panel.
    """
    for ax in axes.flat:
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel(upper)
    axes[1, 0].set_ylabel(lower)
    axes[1, 0].set_xlabel("f [Hz]")
    axes[1, 1].set_xlabel("f [Hz]")
    axes[0, 0].legend(fontsize=legend_fontsize)


def _fig_bla(figs: ReportFigures, plots: Mapping[str, Any]) -> str | None:
    """The multisine tests' best linear approximations side by side: noise against distortion."""
    from hisrig.plotting import bla_distortion_figure

    items = list(plots.get("bla", {}).items())
    if not items:
        return None
    (name0, first), *rest = items
    return figs.save(bla_distortion_figure(first, title=name0, others=rest), "bla_distortion")


def _bla_section(doc: Mapping[str, Any], figs: ReportFigures, name: str | None) -> list[str]:
    rows = []
    for d in doc["transmissibility"]:
        b = d.get("bla")
        if not b:
            continue
        law = next((x.split("=", 1)[1] for x in d.get("conditions", {}).get("set", [])
                    if x.startswith("simulator.valve_law=")), "")
        for out, o in b["outputs"].items():
            rows.append([html.escape(d["test"]), html.escape(law or "–"), html.escape(out),
                         f"{b['realisations']} x {'/'.join(str(p) for p in b['periods'])}",
                         cell(100 * o["noise_rel_modes"] if o.get("noise_rel_modes") is not None else None, ".2g"),
                         cell(100 * o["distortion_rel_modes"] if o.get("distortion_rel_modes") is not None else None,
                            ".2g"),
                         cell(o["distortion_to_noise_modes"], ".3g"), cell(o["distortion_to_noise_all"], ".3g"),
                         cell(o["odd_nonexcited_to_noise"], ".3g"), cell(o["even_nonexcited_to_noise"], ".3g")])
    if not rows:
        return []
    parts = [("<h2>Best linear approximation (multisine tests)</h2><p>Period-synchronous estimate over the "
             "steady periods of each realisation: the noise from the period-to-period variation, the nonlinear "
             "distortion from the variation between realisations (robust method). A ratio of distortion to noise "
             "std near 1 or below: the test is linear within its noise; well above 1: the valves' nonlinearity "
             "shows, and the fitted coefficients are the best linear approximation at this amplitude. "
             "Non-excited lines: mean power over the noise's (1: nothing there).</p>"),
             table(["test", "valve law", "output", "realisations x periods", "noise σ/|G| [%] (modes)",
                     "distortion σ/|G| [%] (modes)", "distortion/noise std (modes)",
                     "(all lines)", "odd non-excited / noise", "even non-excited / noise"], rows, left=3)]
    if name:
        parts.append(figs.img(name, "best linear approximation: noise and distortion"))
    return parts


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-." else "_" for c in s)


def _fig_fit_overlays(figs: ReportFigures, doc: Mapping[str, Any], plots: Mapping[str, Any]) -> list[str]:
    from hisrig.model import frequency_response

    names = []
    for g, fits in plots["valve_fits"].items():
        fit = fits.get("per_test")
        if fit is None:
            continue
        for k, label in enumerate(fit.tests):
            frf = plots["frf"][label]
            f_fit = fit.f_hz[k]
            fig, axes = figs.plt.subplots(2, 2, figsize=(11, 6), sharex=True)
            f_model = np.geomspace(0.3, 20, 300)
            nominal = frequency_response(plots["rigs"][label], f_model, outputs=["bounce", "roll"])
            fitted = frequency_response(fit.fitted_rigs[k], f_model, outputs=["bounce", "roll"])
            truth_rig = plots["rigs"].get(label + "#truth")
            truth = frequency_response(truth_rig, f_model, outputs=["bounce", "roll"]) if truth_rig else None
            for j, out in enumerate(("bounce", "roll")):
                i = frf.index(out)
                keep = (frf.f_hz >= 0.3) & (frf.f_hz <= 20)
                f = frf.f_hz[keep]
                h = frf.h[i][keep]
                e = frf.mag_err[i][keep]
                axes[0, j].loglog(f, np.abs(h), ".", ms=3, color="k", label="measured")
                axes[0, j].fill_between(f, np.maximum(np.abs(h) - 2 * e, 1e-6), np.abs(h) + 2 * e, color="k", alpha=0.12)
                axes[1, j].semilogx(f, np.degrees(np.angle(h)), ".", ms=3, color="k")
                for resp, name, style in ((nominal, "model, nominal R", ":"), (fitted, "model, fitted R", "-"),
                                          (truth, "model, true per-valve R_eq", "--")):
                    if resp is None:
                        continue
                    hm = resp.get(out, "road_left")
                    axes[0, j].loglog(f_model, np.abs(hm), style, lw=1.3, label=name)
                    axes[1, j].semilogx(f_model, np.degrees(np.angle(hm)), style, lw=1.3)
                axes[0, j].axvspan(float(f_fit.min()), float(f_fit.max()), color="y", alpha=0.08)
                axes[0, j].set_title(f"{out} / road_left", fontsize=9)
            _label_frequency_axes(axes, "|T|", "phase [deg]", legend_fontsize=7)
            fig.suptitle(f"{label} ({g}): measured against fitted model (Figs 7.15-7.20); shaded: fit band", fontsize=10)
            names.append(figs.save(fig, f"fit_{_slug(label)}"))
    return names


def _fig_valves(figs: ReportFigures, doc: Mapping[str, Any]) -> str | None:
    groups = doc["valve_fit"]["groups"]
    if not groups:
        return None
    fig, axes = figs.plt.subplots(1, 2, figsize=(11, 3.8))
    for g, gd in groups.items():
        pt = gd.get("per_test", {}).get("parameters", {})
        for ax, key in zip(axes, ("hydraulics.valves.cylinder", "hydraulics.valves.accumulator"), strict=True):
            xs, ys, lo, hi, tr, tr_lo, tr_hi = [], [], [], [], [], [], []
            for test, pa in zip(gd["tests"], gd["mean_pressure_pa"], strict=True):
                p = pt.get(f"{key}@{test}")
                if p is None:
                    continue
                xs.append(pa / 1e5)
                ys.append(p["value"])
                lo.append(p["value"] - p["ci95"][0])
                hi.append(p["ci95"][1] - p["value"])
                tr.append(p.get("truth"))
                ew = p.get("truth_energy_weighted")
                tr_lo.append(ew if ew is not None else p.get("truth"))
                tr_hi.append(ew if ew is not None else p.get("truth"))
            if not xs:
                continue
            eb = ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=f"{g} fitted (95 % CI)")
            if all(t is not None for t in tr):
                ax.plot(xs, tr, "x--", color=eb[0].get_color(), label=f"{g} truth (equivalent linearisation, projected)")
                if all(t is not None for t in tr_lo):
                    ax.plot([x + 0.25 for x in xs], tr_lo, "^", color=eb[0].get_color(), alpha=0.5,
                            label=f"{g} energy-weighted mean of the per-valve R_eq")
            ax.set_title(key, fontsize=9)
            ax.set_xlabel("mean pressure [bar]")
            ax.set_ylabel("R [Pa s/m³]")
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Effective valve loss coefficients per pressure (Table 7.7)", fontsize=10)
    return figs.save(fig, "valve_coefficients")


# ----------------------------------------------------------------------------- HTML


def _held_out_section(entries: Sequence[Mapping[str, Any]]) -> list[str]:
    """Held-out validation: forced tests predicted by fits that did not see them."""
    if not entries:
        return []
    rows = []
    for v in entries:
        head = [html.escape(v["test"]), html.escape(v["held_out"].replace("_", " ")),
                html.escape(", ".join(v["fitted_on"]))]
        if "error" in v:
            rows.append([*head, html.escape(v["error"]), "", "", "", ""])
            continue
        fp = " / ".join(f"{html.escape(k)} {cell(x, '.1f')}" for k, x in v["fit_percent"].items())
        rows.append([*head, fp, cell(100 * v["error_rel"], ".2g"), cell(100 * v["band_rel"], ".2g"),
                     cell(100 * v["band_coverage"], ".0f"), cell(v["band_reduced_chi2"], ".3g")])
    return [("<h3>Held-out validation</h3><p>Each forced test predicted by a joint valve fit that did not see it "
            "(its pressure left out of its group's fit, or a fit of the other line diameter), with the impedance "
            "model at the test's own conditions. The prediction's band is the fit's parameter covariance carried "
            "to T; the coverage is the share of lines whose measurement lies within the 95 % circle of that band "
            "combined with the measurement's error (95 % when the model and both errors are right), χ² per "
            "line likewise (1 when right). An effective coefficient is a linearisation at the amplitude of the "
            "tests it was fitted on: a held-out test at other conditions may miss by more than its band.</p>"),
            table(["test", "held out", "fitted on", "fit %", "median |ΔT|/|T| [%]", "band σ/|T| [%]",
                    "in 95 % band [%]", "χ²/line"], rows, left=3)]


def _html(doc: Mapping[str, Any], figs: ReportFigures, fig_names: Mapping[str, Any]) -> str:
    c = doc["campaign"]
    parts = [page_head(f"hisrig campaign {c['plan']}", _CSS)]
    parts.append(f"<h1>hisrig campaign report: {html.escape(c['plan'])}</h1>")
    parts.append(f"<p>{html.escape(c.get('description', ''))}</p>")
    parts.append(f"<p class='small'>folder <code>{html.escape(c['dir'])}</code>, plan {html.escape(c['plan_source'])}, "
                 f"rig {html.escape(c['rig'])}, {'simulated rig' if c['simulated'] else 'real rig'}, seed {c['seed']}</p>")
    rows = [[html.escape(t["name"]), t["kind"], html.escape(json.dumps(t["conditions"])), html.escape(str(t["file"])),
             t["status"]] for t in c["tests"]]
    parts.append("<h2>Tests</h2>" + table(["test", "kind", "conditions", "file", "status"], rows, left=5))
    # checks
    if doc.get("checks"):
        phys = [x for x in doc["checks"] if x.get("check", "linearisation") == "linearisation"]
        pseudo = [x for x in doc["checks"] if x.get("check") == "pseudo-true"]
        parts.append(f"<h2>Identified against the simulator's truth ({sum(x['pass'] for x in phys)}/{len(phys)} "
                     f"within the intervals of the equivalent linearisation, {sum(x['pass'] for x in pseudo)}/"
                     f"{len(pseudo)} of the noise-free re-run)</h2>")
        rows = []
        for x in doc["checks"]:
            tr = x["truth"]
            trs = _ci(tr) if isinstance(tr, list) else cell(tr)
            cls = "pass" if x["pass"] else "fail"
            rows.append([html.escape(x["what"]), cell(x["identified"]), _ci(x["ci95"]), trs,
                         f"<span class='{cls}'>{'pass' if x['pass'] else 'FAIL'}</span>", html.escape(x["truth_kind"])])
        parts.append(table(["quantity", "identified", "95 % CI", "truth", "", "truth definition"], rows))
        parts.append(
            "<p class='small'>Valve coefficients: the simulator's own equivalent linearisation at the test "
            "amplitude. The test's program is re-run through the simulator without noise; over the steady window "
            "each valve's coefficient is the least-squares linearisation of its quadratic law with its actual flow "
            "record, E[Q Δp(Q)]/E[Q²] (exact for any flow distribution; the Gaussian harmonic balance overstates it by "
            "about 9 % because quadratic damping makes the flows platykurtic), the seals' likewise. The rig file has "
            "one coefficient per valve group while a left-pad input loads the left valves up to four times harder, so "
            "the truth is that per-valve model projected onto the group coefficients: the same fit applied to its "
            "noise-free transmissibilities. Free decays: f_n and ζ of the equivalent linear rig while both modes "
            "ring (dual-input describing functions of valves and seals), averaged along the decay with the kernel by "
            "which a linear fit averages a varying decay rate. Describing functions assume a slowly varying "
            "amplitude: with the valves fitted (ζ 0.2-0.3, the amplitude halves every half cycle) this truth is "
            "approximate to a few per cent. <code>hisrig demo --check</code> widens every interval by "
            "<code>--check-tolerance</code> (default 20 % of the value, ζ at least 0.005) for that reason.</p>")
    # free decays
    parts.append("<h2>Free vibration: natural frequencies and damping per condition (Tables 7.4-7.6)</h2>")
    rows = []
    for fd in doc["free_decay"]:
        cfg = fd["config"]
        cond = f"{cfg['arrangement']}, {cfg['mean_pressure_pa'] / 1e5:g} bar, R_c={cell(cfg['valves_cylinder'], '.3g')}"
        for m in fd["modes"]:
            tr = (fd.get("truth") or {}).get(m["name"], {})
            nominal = next((x for x in fd.get("model_nominal", []) if x["name"] == m["name"]), None)
            rows.append([html.escape(fd["test"]), html.escape(cond), m["name"], cell(m["f_n_hz"], ".5g"),
                         _ci(m["f_n_ci95"], ".5g"),
                         cell(m["zeta"]), _ci(m["zeta_ci95"]),
                         _ci([1e3 * m["amplitude_range_m"][0], 1e3 * m["amplitude_range_m"][1]], ".3g"),
                         _ci(tr.get("f_n_range_hz"), ".5g"), _ci(tr.get("zeta_range")),
                         cell(nominal["f_n_hz"]) if nominal else "–", cell(nominal["zeta"]) if nominal else "–"])
    parts.append(table(["test", "condition", "mode", "f_n [Hz]", "95 % CI", "ζ", "95 % CI", "amplitude [mm]",
                         "true f_n range", "true ζ range", "nominal model f_n", "nominal model ζ"], rows, left=3))
    vm = [(fd["test"], fd["valve_match"]) for fd in doc["free_decay"] if fd.get("valve_match") and "values" in fd["valve_match"]]
    if vm:
        rows = []
        for test, m in vm:
            for k, v in m["values"].items():
                rows.append([html.escape(test), k, cell(v), _ci((m.get("ci95") or {}).get(k)),
                             cell((m.get("equivalent_damping") or {}).get(k))])
        parts.append("<p>Approximate valve loss coefficients from the free decay with valves (matching the model's "
                     "bounce and roll damping to the identified ζ, Table 7.6):</p>")
        parts.append(table(["test", "key", "R [Pa s/m³]", "95 % CI", "c = A²R [N s/m]"], rows, left=2))
    for name in fig_names["decays"]:
        parts.append(figs.img(name, name))
    for name in fig_names["backbones"]:
        parts.append(figs.img(name, name))
    # forced
    parts.append("<h2>Forced vibration: transmissibilities per arrangement and pressure (Figs 7.12-7.14)</h2>")
    rows = []
    for d in doc["transmissibility"]:
        e = d["estimator"]
        for out, o in d["outputs"].items():
            rows.append([html.escape(d["test"]), d["config"]["arrangement"], cell(d["config"]["mean_pressure_pa"] / 1e5),
                         out, cell(o["peak_f_hz"]), cell(o["peak_mag"]), cell(o["mean_coherence_0.5_8hz"], ".3f"),
                         f"{e['estimator']}, {e['window']}, nperseg {e['nperseg']}, n_eff {cell(e['n_eff'], '.3g')}",
                         cell(1e3 * d["excitation"]["pad_rms_m"], ".3g")])
    parts.append(table(["test", "arrangement", "bar", "output", "peak f [Hz]", "peak |T|", "mean γ² 0.5-8 Hz",
                         "estimator", "pad RMS [mm]"], rows, left=2))
    for name in fig_names["transmissibility"]:
        parts.append(figs.img(name, name))
    # valve fit
    parts += _bla_section(doc, figs, fig_names.get("bla"))
    parts.append("<h2>Fitted valve loss coefficients (Table 7.7)</h2>")
    parts.append("<p>Complex transmissibilities of bounce and roll, weighted by their Bendat &amp; Piersol errors, "
                 "fitted with the impedance model in log parameters; per arrangement jointly over the pressures, "
                 "and per test (pressure). SSE is the unweighted complex sum of squares, as in Table 7.7.</p>")
    for g, gd in doc["valve_fit"]["groups"].items():
        for mode in ("per_test", "joint"):
            fd_ = gd.get(mode, {})
            if "error" in fd_:
                parts.append(f"<p class='fail'>{html.escape(g)} ({mode}): {html.escape(fd_['error'])}</p>")
                continue
            rows = []
            for name, p in fd_.get("parameters", {}).items():
                p_truth = p.get("truth")
                trs = cell(p_truth) if p_truth is not None else (_ci(p.get("truth_range")) if p.get("truth_range") else "–")
                inside = p.get("truth_in_ci95", p.get("truth_range_overlaps_ci95"))
                rows.append([html.escape(name), cell(p["value"]), cell(p["std"]), _ci(p["ci95"]), cell(p["at_bound"]),
                             cell(p["equivalent_damping"]), trs,
                             "–" if inside is None else f"<span class='{'pass' if inside else 'fail'}'>{cell(inside)}</span>"])
            parts.append(f"<h3>{html.escape(g)}: {'per pressure' if mode == 'per_test' else 'joint over pressures'}</h3>")
            parts.append(table(["parameter", "value [Pa s/m³]", "std", "95 % CI", "at bound", "c = A²R [N s/m]",
                                 "truth", "truth in CI"], rows))
            parts.append(f"<p class='small'>SSE {cell(fd_.get('sse'))}, reduced χ² {cell(fd_.get('reduced_chi2'))} "
                         f"(expected {_ci(fd_.get('reduced_chi2_range'), '.3g')}), fit % "
                         f"{html.escape(json.dumps({k: round(v, 1) for k, v in fd_.get('fit_percent', {}).items()}))}, "
                         f"condition number {cell(fd_.get('condition_number'), '.3g')}, covariance "
                         f"{html.escape(str(fd_.get('covariance_basis')))}, runs z "
                         f"{cell((fd_.get('runs_total') or {}).get('z'), '.3g')}</p>")
    sens_rows = []
    for g, gd in doc["valve_fit"]["groups"].items():
        for test, rows in gd.get("band_sensitivity", {}).items():
            truth: dict[str, Any] = next(
                (dict(d.get("truth", {})) for d in doc["transmissibility"] if d["test"] == test), {})
            for r in rows:
                if "error" in r:
                    sens_rows.append([html.escape(test), _ci(r["band_hz"], ".3g"), html.escape(r["error"]), "", "", ""])
                    continue
                pc = r["parameters"].get("hydraulics.valves.cylinder", {})
                pa = r["parameters"].get("hydraulics.valves.accumulator", {})
                sens_rows.append([
                    html.escape(f"{test} ({g})"), _ci(r["band_hz"], ".3g"),
                    f"{cell(pc.get('value'))} {_ci(pc.get('ci95'))}", f"{cell(pa.get('value'))} {_ci(pa.get('ci95'))}",
                    cell(r["reduced_chi2"], ".3g"),
                    f"{cell(truth.get('hydraulics.valves.cylinder'))} / {cell(truth.get('hydraulics.valves.accumulator'))}"
                    if truth else "–"])
    if sens_rows:
        parts.append("<h3>Band sensitivity of the effective coefficients</h3><p>Each forced test fitted alone over "
                     "three bands. With nonlinear valves the effective coefficients depend on which part of the "
                     "spectrum the fit sees (body modes against wheel hop): a spread beyond the intervals is a "
                     "model-structure (linearisation) effect, not noise.</p>")
        parts.append(table(["test", "band [Hz]", "R_cylinder (95 % CI)", "R_accumulator (95 % CI)", "reduced χ²",
                             "truth R_c / R_a (energy-weighted)"], sens_rows, left=2))
    if fig_names.get("valves"):
        parts.append(figs.img(fig_names["valves"], "valve coefficients"))
    parts += _held_out_section(doc["valve_fit"].get("held_out", []))
    parts.append("<h2>Measured against fitted model responses (Figs 7.15-7.20)</h2>")
    for name in fig_names["overlays"]:
        parts.append(figs.img(name, name))
    # modes
    parts.append("<h2>Model modes for the identified parameters</h2>")
    rows = []
    for m in doc["modes"]["nominal"]:
        rows.append(["nominal rig", m["name"], cell(m["f_n_hz"]), cell(m["zeta"])])
    for label, md in doc["modes"]["fitted"].items():
        for m in md["modes"]:
            rows.append([html.escape(f"{label} (fitted R)"), m["name"], cell(m["f_n_hz"]), cell(m["zeta"])])
    parts.append(table(["rig", "mode", "f_n [Hz]", "ζ"], rows, left=2))
    # warnings
    parts.append(f"<h2>Warnings ({len(doc['warnings'])})</h2>")
    if doc["warnings"]:
        parts.append("<ul>" + "".join(f"<li class='warn'><b>{html.escape(w['test'])}</b>: {html.escape(w['warning'])}</li>"
                                       for w in doc["warnings"]) + "</ul>")
    else:
        parts.append("<p>none</p>")
    if doc.get("errors"):
        parts.append("<h2>Errors</h2><ul>" + "".join(
            f"<li class='fail'>{html.escape(e['test'])}: {html.escape(e['error'])}</li>" for e in doc["errors"]) + "</ul>")
    t = doc.get("timing", {})
    parts.append(f"<p class='small'>analysis {cell(t.get('total_s'), '.3g')} s (identification "
                 f"{cell(t.get('identify_s'), '.3g')} s, valve fit {cell(t.get('valve_fit_s'), '.3g')} s)</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(analysis: CampaignAnalysis, out_dir: str | Path) -> dict[str, Any]:
    """Write ``report.html``, ``analysis.json`` and the PNG figures into ``out_dir``.

    Returns
    -------
    dict
        ``html``, ``json`` (paths) and ``figures`` (PNG paths).
    """

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc, plots = analysis.doc, analysis.plots
    figs = ReportFigures(out)
    names: dict[str, Any] = {
        "decays": _fig_decays(figs, doc, plots),
        "backbones": _fig_backbones(figs, doc),
        "transmissibility": _fig_transmissibility(figs, doc, plots),
        "overlays": _fig_fit_overlays(figs, doc, plots),
        "valves": _fig_valves(figs, doc),
        "bla": _fig_bla(figs, plots),
    }
    from hisrig.atomic import atomic_output

    json_path = out / "analysis.json"
    html_path = out / "report.html"
    for path, text in ((json_path, dumps(doc, indent=1)), (html_path, _html(doc, figs, names))):
        with atomic_output(path, force=True) as tmp:  # a rerun replaces the report, never half of it
            tmp.write_text(text, encoding="utf-8")
    return {"html": str(html_path), "json": str(json_path),
            "figures": [str(out / f"{n}.png") for n in figs.files]}
