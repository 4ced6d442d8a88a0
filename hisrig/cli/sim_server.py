"""``hisrig sim-server``: the simulated rig served over the socketcand protocol on loopback.

Another process then opens it with python-can::

    can.Bus(interface="socketcand", host="127.0.0.1", port=PORT, channel="rig0")

The simulation is paced to the wall clock (a socketcand client cannot drive virtual time), times
``--speed``; when this process is not scheduled for longer than ``--max-lag`` the simulated rig
waits for it (logged; ``stalls`` and ``slip_us`` in the statistics).  With ``--port 0`` a free
port is picked; the first line on stdout is ``listening on HOST:PORT channel CHANNEL`` (or, with
``--json``, one JSON document with ``host``, ``port``, ``channel``), printed once the simulated rig
runs (its compiled code loaded), so frames flow from the moment a client connects.  SIGINT/SIGTERM stop the server cleanly; the bus statistics go to stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from typing import Any

from hisrig.cli._common import (
    add_json_argument,
    add_live_arguments,
    add_rig_arguments,
    live_view,
    live_view_summary,
    print_json,
    rig_from_args,
)
from hisrig.errors import HisrigError

_WARM_UP_S = 0.02  # simulated seconds run before serving (one status period)


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``sim-server``."""
    p = subparsers.add_parser(
        "sim-server",
        help="the simulated rig as a socketcand server on loopback",
        description="The simulated rig served over the socketcand protocol on loopback "
        "(python-can: interface='socketcand', host=127.0.0.1, port=PORT, channel=rig0).",
    )
    p.add_argument("--host", default="127.0.0.1", help="bind address (loopback only) [127.0.0.1]")
    p.add_argument("--port", type=int, default=29536, help="TCP port, 0 = pick a free one [29536]")
    p.add_argument("--channel", default="rig0", help="channel name clients open [rig0]")
    add_rig_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="simulator and fault seed [0]")
    p.add_argument(
        "--realtime", action="store_true",
        help="pace to the wall clock (always so in server mode; accepted for symmetry with record)",
    )  # fmt: skip
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second [1.0]")
    p.add_argument("--bitrate", type=int, default=None, help="bus bit rate [the rig's can.bitrate]")
    p.add_argument("--faults", default=None, help="fault injection, e.g. 'drop=0.01,silent=0x102@2.0'")
    p.add_argument("--sensor-rate", type=float, default=1000.0, help="DAQ sample rate [Hz] [1000]")
    p.add_argument(
        "--max-lag", type=float, default=0.02,
        help="when this process falls behind the clock by more than this [s] (it was not scheduled), "
        "the rig waits; keep it below the servo's watchdog (0.05 s); 0 = never wait [0.02]",
    )  # fmt: skip
    p.add_argument(
        "--rt-priority", type=int, metavar="N",
        help="serve at SCHED_FIFO priority N (Linux, needs CAP_SYS_NICE): keeps real time on a loaded host",
    )  # fmt: skip
    p.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds")
    p.add_argument(
        "--allow-remote", action="store_true",
        help="permit a non-loopback --host (the rig simulator is meant for loopback tests)",
    )  # fmt: skip
    add_live_arguments(p)
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    codec = None
    if args.live is not None:
        from hisrig.drivers.codec import FrameCodec

        codec = FrameCodec.from_rig(rig_from_args(args))
    with live_view(args, codec) as live:
        status = _serve(args, live)
    line = live_view_summary(args.live_stats)
    if line:
        print(line, file=sys.stderr)
    return status


def _serve(args: argparse.Namespace, live: Any) -> int:
    from hisrig.drivers.simbus import SimulatedRigBus
    from hisrig.drivers.socketcand import SocketcandServer

    if not args.speed > 0:
        raise ValueError(f"--speed {args.speed}: must be > 0")
    rig = rig_from_args(args)
    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise ValueError(f"--rt-priority {args.rt_priority}: must lie in 1..99")
    if args.max_lag < 0:
        raise ValueError(f"--max-lag {args.max_lag}: must be >= 0 s")
    # a virtual-time bus paced by the server: its fast paths cost a fraction of the paced bus's
    # per-frame work, and the simulation advances only while the server runs
    bus = SimulatedRigBus(
        args.channel,
        rig=rig,
        seed=args.seed,
        realtime=False,
        bitrate=args.bitrate,
        faults=args.faults,
        sensor_rate_hz=args.sensor_rate,
    )
    stop = threading.Event()
    try:
        server = SocketcandServer(
            bus,
            args.host,
            args.port,
            channel=args.channel,
            allow_remote=args.allow_remote,
            pace=args.speed,
            max_lag_s=args.max_lag if args.max_lag > 0 else math.inf,
            realtime_priority=args.rt_priority,
            tap=live,
        )
    except BaseException:
        bus.shutdown()
        raise

    def _stop(_signum: int, _frame: Any) -> None:
        stop.set()

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        # The first ticks compile the simulated rig (numba: seconds from its cache, a minute or
        # more on a cold cache under load).  They run before "listening", so a client that
        # connects on that line gets frames at once and its start-up timeouts measure the hop.
        bus.recv(timeout=_WARM_UP_S)
        with server:
            info = {"host": server.host, "port": server.port, "channel": args.channel}
            if args.json:
                print_json(info)
            else:
                print(f"listening on {server.host}:{server.port} channel {args.channel}")
            sys.stdout.flush()
            server.serve_forever(stop, args.duration)
            if server.error is not None:
                raise HisrigError(f"the simulated rig stopped: {server.error}") from server.error
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        stats = {"server": dict(server.stats), "bus": bus.stats}
        bus.shutdown()
        print(json.dumps(stats, default=str), file=sys.stderr)
    return 0
