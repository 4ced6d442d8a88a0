"""A recording session: the one module that glues a live (or simulated) bus to a recording file.

:class:`RecordingSession` opens a recording writer (by default
:class:`~hisrig.io.mcap_process.McapProcessWriter`, see ``writer``) with the run's
metadata (test kind and parameters, operator, rig, mass configuration, mean pressure, hisrig
version, host, start time, plus free ``--meta`` pairs), the resolved rig and its DBC, and feeds it
every received frame together with a :class:`~hisrig.drivers.sensors.SensorStream` that keeps
drop/gap statistics.  Frames hisrig sends (the actuator heartbeat) are logged with direction tx;
test steps and markers go to ``/events``.  The writer flushes at least every ``flush_period_s``
(at most 1 s), which bounds what a crash can lose; rotation options are passed through.

Two ways of reading the bus:

``clock="wall"``
    A :class:`can.Notifier` thread reads the bus and calls ``[writer, stream, commander]``
    (real adapters, a simulated rig paced to real time).
``clock="bus"``
    Virtual time (``hisrig_sim`` with ``realtime=False``): the calling thread reads the bus and
    dispatches to the same listeners (:meth:`RecordingSession.pump`), so the simulated time
    advances exactly as fast as the recording loop consumes frames, the actuator heartbeat is
    timed by the frames' timestamps, and a run is deterministic.

:func:`terminate_on_sigterm` turns SIGTERM into ``SystemExit(143)`` in the main thread for the
duration of a session, so ``with`` blocks unwind and the actuator reaches its safe state before
the bus is shut down; the previous handler is restored afterwards.
"""

from __future__ import annotations

import contextlib
import functools
import gc
import json
import logging
import math
import platform
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Literal, Self

import can

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.drivers.programs import Program, ProgramStep, run_program
from hisrig.drivers.sensors import SensorStream
from hisrig.drivers.trigger import TriggerConfig, TriggeredRecorder
from hisrig.errors import DriverError, DriverTimeoutError, RecordingError
from hisrig.io.losses import LossAccount
from hisrig.io.rt_tuning import set_realtime_priority
from hisrig.model.params import RigParams, resolve_dbc_path

__all__ = ["LiveCounts", "RecordingSession", "SessionSummary", "terminate_on_sigterm"]

log = logging.getLogger(__name__)

SessionClock = Literal["wall", "bus"]
_CLOCKS: tuple[SessionClock, ...] = ("wall", "bus")
SIGTERM_EXIT_CODE = 128 + int(signal.SIGTERM)
"""Exit status of a process stopped by SIGTERM (``SystemExit`` code raised by the handler)."""


@contextlib.contextmanager
def terminate_on_sigterm() -> Iterator[None]:
    """Within the block, SIGTERM raises ``SystemExit(143)`` in the main thread; then restore.

    Only the first SIGTERM raises; later ones are logged and ignored so that the unwinding
    (the actuator's safe sequence) completes.  Outside the main thread this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = [False]

    def _handler(signum: int, frame: FrameType | None) -> None:
        if fired[0]:
            log.warning("SIGTERM again: ignored while shutting down safely")
            return
        fired[0] = True
        log.warning("SIGTERM: stopping (actuator to its safe state, recording finished)")
        raise SystemExit(SIGTERM_EXIT_CODE)

    previous = signal.signal(signal.SIGTERM, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclass(frozen=True, slots=True)
class LiveCounts:
    """What a running session has counted so far (:meth:`RecordingSession.live_counts`).

    Attributes
    ----------
    frames_rx : int
        Frames received and recorded.
    frames_tx : int
        Frames hisrig sent and recorded (the actuator heartbeat).
    bus_bits : float
        Bus time of those frames in nominal bit times (:func:`hisrig.io.frames.frame_bits`).
    dropped : int
        Frames known to be missing by the loss rule (:meth:`hisrig.io.losses.LossAccount.dropped_of`):
        alive-counter gaps of the frames seen plus the frames the writer's queue refused.
    error_frames : int
        CAN error frames.
    actuator : str or None
        The commander's state (idle, starting, running, ...); None without a commander.
    servo : str or None
        The state the servo last reported (``ACT_STATUS``: disabled, enabled, holding, fault).
    fault : str or None
        Why the commander went safe on its own, if it did.
    """

    frames_rx: int
    frames_tx: int
    bus_bits: float
    dropped: int
    error_frames: int
    actuator: str | None = None
    servo: str | None = None
    fault: str | None = None


@dataclass(frozen=True, slots=True)
class SessionSummary:
    """What a session recorded.

    Attributes
    ----------
    path : Path
        The recording (the first file when rotating).
    paths : tuple of Path
        Every file written.
    test : str or None
        Test program kind.
    start_s, end_s : float
        Bus time of the first and the last recorded frame [s].
    frames_rx, frames_tx : int
        Frames received and sent during the recording.
    events : int
        Events written.
    stream : Mapping[str, Any]
        Receive statistics (:meth:`StreamStats.to_dict`).
    commander : Mapping[str, Any] or None
        Actuator statistics (:meth:`CommanderStats.to_dict`), None without a test program.
    writer : Mapping[str, Any]
        The writer's counters (frames, dropped_queue, ...).
    trigger : Mapping[str, Any] or None
        Triggered recording: counters and windows (:attr:`TriggeredRecorder.stats`).
    """

    path: Path
    paths: tuple[Path, ...]
    test: str | None
    start_s: float
    end_s: float
    frames_rx: int
    frames_tx: int
    events: int
    stream: Mapping[str, Any]
    commander: Mapping[str, Any] | None
    writer: Mapping[str, Any]
    trigger: Mapping[str, Any] | None = None

    @property
    def duration_s(self) -> float:
        """``end_s - start_s`` [s]."""
        return self.end_s - self.start_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly mapping (the ``hisrig record --json`` document)."""
        return {
            "out": str(self.path),
            "files": [str(p) for p in self.paths],
            "test": self.test,
            "start_s": self.start_s,
            "duration_s": self.duration_s,
            "frames_rx": self.frames_rx,
            "frames_tx": self.frames_tx,
            "frames": self.frames_rx + self.frames_tx,
            "events": self.events,
            "dropped": LossAccount.dropped_of(self.writer),  # the file's count, as `hisrig info`
            "stream": dict(self.stream),
            "actuator": None if self.commander is None else dict(self.commander),
            "writer": {k: v for k, v in self.writer.items() if _plain(v)},
            **({} if self.trigger is None else {"trigger": dict(self.trigger)}),
        }


