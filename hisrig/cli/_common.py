"""Helpers shared by the command modules: rig arguments, the bus, JSON output (progress: :mod:`hisrig.cli._progress`)."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hisrig.jsondoc import dumps, to_jsonable
from hisrig.model.params import RigParams, load_rig

__all__ = [
    "add_command_group",
    "add_json_argument",
    "add_live_arguments",
    "add_rig_arguments",
    "bus_bitrate",
    "format_table",
    "live_view",
    "live_view_summary",
    "open_bus",
    "print_json",
    "rig_from_args",
    "to_jsonable",
    "virtual_time",
]


def add_command_group(
    subparsers: argparse._SubParsersAction, name: str, *, metavar: str = "SUBCOMMAND", **kwargs: Any
) -> argparse._SubParsersAction:
    """Register the command ``name`` whose subcommand is required; returns its subparsers.

    The chosen subcommand is ``args.NAME_command`` (``-`` in ``name`` as ``_``); ``kwargs`` go to
    ``add_parser`` (``help``, ``description``).
    """
    p = subparsers.add_parser(name, **kwargs)
    sub = p.add_subparsers(dest=f"{name.replace('-', '_')}_command", metavar=metavar)
    sub.required = True
    return sub


def add_rig_arguments(parser: argparse.ArgumentParser) -> None:
    """``--rig R`` and repeatable ``--set KEY=VALUE``."""
    parser.add_argument(
        "--rig", default="uts-half-car", help="rig file (TOML) or embedded rig name [uts-half-car]"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a rig field by dotted key, e.g. hydraulics.valves.cylinder=4e8 (repeatable)",
    )


def rig_from_args(args: argparse.Namespace) -> RigParams:
    """Load the rig named by ``--rig`` with the ``--set`` overrides."""
    return load_rig(args.rig, args.overrides)


def open_bus(args: argparse.Namespace, rig: RigParams) -> Any:
    """The bus of python-can's bus flags (``-i IFACE -c CHANNEL -b BITRATE``, ``--bus-kwargs``)
    or of ``--simulated`` (the simulated rig of ``rig``, ``hisrig_sim``: ``args.seed``,
    ``args.realtime``, ``args.start_time`` where the command has them; ``--bus-kwargs`` such as
    ``faults=...`` go to it too).

    Raises
    ------
    ValueError
        No bus, both kinds, or a bus python-can cannot open.
    """
    import can
    import can.cli

    realtime = bool(getattr(args, "realtime", False))
    if args.simulated:
        if "interface" in args or "channel" in args:
            raise ValueError("--simulated and -i/-c are exclusive: give one bus")
        kwargs: dict[str, Any] = {
            "rig": rig,
            "seed": getattr(args, "seed", 0),
            "realtime": realtime,
            "start_time": getattr(args, "start_time", 0.0),
        }
        if "bitrate" in args:
            kwargs["bitrate"] = args.bitrate
        kwargs.update(getattr(args, "bus_kwargs", {}) or {})
        return can.Bus(interface="hisrig_sim", channel=getattr(args, "channel", "rig0"), **kwargs)
    if realtime:
        raise ValueError("--realtime is for --simulated")
    if "interface" not in args or "channel" not in args:
        raise ValueError("give a bus: --simulated, or -i IFACE -c CHANNEL [-b BITRATE]")
    try:
        return can.cli.create_bus_from_namespace(args)
    except argparse.ArgumentError as err:
        cause = err.__cause__
        raise ValueError(f"cannot open the bus: {cause or err}") from err


def virtual_time(args: argparse.Namespace) -> bool:
    """True when the bus of :func:`open_bus` is the simulated rig on virtual time (heartbeat on
    the bus clock)."""
    paced_by_kwargs = (getattr(args, "bus_kwargs", None) or {}).get("realtime", False) not in _NOT_PACED
    if args.simulated:
        return not getattr(args, "realtime", False) and not paced_by_kwargs
    if getattr(args, "interface", None) == "hisrig_sim":
        return not paced_by_kwargs
    return False


_NOT_PACED = (False, 0, "0", "false", "False", None)
"""``realtime=`` values (``--bus-kwargs``) of a simulated bus on virtual time."""


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    """``--live [HOST:]PORT`` and its options: serve the decoded frames and events to Foxglove
    (:class:`hisrig.drivers.live_view.LiveView`, the ``[live]`` extra)."""
    g = parser.add_argument_group(
        "live view (Foxglove: Open connection -> Foxglove WebSocket -> ws://127.0.0.1:PORT)"
    )
    g.add_argument(
        "--live", metavar="[HOST:]PORT",
        help="serve /signals/<MESSAGE> (every frame), /actuator/status and /events over the Foxglove "
        "WebSocket protocol on HOST (127.0.0.1) and PORT (0: a free one); when the live view falls "
        "behind it drops live frames (counted), never recorded ones",
    )  # fmt: skip
    g.add_argument("--live-allow-remote", action="store_true",
                   help="permit a non-loopback --live HOST (anyone who reaches it sees the rig)")
    g.add_argument("--live-queue", type=int, default=65536, metavar="N",
                   help="frames queued for the live view before they are dropped (counted) [65536]")
    g.add_argument("--live-wait", type=float, default=None, metavar="S",
                   help="before starting, wait up to S s until a viewer subscribes to every live topic")
    g.add_argument("--live-linger", type=float, default=0.0, metavar="S",
                   help="at the end, keep serving up to S s until no viewer is subscribed [0]")


@contextlib.contextmanager
def live_view(args: argparse.Namespace, codec: Any) -> Iterator[Any]:
    """The :class:`~hisrig.drivers.live_view.LiveView` of ``--live`` (None without it), started
    (its address on stderr, ``--live-wait`` waited for) and closed after the block
    (``--live-linger``); ``args.live_stats`` holds its counters afterwards.

    Raises
    ------
    ValueError
        A bad ``--live`` address or option, a non-loopback host without
        ``--live-allow-remote``, a port it cannot listen on, or foxglove-sdk not installed.
    """
    args.live_stats = None
    if getattr(args, "live", None) is None:
        yield None
        return
    from hisrig.drivers.live_view import LiveView, parse_address
    from hisrig.errors import DriverInitializationError

    for opt, v, lo in (("--live-wait", args.live_wait, 0.0), ("--live-linger", args.live_linger, 0.0)):
        if v is not None and not v >= lo:
            raise ValueError(f"{opt} {v}: must be >= {lo} s")
    if args.live_queue < 1:
        raise ValueError(f"--live-queue {args.live_queue}: must be >= 1 frame")
    try:
        host, port = parse_address(args.live)
        view = LiveView(codec, host=host, port=port, allow_remote=args.live_allow_remote, queue_size=args.live_queue)
    except (ValueError, DriverInitializationError) as err:
        raise ValueError(f"--live {args.live}: {err}") from err
    try:
        print(f"live view on {view.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
        if args.live_wait is not None and not view.wait_for_subscribers(timeout=args.live_wait):
            print(f"warning: --live-wait {args.live_wait}: not every live topic has a viewer; starting anyway",
                  file=sys.stderr)
        yield view
    finally:
        args.live_stats = view.close(linger_s=args.live_linger)


def live_view_summary(stats: dict[str, Any] | None) -> str | None:
    """The one-line text summary of a live view's counters (None without a live view)."""
    if not stats:
        return None
    published = sum(stats["published"].values())
    return (f"live view {stats['url']}: {published} messages published, {stats['dropped_queue']} frames dropped "
            f"(queue full), {stats['unsubscribed']} not subscribed")


