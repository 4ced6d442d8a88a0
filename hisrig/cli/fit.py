"""``hisrig fit valves``: effective valve loss coefficients against the impedance model.

Each SOURCE is a recording or a CSV (docs/contract.md §2.3).  Its rig conditions: the recording's attached
rig when it has one, else ``--rig``; then the global ``--set`` overrides; then the source's own
overrides written as ``SOURCE@KEY=VALUE[,KEY=VALUE...]``, e.g.

    hisrig fit valves run15.csv@hydraulics.mean_pressure=15e5 run20.csv@hydraulics.mean_pressure=20e5

The transmissibilities are estimated as in ``identify transmissibility`` (stepped sine when the
recording has dwell events, the periodic best linear approximation for a multisine test or a CSV
whose input repeats, else Welch H1) and fitted jointly (or per test with ``--per-test``); the
lines are weighted by their standard deviation (Bendat & Piersol from the coherence for Welch,
the measured noise + nonlinear distortion variance for the periodic BLA).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Any

from hisrig.cli._common import (
    add_command_group,
    add_force_argument,
    add_json_argument,
    add_rig_arguments,
    check_outputs,
    format_table,
    output_file,
    print_json,
    rig_from_args,
)
from hisrig.cli._sources import add_transmissibility_arguments


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``fit``."""
    sub = add_command_group(subparsers, "fit", help="fit effective valve loss coefficients against the impedance model")
    v = sub.add_parser("valves", help="valve loss coefficients from forced-test transmissibilities",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    v.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="recording or CSV, optionally SOURCE@KEY=VALUE,... for its rig conditions")
    add_rig_arguments(v)
    v.add_argument("--free", default="hydraulics.valves.cylinder,hydraulics.valves.accumulator",
                   metavar="KEY[,KEY]", help="rig keys to fit (default both valve coefficients)")
    v.add_argument("--output", action="append", default=None, metavar="SIG",
                   help="output signal(s) (default body_disp_left/right, else body_acc_left/right)")
    add_transmissibility_arguments(v)
    v.add_argument("--band", default="0.3,8", metavar="F1,F2", help="fitted band [Hz] (0.3,8)")
    v.add_argument("--per-test", action="store_true",
                   help="fit each source separately (effective coefficients depend on amplitude)")
    v.add_argument("--plot", metavar="FILE.png", help="draw measured vs fitted |T| and phase")
    add_force_argument(v)
    add_json_argument(v)
    v.set_defaults(func=_valves)


