"""Loss accounting of CAN frames: one rule for the recorder, the reader and live views.

:class:`LossAccount` counts, over frame records (:data:`~hisrig.io.frames.FRAME_DTYPE`) fed in
the order they arrived (a recording's file order):

* ``error_frames``: frames flagged as error frames;
* against a DBC: ``unknown_ids`` (data frames whose id the DBC does not define, kept raw) and
  ``wrong_dlc`` (payload length differs from the DBC's), per frame id;
* ``alive_counter_missed`` / ``alive_counter_repeats`` / ``alive_counter_gaps`` per frame id,
  from the 8-bit ``alive_counter`` of every stream (id, extended, bus channel, direction);
* what the caller reports: ``dropped_queue`` (receive-queue overflows), ``invalid_frames``
  (messages that could not be converted), ``bus_state_changes``.

The alive-counter rule: a counter that advances by ``1 + n`` (modulo 256) from the previous
frame of its stream means ``n`` frames lost (one gap); an unchanged counter is a repeat.  Frames
are compared in arrival order, never re-sorted by timestamp: the timestamps of sent frames may
step back (a transmit stamp taken before the send of an earlier frame completed), and sorting
would count each such step as about 254 lost frames.  No gap is counted across a segment start
(:meth:`LossAccount.begin_segment`: a triggered recording leaves frames out on purpose).
Losses of a multiple of 256 frames are undetectable by construction.

``dropped`` is the total of frames known to be missing: ``dropped_queue`` plus every
``alive_counter_missed``.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping
from typing import Any, Final

import numpy as np

from hisrig.io.dbc import ALIVE_COUNTER, DbcLayout, SignalLayout, extract_raw
from hisrig.io.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FrameArray

__all__ = ["ALIVE_MODULO", "LOSS_KEYS", "LossAccount", "id_label"]

ALIVE_MODULO: Final = 256
"""The alive counter wraps at this value (8 bits)."""

LOSS_KEYS: Final = (
    "dropped_queue",
    "alive_counter_missed",
    "alive_counter_repeats",
    "alive_counter_gaps",
    "error_frames",
    "bus_state_changes",
    "unknown_ids",
    "wrong_dlc",
    "invalid_frames",
)
"""Keys of :meth:`LossAccount.to_dict` besides ``frames`` and ``dropped``."""


def id_label(frame_id: int, extended: bool) -> str:
    """``0x050`` for a standard id, ``0x18FF0001`` for an extended one."""
    return f"0x{frame_id:X}" if extended else f"0x{frame_id:03X}"


def _add(d: dict[str, int], key: str, n: int) -> None:
    if n:
        d[key] = d.get(key, 0) + n


class LossAccount:
    """Counters of lost and suspicious frames, continued across :meth:`update` calls.

    Parameters
    ----------
    dbc : DbcLayout, optional
        The CAN database (without one only error frames and the caller's counts are kept).
    segments : iterable of int
        Segment starts [ns] known in advance (a reader: the ``segment_start`` events).
    """

    def __init__(self, dbc: DbcLayout | None, *, segments: Iterable[int] = ()) -> None:
        self.dbc = dbc
        self._segments: list[int] = sorted(int(s) for s in segments)
        self.frames = 0
        self.error_frames = 0
        self.dropped_queue = 0
        self.invalid_frames = 0
        self.bus_state_changes = 0
        self.unknown: dict[str, int] = {}
        self.wrong_dlc: dict[str, int] = {}
        self.missed: dict[str, int] = {}
        self.repeats: dict[str, int] = {}
        self.gaps: dict[str, int] = {}
        # per stream (id key, channel * 2 + direction): (last counter, its segment index)
        self._last: dict[tuple[int, int], tuple[int, int]] = {}
        self._alive: dict[int, SignalLayout | None] = {}

    # -- feeding ------------------------------------------------------------------------
    def begin_segment(self, t_ns: int) -> None:
        """Frames from ``t_ns`` [ns] on follow a gap on purpose: no alive gap is counted across it."""
        bisect.insort(self._segments, int(t_ns))

    def add(self, *, dropped_queue: int = 0, invalid_frames: int = 0, bus_state_changes: int = 0) -> None:
        """Count what the caller saw: queue overflows, unconvertible messages, bus-state changes."""
        if min(dropped_queue, invalid_frames, bus_state_changes) < 0:
            raise ValueError(f"{dropped_queue=}, {invalid_frames=}, {bus_state_changes=}: must be >= 0")
        self.dropped_queue += int(dropped_queue)
        self.invalid_frames += int(invalid_frames)
        self.bus_state_changes += int(bus_state_changes)

    def _alive_signal(self, key: int) -> SignalLayout | None:
        try:
            return self._alive[key]
        except KeyError:
            pass
        assert self.dbc is not None
        m = self.dbc.messages.get((key & 0xFFFFFFFF, bool(key >> 32)))
        sig = None
        if m is not None:
            try:
                sig = m.signal(ALIVE_COUNTER)
            except KeyError:
                sig = None
        self._alive[key] = sig
        return sig

    def update(self, frames: FrameArray) -> Iterable[tuple[int, Any]]:
        """Account for the next frames (in arrival order).

        Returns
        -------
        list of (key, rows)
            The DBC-known data frames grouped by id key (``id | extended << 32``), rows in
            arrival order: for callers that decode the same groups (signal previews).
        """
        out: list[tuple[int, Any]] = []
        n = len(frames)
        if n == 0:
            return out
        self.frames += n
        flags = frames["flags"]
        err = (flags & FLAG_ERROR) != 0
        n_err = int(np.count_nonzero(err))
        self.error_frames += n_err
        if self.dbc is None:
            return out
        good = ~err & ((flags & FLAG_REMOTE) == 0)
        rows_all = np.flatnonzero(good) if n_err or not good.all() else None
        keys = frames["arbitration_id"].astype(np.int64) | (((flags & FLAG_EXTENDED) != 0).astype(np.int64) << 32)
        if rows_all is not None:
            keys = keys[rows_all]
        o = np.argsort(keys, kind="stable")  # stable: arrival order within each id
        keys_sorted = keys[o]
        order = rows_all[o] if rows_all is not None else o
        bounds = np.flatnonzero(np.diff(keys_sorted)) + 1
        starts = [0, *bounds.tolist()]
        ends = [*bounds.tolist(), len(keys_sorted)]
        length = frames["length"]
        t = frames["timestamp_ns"]
        for lo, hi in zip(starts, ends, strict=True):
            if hi <= lo:
                continue
            k = int(keys_sorted[lo])
            fid, is_ext = k & 0xFFFFFFFF, bool(k >> 32)
            msg = self.dbc.messages.get((fid, is_ext))
            label = id_label(fid, is_ext)
            if msg is None:
                _add(self.unknown, label, hi - lo)
                continue
            rows = order[lo:hi]
            out.append((k, rows))
            lens = length[rows]
            _add(self.wrong_dlc, label, int(np.count_nonzero(lens != msg.length)))
            sig = self._alive_signal(k)
            if sig is None:
                continue
            usable = rows[lens >= sig.bytes_needed]
            if len(usable) == 0:
                continue
            counter = extract_raw(frames["data"][usable, : max(8, sig.bytes_needed)], sig).astype(np.int64)
            code = frames["channel"][usable].astype(np.int64) * 2 + frames["direction"][usable]
            seg = (
                np.searchsorted(np.asarray(self._segments, dtype=np.int64), t[usable], side="right")
                if self._segments
                else np.zeros(len(usable), dtype=np.int64)
            )
            codes = [int(code[0])] if code.min() == code.max() else np.unique(code).tolist()
            for c in codes:
                sel = code == c if len(codes) > 1 else slice(None)
                self._count_alive(label, (k, c), counter[sel], seg[sel])
        return out

    def _count_alive(self, label: str, stream: tuple[int, int], counter: Any, seg: Any) -> None:
        prev = self._last.get(stream)
        if prev is not None:
            counter = np.concatenate(([prev[0]], counter))
            seg = np.concatenate(([prev[1]], seg))
        self._last[stream] = (int(counter[-1]), int(seg[-1]))
        step = np.diff(counter) % ALIVE_MODULO
        if self._segments:
            step = step[seg[1:] == seg[:-1]]
        jumps = step[step > 1]
        _add(self.missed, label, int(np.sum(jumps - 1)))
        _add(self.gaps, label, len(jumps))
        _add(self.repeats, label, int(np.count_nonzero(step == 0)))

    # -- results ------------------------------------------------------------------------
    @property
    def dropped(self) -> int:
        """Frames known to be missing: queue overflows plus alive-counter gaps."""
        return self.dropped_queue + sum(self.missed.values())

    def to_dict(self) -> dict[str, Any]:
        """``frames``, ``dropped`` and every key of :data:`LOSS_KEYS` (JSON-friendly)."""
        return {
            "frames": self.frames,
            "dropped": self.dropped,
            "dropped_queue": self.dropped_queue,
            "alive_counter_missed": dict(self.missed),
            "alive_counter_repeats": dict(self.repeats),
            "alive_counter_gaps": dict(self.gaps),
            "error_frames": self.error_frames,
            "bus_state_changes": self.bus_state_changes,
            "unknown_ids": dict(self.unknown),
            "wrong_dlc": dict(self.wrong_dlc),
            "invalid_frames": self.invalid_frames,
        }

    def merged(self, upstream: Mapping[str, Any]) -> dict[str, Any]:
        """:meth:`to_dict` with the counts another party kept added (``dropped_queue``,
        ``invalid_frames``, ``bus_state_changes``: a receive path's queue, a file's loss record)."""
        out = self.to_dict()
        for k in ("dropped_queue", "invalid_frames", "bus_state_changes"):
            out[k] += int(upstream.get(k, 0) or 0)
        out["dropped"] = self.dropped_of(out)
        return out

    @staticmethod
    def dropped_of(losses: Mapping[str, Any]) -> int:
        """``dropped`` of a loss mapping (:meth:`to_dict`, or a file's loss record)."""
        missed = losses.get("alive_counter_missed") or {}
        return int(losses.get("dropped_queue", 0) or 0) + sum(int(v) for v in missed.values())