def add_force_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--force``: allow replacing existing output files (refused otherwise)."""
    parser.add_argument("--force", action="store_true", help="overwrite existing output files")


def check_outputs(args: argparse.Namespace, *options: str) -> None:
    """Refuse, before any work, the output files of ``options`` (``--plot``, ``--csv``) that exist
    (unless ``--force``); see :func:`hisrig.atomic.check_output`."""
    from hisrig.atomic import check_output

    for opt in options:
        path = getattr(args, opt.lstrip("-").replace("-", "_"), None)
        if path:
            check_output(path, force=bool(getattr(args, "force", False)), option=opt)


@contextlib.contextmanager
def output_file(args: argparse.Namespace, option: str) -> Iterator[Path]:
    """The temporary path to write the file of ``option`` to; renamed into place on success
    (:func:`hisrig.atomic.atomic_output`)."""
    from hisrig.atomic import atomic_output

    path = getattr(args, option.lstrip("-").replace("-", "_"))
    with atomic_output(path, force=bool(getattr(args, "force", False)), option=option) as tmp:
        yield tmp


@contextlib.contextmanager
def print_warnings_on_error(caught: list[Any]) -> Iterator[None]:
    """When the block fails, print the warnings ``caught`` so far as ``warning: ...`` lines on
    stderr before the error propagates (they often explain it: a DBC that is not the recording's
    own, then nothing decodes)."""
    try:
        yield
    except BaseException:
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        raise


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """``--json``: print one JSON document on stdout and nothing else there."""
    parser.add_argument("--json", action="store_true", help="print the result as one JSON document")


def print_json(obj: Any) -> None:
    """Print ``obj`` as one JSON document on stdout (:func:`hisrig.jsondoc.dumps`, NaN/inf as null)."""
    sys.stdout.write(dumps(obj, indent=2))
    sys.stdout.write("\n")


def bus_bitrate(bus: Any, rig: RigParams) -> float:
    """Nominal bit rate of ``bus`` [bit/s]: the bus's own (the simulated bus's), else the rig's
    ``can.bitrate``."""
    return float(getattr(bus, "bitrate", None) or rig.can.bitrate)


def format_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A plain fixed-width text table."""
    cells = [[str(h) for h in headers]] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v == 0 or 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}"
        return f"{v:.3e}"
    return str(v)
