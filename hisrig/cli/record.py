"""``hisrig record``: acquire (and, with ``--test``, drive the actuator) to an MCAP recording.

Bus flags are python-can's (``-i IFACE -c CHANNEL -b BITRATE``, ``--bus-kwargs``, ...), or
``--simulated`` for the simulated rig (``can.Bus(interface="hisrig_sim")``): virtual time by
default (as fast as the recording loop reads, deterministic per ``--seed``), ``--realtime`` to
pace it to the wall clock.  ``kill -USR1 PID`` adds a ``marker`` event; SIGTERM and Ctrl-C stop
the run with the actuator in its safe state and the file finished.

Progress on a terminal (:mod:`hisrig.cli._progress`): a bar over the seconds recorded in virtual
time; on the wall clock (a real adapter, a paced simulated rig) the one-line live summary of
:mod:`hisrig.cli.record_summary` (frames/s, bus load, losses, actuator state) in its place.

Triggered recording (:mod:`hisrig.drivers.trigger`): ``--trigger-start "body_disp_left > 5 mm"``
and/or ``--trigger-stop COND`` keep only the windows around the conditions, with
``--pre-trigger S`` of history before a start and ``--post-trigger S`` after a stop;
``--trigger-manual`` arms manual triggers only (``kill -USR2 PID``; USR2 also triggers when a
condition is set).  The run itself lasts ``--duration`` (or the test program).

``--live [HOST:]PORT`` serves the recorded frames, decoded, the actuator state and the events to
Foxglove while recording (:mod:`hisrig.drivers.live_view`, ``--live-*`` options in
:func:`hisrig.cli._common.add_live_arguments`).
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import math
import signal
import threading
import warnings
from collections.abc import Callable, Iterator
from typing import Any, cast

from hisrig.cli._common import (
    add_json_argument,
    add_live_arguments,
    add_rig_arguments,
    bus_bitrate,
    live_view,
    live_view_summary,
    open_bus,
    print_json,
    rig_from_args,
    virtual_time,
)
from hisrig.cli._progress import Progress
from hisrig.cli.record_summary import LiveSummary

TEST_KINDS = ("free-decay", "sine", "stepped-sine", "sweep", "random", "multisine", "idle")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``record``."""
    import can.cli

    p = subparsers.add_parser(
        "record",
        help="acquire (and drive the actuator) to an MCAP log",
        description="Record the rig's CAN bus to MCAP; with --test also drive the actuator "
        "through a test program (its steps become /events).",
    )
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="output recording")
    p.add_argument(
        "--force",
        nargs="?",
        const=True,
        default=False,
        metavar="",
        help="overwrite an existing --out (replaced once the bus is open and recording starts)",
    )
    sim = p.add_argument_group("simulated rig")
    sim.add_argument("--simulated", action="store_true", help="record the simulated rig (hisrig_sim)")
    sim.add_argument("--realtime", action="store_true", help="pace the simulated rig to the wall clock")
    sim.add_argument("--seed", type=int, default=0, help="simulator seed [0]")
    sim.add_argument("--start-time", type=float, default=0.0, metavar="S", help="epoch offset of sim timestamps")
    can.cli.add_bus_arguments(p)
    add_rig_arguments(p)
    t = p.add_argument_group("test program")
    t.add_argument("--test", choices=TEST_KINDS, help="drive the actuator through this program")
    t.add_argument("--amplitude", type=float, default=0.002, metavar="M",
                   help="setpoint amplitude [m] (0.002); the RMS for a multisine")
    f = t.add_mutually_exclusive_group()
    f.add_argument("--frequency", type=float, metavar="HZ", help="sine frequency [Hz] (2)")
    f.add_argument("--f-start", type=float, metavar="HZ", help="start of a sweep / band [Hz] (0.5)")
    t.add_argument("--f-end", type=float, metavar="HZ", help="end of a sweep / band [Hz] (20)")
    t.add_argument(
        "--duration",
        type=float,
        default=10.0,
        metavar="S",
        help="excitation (or recording) length [s] (10)",
    )
    t.add_argument("--settle", type=float, default=0.5, metavar="S", help="rest before/after [s]")
    t.add_argument("--ramp", type=float, default=0.5, metavar="S", help="ramp in/out [s] (0.5)")
    t.add_argument("--steps", type=int, default=8, help="stepped-sine: number of frequencies (8)")
    t.add_argument("--sweep", choices=("linear", "log"), default="log", help="sweep law (log)")
    t.add_argument(
        "--decay",
        choices=("pulse", "release", "step"),
        help="free-decay excitation (pulse on the simulated rig, step on hardware)",
    )
    t.add_argument("--pulse-force", type=float, default=1000.0, metavar="N", help="free-decay pulse force [N] (1000)")
    ms = p.add_argument_group("multisine (--test multisine; band --f-start/--f-end, RMS --amplitude)")
    ms.add_argument("--period", type=float, default=20.0, metavar="S", help="period [s] (20)")
    ms.add_argument("--periods", type=int, default=5, metavar="P", help="steady periods per realisation (5)")
    ms.add_argument("--realisations", type=int, default=1, metavar="M",
                    help="realisations with new random phases (1; >= 2 separates distortion from noise)")
    ms.add_argument("--transient-periods", type=int, default=1, metavar="N",
                    help="periods played first in each realisation to reach steady state (1)")
    ms.add_argument("--detection-group", type=int, default=0, metavar="G",
                    help="leave one random line of every G odd lines out, to detect odd distortion (0: none)")
    ms.add_argument("--all-lines", action="store_true", help="excite odd and even lines (default odd only)")
    t.add_argument("--tail", type=float, default=0.0, metavar="S", help="keep recording after the program [s]")
    lim = p.add_argument_group("actuator limits")
    lim.add_argument("--stroke", type=float, metavar="M", help="|setpoint| limit [m] (servo's)")
    lim.add_argument("--max-velocity", type=float, default=0.5, metavar="M_S", help="[m/s] (0.5)")
    lim.add_argument("--max-acceleration", type=float, default=100.0, metavar="M_S2", help="[m/s^2] (100)")
    rec = p.add_argument_group("recording")
    rec.add_argument("--meta", action="append", default=[], metavar="K=V", help="metadata pair (repeatable)")
    rec.add_argument("--operator", help="operator name (default: login name)")
    rec.add_argument("--flush-period", type=float, default=1.0, metavar="S", help="crash-loss window [s] (<= 1)")
    rec.add_argument("--max-bytes", type=int, metavar="N", help="rotate files at this size")
    rec.add_argument("--max-file-duration", type=float, metavar="S", help="rotate files by time")
    rec.add_argument("--fsync", action="store_true", help="os.fsync the file at every flush (power-loss safe)")
    rec.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    rec.add_argument(
        "--writer",
        choices=("process", "thread"),
        default="process",
        help="encode/compress/write in a child process (default: no GIL waits on the receive path) "
        "or in a thread of this process",
    )
    rec.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="receive thread at SCHED_FIFO priority N, writer at N-1, actuator heartbeat at N+1 (Linux, "
        "needs CAP_SYS_NICE): no multi-ms receive stalls or late heartbeats on a loaded machine",
    )
    trg = p.add_argument_group("triggered recording (only the windows around triggers are written)")
    trg.add_argument("--trigger-start", metavar="COND", help="open a window, e.g. 'body_disp_left > 5 mm'")
    trg.add_argument("--trigger-stop", metavar="COND", help="close the window (after --post-trigger)")
    trg.add_argument("--trigger-manual", action="store_true", help="windows on kill -USR2 PID only")
    trg.add_argument("--pre-trigger", type=float, metavar="S", help="history kept before a start [s] (1)")
    trg.add_argument("--post-trigger", type=float, metavar="S", help="kept after a stop / start [s] (1)")
    trg.add_argument("--trigger-count", type=int, metavar="N", help="stop triggering after N windows")
    add_live_arguments(p)
    add_json_argument(p)
    p.set_defaults(func=_record)


