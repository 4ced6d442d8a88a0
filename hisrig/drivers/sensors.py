"""Decoded sensor frames from any python-can bus, with per-identifier drop and gap statistics.

:class:`SensorStream` wraps a :class:`can.BusABC` (composition, docs/design.md §2): ``recv``
and iteration read the bus and return :class:`~hisrig.frames.SensorFrame` records with canonical
SI signals and the frame timestamps.  It is also a :class:`can.Listener`, so under a
:class:`can.Notifier` (as :class:`hisrig.drivers.session.RecordingSession` uses it) it keeps the
same statistics and the latest value of every signal without reading the bus itself.

Statistics per identifier: frames, alive-counter gaps / missing frames / duplicates, late
frames (an interval longer than ``late_factor`` times the DBC cycle time) and the longest
interval; plus frames that failed to decode, unknown identifiers and error frames.  The loss
counts are those of :class:`hisrig.io.losses.LossAccount`, the accounting the recorder and the
reader use: a live view, the recorder and ``hisrig info`` give one recording the same counts.
:class:`BusClock` follows the bus's time base (epoch on real adapters, simulated time on the
simulated rig) from the frame timestamps.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import can

from hisrig.drivers.codec import FrameCodec
from hisrig.errors import FrameDecodeError
from hisrig.frames import Frame, SensorFrame
from hisrig.io.dbc import dbc_layout
from hisrig.io.frames import DIRECTION_TX, ChannelTable, frame_bits
from hisrig.io.losses import LossAccount, id_label
from hisrig.io.messages import convert_messages

__all__ = ["BusClock", "IdStats", "SensorStream", "StreamStats"]

_ACCOUNT_BATCH = 4096
"""Frames buffered before the loss account runs (it also runs whenever statistics are read)."""


def _new_account(codec: FrameCodec) -> LossAccount:
    """A loss account on the codec's CAN database."""
    if codec.dbc_path is not None:
        return LossAccount(dbc_layout(codec.dbc_path))
    return LossAccount(dbc_layout(codec.database.as_dbc_string().encode()))

log = logging.getLogger(__name__)
RECV_LOGGING_LEVEL = 9
"""Per-frame log level, below DEBUG (as python-can's)."""

ErrorPolicy = Literal["raise", "count"]
_ERROR_POLICIES: tuple[ErrorPolicy, ...] = ("raise", "count")


class BusClock:
    """The bus's clock, followed from received frame timestamps.

    ``last`` is the newest frame timestamp [s].  ``now()`` is the current bus time estimated
    with the wall clock (for buses paced to real time); ``now(extrapolate=False)`` is ``last``
    (virtual-time buses, whose clock only advances as frames are read).  Before the first
    frame, ``now()`` is ``time.time()``.

    The estimate: a frame stamped ``ts`` that is received at wall time ``w`` shows that the bus
    time at ``w`` is at least ``ts`` (it was stamped before it arrived), so the offset
    ``bus - wall`` is at least ``ts - w``.  The estimate follows the largest such bound (the
    frames that arrived with the least delay), lowered by :attr:`DECAY` seconds per second so
    that a bus clock that slows down or slips (a stalled simulator) is followed within about a
    second; a bound more than :attr:`RESYNC_S` below it restarts the estimate there.  A frame
    stamped before ``last`` (out of order) is ignored.  ``now()`` never decreases and is never
    less than ``last``: frames stamped with it (the actuator's commands) stay in the order they
    were sent, whatever the delays of the received frames.
    """

    DECAY = 0.05
    """How fast [s/s] the offset estimate sinks between bounds (lets a slower bus clock be followed)."""
    RESYNC_S = 0.25
    """A bound this far [s] below the estimate restarts it (a step back of the bus clock)."""

    def __init__(self) -> None:
        self._ts: float | None = None
        self._offset = 0.0  # estimated bus time - perf_counter [s], as of _perf
        self._perf = 0.0
        self._high = -math.inf  # the largest value now() returned
        self._best = -math.inf  # the largest bound ever seen (no decay, no restart) [s]
        self._lock = threading.Lock()

    def update(self, timestamp: float) -> None:
        """Account for a frame stamped ``timestamp`` [s], received now."""
        perf = time.perf_counter()
        bound = timestamp - perf
        with self._lock:
            if self._ts is None:
                self._ts = timestamp
                self._offset, self._perf, self._best = bound, perf, bound
                return
            if timestamp < self._ts:  # out of order: older than what the clock already shows
                return
            self._ts = timestamp
            self._best = max(self._best, bound)
            current = self._offset - self.DECAY * (perf - self._perf)
            if bound > current or bound < current - self.RESYNC_S:
                current = bound
            self._offset, self._perf = current, perf

    @property
    def last(self) -> float | None:
        """Timestamp of the newest frame [s], None before the first."""
        return self._ts

    def lag(self) -> float:
        """How far [s] the newest frame lies behind the wall clock, measured from the frame that
        arrived with the least delay since the first (0 before the first frame).

        Frames that queue unread in this process (it reads slower than the bus sends, or it was
        not scheduled) make it grow; so do a bus that falls silent and a bus clock that slips
        behind the wall clock (a starved simulator).
        """
        with self._lock:
            if self._ts is None:
                return 0.0
            return max(0.0, time.perf_counter() + self._best - self._ts)

    def now(self, *, extrapolate: bool = True) -> float:
        """Current bus time [s] (never less than an earlier ``now()``)."""
        if self._ts is None:
            return time.time()
        if not extrapolate:
            return self._ts
        perf = time.perf_counter()
        with self._lock:
            t = perf + self._offset - self.DECAY * (perf - self._perf)
            if t < self._high:
                return self._high
            self._high = t
            return t


