"""``hisrig model {modes,frf,ride}``: the impedance model on the command line."""

from __future__ import annotations

import argparse
import csv
import sys
import warnings
from pathlib import Path

import numpy as np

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

MODES_F_MAX_HZ = 5000.0
"""Highest ``model modes --f-max`` [Hz]."""

FRF_F_MAX_HZ = 1e6
"""Highest ``model frf --f-max`` [Hz]."""

FRF_MAX_POINTS = 100_000
"""Most ``model frf --n`` frequencies (each holds every output x input)."""

RIDE_F_MAX_HZ = 1000.0
"""Highest ``model ride --f-max`` [Hz] (ISO 8608 roads hold nothing near it at road speeds)."""

RIDE_MAX_SPEED_M_S = 150.0
"""Highest ``model ride --speed`` [m/s]."""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``model``."""
    sub = add_command_group(subparsers, "model", help="impedance model: modes, FRFs, ride indices")

    modes = sub.add_parser("modes", help="natural modes (roots of the characteristic equation)")
    add_rig_arguments(modes)
    modes.add_argument("--f-max", type=float, default=1000.0, help="highest undamped frequency [Hz] (1000)")
    modes.add_argument("--zeta-max", type=float, default=0.95, help="largest damping ratio searched (0.95)")
    modes.add_argument("--plot", metavar="FILE.png", help="draw the roots in the s-plane")
    add_force_argument(modes)
    add_json_argument(modes)
    modes.set_defaults(func=_modes)

    frf = sub.add_parser("frf", help="frequency responses to left/right ground inputs")
    add_rig_arguments(frf)
    frf.add_argument("--f-min", type=float, default=0.1, help="lowest frequency [Hz] (0.1)")
    frf.add_argument("--f-max", type=float, default=1000.0, help="highest frequency [Hz] (1000)")
    frf.add_argument("--n", type=int, default=500, help="number of frequencies (500)")
    frf.add_argument("--linear", action="store_true", help="linearly spaced frequencies (default log)")
    frf.add_argument(
        "--output", action="append", default=None, metavar="NAME",
        help="output(s) to compute (repeatable; default: the contract set); valve flows on request",
    )
    out = frf.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print the result as one JSON document")
    out.add_argument("--csv", metavar="FILE", help="write f_hz and OUTPUT:INPUT:re/im columns to FILE")
    frf.add_argument("--plot", metavar="FILE.png", help="draw magnitude and phase for road_left")
    add_force_argument(frf)
    frf.set_defaults(func=_frf)

    ride = sub.add_parser("ride", help="ride performance indices on an ISO 8608 road")
    add_rig_arguments(ride)
    ride.add_argument("--road-class", default="C", choices=list("ABCDEFGH"), help="ISO 8608 class (C)")
    ride.add_argument("--speed", type=float, default=20.0, help="speed [m/s] (20)")
    ride.add_argument("--coherence", type=float, default=0.0, help="left/right track coherence 0..1 (0)")
    ride.add_argument("--f-min", type=float, default=0.5, help="band start [Hz] (0.5)")
    ride.add_argument("--f-max", type=float, default=20.0, help="band end [Hz] (20)")
    ride.add_argument(
        "--sweep", metavar="KEY=SPEC",
        help="sensitivity sweep of one rig key: KEY=v1,v2,... or KEY=START:STOP:N or KEY=log:START:STOP:N",
    )
    ride.add_argument(
        "--designs", metavar="FILE.csv",
        help="evaluate many designs at once: one design per row, columns are dotted rig keys",
    )
    ride.add_argument("--plot", metavar="FILE.png", help="draw the output PSDs (or the sweep)")
    add_force_argument(ride)
    add_json_argument(ride)
    ride.set_defaults(func=_ride)


def _warn_to_stderr(caught: list[warnings.WarningMessage]) -> list[str]:
    msgs = [str(w.message) for w in caught]
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)
    return msgs


def _modes(args: argparse.Namespace) -> int:
    from hisrig.model.modes import find_modes

    if not 0 < args.f_max <= MODES_F_MAX_HZ:
        raise ValueError(f"--f-max {args.f_max:g}: must lie in (0, {MODES_F_MAX_HZ:g}] Hz "
                         "(the root search's work grows with the band)")
    if not 0 < args.zeta_max < 1:
        raise ValueError(f"--zeta-max {args.zeta_max:g}: must lie in (0, 1)")
    check_outputs(args, "--plot")
    rig = rig_from_args(args)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        modes = find_modes(rig, f_max_hz=args.f_max, zeta_max=args.zeta_max)
    msgs = _warn_to_stderr(caught)
    if args.plot:
        with output_file(args, "--plot") as tmp:
            _plot_modes(modes, str(tmp))
    if args.json:
        print_json(
            {
                "rig": rig.name,
                "line_model": rig.hydraulics.fluid.line_model,
                "arrangement": rig.hydraulics.arrangement,
                "f_max_hz": args.f_max,
                "modes": [m.to_dict() for m in modes],
                "warnings": msgs,
            }
        )
        return 0
    print(f"{rig.name}: {rig.hydraulics.arrangement}, line model {rig.hydraulics.fluid.line_model}")
    rows = [[m.name, m.f_n_hz, m.f_d_hz, m.zeta, m.fluid_energy_fraction] for m in modes]
    print(format_table(["mode", "f_n [Hz]", "f_d [Hz]", "zeta", "fluid energy"], rows))
    return 0


def _frequencies(args: argparse.Namespace) -> np.ndarray:
    if not 0 < args.f_min < args.f_max <= FRF_F_MAX_HZ:
        raise ValueError(f"need 0 < --f-min ({args.f_min:g}) < --f-max ({args.f_max:g}) <= {FRF_F_MAX_HZ:g} Hz")
    if not 2 <= args.n <= FRF_MAX_POINTS:
        raise ValueError(f"--n {args.n}: must lie in 2..{FRF_MAX_POINTS} frequencies")
    if args.linear:
        return np.linspace(args.f_min, args.f_max, args.n)
    return np.geomspace(args.f_min, args.f_max, args.n)


def _frf(args: argparse.Namespace) -> int:
    from hisrig.model.response import frequency_response

    f = _frequencies(args)
    check_outputs(args, "--plot", "--csv")
    rig = rig_from_args(args)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fr = frequency_response(rig, f, outputs=args.output)
    msgs = _warn_to_stderr(caught)
    if args.plot:
        with output_file(args, "--plot") as tmp:
            _plot_frf(fr, str(tmp))
    if args.json:
        print_json({**fr.to_dict(), "units": {o: fr.units(o) for o in fr.outputs}, "warnings": msgs})
        return 0
    if args.csv:
        with output_file(args, "--csv") as tmp:
            _write_csv(fr, tmp)
        print(f"wrote {len(f)} frequencies x {len(fr.outputs)} outputs x 2 inputs to {args.csv}")
        return 0
    rows = []
    for out in fr.outputs:
        mag = np.abs(fr.get(out, "road_left"))
        k = int(np.argmax(mag))
        rows.append([out, fr.units(out), mag[0], float(f[k]), mag[k]])
    print(f"{rig.name}: response to road_left, {f[0]:g}-{f[-1]:g} Hz ({len(f)} points)")
    print(format_table(["output", "unit", f"|H| at {f[0]:g} Hz", "peak f [Hz]", "peak |H|"], rows))
    return 0


def _write_csv(fr: object, path: Path) -> None:
    from hisrig.model.response import FrequencyResponse

    assert isinstance(fr, FrequencyResponse)
    header = ["f_hz"]
    cols = [fr.f_hz]
    for i, out in enumerate(fr.outputs):
        for j, inp in enumerate(fr.inputs):
            header += [f"{out}:{inp}:re", f"{out}:{inp}:im"]
            cols += [fr.h[i, j].real, fr.h[i, j].imag]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(np.column_stack(cols).tolist())


def _ride(args: argparse.Namespace) -> int:
    from hisrig.model.ride import parse_sweep, ride_indices, sensitivity_sweep

    if not 0 < args.speed <= RIDE_MAX_SPEED_M_S:
        raise ValueError(f"--speed {args.speed:g}: must lie in (0, {RIDE_MAX_SPEED_M_S:g}] m/s")
    if not 0 <= args.coherence <= 1:
        raise ValueError(f"--coherence {args.coherence:g}: must lie in [0, 1]")
    if not 0 < args.f_min < args.f_max <= RIDE_F_MAX_HZ:
        raise ValueError(f"need 0 < --f-min ({args.f_min:g}) < --f-max ({args.f_max:g}) <= {RIDE_F_MAX_HZ:g} Hz")
    check_outputs(args, "--plot")
    rig = rig_from_args(args)
    if args.designs:
        if args.sweep:
            raise ValueError("--designs and --sweep cannot be combined")
        return _ride_designs(args, rig)
    kw = {
        "road_class": args.road_class,
        "speed": args.speed,
        "coherence": args.coherence,
        "f_min_hz": args.f_min,
        "f_max_hz": args.f_max,
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = ride_indices(rig, **kw)  # type: ignore[arg-type]
        sweep = None
        if args.sweep:
            key, values = parse_sweep(args.sweep)
            sweep = (key, sensitivity_sweep(rig, key, values, evaluate=lambda r: ride_indices(r, **kw).indices))  # type: ignore[arg-type]
    msgs = _warn_to_stderr(caught)
    if args.plot:
        with output_file(args, "--plot") as tmp:
            _plot_ride(result, sweep, str(tmp))
    if args.json:
        doc: dict[str, object] = {"indices": result.indices, "settings": result.settings, "warnings": msgs}
        if sweep is not None:
            doc["sweep"] = {"key": sweep[0], "points": [{"value": v, "indices": ind} for v, ind in sweep[1]]}
        print_json(doc)
        return 0
    units = {"bounce_acc_weighted": "m/s^2", "roll_acc_weighted": "rad/s^2", "bounce_acc": "m/s^2", "roll_acc": "rad/s^2"}
    rows = [[k, v, units.get(k, "m" if "defl" in k else "N")] for k, v in result.indices.items()]
    print(f"{rig.name}: ISO 8608 class {args.road_class} at {args.speed:g} m/s, coherence {args.coherence:g}")
    print(format_table(["index (RMS)", "value", "unit"], rows))
    if sweep is not None:
        names = list(result.indices)[:6]
        print(f"\nsensitivity to {sweep[0]}:")
        print(format_table([sweep[0], *names], [[v, *[ind[n] for n in names]] for v, ind in sweep[1]]))
    return 0


def _read_designs(path: Path) -> tuple[list[str], list[dict[str, object]]]:
    """Rows of a designs CSV as ``{dotted key: value}`` (numbers as floats, other cells as strings)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ValueError(f"{path}: cannot read: {err.strerror or err}") from err
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if not header or not all(h.strip() for h in header):
        raise ValueError(f"{path}: line 1: expected a header of dotted rig keys, got {header!r}")
    keys = [h.strip() for h in header]
    if len(set(keys)) != len(keys):
        raise ValueError(f"{path}: line 1: a column appears twice")
    rows: list[dict[str, object]] = []
    for line, cells in enumerate(reader, start=2):
        if not cells or all(not c.strip() for c in cells):
            continue
        if len(cells) != len(keys):
            raise ValueError(f"{path}: line {line}: {len(cells)} cells, expected {len(keys)} ({', '.join(keys)})")
        row: dict[str, object] = {}
        for k, c in zip(keys, cells, strict=True):
            c = c.strip()
            if not c:
                raise ValueError(f"{path}: line {line}: {k}: empty cell")
            try:
                row[k] = float(c)
            except ValueError:
                row[k] = c
        rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no designs (only a header)")
    return keys, rows


