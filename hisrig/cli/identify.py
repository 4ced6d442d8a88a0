"""``hisrig identify {free-decay,transmissibility}``: modal fits and transmissibility estimates.

SOURCE is a CSV (docs/contract.md §2.3) or a recording; see :mod:`hisrig.cli._sources`.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import Any

import numpy as np

from hisrig.cli._common import (
    add_command_group,
    add_force_argument,
    add_json_argument,
    check_outputs,
    format_table,
    output_file,
    print_json,
)
from hisrig.cli._sources import add_transmissibility_arguments
from hisrig.errors import HisrigError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``identify``."""
    sub = add_command_group(subparsers, "identify", help="free-decay modal fit, transmissibility estimation")

    fd = sub.add_parser("free-decay", help="natural frequencies and damping ratios from a free decay")
    fd.add_argument("source", metavar="SOURCE", help="recording (.mcap) or CSV with a time column")
    fd.add_argument("--signals", metavar="A,B",
                    help="channels to fit (default body_disp_left,body_disp_right, else body_acc_*)")
    fd.add_argument("--modes", type=int, default=2, help="number of modes (2)")
    fd.add_argument("--t-start", type=float, default=None, metavar="S",
                    help="start of the fit window [s] (default: end of the release plateau / first peak)")
    fd.add_argument("--t-end", type=float, default=None, metavar="S", help="end of the fit window [s]")
    fd.add_argument("--lowpass", type=float, default=None, metavar="HZ",
                    help="zero-phase low-pass before fitting [Hz] (warns about the start transient)")
    fd.add_argument("--f-max", type=float, default=None, metavar="HZ",
                    help="highest admissible natural frequency [Hz]")
    fd.add_argument("--plot", metavar="FILE.png", help="draw the reconstruction and zeta(A)")
    add_force_argument(fd)
    add_json_argument(fd)
    fd.set_defaults(func=_free_decay)

    tr = sub.add_parser("transmissibility",
                        help="transmissibility estimate with coherence and error bounds")
    tr.add_argument("source", metavar="SOURCE", help="recording (.mcap) or CSV with a time column")
    tr.add_argument("--output", action="append", required=True, metavar="SIG",
                    help="output signal (repeatable or comma-separated; also bounce, roll, "
                         "bounce_acc, roll_acc)")
    add_transmissibility_arguments(tr)
    tr.add_argument("--overlap", type=float, default=0.5, help="Welch overlap fraction (0.5)")
    tr.add_argument("--window", default="hann", help="Welch window (hann)")
    tr.add_argument("--f-max", type=float, default=None, metavar="HZ", help="highest line [Hz]")
    tr.add_argument("--plot", metavar="FILE.png", help="draw |T|, phase and coherence")
    add_force_argument(tr)
    add_json_argument(tr)
    tr.set_defaults(func=_transmissibility)


def _collect(caught: list[warnings.WarningMessage], known: tuple[str, ...]) -> list[str]:
    """Warning strings: the result's named ones, plus any other caught warnings."""
    out = list(known)
    for w in caught:
        msg = str(w.message)
        if not any(k.endswith(msg) for k in known):
            name = getattr(w.category, "name", None)
            out.append(f"{name}: {msg}" if isinstance(name, str) else msg)
    return out


def _default_signals(names: list[str]) -> list[str]:
    for pair in (("body_disp_left", "body_disp_right"), ("body_acc_left", "body_acc_right")):
        if all(p in names for p in pair):
            return list(pair)
    for single in ("body_disp_left", "body_disp_right", "body_acc_left", "body_acc_right", "bounce"):
        if single in names:
            return [single]
    raise HisrigError(f"no body signal in the source; give --signals (available: {', '.join(names)})")