def _valves(args: argparse.Namespace) -> int:
    from hisrig.cli._sources import load_source, source_rig, split_source_spec, transmissibility_checked
    from hisrig.errors import HisrigError
    from hisrig.identification.valves import ValveTest, fit_valve_coefficients

    check_outputs(args, "--plot")

    free = [k.strip() for k in args.free.split(",") if k.strip()]
    try:
        band = tuple(float(x) for x in args.band.split(","))
    except ValueError:
        raise ValueError(f"--band {args.band!r} must be F1,F2 in Hz") from None
    if len(band) != 2 or not 0 <= band[0] < band[1]:
        raise ValueError(f"--band {args.band!r} must be F1,F2 with 0 <= F1 < F2")
    base = rig_from_args(args)
    tests: list[ValveTest] = []
    info: list[dict[str, Any]] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for i, spec in enumerate(args.sources):
            path, overrides = split_source_spec(spec)
            probe = load_source(path)
            outputs = [s.strip() for o in (args.output or []) for s in o.split(",") if s.strip()]
            if not outputs:
                names = probe.names
                for pair in (("body_disp_left", "body_disp_right"), ("body_acc_left", "body_acc_right")):
                    if all(p in names for p in pair):
                        outputs = list(pair)
                        break
                if not outputs:
                    raise HisrigError(f"{path}: no body signals; give --output")
            src = probe.require([args.input, *outputs])
            rig = source_rig(src, base, [*args.overrides, *overrides]) if src.rig is not None else (
                base.with_values(dict(_parse(o) for o in overrides)) if overrides else base)
            est, _ = transmissibility_checked(
                src, args.input, outputs, method=args.method, estimator=args.estimator,
                nperseg=args.nperseg, coherence_min=args.coherence_min, settle_s=args.settle,
                half_track=rig.vehicle.half_track, period_s=args.period, check=False)
            label = f"test{i + 1}"
            tests.append(ValveTest(rig, est, label))
            info.append({"label": label, "source": path, "overrides": overrides,
                         "rig_from": "recording" if src.rig is not None else "--rig/--set",
                         "mean_pressure_pa": rig.hydraulics.mean_pressure,
                         "excitation": est.excitation, "estimator": est.estimator,
                         "nperseg": est.nperseg, "n_eff": est.n_eff, "notes": src.notes})
        fit = fit_valve_coefficients(base, tests, free=free, band_hz=band,  # type: ignore[arg-type]
                                     coherence_min=args.coherence_min, per_test=args.per_test)
    known = fit.warnings
    warn = list(known)
    for w in caught:
        msg = str(w.message)
        if not any(k.endswith(msg) for k in known):
            name = getattr(w.category, "name", None)
            warn.append(f"{name}: {msg}" if isinstance(name, str) else msg)
    params = {p.name: {"value": p.value, "std": p.std, "ci95": list(p.ci95), "at_bound": p.at_bound,
                       "std_unscaled": p.std_unscaled, "std_scaled": p.std_scaled,
                       "initial": p.initial, "bounds": list(p.bounds),
                       "equivalent_damping_n_s_per_m": p.equivalent_damping}
              for p in fit.parameters}
    doc: dict[str, Any] = {
        "parameters": params,
        "sse": fit.sse,
        "reduced_chi2": fit.reduced_chi2,
        "fit_percent": dict(fit.fit_percent),
        "chi2": fit.chi2,
        "dof": fit.dof,
        "reduced_chi2_range": list(fit.reduced_chi2_range),
        "covariance_basis": fit.covariance_basis,
        "correlation": fit.correlation.tolist(),
        "condition_number": fit.condition_number,
        "covariance_unscaled": fit.covariance_unscaled.tolist(),
        "covariance_scaled": fit.covariance_scaled.tolist(),
        "fit_percent_by_test": {k: dict(v) for k, v in fit.fit_percent_by_test.items()},
        "runs_test": {"total": {"runs": fit.runs_total.runs, "expected": fit.runs_total.expected,
                                "z": fit.runs_total.z},
                      **{k: {"runs": r.runs, "expected": r.expected, "z": r.z} for k, r in fit.runs.items()}},
        "worst_lines": [{"test": a, "signal": b, "f_hz": c, "residual_sigma": d} for a, b, c, d in fit.worst_lines],
        "flow_levels": {lab: dict(fl) for lab, fl in zip(fit.tests, fit.flow_levels, strict=True)},
        "tests": info,
        "settings": fit.settings,
        "n_evaluations": fit.n_evaluations,
        "warnings": warn,
    }
    if args.plot:
        from hisrig.plotting import plot_valve_fit

        with output_file(args, "--plot") as tmp:
            plot_valve_fit(fit, tmp)
    if args.json:
        print_json(doc)
        return 0
    rows = [[p.name, p.value, p.std, f"[{p.ci95[0]:.4g}, {p.ci95[1]:.4g}]", "yes" if p.at_bound else "",
             "" if p.equivalent_damping is None else f"{p.equivalent_damping:.4g}"] for p in fit.parameters]
    print(format_table(["key", "value", "std", "95% CI", "at bound", "c = A²R [N s/m]"], rows))
    print(f"SSE {fit.sse:.4g}; reduced chi2 {fit.reduced_chi2:.4g} (expected {fit.reduced_chi2_range[0]:.3g}-"
          f"{fit.reduced_chi2_range[1]:.3g}); std {fit.covariance_basis}; condition number "
          f"{fit.condition_number:.3g}; runs z {fit.runs_total.z:.2f}")
    print("fit %: " + ", ".join(f"{k} {v:.1f}" for k, v in fit.fit_percent.items()))
    for text in warn:
        print(f"warning: {text}", file=sys.stderr)
    return 0


def _parse(text: str) -> tuple[str, Any]:
    from hisrig.model.params import parse_override

    return parse_override(text)