def _ride_designs(args: argparse.Namespace, rig: object) -> int:
    from hisrig.design.batch import NUMERIC_KEYS, RideSettings, evaluate_designs, validate_design
    from hisrig.design.objectives import OBJECTIVES, objective_values
    from hisrig.errors import RigFileError
    from hisrig.model.params import RigParams

    assert isinstance(rig, RigParams)
    path = Path(args.designs)
    keys, rows = _read_designs(path)
    for line, row in enumerate(rows, start=2):
        try:
            validate_design(rig, row)
        except RigFileError as err:
            raise ValueError(f"{path}: line {line}: {err}") from None
    cols = {k: np.array([r[k] for r in rows], dtype=float if k in NUMERIC_KEYS else object) for k in keys}
    settings = RideSettings(
        road_class=args.road_class, speed=args.speed, coherence=args.coherence, f_min_hz=args.f_min,
        f_max_hz=args.f_max, n=800,
    )
    res = evaluate_designs(rig, cols, settings)
    names = OBJECTIVES[:3]
    obj, _ = objective_values(res, names)
    msgs = []
    bottomed = [i + 2 for i in np.flatnonzero(~res.accumulator_active)] if rig.hydraulics.arrangement != "none" else []
    if bottomed and any(str(r.get("hydraulics.arrangement", rig.hydraulics.arrangement)) != "none" for r in rows):
        msgs.append(f"mean_pressure <= accumulator precharge on line(s) {', '.join(map(str, bottomed[:10]))}: "
                    "the accumulator is bottomed out and adds no gas compliance")
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)
    designs = [
        {"design": rows[i], "indices": res.row(i), "objectives": dict(zip(names, obj[i].tolist(), strict=True))}
        for i in range(len(rows))
    ]
    if args.json:
        print_json({"designs": designs, "settings": settings.to_dict(), "warnings": msgs})
        return 0
    print(f"{rig.name}: {len(rows)} designs, ISO 8608 class {args.road_class} at {args.speed:g} m/s")
    table = [[i + 2, *obj[i].tolist(), float(res.indices["roll_stiffness"][i])] for i in range(len(rows))]
    print(format_table(["line", *names, "roll stiffness [N m/rad]"], table))
    return 0