@dataclass(frozen=True, slots=True)
class IdStats:
    """Reception statistics of one identifier.

    Attributes
    ----------
    arbitration_id : int
        CAN identifier.
    name : str
        DBC message name.
    frames : int
        Frames received.
    gaps : int
        Alive-counter discontinuities.
    missing : int
        Frames missing according to the alive counter.
    duplicates : int
        Frames that repeated the previous counter.
    late : int
        Intervals longer than ``late_factor`` x the DBC cycle time.
    max_interval_s : float
        Longest interval between two frames [s] (0 with fewer than two frames).
    mean_interval_s : float
        Mean interval [s] (0 with fewer than two frames).
    """

    arbitration_id: int
    name: str
    frames: int
    gaps: int
    missing: int
    duplicates: int
    late: int
    max_interval_s: float
    mean_interval_s: float


@dataclass(frozen=True, slots=True)
class StreamStats:
    """Statistics of a :class:`SensorStream`.

    Attributes
    ----------
    per_id : Mapping[int, IdStats]
        Per identifier.
    frames : int
        Frames received in total (every identifier, error frames excluded).
    decode_errors : int
        Frames of known identifiers that failed to decode (wrong DLC, bad state value).
    unknown : int
        Frames with identifiers the DBC does not define.
    error_frames : int
        CAN error frames.
    losses : Mapping[str, Any]
        The loss counts (:meth:`hisrig.io.losses.LossAccount.to_dict`) of every frame seen,
        sent ones included.
    """

    per_id: Mapping[int, IdStats] = field(default_factory=dict)
    frames: int = 0
    decode_errors: int = 0
    unknown: int = 0
    error_frames: int = 0
    losses: Mapping[str, Any] = field(default_factory=dict)

    @property
    def missing(self) -> int:
        """Frames missing over all streams (alive counters; sent frames included)."""
        return sum((self.losses.get("alive_counter_missed") or {}).values())

    @property
    def gaps(self) -> int:
        """Alive-counter gaps over all streams."""
        return sum((self.losses.get("alive_counter_gaps") or {}).values())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly mapping (identifiers as ``"0x100"`` strings)."""
        return {
            "frames": self.frames,
            "missing": self.missing,
            "gaps": self.gaps,
            "decode_errors": self.decode_errors,
            "unknown": self.unknown,
            "error_frames": self.error_frames,
            "losses": dict(self.losses),
            "per_id": {
                f"0x{i:03X}": {
                    "name": s.name,
                    "frames": s.frames,
                    "gaps": s.gaps,
                    "missing": s.missing,
                    "duplicates": s.duplicates,
                    "late": s.late,
                    "max_interval_s": s.max_interval_s,
                    "mean_interval_s": s.mean_interval_s,
                }
                for i, s in self.per_id.items()
            },
        }


class _Timing:
    __slots__ = ("first", "last", "late", "max_interval", "n")

    def __init__(self) -> None:
        self.first = 0.0
        self.last = 0.0
        self.n = 0
        self.late = 0
        self.max_interval = 0.0


class SensorStream(can.Listener):
    """Decoded sensor frames of a bus, with statistics.

    Parameters
    ----------
    bus : can.BusABC or None
        The bus to read with :meth:`recv` / iteration.  None for a stream used only as a
        listener of a :class:`can.Notifier`.
    codec : FrameCodec
        The rig's frame codec.
    errors : {"raise", "count"}
        What a frame that does not match the DBC does: raise :class:`FrameDecodeError` from
        :meth:`recv` (default, strict) or only count it (for long acquisitions).
    late_factor : float
        An interval longer than this many DBC cycle times counts as late.
    include_actuator : bool
        Also return the decoded ``ACT_CMD`` / ``ACT_STATUS`` frames from :meth:`recv`.
    on_frame : callable, optional
        Called with every decoded frame (in the thread that reads the bus).

    Examples
    --------
    >>> import can
    >>> with can.Bus("rig", interface="virtual") as bus:  # doctest: +SKIP
    ...     stream = SensorStream(bus, FrameCodec())
    ...     frame = stream.recv(timeout=1.0)
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        codec: FrameCodec,
        *,
        errors: ErrorPolicy = "raise",
        late_factor: float = 1.5,
        include_actuator: bool = False,
        on_frame: Callable[[Frame], None] | None = None,
    ) -> None:
        if errors not in _ERROR_POLICIES:
            raise ValueError(f"{errors=} must be one of {_ERROR_POLICIES}")
        if not late_factor > 1.0:
            raise ValueError(f"{late_factor=} must be > 1")
        self.bus = bus
        self.codec = codec
        self.errors = errors
        self.late_factor = float(late_factor)
        self.include_actuator = include_actuator
        self.on_frame = on_frame
        self.clock = BusClock()
        self._loss = _new_account(codec)
        self._channels = ChannelTable()
        self._pending: list[can.Message] = []  # accounted in batches (one vectorised rule)
        self._pending_tx: list[can.Message] = []
        self._timing: dict[int, _Timing] = {}
        self._latest: dict[str, float] = {}
        self._latest_time: dict[str, float] = {}
        self._frames = 0
        self._decode_errors = 0
        self._unknown = 0
        self._error_frames = 0
        self._bus_bits = 0.0
        self._unknown_seen: set[int] = set()
        self._lock = threading.Lock()

    # -- processing --------------------------------------------------------------------------
    def process(self, msg: can.Message) -> Frame | None:
        """Decode one frame and account for it; returns the decoded frame (None if not decodable).

        Raises
        ------
        FrameDecodeError
            With ``errors="raise"``, for a frame that does not match the DBC.
        """
        if msg.is_error_frame:
            with self._lock:
                self._error_frames += 1
                self._queue_for_account(self._pending, msg)
            log.debug("error frame at %s", msg.timestamp)
            return None
        arb_id = msg.arbitration_id
        lay = self.codec.layouts.get(arb_id)
        with self._lock:
            self._frames += 1
            self.clock.update(msg.timestamp)
            self._queue_for_account(self._pending, msg)
            if lay is None:
                self._unknown += 1
                if arb_id not in self._unknown_seen:
                    self._unknown_seen.add(arb_id)
                    log.warning("frames with arbitration_id=0x%03X are not in the CAN database", arb_id)
                if self.errors == "raise" and not self.codec.allow_unknown:
                    raise FrameDecodeError(f"arbitration_id=0x{arb_id:03X} is not in the CAN database")
                return None
            try:
                frame = self.codec.decode(msg)
            except FrameDecodeError:
                self._decode_errors += 1
                if self.errors == "raise":
                    raise
                return None
            self._account(arb_id, msg.timestamp, frame)
        log.log(RECV_LOGGING_LEVEL, "rx %s", frame)
        if self.on_frame is not None and frame is not None:
            self.on_frame(frame)
        return frame

    def _account(self, arb_id: int, ts: float, frame: Frame | None) -> None:
        tm = self._timing.get(arb_id)
        if tm is None:
            tm = self._timing[arb_id] = _Timing()
            tm.first = ts
        else:
            interval = ts - tm.last
            tm.max_interval = max(tm.max_interval, interval)
            cycle = self.codec.layouts[arb_id].cycle_time_s
            if cycle and interval > self.late_factor * cycle:
                tm.late += 1
        tm.last = ts
        tm.n += 1
        if isinstance(frame, SensorFrame):
            for name, value in frame.signals.items():
                self._latest[name] = value
                self._latest_time[name] = ts

    def on_message_received(self, msg: can.Message) -> None:
        """Listener entry point: account for ``msg`` (never raises with ``errors="count"``)."""
        self.process(msg)

    def on_message_sent(self, msg: can.Message) -> None:
        """A frame hisrig sent (direction tx): counted in :attr:`losses` only."""
        with self._lock:
            self._queue_for_account(self._pending_tx, msg)

    def _queue_for_account(self, pending: list[can.Message], msg: can.Message) -> None:
        pending.append(msg)
        if len(pending) >= _ACCOUNT_BATCH:
            self._run_account()

    def _run_account(self) -> None:
        """Account the pending frames (caller holds the lock)."""
        for pending, direction in ((self._pending, None), (self._pending_tx, DIRECTION_TX)):
            if pending:
                frames, bad = convert_messages(pending, self._channels, direction)
                pending.clear()
                self._loss.add(invalid_frames=bad)
                self._loss.update(frames)
                self._bus_bits += float(frame_bits(frames).sum())

    @property
    def losses(self) -> dict[str, Any]:
        """The loss counts of the frames seen (:meth:`hisrig.io.losses.LossAccount.to_dict`)."""
        with self._lock:
            self._run_account()
            return self._loss.to_dict()

    @property
    def bus_bits(self) -> float:
        """Bus time of every frame seen, sent ones included, in nominal bit times
        (:func:`hisrig.io.frames.frame_bits`, the recording's rule)."""
        with self._lock:
            self._run_account()
            return self._bus_bits

    # -- reading -----------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> Frame | None:
        """The next sensor frame from the bus (None when ``timeout`` [s] expires).

        ``timeout`` is wall-clock seconds, or the bus's own seconds on a bus whose
        ``timeouts_in_bus_time`` is true (the virtual-time simulated rig).

        Other frames (actuator command/status, unknown ids with ``errors="count"``) are
        accounted for and skipped, unless ``include_actuator`` is set.
        """
        if self.bus is None:
            raise ValueError("this SensorStream has no bus (bus=None); use it as a Notifier listener")
        if getattr(self.bus, "timeouts_in_bus_time", False):
            # a virtual-time bus measures ``timeout`` in its own seconds: each wait gets all of it
            # (a wall-clock deadline would end the wait while the simulator compiles or starves)
            while True:
                msg = self.bus.recv(timeout=timeout)
                if msg is None:
                    return None
                frame = self.process(msg)
                if frame is not None and (self.include_actuator or isinstance(frame, SensorFrame)):
                    return frame
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.perf_counter())
            msg = self.bus.recv(timeout=remaining)
            if msg is None:
                return None
            frame = self.process(msg)
            if frame is not None and (self.include_actuator or isinstance(frame, SensorFrame)):
                return frame
            if deadline is not None and time.perf_counter() >= deadline:
                return None

    def iter_frames(self, *, timeout: float = 1.0, max_frames: int | None = None) -> Iterator[Frame]:
        """Yield frames until ``timeout`` [s] passes without one, or ``max_frames`` were yielded."""
        n = 0
        while max_frames is None or n < max_frames:
            frame = self.recv(timeout=timeout)
            if frame is None:
                return
            n += 1
            yield frame

    def __iter__(self) -> Iterator[Frame]:
        """Iterate until one second passes without a frame."""
        return self.iter_frames()

    # -- results -----------------------------------------------------------------------------
    @property
    def latest(self) -> dict[str, float]:
        """Latest value of every signal received so far (SI)."""
        with self._lock:
            return dict(self._latest)

    def latest_time(self, signal: str) -> float | None:
        """Timestamp [s] of the latest value of ``signal`` (None when never received)."""
        with self._lock:
            return self._latest_time.get(signal)

    @property
    def stats(self) -> StreamStats:
        """A snapshot of the statistics."""
        with self._lock:
            self._run_account()
            acc = self._loss
            per_id = {}
            for arb_id, tm in sorted(self._timing.items()):
                label = id_label(arb_id, False)
                mean = (tm.last - tm.first) / (tm.n - 1) if tm.n > 1 else 0.0
                per_id[arb_id] = IdStats(
                    arbitration_id=arb_id,
                    name=self.codec.layouts[arb_id].name,
                    frames=tm.n,
                    gaps=acc.gaps.get(label, 0),
                    missing=acc.missed.get(label, 0),
                    duplicates=acc.repeats.get(label, 0),
                    late=tm.late,
                    max_interval_s=tm.max_interval,
                    mean_interval_s=mean,
                )
            return StreamStats(
                per_id=per_id,
                frames=self._frames,
                decode_errors=self._decode_errors,
                unknown=self._unknown,
                error_frames=self._error_frames,
                losses=acc.to_dict(),
            )

    def reset_stats(self) -> None:
        """Forget all statistics (the latest values are kept)."""
        with self._lock:
            self._pending.clear()
            self._pending_tx.clear()
            self._loss = _new_account(self.codec)
            self._timing.clear()
            self._frames = self._decode_errors = self._unknown = self._error_frames = 0