def _plain(v: Any) -> bool:
    return isinstance(v, str | int | float | bool | type(None) | dict | list)


class _Gate(can.Listener):
    """Passes frames to the writer, to ``live`` (the session's stream) and to the ``taps`` while
    the session records; counts them.  The stream sees exactly the frames the writer sees, so
    its loss account counts what the file holds; taps (a live view) see them after the writer."""

    def __init__(self, writer: Any, live: Any = None, taps: tuple[Any, ...] = ()) -> None:
        self.writer = writer
        self.live = live
        self.taps = taps
        self.open = True
        self._early: list[can.Message] | None = None  # see hold / attach
        self._early_lock = threading.Lock()
        self.rx = 0
        self.tx = 0
        self.first: float | None = None
        self.last: float | None = None
        self.channel: Any = None  # of the received frames: the frames hisrig sends carry it too

    def _stamp(self, t: float) -> None:
        if self.first is None:
            self.first = t
        if self.last is None or t > self.last:
            self.last = t

    def hold(self) -> None:
        """Keep the frames received from now on (the writer is not there yet) until :meth:`attach`."""
        self._early = []

    def attach(self, writer: Any, live: Any) -> None:
        """The writer is ready: hand it the frames held since :meth:`hold`, in order, then pass
        frames through (the reading thread may be delivering one meanwhile: it waits)."""
        with self._early_lock:
            self.writer, self.live = writer, live
            for msg in self._early or ():
                self._deliver(msg)
            self._early = None  # last: a frame arriving meanwhile waits for the lock, then follows

    def on_message_received(self, msg: can.Message) -> None:
        if self._early is not None:
            with self._early_lock:
                early = self._early
                if early is not None:
                    early.append(msg)
                    return
        self._deliver(msg)

    def _deliver(self, msg: can.Message) -> None:
        if self.channel is None:
            self.channel = msg.channel
        if self.open:
            self.rx += 1
            self._stamp(msg.timestamp)
            self.writer.on_message_received(msg)
            if self.live is not None:
                self.live.on_message_received(msg)
            for tap in self.taps:
                tap.on_message_received(msg)

    def on_message_sent(self, msg: can.Message) -> None:
        if self.open:
            self.tx += 1
            self._stamp(msg.timestamp)
            self.writer.on_message_sent(msg)
            if self.live is not None:
                self.live.on_message_sent(msg)
            for tap in self.taps:
                tap.on_message_sent(msg)

    def on_error(self, exc: Exception) -> None:
        on_error = getattr(self.writer, "on_error", None)
        if callable(on_error):
            on_error(exc)


class _RealtimeOnce(can.Listener):
    """Raises the thread that delivers the first frame (the Notifier's) to SCHED_FIFO."""

    def __init__(self, priority: int) -> None:
        self.priority = priority
        self.done = False

    def on_message_received(self, msg: can.Message) -> None:
        if not self.done:
            self.done = True
            set_realtime_priority(self.priority, "Notifier receive thread")


