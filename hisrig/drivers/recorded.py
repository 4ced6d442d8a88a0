"""Replay of recordings: :class:`RecordedBus` (interface ``hisrig_replay``) and :func:`replay_to_bus`.

:class:`RecordedBus` is ``can.Bus(interface="hisrig_replay")``; :func:`replay_to_bus` is what
``hisrig replay`` runs.

Pacing anchors the recording's first timestamp to ``time.perf_counter()`` once and schedules every
frame at ``t0 + (t - t_first) / speed``, so timing does not drift over long replays (the jitter of
a single frame is the OS scheduler's).  ``speed=0`` replays as fast as possible.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from hisrig.errors import DriverInitializationError


def _check_window(start_s: float, end_s: float | None) -> None:
    if not (math.isfinite(start_s) and start_s >= 0):
        raise ValueError(f"{start_s=}: must be a finite number >= 0 [s]")
    if end_s is not None and not (math.isfinite(end_s) and end_s > start_s):
        raise ValueError(f"{end_s=}: must be a finite number > {start_s=} [s]")


def _window(path: Path, *, rx_only: bool, start_s: float, end_s: float | None) -> Iterator[can.Message]:
    """The frames of one pass, ``start_s <= t - t_first <= end_s`` (seconds from the first frame)."""
    from hisrig.io.convert import iter_messages

    first: float | None = None
    for m in iter_messages(path):
        if first is None:
            first = m.timestamp
        rel = m.timestamp - first
        if rel < start_s or (end_s is not None and rel > end_s):
            continue
        if rx_only and not m.is_rx:
            continue
        yield m


def _recorded_messages(
    path: Path, *, rx_only: bool, loops: int | None, start_s: float = 0.0, end_s: float | None = None
) -> Iterator[can.Message]:
    k = 0
    while loops is None or k < loops:
        n = 0
        for m in _window(path, rx_only=rx_only, start_s=start_s, end_s=end_s):
            n += 1
            yield m
        if n == 0:
            return
        k += 1


class RecordedBus(can.BusABC):
    """A python-can bus that receives the frames of a recording (MCAP or any python-can log).

    Parameters
    ----------
    channel : path
        The recording.
    speed : float
        Replay speed factor (1 = original timing); 0 = as fast as possible.
    loop : bool
        Start again at the end (timestamps keep increasing across loops).
    preserve_timestamps : bool
        Keep the recorded timestamps (default) or stamp frames with ``time.time()`` on receipt.
    rx_only : bool
        Skip frames the recorder had sent itself (tx).
    start_s, end_s : float
        Seek: replay only the frames from ``start_s`` to ``end_s`` [s] after the recording's
        first frame (every loop replays the same window).
    """

    def __init__(
        self,
        channel: Any = None,
        *,
        speed: float = 1.0,
        loop: bool = False,
        preserve_timestamps: bool = True,
        rx_only: bool = False,
        start_s: float = 0.0,
        end_s: float | None = None,
        can_filters: Any = None,
        **kwargs: Any,
    ) -> None:
        if channel is None:
            raise DriverInitializationError("hisrig_replay: channel must be the recording's path")
        path = Path(os.fspath(channel))
        if not path.exists():
            raise DriverInitializationError(f"hisrig_replay: recording {str(path)!r} does not exist")
        if speed < 0:
            raise ValueError(f"{speed=}: must be >= 0")
        _check_window(float(start_s), None if end_s is None else float(end_s))
        self.path = path
        self.speed = float(speed)
        self.preserve_timestamps = preserve_timestamps
        self.channel_info = f"hisrig replay of {path.name}"
        self._it = _recorded_messages(
            path,
            rx_only=rx_only,
            loops=None if loop else 1,
            start_s=float(start_s),
            end_s=None if end_s is None else float(end_s),
        )
        self._pending: can.Message | None = None
        self._t_wall0: float | None = None
        self._t_rec0: float | None = None
        self._loop_offset = 0.0
        self._last_ts = 0.0
        self._first_ts: float | None = None
        self.exhausted = False
        self.sent: list[can.Message] = []
        super().__init__(channel=str(path), can_filters=can_filters, **kwargs)

    def _next(self) -> can.Message | None:
        if self._pending is None and not self.exhausted:
            m = next(self._it, None)
            if m is None:
                self.exhausted = True
                return None
            if self._first_ts is None:
                self._first_ts = m.timestamp
            if m.timestamp + self._loop_offset < self._last_ts and m.timestamp == self._first_ts:
                # a new loop: continue the time line
                self._loop_offset = self._last_ts - m.timestamp + 1e-3
            m.timestamp += self._loop_offset
            self._pending = m
        return self._pending

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        m = self._next()
        if m is None:
            time.sleep(0.1 if timeout is None else max(0.0, min(timeout, 0.1)))
            return None, False
        if self.speed > 0:
            now = time.perf_counter()
            if self._t_wall0 is None or self._t_rec0 is None:
                self._t_wall0, self._t_rec0 = now, m.timestamp
            due = self._t_wall0 + (m.timestamp - self._t_rec0) / self.speed
            wait = due - now
            if timeout is not None and wait > timeout:
                time.sleep(max(timeout, 0.0))
                return None, False
            if wait > 0:
                time.sleep(wait)
        self._pending = None
        self._last_ts = m.timestamp
        if not self.preserve_timestamps:
            m.timestamp = time.time()
        return m, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Frames sent to a replay bus are kept in :attr:`sent` (nothing else listens)."""
        self.sent.append(msg)

    def shutdown(self) -> None:
        """Stop the replay."""
        self.exhausted = True
        super().shutdown()


