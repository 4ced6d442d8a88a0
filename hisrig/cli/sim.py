"""``hisrig sim``: the nonlinear simulated rig (compare its modes with the impedance model)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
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


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sim``."""
    sub = add_command_group(subparsers, "sim", help="simulated rig: compare its modes with the impedance model")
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
    frf = sub.add_parser(
        "frf",
        help="transmissibilities from simulated sine dwells vs the impedance model (thesis Fig. 6.3)",
        description=(
            "Left-pad sine dwells on the nonlinear simulation; first-harmonic transmissibilities "
            "compared with the impedance model of the rig (nominal coefficients) and with its "
            "harmonic-balance linearisation (one R_eq per valve) at each dwell."
        ),
    )
    add_rig_arguments(frf)
    add_json_argument(frf)
    frf.add_argument("--amplitude", type=float, default=0.002, help="pad amplitude [m] [0.002]")
    frf.add_argument(
        "--frequencies",
        default="0.5,1,2,3,5,8,12,20",
        metavar="HZ[,HZ...]",
        help="dwell frequencies [Hz] [0.5,1,2,3,5,8,12,20]",
    )
    frf.add_argument("--plot", metavar="FILE.png", help="draw |T| of each output")
    add_force_argument(frf)
    frf.set_defaults(func=_frf)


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


FRF_OUTPUTS = ("body_disp_left", "body_disp_right", "bounce", "roll")


def _frf(args: argparse.Namespace) -> int:
    import numpy as np

    from hisrig.model import frequency_response
    from hisrig.sim.experiments import sine_dwell
    from hisrig.sim.valves import SineExcitation, equivalent_linear_rig

    check_outputs(args, "--plot")
    rig = rig_from_args(args)
    if not (math.isfinite(args.amplitude) and 0 < args.amplitude <= 0.05):
        raise ValueError(f"--amplitude {args.amplitude!r}: must lie in (0, 0.05] m")
    try:
        f = [float(x) for x in args.frequencies.split(",") if x.strip()]
    except ValueError as err:
        raise ValueError(f"--frequencies {args.frequencies!r}: expected numbers") from err
    if not f or any(not (0.05 <= x <= 100.0) for x in f):
        raise ValueError(f"--frequencies {args.frequencies!r}: each must lie in [0.05, 100] Hz")
    res = sine_dwell(rig, f, args.amplitude, outputs=FRF_OUTPUTS)
    nominal = frequency_response(rig, f, outputs=list(FRF_OUTPUTS))
    hb = {o: np.zeros(len(f), dtype=complex) for o in FRF_OUTPUTS}
    for i, fi in enumerate(f):
        eq = equivalent_linear_rig(rig, SineExcitation(float(res.road_amplitude[i]), fi))
        fr = frequency_response(eq.model, [fi], outputs=list(FRF_OUTPUTS))
        for o in FRF_OUTPUTS:
            hb[o][i] = fr.get(o, "road_left")[0]
    doc: dict[str, object] = {"f_hz": f, "amplitude_m": args.amplitude, "outputs": {}}
    rows = []
    for o in FRF_OUTPUTS:
        h_sim = res.get(o)
        h_nom = nominal.get(o, "road_left")
        entry = {
            "simulated": {"re": h_sim.real.tolist(), "im": h_sim.imag.tolist()},
            "model": {"re": h_nom.real.tolist(), "im": h_nom.imag.tolist()},
            "harmonic_balance": {"re": hb[o].real.tolist(), "im": hb[o].imag.tolist()},
            "harmonic_distortion": res.harmonic_distortion[res.outputs.index(o)].tolist(),
        }
        doc["outputs"][o] = entry  # type: ignore[index]
        for i, fi in enumerate(f):
            rows.append(
                [
                    o,
                    fi,
                    abs(h_sim[i]),
                    abs(h_nom[i]),
                    abs(hb[o][i]),
                    f"{100 * (abs(h_sim[i]) / abs(hb[o][i]) - 1):+.1f}",
                    f"{np.degrees(np.angle(h_sim[i] / hb[o][i])):+.1f}",
                ]
            )
    if args.plot:
        f_dense = np.geomspace(min(f) / 1.5, max(f) * 1.5, 300)
        dense = frequency_response(rig, f_dense, outputs=list(FRF_OUTPUTS))
        with output_file(args, "--plot") as tmp:
            _plot_frf(str(tmp), f, res, (f_dense, dense), hb)
    if args.json:
        print_json(doc)
        return 0
    print(
        f"# {rig.name}: left-pad sine dwells of {args.amplitude * 1e3:g} mm, simulated vs "
        "impedance model (nominal) and harmonic balance (HB, one R_eq per valve)"
    )
    print(format_table(["output", "f [Hz]", "|T| sim", "|T| model", "|T| HB", "sim/HB %", "phase sim-HB [deg]"], rows))
    return 0


def _plot_frf(path: str, f: list[float], res: Any, nominal: Any, hb: Mapping[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ax, o in zip(axes.ravel(), FRF_OUTPUTS, strict=True):
        ax.loglog(nominal[0], np.abs(nominal[1].get(o, "road_left")), "k-", label="model (nominal)")
        ax.loglog(f, np.abs(hb[o]), "bs", mfc="none", label="model (harmonic balance at each dwell)")
        ax.loglog(f, np.abs(res.get(o)), "r.", ms=9, label="simulation")
        ax.set_title(o)
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("f [Hz]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