class _BusStateWatch:
    """Polls ``bus.state``; a change goes into the recording as a ``bus_state`` event.

    An interface without a readable state (``NotImplementedError``) is not polled again.
    """

    def __init__(self, bus: can.BusABC, on_change: Callable[[Any, float], None]) -> None:
        self.bus = bus
        self.on_change = on_change
        self.last: Any = None
        self.readable = True
        self.initial: Any = None
        self.poll(None)
        self.initial = self.last

    def poll(self, t: float | None) -> None:
        if not self.readable:
            return
        try:
            state = self.bus.state
        except (NotImplementedError, AttributeError, can.CanError, OSError):
            self.readable = False
            return
        if state != self.last:
            if self.last is not None and t is not None:
                self.on_change(state, t)
            self.last = state


WriterKind = Literal["process", "thread"]
_WRITER_KINDS: tuple[WriterKind, ...] = ("process", "thread")


def _default_writer(path: Path, *, kind: WriterKind = "process", **kwargs: Any) -> Any:
    """The recording writer of a session.

    :class:`~hisrig.io.mcap_process.McapProcessWriter` (a child process writes; the receive
    thread never waits for a writer thread's GIL) when it can start, else (or with
    ``kind="thread"``) :class:`~hisrig.io.mcap_writer.McapCanWriter`.
    """
    from hisrig.io.mcap_writer import McapCanWriter

    if kind == "process":
        from hisrig.errors import RecordingError
        from hisrig.io.mcap_process import McapProcessWriter

        try:
            return McapProcessWriter(path, **kwargs)
        except (RecordingError, OSError) as err:
            log.warning("the writer process could not start (%s); recording with the writer thread instead", err)
    return McapCanWriter(path, **kwargs)


