"""The checks of a simulated campaign: every identified value against its truth and pseudo-truth."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from hisrig.campaign.valve_fit import TRUTH_KIND_VALVES

__all__ = ["campaign_checks"]


def campaign_checks(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Identified against true values (simulated campaigns)."""
    checks: list[dict[str, Any]] = []
    for fd in doc["free_decay"]:
        if "truth" not in fd:       # not a simulated campaign
            continue
        truth = fd.get("truth") or {}
        for m in fd.get("modes", []):
            t = truth.get(m["name"])
            if m["name"] not in ("bounce", "roll"):
                continue
            if t is None or not t.get("at_reference") or ("path" not in t["at_reference"]
                                                          and "error" in truth):
                why = truth.get("error", "no truth for this mode")
                for q in ("zeta", "f_n [Hz]"):
                    checks.append({"what": f"{fd['test']}: {m['name']} {q}", "identified": m.get(
                        "zeta" if q == "zeta" else "f_n_hz"), "ci95": m.get("zeta_ci95" if q == "zeta" else "f_n_ci95"),
                        "truth": None, "truth_kind": f"truth unavailable: {why}", "pass": False})
                continue
            ref = t["at_reference"]
            pt = (fd.get("pseudo_truth") or {}).get(m["name"])
            for q, val, ci, key in (("zeta", m["zeta"], m["zeta_ci95"], "zeta"),
                                    ("f_n [Hz]", m["f_n_hz"], m["f_n_ci95"], "f_n_hz")):
                tv = pt.get(key) if pt else None
                checks.append({
                    "what": f"{fd['test']}: {m['name']} {q} (pseudo-true)", "identified": val, "ci95": ci,
                    "truth": tv, "check": "pseudo-true",
                    "truth_kind": (f"{q.split()[0]} found by the same fit on a noise-free re-run of the test"
                                   if tv is not None else "truth unavailable: "
                                   + str((fd.get("pseudo_truth") or {}).get("error", "no such mode in the re-run"))),
                    "pass": bool(tv is not None and math.isfinite(tv) and ci[0] <= tv <= ci[1]),
                })
            how = ("averaged along the decay with the fit's kernel, both modes ringing (dual-input describing "
                   "functions of the valves and seals)" if "path" in ref else
                   f"at the fit's reference amplitude {ref['amplitude_m'] * 1e3:.3g} mm on {m['amplitude_channel']}")
            kind = (f"of the equivalent linear rig {how}; the decay spans "
                    f"{m['amplitude_range_m'][0] * 1e3:.3g}-{m['amplitude_range_m'][1] * 1e3:.3g} mm")
            for q, val, ci, tr in (("zeta", m["zeta"], m["zeta_ci95"], ref["zeta"]),
                                   ("f_n [Hz]", m["f_n_hz"], m["f_n_ci95"], ref["f_n_hz"])):
                checks.append({
                    "what": f"{fd['test']}: {m['name']} {q}", "identified": val, "ci95": ci, "truth": tr,
                    "truth_range": t["zeta_range"] if q == "zeta" else t["f_n_range_hz"],
                    "truth_kind": f"{q.split()[0]} {kind}",
                    "pass": bool(math.isfinite(tr) and ci[0] <= tr <= ci[1]),
                })
    for g, gd in doc["valve_fit"]["groups"].items():
        simulated = any("truth" in d for d in doc.get("transmissibility", []) if d.get("test") in gd.get("tests", []))
        for mode in ("per_test", "joint"):
            for name, p in gd.get(mode, {}).get("parameters", {}).items():
                if p.get("truth") is None:
                    if simulated:
                        checks.append({"what": f"{g}: {name}" + ("" if mode == "per_test" else " (joint)"),
                                       "identified": p["value"], "ci95": p["ci95"], "truth": None,
                                       "truth_kind": f"truth unavailable: {gd.get('truth_error', 'no truth')}",
                                       "pass": False})
                    continue
                label = name if mode == "per_test" else f"{name} (joint)"
                if simulated:
                    pv = p.get("pseudo_truth")
                    checks.append({
                        "what": f"{g}: {label} (pseudo-true)", "identified": p["value"], "ci95": p["ci95"],
                        "truth": pv, "check": "pseudo-true",
                        "truth_kind": ("the same fit on noise-free re-runs of the tests" if pv is not None else
                                       "truth unavailable: " + str(gd.get("pseudo_truth_error", "no re-run"))),
                        "pass": bool(pv is not None and p["ci95"][0] <= pv <= p["ci95"][1]),
                    })
                checks.append({
                    "what": f"{g}: {label}", "identified": p["value"], "ci95": p["ci95"], "truth": p["truth"],
                    "truth_energy_weighted": p.get("truth_energy_weighted"),
                    "truth_kind": p.get("truth_kind", TRUTH_KIND_VALVES), "pass": bool(p["truth_in_ci95"]),
                })
    return checks