def _free_decay(args: argparse.Namespace) -> int:
    from hisrig.cli._sources import load_source
    from hisrig.drivers.trajectories import free_decay_window
    from hisrig.identification.free_decay import fit_free_decay

    check_outputs(args, "--plot")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        probe = load_source(args.source)
        if args.signals:
            names = [s.strip() for s in args.signals.split(",") if s.strip()]
        else:
            names = _default_signals(probe.names)
        src = probe.require(names)
        t_decay, t_end = free_decay_window(src.events)
        if t_decay is not None and args.t_start is None:
            # free response only: after the pulse / release, up to the program's end
            src = src.window(t_decay, t_end if args.t_end is None else None)
        y = np.vstack([src.get(n) for n in names])
        fit = fit_free_decay(src.t, y, n_modes=args.modes, channel_names=names, t_start=args.t_start,
                             t_end=args.t_end, lowpass_hz=args.lowpass, f_max_hz=args.f_max)
        anchors = _anchors(src.t, y, fit, names)
    warn = _collect(caught, fit.warnings)
    doc: dict[str, Any] = {
        "modes": [{
            "name": m.name, "f_n_hz": m.f_n_hz, "zeta": m.zeta,
            "f_n_ci95": list(m.f_n_ci95), "zeta_ci95": list(m.zeta_ci95),
            "f_d_hz": m.f_d_hz, "f_n_std": m.f_n_std, "zeta_std": m.zeta_std,
            "amplitude_range": list(m.amplitude_range), "amplitude_channel": m.amplitude_channel,
            "amplitude_ref": m.amplitude_ref, "phase_lr_deg": m.phase_lr_deg,
            "at_bound": m.at_bound, "zeta_unconstrained": m.zeta_unconstrained, "zeta_interval": m.zeta_interval,
        } for m in fit.modes],
        "warnings": warn,
        "source": src.path,
        "signals": names,
        "fit": {
            "t_start": fit.t_start, "t_end": fit.t_end, "fs_hz": fit.fs_hz,
            "amplitude_range": list(fit.amplitude_range),
            "noise_std": fit.noise_std.tolist(), "residual_rms": fit.residual_rms.tolist(),
            "residual_to_noise": fit.residual_to_noise, "cycles_above_10_sigma": fit.cycles_above_10_sigma,
            "covariance_inflation": fit.covariance_inflation, "dof": fit.dof, "method": fit.method,
            "offsets": fit.offsets.tolist(), "notes": src.notes,
        },
        "stabilisation": [{"order": r.order, "f_n_hz": list(r.f_n_hz), "zeta": list(r.zeta),
                           "stable": list(r.stable)} for r in fit.stabilisation],
        "zeta_vs_amplitude": {k: {"channel": b.channel, "amplitude": b.amplitude.tolist(),
                                  "zeta": b.zeta.tolist(), "f_d_hz": b.f_d_hz.tolist(),
                                  "valid": b.valid.tolist(), "valid_range": list(b.valid_range),
                                  "zeta_std": b.zeta_std.tolist(), "zeta_ci95": b.zeta_ci95.tolist(),
                                  "amplitude_std": b.amplitude_std.tolist(), "min_snr": b.min_snr}
                              for k, b in fit.zeta_vs_amplitude.items()},
        "anchors": anchors,
    }
    if args.plot:
        from hisrig.plotting import plot_free_decay

        with output_file(args, "--plot") as tmp:
            plot_free_decay(fit, src.t, y, tmp)
    if args.json:
        print_json(doc)
        return 0
    rows = [[m.name, m.f_n_hz, f"[{m.f_n_ci95[0]:.4g}, {m.f_n_ci95[1]:.4g}]", m.zeta,
             f"[{m.zeta_ci95[0]:.4g}, {m.zeta_ci95[1]:.4g}]", f"{m.amplitude_ref:.3g}",
             f"{m.amplitude_range[0]:.3g}..{m.amplitude_range[1]:.3g} ({m.amplitude_channel})"]
            for m in fit.modes]
    print(format_table(["mode", "f_n [Hz]", "95% CI", "zeta", "95% CI", "zeta at amplitude", "amplitude range"],
                       rows))
    t0 = float(src.t[0])  # recordings carry epoch timestamps: show the window from the record start
    print(f"fit window {fit.t_start - t0:.4g}-{fit.t_end - t0:.4g} s after the first sample, "
          f"residual/noise {fit.residual_to_noise:.3g}, "
          f"{fit.cycles_above_10_sigma:g} cycles above 10 sigma; {fit.method}")
    stab = "; ".join(f"{r.order}: " + "/".join(f"{f:.3g}{'*' if st else ''}" for f, st in
                                                 zip(r.f_n_hz, r.stable, strict=True) if f < 20)
                     for r in fit.stabilisation)
    print(f"stabilisation (order: f_n [Hz] below 20 Hz, * = stable): {stab}")
    for k, b in fit.zeta_vs_amplitude.items():
        if b.valid.any():
            pts = ", ".join(f"{z:.3f}@{a:.3g}" for a, z in zip(b.amplitude[b.valid], b.zeta[b.valid], strict=True))
            print(f"zeta(A) {k} [{b.channel}]: {pts}")
    for w in warn:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _anchors(t: np.ndarray, y: np.ndarray, fit: Any, names: list[str]) -> dict[str, Any]:
    """Log decrement and Hilbert on the first mode's modally filtered channel (anchors)."""
    from hisrig.identification.free_decay import hilbert_damping, log_decrement

    out: dict[str, Any] = {}
    win = (t >= fit.t_start) & (t <= fit.t_end)
    c = int(np.argmax(fit.noise_std ** -1 * np.ptp(y[:, win], axis=1)))
    yc = y[c, win] - fit.offsets[c]
    for key, fn in (("log_decrement", lambda: log_decrement(t[win], yc, noise_std=float(fit.noise_std[c]), offset=0.0)),
                    ("hilbert", lambda: hilbert_damping(t[win], yc, noise_std=float(fit.noise_std[c]), offset=0.0))):
        try:
            est = fn()
            out[key] = {"channel": names[c], "f_n_hz": est.f_n_hz, "zeta": est.zeta,
                        "amplitude_range": list(est.amplitude_range)}
        except (HisrigError, ValueError) as err:
            out[key] = {"channel": names[c], "error": str(err)}
    return out