def _force_option(args: argparse.Namespace) -> None:
    """``--force`` is the overwrite flag; ``--force N`` (the pulse force before) still works, with a warning."""
    if args.force is True or args.force is False:
        return
    try:
        value = float(args.force)
    except ValueError:
        raise ValueError(f"--force {args.force!r}: --force takes no value (the pulse force is --pulse-force N)") from None
    warnings.warn(f"--force {args.force}: the pulse force is now --pulse-force N; --force means overwrite",
                  FutureWarning, stacklevel=2)
    args.pulse_force, args.force = value, False


def _check_outputs(args: argparse.Namespace) -> None:
    """Refuse an existing recording (and rotated parts ``STEM_NNN.mcap``) unless ``--force``."""
    from hisrig.atomic import OutputExistsError, check_output

    out = check_output(args.out, force=bool(args.force), option="--out")
    if args.max_bytes is not None or args.max_file_duration is not None:
        parts = sorted(out.parent.glob(f"{glob.escape(out.stem)}_[0-9][0-9][0-9]{out.suffix}"))
        if parts and not args.force:
            raise OutputExistsError(
                f"--out {args.out!r}: rotated parts exist ({', '.join(p.name for p in parts[:3])}"
                f"{' ...' if len(parts) > 3 else ''}): pass --force to overwrite them"
            )