def replay_to_bus(
    path: str | os.PathLike[str],
    bus: can.BusABC,
    *,
    speed: float = 1.0,
    rx_only: bool = False,
    loops: int = 1,
    start_s: float = 0.0,
    end_s: float | None = None,
    listener: can.Listener | None = None,
) -> dict[str, Any]:
    """Send the frames of a recording onto ``bus`` with their original timing / ``speed``.

    Parameters
    ----------
    path : path
        The recording (MCAP or any python-can log).
    bus : can.BusABC
        The bus to send on (not shut down here).
    speed : float
        Replay rate: 1 = recorded timing, 10 = ten times faster, 0 = as fast as possible.
    rx_only : bool
        Send only the frames the recorder received (leave out what it sent).
    loops : int
        Play the window this many times, on one time line: loop ``k`` is scheduled ``k``
        window lengths plus one mean frame interval later, all against one ``perf_counter``
        anchor (no drift across loops).
    start_s, end_s : float
        Window to play [s after the first frame]; ``end_s=None`` plays to the end.
    listener : can.Listener, optional
        Given every frame the bus accepted (``on_message_received``), right after its send; it
        must not wait (a :class:`~hisrig.drivers.live_view.LiveView` queues or drops).

    Returns
    -------
    dict
        ``sent``, ``skipped`` (error frames, which cannot be sent), ``failed`` (frames the bus
        refused), ``wall_s``, ``recorded_s`` and ``late_max_s`` (the latest a frame went out
        after its due time [s]).
    """
    if speed < 0:
        raise ValueError(f"{speed=}: must be >= 0")
    if loops < 1:
        raise ValueError(f"{loops=}: must be >= 1")
    _check_window(float(start_s), None if end_s is None else float(end_s))

    sent = skipped = failed = 0
    t_start = time.perf_counter()
    first = last = None
    t_wall0: float | None = None
    t_rec0: float | None = None
    offset = 0.0  # recorded time added per loop
    late_max = 0.0
    for _ in range(loops):
        n_loop = 0
        loop_first = loop_last = None
        for m in _window(Path(path), rx_only=False, start_s=float(start_s), end_s=end_s):
            if m.is_error_frame or (rx_only and not m.is_rx):
                skipped += 1
                continue
            t_rec = m.timestamp + offset
            if speed > 0:
                now = time.perf_counter()
                if t_wall0 is None or t_rec0 is None:
                    t_wall0, t_rec0 = now, t_rec
                due = t_wall0 + (t_rec - t_rec0) / speed
                wait = due - now
                if wait > 1e-4:
                    time.sleep(wait)
                late_max = max(late_max, time.perf_counter() - due)
            loop_first = m.timestamp if loop_first is None else loop_first
            loop_last = m.timestamp
            n_loop += 1
            first = m.timestamp if first is None else first
            last = m.timestamp
            try:
                bus.send(m)
                sent += 1
                if listener is not None:
                    listener.on_message_received(m)
            except can.CanOperationError:
                failed += 1
        if n_loop == 0 or loop_first is None or loop_last is None:
            break
        span = loop_last - loop_first
        offset += span + (span / (n_loop - 1) if n_loop > 1 else 1e-3)
    return {
        "sent": sent,
        "skipped": skipped,
        "failed": failed,
        "wall_s": time.perf_counter() - t_start,
        "recorded_s": (last - first) if first is not None and last is not None else 0.0,
        "late_max_s": late_max,
    }
