"""The one-line live summary of ``hisrig record`` on the wall clock (a real adapter).

:func:`summary_line` turns two snapshots of a session's counters
(:class:`~hisrig.drivers.session.LiveCounts`) into the line: elapsed and total seconds, frames
received per second, bus load, losses by the loss rule, and the actuator's state when a
commander runs.  :class:`LiveSummary` is the session's progress callback that shows it, about
twice a second, in place of the bar (:class:`~hisrig.cli._progress.Progress`: on a terminal
only); it reads the counters in the thread that waits for the recording, never in the receive
thread.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from hisrig.cli._progress import Progress

if TYPE_CHECKING:
    from hisrig.drivers.session import LiveCounts

__all__ = ["SUMMARY_FORMAT", "LiveSummary", "summary_line"]

SUMMARY_FORMAT = "{desc}  {elapsed}/{total} s | {rate} frames/s | load {load} % | lost {lost}"
"""The summary line (``| actuator STATE (servo STATE), fault FAULT`` follows with a commander)."""


def summary_line(
    desc: str,
    counts: LiveCounts,
    previous: LiveCounts,
    *,
    elapsed_s: float,
    total_s: float,
    interval_s: float,
    bitrate: float,
) -> str:
    """The live summary line.

    Parameters
    ----------
    desc : str
        What is recorded (``"record sine"``).
    counts, previous : LiveCounts
        The session's counters now and ``interval_s`` earlier.
    elapsed_s, total_s : float
        Time recorded and to record [s].
    interval_s : float
        Time between the two snapshots [s]; the rates are over it ("-" when it is not > 0).
    bitrate : float
        Nominal bit rate of the bus [bit/s].

    Returns
    -------
    str
        One line, no newline.
    """
    if interval_s > 0 and math.isfinite(interval_s):
        rate = f"{(counts.frames_rx - previous.frames_rx) / interval_s:.0f}"
        load = f"{100.0 * (counts.bus_bits - previous.bus_bits) / (bitrate * interval_s):.1f}"
    else:
        rate = load = "-"
    lost = f"{counts.dropped}"
    if counts.error_frames:
        lost += f" ({counts.error_frames} error frames)"
    line = SUMMARY_FORMAT.format(desc=desc, elapsed=f"{min(elapsed_s, total_s):.1f}", total=f"{total_s:.1f}",
                                 rate=rate, load=load, lost=lost)
    if counts.actuator is not None:
        servo = f" (servo {counts.servo})" if counts.servo is not None else ""
        line += f" | actuator {counts.actuator}{servo}, fault {counts.fault or 'none'}"
    return line


class LiveSummary:
    """The progress callback ``(elapsed_s, total_s)`` that shows :func:`summary_line`.

    Parameters
    ----------
    read : callable
        Returns the session's counters (:meth:`~hisrig.drivers.session.RecordingSession.live_counts`).
    progress : Progress
        Where the line goes (made with ``bar_format="{desc}"``); without a bar nothing is read
        or shown.
    desc : str
        Label at the start of the line.
    bitrate : float
        Nominal bit rate of the bus [bit/s].
    every_s : float
        Least wall time between two lines [s]; the last report (elapsed = total) always shows.
    clock : callable
        Wall clock [s].
    """

    def __init__(
        self,
        read: Callable[[], LiveCounts],
        progress: Progress,
        *,
        desc: str,
        bitrate: float,
        every_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._read = read
        self._progress = progress
        self._desc = desc
        self._bitrate = bitrate
        self._every_s = every_s
        self._clock = clock
        self._prev: tuple[float, LiveCounts] | None = None
        self.lines = 0
        """Lines shown so far."""

    def __call__(self, elapsed: float, total: float) -> None:
        """Report ``elapsed`` of ``total`` seconds."""
        if not self._progress.bar:
            return
        now = self._clock()
        if self._prev is not None and elapsed < total and now - self._prev[0] < self._every_s:
            return
        counts = self._read()
        if self._prev is None:
            self._prev = (now, counts)
            if elapsed < total:
                return  # the first snapshot: rates need a second one
        t0, before = self._prev
        self._progress.status(summary_line(self._desc, counts, before, elapsed_s=elapsed, total_s=total,
                                           interval_s=now - t0, bitrate=self._bitrate))
        self.lines += 1
        self._prev = (now, counts)

    def close(self) -> None:
        """Close the line."""
        self._progress.close()

