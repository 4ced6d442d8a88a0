"""``hisrig check``: the pre-test check, go/no-go per signal of the rig's DBC.

Listens to the bus (python-can's ``-i IFACE -c CHANNEL [-b BITRATE] [--bus-kwargs ...]``, or
``--simulated`` for the simulated rig on virtual time) for ``--duration`` seconds of bus time
while the actuator answers hisrig's heartbeat holding its position, then puts it in its safe state
(:func:`hisrig.drivers.check_bus.run_check`).  Prints per canonical signal: present, rate against
the DBC cycle time, flat line, at a DBC range limit, noise level (in the signal's unit); the
alive-counter frames missed, error frames, the bus load and the actuator's answer
(:mod:`hisrig.drivers.check`).  Exit status 1 on any no-go, 0 on go.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from hisrig.cli._common import (
    add_json_argument,
    add_rig_arguments,
    bus_bitrate,
    format_table,
    open_bus,
    print_json,
    rig_from_args,
    virtual_time,
)

DEFAULT_DURATION_S = 2.0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``check``."""
    import can.cli

    p = subparsers.add_parser(
        "check",
        help="pre-test check: go/no-go per signal, losses, bus load, the actuator's answer",
        description="Listen to the rig's bus and judge every signal of its DBC (present, rate, flat "
        "line, range limit, noise), the alive counters, error frames, the bus load and the actuator's "
        "heartbeat answer; the actuator holds its position and ends in its safe state. Exit 1 on no-go.",
    )
    sim = p.add_argument_group("simulated rig")
    sim.add_argument("--simulated", action="store_true", help="check the simulated rig (hisrig_sim, virtual time)")
    sim.add_argument("--seed", type=int, default=0, help="simulator seed [0]")
    can.cli.add_bus_arguments(p)
    add_rig_arguments(p)
    p.add_argument(
        "--duration",
        type=float,
        default=DEFAULT_DURATION_S,
        metavar="S",
        help=f"bus time to listen [s] ({DEFAULT_DURATION_S:g})",
    )
    add_json_argument(p)
    p.set_defaults(func=_check)


def check_rig(bus: Any, rig: Any, *, duration_s: float, virtual: bool, bitrate: float | None = None) -> Any:
    """:func:`hisrig.drivers.check_bus.run_check` of ``rig`` on ``bus`` (its codec, limits and
    bit rate: ``bitrate``, else the simulated bus's, else the rig's ``can.bitrate``)."""
    from hisrig.drivers.check_bus import run_check
    from hisrig.drivers.codec import FrameCodec
    from hisrig.drivers.limits import ActuatorLimits

    if bitrate is None:
        bitrate = bus_bitrate(bus, rig)
    return run_check(
        bus,
        FrameCodec.from_rig(rig),
        duration_s=duration_s,
        limits=ActuatorLimits.from_rig(rig),
        bitrate=bitrate,
        clock="bus" if virtual else "wall",
    )


def _num(v: float, unit: str = "") -> str:
    if not math.isfinite(v):
        return "-"
    return f"{v:.4g} {unit}".rstrip()


def report_text(report: Any, rig_name: str) -> str:
    """The human-readable check: a table of the signals, then the bus, the actuator, the verdict."""
    rows = []
    for v in report.signals:
        s = v.spec
        rows.append(
            [
                s.name,
                "go" if v.go else "NO-GO",
                v.samples,
                _num(v.rate_hz),
                "-" if v.expected_hz is None else _num(v.expected_hz),
                _num(v.noise, s.unit),
                "-" if v.flat is None else ("yes" if v.flat else "no"),
                v.at_limit or "no",
                "; ".join(v.problems),
            ]
        )
    table = format_table(
        ["signal", "verdict", "samples", "rate [Hz]", "DBC [Hz]", "noise", "flat", "at limit", "why"], rows
    )
    lines = [f"check of {rig_name}: {report.window_s:.3f} s of bus time", *(ln.rstrip() for ln in table.splitlines())]
    missed = report.losses.get("alive_counter_missed") or {}
    lines.append(
        f"alive counters: {report.missed} frames missed"
        + (f" ({', '.join(f'{k} {n}' for k, n in sorted(missed.items()))})" if missed else "")
    )
    lines.append(f"error frames: {report.error_frames}")
    lines.append(f"bus load: {100 * report.bus_load:.1f} % of {report.bitrate / 1e3:g} kbit/s")
    a = report.actuator
    if a is not None:
        probs = a.problems(report.thresholds)
        age = "-" if not math.isfinite(a.max_command_age_s) else f"{a.max_command_age_s * 1e3:.3g} ms"
        lines.append(
            f"actuator: {'go' if not probs else 'NO-GO'}: {a.status_frames} ACT_STATUS, "
            f"{'enabled' if a.enabled else 'not enabled'} on the heartbeat, command age up to {age}, "
            f"after the safe sequence {a.final_state or 'no status'}"
        )
    if report.go:
        lines.append("GO")
    else:
        lines.append(f"NO-GO: {len(report.problems)} problem(s)")
        lines += [f"  {p}" for p in report.problems]
    return "\n".join(lines)


def _check(args: argparse.Namespace) -> int:
    from hisrig.drivers.check_bus import MAX_DURATION_S

    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_DURATION_S):
        raise ValueError(
            f"--duration {args.duration}: must be a finite number of seconds > 0 and at most {MAX_DURATION_S:g} s"
        )
    rig = rig_from_args(args)
    bus = open_bus(args, rig)
    try:
        report = check_rig(
            bus, rig, duration_s=args.duration, virtual=virtual_time(args), bitrate=getattr(args, "bitrate", None)
        )
    finally:
        bus.shutdown()  # after the commander: its safe state went out first
    if args.json:
        doc = report.to_dict()
        doc.update(rig=rig.name, simulated=bool(args.simulated))
        print_json(doc)
    else:
        print(report_text(report, rig.name))
    return 0 if report.go else 1