def _transmissibility(args: argparse.Namespace) -> int:
    from hisrig.cli._sources import (
        load_source,
        periodic_period,
        periodic_transmissibility,
        transmissibility_checked,
    )

    check_outputs(args, "--plot")

    outputs = [s.strip() for o in args.output for s in o.split(",") if s.strip()]
    periodic = None
    check: dict[str, Any] | None = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        src = load_source(args.source, [args.input, *outputs])
        method = args.method
        if method == "auto" and args.estimator != "lpm" and not any(e.get("name") == "dwell" for e in src.events):
            method = "periodic" if (args.period or periodic_period(src, src.get(args.input))) else "auto"
        if method == "periodic":
            periodic = periodic_transmissibility(src, args.input, outputs, period_s=args.period,
                                                 coherence_min=args.coherence_min, f_max_hz=args.f_max)
            est = periodic.estimate
        else:
            est, check = transmissibility_checked(
                src, args.input, outputs, method=method, estimator=args.estimator,
                nperseg=args.nperseg, overlap=args.overlap, window=args.window,
                coherence_min=args.coherence_min, f_max_hz=args.f_max, settle_s=args.settle)
    warn = _collect(caught, est.warnings)
    doc: dict[str, Any] = {
        "f_hz": est.f_hz.tolist(),
        "outputs": {},
        "input": est.input,
        "estimator": est.estimator,
        "excitation": est.excitation,
        "window": est.window,
        "nperseg": est.nperseg,
        "overlap": est.overlap,
        "n_seg": est.n_seg,
        "n_eff": est.n_eff,
        "fs_hz": est.fs_hz,
        "df_hz": (est.fs_hz / est.nperseg) if est.nperseg else None,
        "coherence_threshold": est.coherence_threshold,
        "source": src.path,
        "notes": src.notes,
        "resolution_check": check,
        "warnings": warn,
    }
    for i, o in enumerate(est.outputs):
        entry: dict[str, Any] = {
            "re": est.h[i].real.tolist(), "im": est.h[i].imag.tolist(),
            "coherence": est.coherence[i].tolist(), "mag_err": est.mag_err[i].tolist(),
            "rel_err": est.rel_err[i].tolist(), "circle_radius95": est.circle_radius95[i].tolist(),
            "valid": est.valid[i].tolist(),
        }
        if est.harmonic_distortion is not None:
            entry["harmonic_distortion"] = est.harmonic_distortion[i].tolist()
        if est.noise_std is not None:
            entry["noise_std"] = est.noise_std[i].tolist()
        if est.distortion_std is not None:
            entry["distortion_std"] = est.distortion_std[i].tolist()
        doc["outputs"][o] = entry
    if est.input_amplitude is not None:
        doc["input_amplitude"] = est.input_amplitude.tolist()
    if periodic is not None:
        doc["periodic"] = _periodic_doc(periodic)
    if args.plot:
        from hisrig.plotting import plot_transmissibility

        with output_file(args, "--plot") as tmp:
            plot_transmissibility(est, tmp)
        if periodic is not None:
            from hisrig.atomic import atomic_output
            from hisrig.plotting import plot_bla_distortion

            with atomic_output(_sibling(args.plot, "-distortion"), force=bool(getattr(args, "force", False)),
                               option="--plot") as tmp:
                plot_bla_distortion(periodic, tmp)
    if args.json:
        print_json(doc)
        return 0
    print(f"{est.estimator} ({est.excitation}) of {', '.join(est.outputs)} per {est.input}: "
          f"{est.f_hz.size} lines, nperseg {est.nperseg}, n_seg {est.n_seg}, n_eff {est.n_eff:.1f}, "
          f"coherence threshold {est.coherence_threshold:g}")
    for i, o in enumerate(est.outputs):
        v = est.valid[i]
        if not v.any():
            print(f"{o}: no valid line")
            continue
        k = int(np.argmax(np.where(v, np.abs(est.h[i]), -np.inf)))
        print(f"{o}: peak |T| {abs(est.h[i, k]):.4g} ± {est.mag_err[i, k]:.2g} at {est.f_hz[k]:.3f} Hz; "
              f"{int(v.sum())}/{v.size} valid lines")
    if periodic is not None:
        ne = periodic.nonexcited
        print(f"periodic: {periodic.n_realisations} realisation(s) x {min(periodic.n_periods)} steady "
              f"periods of {periodic.period_s:g} s ({sum(periodic.transient_periods)} transient dropped)")
        for i, o in enumerate(est.outputs):
            dist = "" if est.distortion_std is None or np.all(np.isnan(est.distortion_std[i])) else (
                f"; median distortion/noise std {np.nanmedian(est.distortion_std[i] / est.noise_std[i]):.3g}")
            print(f"{o}: odd/even non-excited level^2 / noise^2 {ne.ratio_to_noise('odd')[i]:.3g} / "
                  f"{ne.ratio_to_noise('even')[i]:.3g}{dist}")
    for w in warn:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _sibling(path: str, suffix: str) -> str:
    """``a/b.png`` -> ``a/b-suffix.png``."""
    from pathlib import Path

    p = Path(path)
    return str(p.with_name(p.stem + suffix + p.suffix))


def _periodic_doc(res: Any) -> dict[str, Any]:
    """JSON of a PeriodicFrf's layout and its non-excited lines."""
    ne = res.nonexcited
    return {
        "period_s": res.period_s,
        "n_realisations": res.n_realisations,
        "n_periods": list(res.n_periods),
        "transient_periods": list(res.transient_periods),
        "excited_lines": res.excited_lines.tolist(),
        "odd_multisine": ne.odd_multisine,
        "nonexcited": {
            "f_odd_hz": ne.f_odd_hz.tolist(), "f_even_hz": ne.f_even_hz.tolist(),
            "outputs": {o: {"excited": ne.excited[i].tolist(), "noise_excited": ne.noise_excited[i].tolist(),
                            "odd": ne.odd[i].tolist(), "noise_odd": ne.noise_odd[i].tolist(),
                            "even": ne.even[i].tolist(), "noise_even": ne.noise_even[i].tolist(),
                            "odd_to_noise": float(ne.ratio_to_noise("odd")[i]),
                            "even_to_noise": float(ne.ratio_to_noise("even")[i])}
                        for i, o in enumerate(res.estimate.outputs)},
        },
    }