def _parse_meta(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--meta {item!r}: expected KEY=VALUE")
        out[key.strip()] = value
    return out


def _program(args: argparse.Namespace, limits: Any, *, simulated: bool) -> Any:
    from hisrig.drivers.programs import (
        FreeDecayMethod,
        free_decay_program,
        idle_program,
        random_program,
        sine_program,
        stepped_sine_program,
        sweep_program,
    )

    kind = args.test
    common = {"settle_s": args.settle}
    f_start = 0.5 if args.f_start is None else args.f_start
    f_end = 20.0 if args.f_end is None else args.f_end
    if args.f_end is not None and kind == "sine":
        raise ValueError("--f-end is for sweep, stepped-sine and random; sine takes --frequency")
    if args.frequency is not None and kind in ("sweep", "stepped-sine", "random", "multisine"):
        raise ValueError(f"--test {kind} takes --f-start/--f-end, not --frequency")
    if kind == "sine":
        freq = 2.0 if args.frequency is None else args.frequency
        return sine_program(args.amplitude, freq, args.duration, ramp_s=args.ramp, **common)
    if kind == "stepped-sine":
        return stepped_sine_program(
            args.amplitude,
            f_start,
            f_end,
            n_steps=args.steps,
            dwell_s=args.duration / max(1, args.steps),
            ramp_s=min(args.ramp, args.duration / max(1, args.steps) / 4),
            **common,
        )
    if kind == "sweep":
        return sweep_program(
            args.amplitude, f_start, f_end, args.duration, method=args.sweep, ramp_s=args.ramp, **common
        )
    if kind == "random":
        return random_program(args.amplitude, f_start, f_end, args.duration, seed=args.seed, ramp_s=args.ramp, **common)
    if kind == "multisine":
        from hisrig.drivers.programs import check_program_scaled, multisine_program

        prog = multisine_program(
            args.amplitude, f_start, f_end, period_s=args.period, periods=args.periods,
            realisations=args.realisations, transient_periods=args.transient_periods,
            odd=not args.all_lines, detection_group=args.detection_group, seed=args.seed,
            ramp_s=args.ramp, **common)
        check_program_scaled(prog, limits, args.amplitude)
        return prog
    if kind == "idle":
        return idle_program(args.duration)
    method = args.decay or ("pulse" if simulated else "step")
    return free_decay_program(
        args.duration,
        method=cast(FreeDecayMethod, method),
        amplitude_m=args.amplitude,
        force_n=args.pulse_force,
        limits=limits,
        **common,
    )


@contextlib.contextmanager
def _on_signal(name: str, handler: Callable[[int, Any], None]) -> Iterator[None]:
    """``handler`` on the signal ``name`` (e.g. ``"SIGUSR1"``) while the block runs, then the
    previous handler again; nothing where the platform has no such signal or off the main thread
    (where Python cannot install handlers)."""
    if not hasattr(signal, name) or threading.current_thread() is not threading.main_thread():
        yield
        return
    signum = getattr(signal, name)
    previous = signal.signal(signum, handler)
    try:
        yield
    finally:
        signal.signal(signum, previous)


@contextlib.contextmanager
def _markers_on_sigusr1(session: Any) -> Iterator[None]:
    """``kill -USR1 PID`` writes a ``marker`` event (numbered) while recording."""
    count = [0]

    def _mark(_signum: int, _frame: Any) -> None:
        count[0] += 1
        session.add_event("marker", index=count[0], source="SIGUSR1")

    with _on_signal("SIGUSR1", _mark):
        yield


def _trigger_config(args: argparse.Namespace) -> Any:
    """The TriggerConfig of the --trigger-* options (None when none is given)."""
    from hisrig.drivers.codec import FrameCodec
    from hisrig.drivers.trigger import TriggerConfig

    on = args.trigger_start is not None or args.trigger_stop is not None or args.trigger_manual
    tuning = [
        name
        for name, v in (
            ("--pre-trigger", args.pre_trigger),
            ("--post-trigger", args.post_trigger),
            ("--trigger-count", args.trigger_count),
        )
        if v is not None
    ]
    if not on:
        if tuning:
            raise ValueError(f"{', '.join(tuning)}: needs --trigger-start, --trigger-stop or --trigger-manual")
        return None
    config = TriggerConfig(
        start=args.trigger_start,
        stop=args.trigger_stop,
        pre_s=1.0 if args.pre_trigger is None else args.pre_trigger,
        post_s=1.0 if args.post_trigger is None else args.post_trigger,
        max_windows=args.trigger_count,
    )
    return config, FrameCodec


@contextlib.contextmanager
def _trigger_on_sigusr2(session: Any, enabled: bool) -> Iterator[None]:
    """``kill -USR2 PID`` fires a manual trigger while recording (triggered recordings)."""
    if not enabled:
        yield
        return

    def _fire(_signum: int, _frame: Any) -> None:
        session.trigger(reason="manual", source="SIGUSR2")

    with _on_signal("SIGUSR2", _fire):
        yield


def _bar_progress(bar: Progress) -> Callable[[float, float], None]:
    """The session's progress callback ``(elapsed_s, total_s)`` that moves ``bar``."""

    def report(elapsed: float, total: float) -> None:
        bar.set(round(min(elapsed, total), 1))

    return report


def _record(args: argparse.Namespace) -> int:
    from hisrig.drivers.limits import ActuatorLimits
    from hisrig.drivers.programs import check_program
    from hisrig.drivers.session import RecordingSession

    if not args.out.endswith(".mcap"):
        raise ValueError(f"--out {args.out!r}: the recording must be a .mcap file")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise ValueError(f"--duration {args.duration}: must be a finite number of seconds > 0")
    _force_option(args)
    _check_outputs(args)
    rig = rig_from_args(args)
    meta = _parse_meta(args.meta)
    overrides = {"max_velocity_m_s": args.max_velocity, "max_acceleration_m_s2": args.max_acceleration}
    if args.stroke is not None:
        overrides["stroke_m"] = args.stroke
    limits = ActuatorLimits.from_rig(rig, **overrides)
    program = None
    if args.test:
        program = _program(args, limits, simulated=args.simulated)
        check_program(program, limits)  # before any bus is opened
    if args.rt_priority is not None and not 2 <= args.rt_priority <= 99:
        raise ValueError(f"--rt-priority {args.rt_priority}: must lie in 2..99")
    trigger = None
    trig = _trigger_config(args)
    if trig is not None:
        config, codec_cls = trig
        trigger = config.resolved(codec_cls.from_rig(rig))  # a bad condition fails before the bus opens
    writer_options: dict[str, Any] = {}
    if args.max_bytes is not None:
        writer_options["max_bytes"] = args.max_bytes
    if args.max_file_duration is not None:
        writer_options["max_duration_s"] = args.max_file_duration
    if args.fsync:
        writer_options["fsync"] = True
    virtual = virtual_time(args)
    total = program.duration_s if program is not None else args.duration
    desc = f"record {args.test or 'passive'}"
    # virtual time: a bar over the seconds recorded; on the wall clock (a real adapter) the live summary
    bar = Progress(round(total, 1), desc=desc, unit="s", enabled=not args.no_progress, long_enough=total >= 2.0,
                   bar_format=None if virtual else "{desc}")
    codec = None
    if args.live is not None:
        from hisrig.drivers.codec import FrameCodec

        codec = FrameCodec.from_rig(rig)
    with live_view(args, codec) as live:
        bus = open_bus(args, rig)
        try:
            with (
                RecordingSession(
                    bus,
                    args.out,
                    rig=rig,
                    clock="bus" if virtual else "wall",
                    test=args.test,
                    parameters=dict(program.parameters) if program is not None else {"duration_s": total},
                    operator=args.operator,
                    metadata=meta,
                    limits=limits,
                    flush_period_s=args.flush_period,
                    writer_options=writer_options,
                    trigger=trigger,
                    realtime_priority=args.rt_priority,
                    writer=args.writer,
                    codec=codec,
                    taps=() if live is None else (live,),
                ) as session,
                _markers_on_sigusr1(session),
                _trigger_on_sigusr2(session, trigger is not None),
            ):
                report = (
                    _bar_progress(bar)
                    if virtual
                    else LiveSummary(session.live_counts, bar, desc=desc, bitrate=bus_bitrate(bus, rig))
                )
                if program is not None:
                    session.run_program(program, progress=report, tail_s=args.tail)
                else:
                    session.add_event("record_start")
                    session.record_for(args.duration, progress=report)
                    session.add_event("record_end")
        finally:
            bar.close()
            bus.shutdown()  # after the session: the actuator's safe state went out first
    summary = session.summary
    assert summary is not None
    doc = summary.to_dict()
    doc.update(
        rig=rig.name,
        simulated=bool(args.simulated),
        realtime=bool(args.realtime),
        parameters=dict(program.parameters) if program is not None else {"duration_s": total},
        metadata=meta,
    )
    if args.live_stats is not None:
        doc["live"] = args.live_stats
    if args.json:
        print_json(doc)
        return 0
    print(
        f"recorded {doc['out']}: {doc['frames']} frames ({doc['frames_tx']} sent), "
        f"{doc['duration_s']:.3f} s, {doc['events']} events, {doc['dropped']} dropped"
    )
    trig_doc = doc.get("trigger")
    if trig_doc:
        print(
            f"trigger: {len(trig_doc['windows'])} windows, {trig_doc['frames_written']} frames written, "
            f"{trig_doc['frames_discarded']} outside the windows, state {trig_doc['state']}"
        )
    act = doc.get("actuator")
    if act:
        print(
            f"actuator: {act['frames_sent']} commands, velocity-limited {act['velocity_limited']}, "
            f"acceleration-limited {act['acceleration_limited']}, fault: {act['fault'] or 'none'}"
        )
    line = live_view_summary(args.live_stats)
    if line:
        print(line)
    return 0
