"""Triggered recording: pre/post-trigger buffers, start/stop on signal thresholds, manual triggers.

Windows of a recording as CANalyzer logging blocks, Kvaser Memorator or rosbag2 snapshot mode
make them.

:class:`TriggeredRecorder` sits between the receive path and the recording writer (a
:class:`~hisrig.io.mcap_writer.McapCanWriter`): every frame, received or sent, passes through it,
and only the frames of a *window* reach the writer:

* while **armed**, frames go into a ring buffer that keeps the last ``pre_s`` seconds (frame
  time) and nothing older;
* a **start** (the start condition fires, or :meth:`TriggeredRecorder.trigger` is called) opens a
  window: the whole ring buffer goes to the writer first, then every frame as it arrives;
* with a stop condition the window stays open until that condition fires; ``post_s`` seconds
  (frame time) later it closes.  Without a stop condition it closes ``post_s`` after the (last)
  start.  A start during the post-trigger time re-triggers: the window goes on, nothing is lost;
* after ``max_windows`` windows the recorder is **done** and discards the rest; without a start
  condition the recording is open from the first frame (a stop-only trigger).

Within a window the recording is lossless: every frame whose timestamp lies in
``[start_time - pre_s, stop_time + post_s]`` is written (the ring buffer is bounded in frames as
well, ``max_buffer_frames``; frames it had to give up are counted in ``buffer_overflow`` and
written into the log).  The trigger configuration goes into a ``trigger`` metadata record, each
start/stop/window end into ``/events`` (``trigger_start``, ``trigger_stop``, ``trigger_window``),
and a ``trigger.summary`` metadata record lists the windows at the end.  The writer is told where
each window begins (``begin_segment``) so that its alive-counter accounting does not count the
frames left out between windows as lost.

Conditions are written ``SIGNAL OP VALUE [UNIT]`` with a canonical signal of the rig's DBC, OP
one of ``> >= < <=`` (fires when the comparison becomes true, also on the first frame) or
``rising`` / ``falling`` (fires only on a crossing of VALUE in that direction), e.g.
``"body_disp_left > 5 mm"``, ``"pressure_left_top falling 15 bar"``.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import re
import threading
from dataclasses import dataclass, field
from typing import Any, Final, Literal

import can

from hisrig.drivers.codec import FrameCodec
from hisrig.errors import FrameDecodeError

__all__ = ["SignalCondition", "TriggerConfig", "TriggeredRecorder", "parse_condition"]

log = logging.getLogger(__name__)

ConditionOp = Literal[">", ">=", "<", "<=", "rising", "falling"]
_OPS: Final[tuple[ConditionOp, ...]] = (">", ">=", "<", "<=", "rising", "falling")

UNITS: Final[dict[str, tuple[float, str]]] = {
    "m": (1.0, "m"),
    "cm": (1e-2, "m"),
    "mm": (1e-3, "m"),
    "um": (1e-6, "m"),
    "µm": (1e-6, "m"),
    "Pa": (1.0, "Pa"),
    "kPa": (1e3, "Pa"),
    "MPa": (1e6, "Pa"),
    "bar": (1e5, "Pa"),
    "mbar": (1e2, "Pa"),
    "N": (1.0, "N"),
    "kN": (1e3, "N"),
    "m/s^2": (1.0, "m/s^2"),
    "m/s2": (1.0, "m/s^2"),
    "g": (9.80665, "m/s^2"),
    "degC": (1.0, "degC"),
    "°C": (1.0, "degC"),
    "s": (1.0, "s"),
    "ms": (1e-3, "s"),
}
"""Units a condition may be written in: factor to the DBC unit, and that unit."""

_COND_RE = re.compile(
    r"^\s*(?P<signal>[A-Za-z_][A-Za-z0-9_]*)\s*(?P<op>>=|<=|>|<|rising|falling)\s*"
    r"(?P<value>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(?P<unit>\S+)?\s*$"
)


@dataclass(frozen=True, slots=True)
class SignalCondition:
    """A threshold on one decoded signal.

    Attributes
    ----------
    signal : str
        Canonical signal name (a DBC signal).
    op : {">", ">=", "<", "<=", "rising", "falling"}
    threshold : float
        In the signal's SI / DBC unit.
    text : str
        The condition as written.
    """

    signal: str
    op: ConditionOp
    threshold: float
    text: str = ""

    def __post_init__(self) -> None:
        """Check the operator and the threshold."""
        if self.op not in _OPS:
            raise ValueError(f"op={self.op!r} must be one of {_OPS}")
        if not math.isfinite(self.threshold):
            raise ValueError(f"threshold={self.threshold!r} must be finite")

    def holds(self, value: float) -> bool:
        """Whether the comparison is true for ``value`` (rising as ``>``, falling as ``<``)."""
        op, thr = self.op, self.threshold
        if op in (">", "rising"):
            return value > thr
        if op == ">=":
            return value >= thr
        if op in ("<", "falling"):
            return value < thr
        return value <= thr

    @property
    def edge_only(self) -> bool:
        """True for ``rising`` / ``falling``: fires on a crossing only, not on the first frame."""
        return self.op in ("rising", "falling")

    def describe(self) -> str:
        """The condition as text (as written when known)."""
        return self.text or f"{self.signal} {self.op} {self.threshold!r}"


def parse_condition(text: str, codec: FrameCodec | None = None) -> SignalCondition:
    """A :class:`SignalCondition` from ``"SIGNAL OP VALUE [UNIT]"`` (e.g. ``"body_disp_left > 5 mm"``).

    With ``codec``, the signal must be one of its DBC signals and the unit must match the DBC's.

    Raises
    ------
    ValueError
        A malformed condition, an unknown unit or signal, or a unit of the wrong kind.
    """
    m = _COND_RE.match(text)
    if m is None:
        raise ValueError(
            f"condition {text!r}: expected 'SIGNAL OP VALUE [UNIT]' with OP one of {' '.join(_OPS)}, "
            "e.g. 'body_disp_left > 5 mm'"
        )
    signal, op, value, unit = m["signal"], m["op"], float(m["value"]), m["unit"]
    factor, base = 1.0, None
    if unit is not None:
        if unit not in UNITS:
            raise ValueError(f"condition {text!r}: unknown unit {unit!r}; known: {', '.join(UNITS)}")
        factor, base = UNITS[unit]
    if codec is not None:
        units = _signal_units(codec)
        if signal not in units:
            raise ValueError(f"condition {text!r}: {signal=} is not a signal of the DBC; known: {sorted(units)}")
        dbc_unit = units[signal]
        if base is not None and dbc_unit and base != dbc_unit:
            raise ValueError(f"condition {text!r}: unit {unit!r} is not a unit of {signal} (DBC unit {dbc_unit!r})")
    return SignalCondition(signal=signal, op=op, threshold=value * factor, text=text.strip())  # type: ignore[arg-type]


def _signal_units(codec: FrameCodec) -> dict[str, str]:
    out: dict[str, str] = {}
    for lay in codec.layouts.values():
        for s in lay.value_names:
            out.setdefault(s, lay.units.get(s, ""))
    return out


@dataclass(frozen=True, slots=True)
class TriggerConfig:
    """What a triggered recording keeps.

    Attributes
    ----------
    start : SignalCondition or str, optional
        Opens a window (a string is parsed with :func:`parse_condition`).  None: the recording
        is open from the first frame (with ``stop``), or waits for manual triggers.
    stop : SignalCondition or str, optional
        Closes the window ``post_s`` after it fires.  None: a window closes ``post_s`` after
        its (last) start.
    pre_s : float
        Pre-trigger time kept before a start [s] (frame time).
    post_s : float
        Post-trigger time kept after a stop (or a start without stop condition) [s].
    max_windows : int, optional
        Done after this many windows (1 = single shot); None: re-arm for ever.
    max_buffer_frames : int
        Capacity of the pre-trigger ring buffer [frames]; older frames beyond it are given up
        and counted (``buffer_overflow``).
    """

    start: SignalCondition | str | None = None
    stop: SignalCondition | str | None = None
    pre_s: float = 1.0
    post_s: float = 1.0
    max_windows: int | None = None
    max_buffer_frames: int = 1_000_000

    def __post_init__(self) -> None:
        """Check the pre/post-trigger times, the window count and the buffer size."""
        for name in ("pre_s", "post_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r} must be a finite number >= 0 [s]")
        if self.max_windows is not None and self.max_windows < 1:
            raise ValueError(f"max_windows={self.max_windows!r} must be >= 1 or None")
        if self.max_buffer_frames < 1:
            raise ValueError(f"max_buffer_frames={self.max_buffer_frames!r} must be >= 1")

    def resolved(self, codec: FrameCodec | None = None) -> TriggerConfig:
        """A copy with the string conditions parsed (and checked against ``codec``)."""

        def res(c: SignalCondition | str | None) -> SignalCondition | None:
            if c is None or isinstance(c, SignalCondition):
                if c is not None and codec is not None and c.signal not in _signal_units(codec):
                    raise ValueError(f"trigger condition {c.describe()!r}: {c.signal!r} is not a signal of the DBC")
                return c
            return parse_condition(c, codec)

        return TriggerConfig(
            start=res(self.start),
            stop=res(self.stop),
            pre_s=self.pre_s,
            post_s=self.post_s,
            max_windows=self.max_windows,
            max_buffer_frames=self.max_buffer_frames,
        )

    def to_metadata(self) -> dict[str, str]:
        """The ``trigger`` metadata record (all values strings)."""

        def txt(c: SignalCondition | str | None) -> str:
            return "" if c is None else c if isinstance(c, str) else c.describe()

        doc = {
            "start": txt(self.start),
            "stop": txt(self.stop),
            "pre_s": repr(float(self.pre_s)),
            "post_s": repr(float(self.post_s)),
            "max_windows": "" if self.max_windows is None else str(self.max_windows),
            "max_buffer_frames": str(self.max_buffer_frames),
        }
        for name in ("start", "stop"):
            c = getattr(self, name)
            if isinstance(c, SignalCondition):
                doc[f"{name}_signal"] = c.signal
                doc[f"{name}_op"] = c.op
                doc[f"{name}_threshold"] = repr(c.threshold)
        return doc


@dataclass(slots=True)
class _Window:
    index: int
    start_s: float
    trigger_s: float
    reason: str
    stop_s: float | None = None
    end_s: float | None = None
    frames: int = 0
    last_s: float | None = None
    retriggers: int = 0
    closed_by: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "start_s": self.start_s,
            "trigger_s": self.trigger_s,
            "reason": self.reason,
            "stop_s": self.stop_s,
            "end_s": self.end_s,
            "frames": self.frames,
            "last_frame_s": self.last_s,
            "retriggers": self.retriggers,
            "closed_by": self.closed_by,
        }


_ARMED: Final = "armed"
_ACTIVE: Final = "active"  # open until the stop condition fires
_POST: Final = "post"  # open until post_end
_DONE: Final = "done"


@dataclass(slots=True)
class _CondState:
    cond: SignalCondition
    arb_id: int
    last: bool | None = None
    value: float = math.nan


@dataclass(slots=True)
class _Counters:
    frames_seen: int = 0
    frames_written: int = 0
    frames_discarded: int = 0
    buffer_overflow: int = 0
    decode_errors: int = 0
    starts: int = 0
    stops: int = 0
    manual: int = 0
    windows: list[_Window] = field(default_factory=list)


class TriggeredRecorder(can.Listener):
    """A listener that passes only the trigger windows of the bus on to a recording writer.

    Parameters
    ----------
    writer : McapCanWriter or any listener with ``on_message_received`` / ``on_message_sent``
        Receives the frames of the windows; ``add_event`` / ``add_metadata`` /
        ``begin_segment`` / ``extend_received`` / ``extend_sent`` are used when it has them.
    config : TriggerConfig
    codec : FrameCodec
        Decodes the condition signals (only frames carrying them are decoded).

    Notes
    -----
    Runs in the receive thread: per frame a lock, a ring-buffer append and, for frames that
    carry a condition signal, one precompiled decode.  Opening a window hands the ring buffer
    to the writer's queue in one call.  :meth:`trigger` may be called from any thread.
    """

    def __init__(self, writer: Any, config: TriggerConfig, codec: FrameCodec) -> None:
        self.writer = writer
        self.config = config.resolved(codec)
        self.codec = codec
        self._pre_s = float(self.config.pre_s)
        self._post_s = float(self.config.post_s)
        self._lock = threading.Lock()
        self._ring: collections.deque[tuple[can.Message, bool]] = collections.deque()
        self._ring_max = int(self.config.max_buffer_frames)
        self._post_end = math.inf
        self._window: _Window | None = None
        self._c = _Counters()
        self._conds: dict[int, list[_CondState]] = {}
        self._start: _CondState | None = None
        self._stop: _CondState | None = None
        for role in ("start", "stop"):
            cond = getattr(self.config, role)
            if cond is None:
                continue
            arb_id = self._id_of(cond.signal)
            st = _CondState(cond, arb_id)
            self._conds.setdefault(arb_id, []).append(st)
            setattr(self, f"_{role}", st)
        # re-arm after a window unless this is a stop-only trigger (open from the first frame)
        self._rearm = self.config.start is not None or self.config.stop is None
        self._state: str = _ARMED if self._rearm else _ACTIVE
        self._closed = False
        self._call("add_metadata", "trigger", self.config.to_metadata())

    def _id_of(self, signal: str) -> int:
        for arb_id, lay in self.codec.layouts.items():
            if signal in lay.value_names:
                return arb_id
        raise ValueError(f"{signal=} is not a signal of the DBC")

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        fn = getattr(self.writer, name, None)
        if callable(fn):
            return fn(*args, **kwargs)
        return None

    # -- state ----------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """``"armed"``, ``"active"``, ``"post"`` or ``"done"``."""
        return self._state

    @property
    def recording(self) -> bool:
        """True while a window is open (frames go to the writer)."""
        return self._state in (_ACTIVE, _POST)

    @property
    def stats(self) -> dict[str, Any]:
        """Counters and the windows so far (JSON-friendly)."""
        c = self._c
        return {
            "state": self._state,
            "frames_seen": c.frames_seen,
            "frames_written": c.frames_written,
            "frames_discarded": c.frames_discarded,
            "buffered": len(self._ring),
            "buffer_overflow": c.buffer_overflow,
            "decode_errors": c.decode_errors,
            "starts": c.starts,
            "stops": c.stops,
            "manual_triggers": c.manual,
            "windows": [w.to_dict() for w in c.windows],
        }

    # -- listener ---------------------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        """A received frame: through the conditions, into the ring buffer or the writer."""
        self._feed(msg, False)

    def on_message_sent(self, msg: can.Message) -> None:
        """A frame hisrig sent (direction tx): as received ones."""
        self._feed(msg, True)

    def on_error(self, exc: Exception) -> None:
        """Passed on to the writer."""
        self._call("on_error", exc)

    def _feed(self, msg: can.Message, tx: bool) -> None:
        with self._lock:
            c = self._c
            c.frames_seen += 1
            if self._closed:
                c.frames_discarded += 1
                return
            t = msg.timestamp
            conds = self._conds.get(msg.arbitration_id)
            if conds is not None and not msg.is_error_frame and not msg.is_remote_frame:
                self._evaluate(msg, conds)
            state = self._state
            if state == _POST and t > self._post_end:
                self._close_window(self._post_end, "post_trigger_elapsed")
                state = self._state
            if state == _ARMED:
                ring = self._ring
                ring.append((msg, tx))
                limit = t - self._pre_s
                while ring and ring[0][0].timestamp < limit:
                    ring.popleft()
                    c.frames_discarded += 1
                if len(ring) > self._ring_max:
                    ring.popleft()
                    c.buffer_overflow += 1
                    c.frames_discarded += 1
            elif state == _DONE:
                c.frames_discarded += 1
            else:
                self._write(msg, tx)

    def _write(self, msg: can.Message, tx: bool) -> None:
        if tx:
            self.writer.on_message_sent(msg)
        else:
            self.writer.on_message_received(msg)
        self._c.frames_written += 1
        w = self._window
        if w is None:  # a stop-only trigger records from the first frame
            w = self._open_initial_window(msg.timestamp)
        w.frames += 1
        w.last_s = msg.timestamp

    def _evaluate(self, msg: can.Message, conds: list[_CondState]) -> None:
        try:
            values = self.codec.decode_signals(msg)
        except FrameDecodeError:
            self._c.decode_errors += 1
            return
        if values is None:
            return
        t = msg.timestamp
        for st in conds:
            v = values.get(st.cond.signal)
            if v is None:
                continue
            v = float(v)
            if math.isnan(v):
                continue
            now = st.cond.holds(v)
            fired = now and (st.last is False or (st.last is None and not st.cond.edge_only))
            st.last = now
            st.value = v
            if not fired:
                continue
            if st is self._start:
                self._on_start(t, st.cond.describe(), value=v, signal=st.cond.signal)
            elif st is self._stop:
                self._on_stop(t, st.cond.describe(), value=v, signal=st.cond.signal)

    # -- transitions (lock held) -------------------------------------------------------------------
    def _on_start(self, t: float, reason: str, **data: Any) -> None:
        state = self._state
        if state in (_DONE, _ACTIVE):
            return
        c = self._c
        c.starts += 1
        if state == _POST:  # re-trigger: the window goes on
            assert self._window is not None
            self._window.retriggers += 1
            self._window.stop_s = None
            self._call(
                "add_event", "trigger_start", t, reason=reason, window=self._window.index, retrigger=True, **data
            )
            if self._stop is not None:
                self._state = _ACTIVE
                self._post_end = math.inf
            else:
                self._post_end = t + self._post_s
            return
        ring = self._ring
        limit = t - self._pre_s  # the ring was trimmed for the previous frame's time: trim for t
        while ring and ring[0][0].timestamp < limit:
            ring.popleft()
            self._c.frames_discarded += 1
        start_s = ring[0][0].timestamp if ring else t
        start_s = min(start_s, t)
        w = _Window(index=len(c.windows), start_s=start_s, trigger_s=t, reason=reason)
        c.windows.append(w)
        self._window = w
        self._call("begin_segment", start_s)
        self._call(
            "add_event",
            "trigger_start",
            t,
            reason=reason,
            window=w.index,
            window_start_s=start_s,
            pre_trigger_s=self._pre_s,
            buffered_frames=len(ring),
            **data,
        )
        self._flush_ring()
        if self._stop is not None:
            self._state = _ACTIVE
            self._post_end = math.inf
        else:
            self._state = _POST
            self._post_end = t + self._post_s

    def _on_stop(self, t: float, reason: str, **data: Any) -> None:
        if self._state != _ACTIVE:
            return
        self._c.stops += 1
        w = self._window if self._window is not None else self._open_initial_window(t)
        w.stop_s = t
        self._post_end = t + self._post_s
        self._state = _POST
        self._call("add_event", "trigger_stop", t, reason=reason, window=w.index, post_end_s=self._post_end, **data)

    def _open_initial_window(self, t: float) -> _Window:
        c = self._c
        w = _Window(index=len(c.windows), start_s=t, trigger_s=t, reason="recording start")
        c.windows.append(w)
        self._window = w
        return w

    def _flush_ring(self) -> None:
        ring = self._ring
        if not ring:
            return
        rx = [m for m, tx in ring if not tx]
        txs = [m for m, tx in ring if tx]
        ring.clear()
        for msgs, bulk, single in (
            (rx, "extend_received", "on_message_received"),
            (txs, "extend_sent", "on_message_sent"),
        ):
            if not msgs:
                continue
            fn = getattr(self.writer, bulk, None)
            if callable(fn):
                fn(msgs)
            else:
                one = getattr(self.writer, single)
                for m in msgs:
                    one(m)
        n = len(rx) + len(txs)
        self._c.frames_written += n
        if self._window is not None:
            self._window.frames += n
            self._window.last_s = max(m.timestamp for m in (rx[-1:] + txs[-1:]))

    def _close_window(self, end_s: float, closed_by: str) -> None:
        w = self._window
        if w is not None:
            w.end_s = end_s
            w.closed_by = closed_by
            self._call(
                "add_event",
                "trigger_window",
                end_s,
                window=w.index,
                start_s=w.start_s,
                end_s=end_s,
                frames=w.frames,
                closed_by=closed_by,
            )
        self._window = None
        self._post_end = math.inf
        done = self.config.max_windows is not None and len(self._c.windows) >= self.config.max_windows
        self._state = _DONE if done or not self._rearm else _ARMED

    # -- API ----------------------------------------------------------------------------------
    def trigger(self, timestamp_s: float | None = None, *, reason: str = "manual", **data: Any) -> bool:
        """A manual start at ``timestamp_s`` [s] (default: the newest frame's time).

        Returns True when it opened or extended a window (False when done or already open
        until a stop condition).
        """
        with self._lock:
            if self._closed:
                return False
            t = timestamp_s
            if t is None:
                t = self._latest_time()
            before = (self._state, self._post_end, self._c.starts)
            self._c.manual += 1
            self._on_start(float(t), reason, **data)
            return (self._state, self._post_end, self._c.starts) != before

    def _latest_time(self) -> float:
        if self._ring:
            return float(self._ring[-1][0].timestamp)
        w = self._window
        if w is not None:
            return w.last_s if w.last_s is not None else w.trigger_s
        return 0.0

    def close(self, end_s: float | None = None) -> dict[str, Any]:
        """End of the recording: close an open window, write ``trigger.summary``; returns :attr:`stats`."""
        with self._lock:
            if not self._closed:
                self._closed = True
                w = self._window
                if self._state in (_ACTIVE, _POST) and w is not None:
                    last = w.last_s if w.last_s is not None else w.trigger_s
                    self._close_window(end_s if end_s is not None else last, "recording_stopped")
                self._c.frames_discarded += len(self._ring)
                self._ring.clear()
                self._state = _DONE
                stats = self.stats
                summary = {k: json.dumps(v) for k, v in stats.items()}
                self._call("add_metadata", "trigger.summary", summary)
        return self.stats