# ---------------------------------------------------------------------- plots


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_modes(modes: tuple, path: str) -> None:  # type: ignore[type-arg]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    for m in modes:
        ax.plot(m.s.real / (2 * np.pi), m.s.imag / (2 * np.pi), "o" if m.name != "fluid" else "s")
        ax.annotate(f"{m.name} {m.f_n_hz:.3g} Hz, ζ={m.zeta:.2f}", (m.s.real / (2 * np.pi), m.s.imag / (2 * np.pi)), fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("Re s / 2π [Hz]")
    ax.set_ylabel("Im s / 2π [Hz]")
    ax.set_title("Roots of det D(s)")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_frf(fr: object, path: str) -> None:
    plt = _pyplot()
    from hisrig.model.response import FrequencyResponse

    assert isinstance(fr, FrequencyResponse)
    mech = [o for o in fr.outputs if o.startswith(("body_disp", "bounce", "roll", "wheel_disp", "susp"))]
    other = [o for o in fr.outputs if o not in mech]
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for o in mech:
        h = fr.get(o, "road_left")
        axes[0].loglog(fr.f_hz, np.abs(h), label=o)
        axes[1].semilogx(fr.f_hz, np.degrees(np.angle(h)), label=o)
    for o in other:
        axes[2].loglog(fr.f_hz, np.abs(fr.get(o, "road_left")), label=f"{o} [{fr.units(o)}]")
    axes[0].set_ylabel("|H| per m of road_left")
    axes[1].set_ylabel("phase [deg]")
    axes[2].set_ylabel("|H|")
    axes[2].set_xlabel("frequency [Hz]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_ride(result: object, sweep: object, path: str) -> None:
    plt = _pyplot()
    from hisrig.model.ride import RideResult

    assert isinstance(result, RideResult)
    fig, ax = plt.subplots(figsize=(8, 5))
    for name in ("bounce_acc_weighted", "roll_acc_weighted", "susp_defl_left", "tyre_force_left"):
        psd = result.psd[name]
        ax.loglog(result.f_hz, psd / psd.max(), label=f"{name} (RMS {result.indices[name]:.3g})")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("PSD / max")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