class RecordingSession:
    """Record a bus to a file, optionally driving the actuator through a test program.

    Parameters
    ----------
    bus : can.BusABC
        The bus (the caller shuts it down after the session).
    out : path
        Output recording (``.mcap``).
    rig : RigParams
        The rig (attached to the recording; its DBC decodes the frames).
    codec : FrameCodec, optional
        Default: the rig's codec.
    clock : {"wall", "bus"}
        ``"bus"`` for a virtual-time simulated rig (see the module notes).
    test : str, optional
        Test kind recorded in the metadata (set by :meth:`run_program` too).
    parameters : mapping, optional
        Test parameters recorded in the metadata (JSON).
    operator : str, optional
        Operator name (default: the login name when available).
    metadata : mapping of str to str, optional
        Free ``--meta KEY=VALUE`` pairs (metadata record ``user``).
    limits : ActuatorLimits, optional
        Actuator limits for :meth:`commander` / :meth:`run_program`.
    flush_period_s : float
        Longest time between flushes of the recording [s] (0 < value <= 1): the crash-loss window.
    writer_options : mapping, optional
        Passed to the writer (rotation: ``max_bytes``, ``max_duration_s``; compression, ...).
    writer_factory : callable, optional
        ``factory(path, rig=, dbc=, metadata=, flush_period_s=, **writer_options)``; default
        per ``writer``.
    writer : {"process", "thread"}
        Without ``writer_factory``: ``"process"`` (default) records with
        :class:`~hisrig.io.mcap_process.McapProcessWriter`, whose encoding, compression and I/O
        run in a child process (falling back, with a logged warning, to the thread writer when
        the child cannot start); ``"thread"`` with :class:`~hisrig.io.mcap_writer.McapCanWriter`
        (a writer thread in this process).
    handle_sigterm : bool
        Install :func:`terminate_on_sigterm` while the session runs (main thread only).
    first_frame_timeout_s : float
        How long to wait for the bus's first frame before a program or a timed recording [s]
        (wall clock; a simulated rig may compile its model first).
    freeze_gc : bool
        ``gc.freeze()`` once the session is set up (``gc.unfreeze()`` at stop): every object
        alive then (modules, the DBC, the rig, numpy/pandas internals) leaves the collector's
        generations, so a full collection during the recording traverses only the objects
        created since (frames in flight) instead of the whole heap: tens of ms of GIL-holding
        pause on the receive path otherwise.  Garbage alive at that moment waits for the
        unfreeze (a one-off, bounded amount).
    realtime_priority : int, optional
        Run the receive thread (the Notifier's, or the calling thread with ``clock="bus"``) at
        ``SCHED_FIFO`` priority ``realtime_priority`` and the writer thread one below (Linux,
        2..99, needs CAP_SYS_NICE; a refusal is logged and the session runs at normal
        priority), and the actuator heartbeat thread one above.  On a loaded machine this is
        what removes the multi-millisecond receive stalls the OS scheduler causes (see
        ``benchmarks/bench_io.py``).
    trigger : TriggerConfig, optional
        Triggered recording (:mod:`hisrig.drivers.trigger`): only the windows around start
        and stop conditions, with pre/post-trigger buffers, go into the file.
    taps : sequence of can.Listener
        Listeners fed every recorded frame after the writer (received and sent; with a
        ``trigger``, every frame, inside the windows or not), on the receive path: they must never wait (a :class:`~hisrig.drivers.live_view.LiveView`
        queues or drops).  A tap with ``add_event(name, timestamp_s, **data)`` also gets the
        session's events (test steps, markers, bus-state changes).
    """

    def __init__(
        self,
        bus: can.BusABC,
        out: str | Path,
        *,
        rig: RigParams,
        codec: FrameCodec | None = None,
        clock: SessionClock = "wall",
        test: str | None = None,
        parameters: Mapping[str, Any] | None = None,
        operator: str | None = None,
        metadata: Mapping[str, str] | None = None,
        limits: ActuatorLimits | None = None,
        flush_period_s: float = 1.0,
        writer_options: Mapping[str, Any] | None = None,
        writer_factory: Callable[..., Any] | None = None,
        writer: WriterKind = "process",
        handle_sigterm: bool = True,
        first_frame_timeout_s: float = 10.0,
        freeze_gc: bool = True,
        realtime_priority: int | None = None,
        trigger: TriggerConfig | None = None,
        taps: Sequence[Any] = (),
    ) -> None:
        if clock not in _CLOCKS:
            raise ValueError(f"{clock=} must be one of {_CLOCKS}")
        if not (math.isfinite(flush_period_s) and 0 < flush_period_s <= 1.0):
            raise ValueError(f"{flush_period_s=} must lie in (0, 1] s (the crash-loss window)")
        self.bus = bus
        self.out = Path(out)
        self.rig = rig
        self.codec = codec if codec is not None else FrameCodec.from_rig(rig)
        self.clock: SessionClock = clock
        self.test = test
        self.parameters = dict(parameters or {})
        self.operator = operator if operator is not None else _login()
        self.user_metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.limits = limits if limits is not None else ActuatorLimits()
        self.flush_period_s = float(flush_period_s)
        self._hold_off = False
        self.writer_options = dict(writer_options or {})
        if writer not in _WRITER_KINDS:
            raise ValueError(f"{writer=} must be one of {_WRITER_KINDS}")
        self.writer_kind: WriterKind = writer
        self._default_factory = writer_factory is None
        self._writer_factory = writer_factory or functools.partial(_default_writer, kind=writer)
        self._handle_sigterm = handle_sigterm
        self.first_frame_timeout_s = float(first_frame_timeout_s)
        if realtime_priority is not None and not 2 <= realtime_priority <= 99:
            raise ValueError(f"{realtime_priority=} must lie in 2..99 (SCHED_FIFO) or be None")
        self.realtime_priority = realtime_priority
        self._rt_main = False
        self.freeze_gc = bool(freeze_gc)
        self._gc_frozen = False
        self.trigger_config = trigger
        self.taps = tuple(taps)
        self._event_taps = tuple(t for t in self.taps if callable(getattr(t, "add_event", None)))
        self._trigger: TriggeredRecorder | None = None
        self.writer: Any = None
        self.stream = SensorStream(None, self.codec, errors="count")
        self._gate: _Gate | None = None
        self._listeners: list[can.Listener] = []
        self._notifier: can.Notifier | None = None
        self._commander: ActuatorCommander | None = None
        self._events = 0
        self._sigterm: contextlib.ExitStack | None = None
        self._started_wall = datetime.now(UTC)
        self._summary: SessionSummary | None = None
        self._running = False
        self._sigterm_pending = False
        self._pumped = 0
        self._programs = 0
        self._state_watch: _BusStateWatch | None = None
        self._watch_stop = threading.Event()
        self._watch_thread: threading.Thread | None = None
        self._bus_states = 0

    # -- lifecycle ---------------------------------------------------------------------------
    def __enter__(self) -> Self:
        """Open the writer and start reading the bus (:meth:`start`)."""
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Bring the actuator to its safe state, then stop reading and finish the file (:meth:`stop`)."""
        self.stop()

    def run_metadata(self) -> dict[str, str]:
        """The ``run`` metadata record (all values strings)."""
        from hisrig._version import __version__

        veh = self.rig.vehicle
        mass = {
            "sprung_mass": veh.sprung_mass,
            "roll_inertia": veh.roll_inertia,
            "unsprung_mass": list(veh.unsprung_mass),
        }
        return {
            "test": self.test or "",
            "parameters": json.dumps(self.parameters, sort_keys=True),
            "operator": self.operator,
            "rig": self.rig.name,
            "rig_source": self.rig.source or "",
            "arrangement": str(self.rig.hydraulics.arrangement),
            "mass_configuration": json.dumps(mass),
            "mean_pressure_pa": repr(float(self.rig.hydraulics.mean_pressure)),
            "hisrig_version": __version__,
            "host": socket.gethostname(),
            "platform": platform.platform(),
            "start_time": self._started_wall.isoformat(),
            "bus": str(getattr(self.bus, "channel_info", type(self.bus).__name__)),
            "clock": self.clock,
            "flush_period_s": repr(self.flush_period_s),
        }

    def start(self) -> None:
        """Open the writer and start reading the bus."""
        if self._running:
            raise DriverError("the session is already running")
        if self._handle_sigterm:
            self._sigterm = contextlib.ExitStack()
            self._sigterm.enter_context(terminate_on_sigterm())
        self._started_wall = datetime.now(UTC)
        metadata: dict[str, Mapping[str, str]] = {"run": self.run_metadata()}
        if self.user_metadata:
            metadata["user"] = self.user_metadata
        options = dict(self.writer_options)
        # wall clock: the bus is read from here on and its frames are held until the writer is
        # ready.  Starting the writer (a process spawned on a loaded host) can take seconds; a
        # bus left unread meanwhile queues its frames (a socketcand server's per-client backlog,
        # the kernel's socket buffers, python-can's virtual queue), and the commander started
        # afterwards would read statuses seconds old: it saw "no ACT_CMD received yet" while
        # the servo had its commands.
        self._gate = _Gate(None, None, self.taps)
        if self.clock == "wall":
            self._gate.hold()
            self._listeners = [self._gate]
            if self.realtime_priority is not None:  # the Notifier's thread raises itself on its first frame
                self._listeners.insert(0, _RealtimeOnce(self.realtime_priority))
            self._notifier = can.Notifier(self.bus, list(self._listeners))
        try:
            self._start_writer(metadata, options)
        except BaseException:
            if self._notifier is not None:
                self._notifier.stop()
                self._notifier = None
            raise

    def _start_writer(self, metadata: dict[str, Mapping[str, str]], options: dict[str, Any]) -> None:
        """The rest of :meth:`start`: the writer, the trigger, the gate's sink, and the bus-state watch."""
        gate = self._gate
        assert gate is not None
        if self._default_factory and self.clock == "bus":
            # virtual time has no receive deadline: the writer child competes for the CPU as an
            # equal (at its default nice 19 a loaded machine starves it and the pump waits)
            options.setdefault("process_nice", 0)
        if self.realtime_priority is not None:
            options.setdefault("thread_priority", self.realtime_priority - 1)
        try:
            self.writer = self._writer_factory(
                self.out,
                rig=self.rig,
                dbc=resolve_dbc_path(self.rig),
                metadata=metadata,
                flush_period_s=self.flush_period_s,
                **options,
            )
        except BaseException:
            self._restore_signals()
            raise
        sink: Any = self.writer
        if self.trigger_config is not None:
            try:
                self._trigger = TriggeredRecorder(self.writer, self.trigger_config, self.codec)
            except BaseException:
                self.writer.stop()
                self._restore_signals()
                raise
            sink = self._trigger
        gate.attach(sink, self.stream)
        if self.clock != "wall":
            self._listeners = [gate]
            if self.realtime_priority is not None:
                self._rt_main = set_realtime_priority(self.realtime_priority, "receive (calling) thread")
        if self.freeze_gc:  # O(1); no gc.collect() first: frames queue in the bus meanwhile
            gc.freeze()
            self._gc_frozen = True
        self._state_watch = _BusStateWatch(self.bus, self._bus_state_changed)
        self._running = True
        initial = self._state_watch.initial
        if initial is not None and initial != can.BusState.ACTIVE:  # e.g. error-passive already
            self._bus_state_changed(initial, self.now())
        if self.clock == "wall":
            self._watch_stop.clear()
            self._watch_thread = threading.Thread(target=self._watch_bus_state, name="bus-state", daemon=True)
            self._watch_thread.start()
        self._running = True
        log.info("recording %s to %s (%s clock)", self.bus, self.out, self.clock)

    def stop(self) -> SessionSummary:
        """Safe state (if a commander runs), stop reading, finish the file; idempotent."""
        if self._summary is not None:
            return self._summary
        self._disarm_sigterm()
        try:
            if self._commander is not None:
                self._commander.close()
        finally:
            try:
                if self._gate is not None:  # first: nothing after this instant is recorded
                    self._gate.open = False
                self._watch_stop.set()
                if self._watch_thread is not None:
                    self._watch_thread.join()
                    self._watch_thread = None
                if self._notifier is not None:
                    self._notifier.stop()
                if self._trigger is not None:
                    self._trigger.close()
                if self.writer is not None:
                    self.writer.stop()
            finally:
                self._running = False
                self._restore_signals()
                if self._gc_frozen:
                    gc.unfreeze()
                    self._gc_frozen = False
                if self._rt_main:
                    set_realtime_priority(None)
                    self._rt_main = False
        self._summary = self._make_summary()
        if self._sigterm_pending:
            self._sigterm_pending = False
            raise SystemExit(SIGTERM_EXIT_CODE)
        return self._summary

    def _disarm_sigterm(self) -> None:
        """While stopping, a SIGTERM must not interrupt the safe sequence or the file's finish.

        Without this, a SIGTERM arriving during a normal stop raised inside
        ``McapCanWriter.stop()`` and left the file without its footer and without the
        commander's last (enable=0) frames.  The signal is deferred, not dropped: ``stop()``
        raises ``SystemExit(143)`` once the session has finished.
        """
        if self._sigterm is None or threading.current_thread() is not threading.main_thread():
            return

        def _defer(signum: int, frame: FrameType | None) -> None:
            log.warning("SIGTERM: deferred until the session has finished (safe state, file footer)")
            self._sigterm_pending = True

        signal.signal(signal.SIGTERM, _defer)

    def _restore_signals(self) -> None:
        if self._sigterm is not None:
            self._sigterm.close()
            self._sigterm = None

    def _make_summary(self) -> SessionSummary:
        gate = self._gate
        writer_stats = dict(getattr(self.writer, "stats", {}) or {})
        paths = tuple(getattr(self.writer, "paths", ()) or (self.out,))
        return SessionSummary(
            path=paths[0] if paths else self.out,
            paths=paths,
            test=self.test,
            start_s=(gate.first if gate and gate.first is not None else 0.0),
            end_s=(gate.last if gate and gate.last is not None else 0.0),
            frames_rx=gate.rx if gate else 0,
            frames_tx=gate.tx if gate else 0,
            events=self._events,
            stream=self.stream.stats.to_dict(),
            commander=None if self._commander is None else self._commander.stats.to_dict(),
            writer=writer_stats,
            trigger=None if self._trigger is None else self._trigger.stats,
        )

    @property
    def summary(self) -> SessionSummary | None:
        """The summary, once stopped."""
        return self._summary

    def live_counts(self) -> LiveCounts:
        """The counters kept so far (for a live display: reads them, adds no work to the
        receive path beyond the stream's batched loss accounting it does anyway)."""
        gate = self._gate
        losses = self.stream.losses
        cmd = self._commander
        status = None if cmd is None else cmd.status
        fault = None if cmd is None else cmd.fault
        return LiveCounts(
            frames_rx=gate.rx if gate else 0,
            frames_tx=gate.tx if gate else 0,
            bus_bits=self.stream.bus_bits,
            # the loss rule over the stream's alive-counter gaps and the writer's queue refusals
            dropped=LossAccount.dropped_of({**losses, "dropped_queue": int(getattr(self.writer, "refused", 0))}),
            error_frames=int(losses.get("error_frames", 0)),
            actuator=None if cmd is None else cmd.state,
            servo=None if status is None else status.state.name.lower(),
            fault=None if fault is None else str(fault),
        )

    # -- reading -----------------------------------------------------------------------------
    def pump(self, max_frames: int = 64) -> int:
        """Virtual time: read up to ``max_frames`` frames and dispatch them; returns the count.

        Only for ``clock="bus"``; the commander calls it while it waits.
        """
        if self.clock != "bus":
            raise DriverError("pump() is for clock='bus'; a notifier reads the bus in wall mode")
        n = 0
        listeners = self._listeners
        for _ in range(max_frames):
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                break
            n += 1
            for listener in listeners:
                try:
                    listener.on_message_received(msg)
                except Exception as err:  # as can.Notifier: report, keep the others going
                    log.exception("listener %s failed", listener)
                    try:
                        listener.on_error(err)
                    except NotImplementedError:
                        pass
        self._pumped += n
        if self._state_watch is not None and self._pumped % 256 < n:
            self._state_watch.poll(self.now())
        if n:
            self._hold_for_flush()
        if self._pumped >= 20_000:
            self._pumped = 0
            self._backpressure()
        return n

    def _hold_for_flush(self) -> None:
        """Virtual time: read no further than 3/4 of a flush period ahead of what the writer has
        flushed, so that a killed recorder loses less than ``flush_period_s`` of recorded time
        (the bus would otherwise run ahead by as much as the writer's queue holds)."""
        w, gate = self.writer, self._gate
        if getattr(w, "error", None) is not None:
            return  # the program's next progress report ends the recording (_check_writer)
        if gate is None or not gate.open or self._trigger is not None or gate.last is None or self._hold_off:
            return  # a trigger leaves data out on purpose: the writer's time lags the bus's
        if not hasattr(w, "flushed_ns"):
            return  # a writer that does not say what it has flushed (a test double, a log writer)
        lead_ns = int(0.75 * self.flush_period_s * 1e9)
        t_ns = round(gate.last * 1e9)
        deadline = None
        while True:
            flushed = getattr(w, "flushed_ns", None)
            ref = flushed if flushed is not None else round((gate.first or gate.last) * 1e9)
            if t_ns - ref <= lead_ns:
                return
            if getattr(w, "error", None) is not None:
                return
            now = time.monotonic()
            if deadline is None:
                deadline = now + 60.0
            elif now > deadline:  # a writer that stopped flushing: record on, unbounded
                log.warning("the writer has flushed nothing for 60 s; recording on without waiting for it")
                self._hold_off = True
                return
            time.sleep(0.002)

    def _watch_bus_state(self) -> None:
        while not self._watch_stop.wait(0.1):
            if self._state_watch is not None:
                self._state_watch.poll(self.now())

    def _bus_state_changed(self, state: Any, t: float) -> None:
        name = getattr(state, "name", str(state))
        log.warning("bus state changed to %s at %.6f s", name, t)
        self._bus_states += 1
        add = getattr(self.writer, "add_bus_state", None)
        if callable(add) and self._running and self._gate is not None and self._gate.open:
            add(state, t)
            self._tap_event("bus_state", t, {"state": name})

    def _check_writer(self) -> None:
        """End the recording when the writer failed (a full disk): raised where a program or a
        passive recording reports progress, so the actuator goes to its safe state as for any
        abort; the writer's ``stop()`` then reports the frames written and lost."""
        err = getattr(self.writer, "error", None)
        if err is not None:
            raise RecordingError(f"the writer failed: {err}") from err

    def _pump_once(self) -> None:
        self.pump()

    def _backpressure(self) -> None:
        """Let the writer catch up before reading further (virtual time only)."""
        limit = int(self.writer_options.get("queue_size", 200_000)) // 4
        for _ in range(2000):
            queued = int(dict(getattr(self.writer, "stats", {}) or {}).get("queued", 0))
            if queued <= limit:
                return
            time.sleep(0.005)

    def now(self) -> float:
        """Current bus time [s] (the newest frame's time in virtual time)."""
        return self.stream.clock.now(extrapolate=self.clock == "wall")

    def wait_first_frame(self, timeout: float | None = None) -> bool:
        """Wait (wall clock, default ``first_frame_timeout_s``) for a first frame; True when one came."""
        deadline = time.perf_counter() + (self.first_frame_timeout_s if timeout is None else timeout)
        while self.stream.clock.last is None:
            if time.perf_counter() > deadline:
                return False
            if self.clock == "bus":
                self.pump(1)
            else:
                time.sleep(0.005)
        return True

    def record_for(self, duration_s: float, *, progress: Callable[[float, float], None] | None = None) -> None:
        """Record ``duration_s`` [s] of bus time without driving the actuator."""
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"{duration_s=} must be a finite number > 0")
        self._check_running()
        if not self.wait_first_frame():
            raise DriverTimeoutError(f"no frame received within {self.first_frame_timeout_s} s: is the bus connected?")
        t_end = self.now() + duration_s
        t0 = t_end - duration_s
        last_report = 0.0
        while True:
            self._check_writer()
            now = self.now()
            if now >= t_end:
                break
            if self.clock == "bus":
                if self.pump() == 0 and self.stream.clock.last is None:
                    raise DriverTimeoutError("the bus delivers no frames")
            else:
                time.sleep(min(0.05, max(0.0, t_end - now)))
            if progress is not None and time.perf_counter() - last_report > 0.1:
                last_report = time.perf_counter()
                progress(min(duration_s, now - t0), duration_s)
        if progress is not None:
            progress(duration_s, duration_s)

    def _check_running(self) -> None:
        if not self._running:
            raise DriverError("the session is not running (use it as a context manager)")

    # -- events and the actuator -------------------------------------------------------------
    def add_event(self, name: str, *, timestamp_s: float | None = None, **data: Any) -> float:
        """Write an event (test step, marker) at ``timestamp_s`` [s] (default: now, bus clock)."""
        self._check_running()
        t = self.now() if timestamp_s is None else float(timestamp_s)
        self.writer.add_event(name, t, **data)
        self._events += 1
        self._tap_event(name, t, data)
        return t

    def _tap_event(self, name: str, t: float, data: Mapping[str, Any]) -> None:
        for tap in self._event_taps:
            tap.add_event(name, t, **data)

    def trigger(self, *, timestamp_s: float | None = None, reason: str = "manual", **data: Any) -> bool:
        """A manual trigger (start of a window) at ``timestamp_s`` [s] (default: now, bus clock).

        Returns True when it opened or extended a window.  Without a trigger configuration the
        whole bus is recorded anyway: this writes a ``marker`` event and returns False.
        """
        self._check_running()
        t = self.now() if timestamp_s is None else float(timestamp_s)
        if self._trigger is None:
            self.add_event("marker", timestamp_s=t, reason=reason, **data)
            return False
        return self._trigger.trigger(t, reason=reason, **data)

    @property
    def trigger_stats(self) -> dict[str, Any] | None:
        """The triggered recording's counters and windows (None without a trigger)."""
        return None if self._trigger is None else self._trigger.stats

    def commander(self, **kwargs: Any) -> ActuatorCommander:
        """An :class:`ActuatorCommander` wired to this session (not started).

        Its frames are logged with direction tx; it reads status through the session's notifier
        (wall clock) or pump (bus clock).  The session closes it (safe state) before it stops.
        """
        self._check_running()
        if self._commander is not None and not self._commander.stopped:
            raise DriverError("the session already has an active commander")
        assert self._gate is not None
        kwargs.setdefault("limits", self.limits)
        kwargs.setdefault("channel", self._gate.channel)
        if self._commander is not None:  # a finished one: stop dispatching frames to it
            self._listeners = [x for x in self._listeners if x is not self._commander]
        if self.clock == "bus":
            cmd = ActuatorCommander(
                self.bus,
                self.codec,
                pump=self._pump_once,
                clock="bus",
                on_tx=self._gate.on_message_sent,
                bus_clock=self.stream.clock,
                **kwargs,
            )
            self._listeners.append(cmd)
        else:
            if self.realtime_priority is not None:  # the heartbeat above the receive thread
                kwargs.setdefault("realtime_priority", min(99, self.realtime_priority + 1))
            cmd = ActuatorCommander(
                self.bus,
                self.codec,
                notifier=self._notifier,
                clock="wall",
                on_tx=self._gate.on_message_sent,
                bus_clock=self.stream.clock,
                **kwargs,
            )
        self._commander = cmd
        return cmd

    def run_program(
        self,
        program: Program,
        *,
        progress: Callable[[float, float], None] | None = None,
        tail_s: float = 0.0,
        timeout: float | None = None,
    ) -> None:
        """Drive the actuator through ``program``: enable, play, mark every step, go safe.

        Parameters
        ----------
        program : Program
        progress : callable, optional
            ``progress(elapsed_s, duration_s)`` while it plays.
        tail_s : float
            Keep recording this long [s] after the actuator is disabled.
        timeout : float, optional
            Wall-clock limit for the program [s].
        """
        self._check_running()
        self.test = program.kind
        self.parameters = dict(program.parameters)
        self._programs += 1
        name = "test" if self._programs == 1 else f"test.{self._programs}"  # one per program
        self.writer.add_metadata(
            name, {k: json.dumps(v) for k, v in program.parameters.items()} | {"kind": program.kind}
        )
        if not self.wait_first_frame():
            raise DriverTimeoutError(f"no frame received within {self.first_frame_timeout_s} s: is the bus connected?")

        def on_step(step: ProgramStep, t_bus: float) -> None:
            data = dict(step.data)
            if step.action is not None:
                data["action"] = step.action
            self.writer.add_event(step.name, t_bus, test=program.kind, t_program_s=step.t_s, **data)
            self._events += 1
            self._tap_event(step.name, t_bus, {"test": program.kind, "t_program_s": step.t_s, **data})

        def report(elapsed: float, total: float) -> None:
            self._check_writer()
            if progress is not None:
                progress(elapsed, total)

        with self.commander() as cmd:
            self.add_event("actuator_enabled", hold_position_m=cmd.hold_position)
            run_program(program, cmd, bus=self.bus, on_step=on_step, progress=report, timeout=timeout)
        self.add_event("actuator_disabled")
        if tail_s > 0:
            self.record_for(tail_s)


def _login() -> str:
    import getpass

    try:
        return getpass.getuser()
    except (OSError, KeyError, ImportError):  # no login name (containers, services)
        return ""
