"""``hisrig sim``: the nonlinear simulated rig (compare its modes with the impedance model)."""

from __future__ import annotations

import argparse
import math

from hisrig.cli._common import (
    add_json_argument,
    add_rig_arguments,
    format_table,
    print_json,
    rig_from_args,
)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sim``."""
    p = subparsers.add_parser("sim", help="simulated rig: compare its modes with the impedance model")
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    sub.required = True
    cmp_ = sub.add_parser(
        "compare",
        help="modal parameters: impedance model vs simulated 2 mm / 20 mm pad steps (thesis ch. 6)",
        description=(
            "Bounce test: both pads step up; roll test: opposite pads (left up, right down). "
            "The free responses after the pads settle are fitted with damped sinusoids."
        ),
    )
    add_rig_arguments(cmp_)
    add_json_argument(cmp_)
    cmp_.add_argument(
        "--amplitudes",
        default="0.002,0.02",
        metavar="M[,M...]",
        help="step heights in metres, comma-separated [0.002,0.02]",
    )
    cmp_.add_argument("--duration", type=float, default=3.0, help="record length per step [s] [3]")
    cmp_.set_defaults(func=_compare)


def _parse_amplitudes(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError as err:
        raise ValueError(f"--amplitudes {text!r}: expected comma-separated numbers") from err
    if not values or any(not (math.isfinite(v) and 0 < v <= 0.05) for v in values):
        raise ValueError(f"--amplitudes {text!r}: each must lie in (0, 0.05] m")
    return values


def _compare(args: argparse.Namespace) -> int:
    from hisrig.sim.compare import compare_steps
    from hisrig.sim.config import simulator_config

    rig = rig_from_args(args)
    if rig.hydraulics.arrangement == "none":
        raise ValueError("hisrig sim compare needs a hydraulic arrangement (not 'none')")
    if not args.duration > 0.5:
        raise ValueError(f"--duration {args.duration!r}: must be > 0.5 s")
    amps = _parse_amplitudes(args.amplitudes)
    result = compare_steps(rig, amps, duration=args.duration)
    cfg = simulator_config(rig)
    if args.json:
        doc = result.to_dict()
        doc["valve_reference_flow"] = cfg.valve_reference_flow
        doc["valve_laminar_flow"] = cfg.valve_laminar_flow
        print_json(doc)
        return 0
    headers = ["mode", "test", "model f_n [Hz]", "model zeta", "lin f_n", "lin zeta"]
    for a in amps:
        tag = f"{a * 1e3:g} mm"
        headers += [f"{tag} f_n", f"{tag} zeta", f"{tag} df_n %", f"{tag} dzeta %"]
    rows = []
    for m in result.modes:
        ref = m.linear_reference
        row: list[object] = [
            m.name,
            m.test,
            m.model_f_n_hz,
            m.model_zeta,
            ref.f_n_hz if ref else "-",
            ref.zeta if ref else "-",
        ]
        for a in amps:
            s = m.simulated[a]
            mark = "" if s.identifiable else "?"
            row += [
                f"{s.f_n_hz:.4g}{mark}",
                f"{s.zeta:.4g}{mark}",
                f"{100 * (s.f_n_hz / m.model_f_n_hz - 1):+.1f}",
                f"{100 * (s.zeta / m.model_zeta - 1):+.1f}",
            ]
        rows.append(row)
    print(
        f"# {rig.name}: impedance model ({result.line_model} lines) vs nonlinear simulation "
        f"({result.valve_law} valves, R = R_eq at {cfg.valve_reference_flow:g} m^3/s)"
    )
    print(f"# bounce test: {result.excitation['bounce']}; roll test: {result.excitation['roll']}")
    print(format_table(headers, rows))
    print(
        f"# lin = simulated {amps[0] * 1e3:g} mm steps with linear valves and no seal friction "
        "(the simulation's own agreement with the model)"
    )
    if any(not s.identifiable for m in result.modes for s in m.simulated.values()):
        print("# ? = not identifiable from this response (large fit uncertainty)")
    return 0
