"""``hisrig replay FILE -i IFACE -c CHANNEL [--speed X]``: play a recording onto a bus."""

from __future__ import annotations

import argparse
import json
import math

from hisrig.cli._common import add_json_argument, add_live_arguments, live_view, live_view_summary, print_json


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``replay``."""
    p = subparsers.add_parser(
        "replay",
        help="play a recording (MCAP or any python-can log) onto a CAN bus",
        description="Send the frames of a recording onto any python-can interface with their "
        "original timing, a speed factor, or as fast as possible (--speed 0).",
    )
    p.add_argument("file", help="recording (.mcap .blf .asc .trc .csv .log)")
    p.add_argument("-i", "--interface", required=True, help="python-can interface, e.g. virtual")
    p.add_argument("-c", "--channel", required=True, help="python-can channel")
    p.add_argument("-b", "--bitrate", type=int, default=None, help="bit rate [bit/s]")
    p.add_argument("--fd", action="store_true", help="open the bus in CAN FD mode")
    p.add_argument(
        "--bus-kwargs",
        default=None,
        metavar="JSON",
        help="extra bus keyword arguments as JSON, e.g. '{\"receive_own_messages\": true}'",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="speed factor (1 = original timing, 2 = twice as fast, 0 = as fast as possible)",
    )
    p.add_argument("--rx-only", action="store_true", help="skip frames the recorder had sent (tx)")
    p.add_argument("--loop", type=int, default=1, help="play the recording this many times")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="seek: from S after the first frame [s]")
    p.add_argument("--end", type=float, default=None, metavar="S", help="until S after the first frame [s]")
    add_live_arguments(p)
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import can
    from can.cli import create_bus_from_namespace

    from hisrig.drivers.recorded import replay_to_bus

    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise ValueError(f"--speed {args.speed}: must be a finite factor >= 0 (0 = as fast as possible)")
    if not (math.isfinite(args.start) and args.start >= 0) or (
        args.end is not None and not (math.isfinite(args.end) and args.end > args.start)
    ):
        raise ValueError(f"--start {args.start} --end {args.end}: need 0 <= start < end (finite)")
    if args.loop < 1:
        raise ValueError(f"--loop {args.loop}: must be >= 1")
    ns = argparse.Namespace(channel=args.channel, interface=args.interface)
    if args.bitrate is not None:
        ns.bitrate = args.bitrate
    if args.fd:
        ns.fd = True
    if args.bus_kwargs:
        try:
            ns.bus_kwargs = dict(json.loads(args.bus_kwargs))
        except (ValueError, TypeError) as err:
            raise ValueError(f"--bus-kwargs {args.bus_kwargs!r}: not a JSON object: {err}") from err
    codec, events = None, []
    if args.live is not None:  # the recording's own DBC decodes it, its events go along
        from hisrig.drivers.codec import FrameCodec
        from hisrig.io import open_recording

        recording = open_recording(args.file)
        dbc = recording.dbc
        codec = FrameCodec(dbc.database) if dbc is not None else FrameCodec()
        events = recording.events
    with live_view(args, codec) as live:
        try:
            bus = create_bus_from_namespace(ns)
        except argparse.ArgumentError as err:
            raise ValueError(f"cannot open -i {args.interface} -c {args.channel}: {err.__cause__}") from err
        listener = None
        if live is not None:
            from hisrig.drivers.live_view import WithEvents

            listener = WithEvents(live, events)
        try:
            rep = replay_to_bus(
                args.file,
                bus,
                speed=args.speed,
                rx_only=args.rx_only,
                loops=args.loop,
                start_s=args.start,
                end_s=args.end,
                listener=listener,
            )
            if listener is not None:
                listener.flush()
        except can.CanError as err:
            raise ValueError(f"sending to -i {args.interface} -c {args.channel} failed: {err}") from err
        finally:
            bus.shutdown()
    if args.live_stats is not None:
        rep["live"] = args.live_stats
    if args.json:
        print_json(rep)
        return 0
    print(f"sent {rep['sent']} frames in {rep['wall_s']:.3f} s (skipped {rep['skipped']}, failed {rep['failed']})")
    line = live_view_summary(args.live_stats)
    if line:
        print(line)
    return 0
