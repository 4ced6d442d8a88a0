"""The queueing front end of hisrig's MCAP writers: what a recording thread calls.

:class:`QueueingWriter` holds the receive queues (one of received frames, one of frames hisrig
sent), the rule that refuses a frame when they are full (counted in ``dropped_queue``, or
``dropped_after_stop`` once stopping: never waiting) and the user API that posts events,
bus-state changes, metadata and attachments to the back end.  The back ends are
:class:`~hisrig.io.mcap_writer.McapCanWriter` (a writer thread in this process) and
:class:`~hisrig.io.mcap_process.McapProcessWriter` (a child process): each defines the
per-frame calls (``on_message_received`` / ``on_message_sent``, kept in the back end: they are
the receive path's hot loop), what happens after a batch was queued (:meth:`_queued_many`) and
how a command reaches the writer (:meth:`_post`).
"""

from __future__ import annotations

import collections
import logging
import time
from abc import abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import can
from can.io.generic import MessageWriter

from hisrig.errors import RecordingError
from hisrig.jsondoc import to_jsonable

__all__ = ["QueueingWriter"]

log = logging.getLogger(__name__)


class QueueingWriter(MessageWriter):
    """Receive queues, their overflow rule and the user API of a python-can message writer.

    A subclass calls :meth:`_init_queues` in its constructor and defines :meth:`_post`.
    """

    _q: collections.deque[can.Message]
    _qtx: collections.deque[can.Message]
    _qmax: int
    _room: int
    _stopping: bool
    _dropped_queue: int
    _after_stop: int

    def _init_queues(self, queue_size: int) -> None:
        """Empty queues of ``queue_size`` frames [frames] at most, nothing refused yet."""
        self._qmax = int(queue_size)
        self._room = self._qmax  # what the receive path compares with: 0 once stopping or failed
        self._q = collections.deque()
        self._qtx = collections.deque()
        self._dropped_queue = 0  # refused: full queue (and the back end's own refusals)
        self._after_stop = 0  # offered after stop()
        self._stopping = False

    @property
    def refused(self) -> int:
        """Frames refused so far for lack of room (``dropped_queue`` of this side; a plain read
        of the counter, for a live display)."""
        return self._dropped_queue

    # ---------------------------------------------------------------- receive path
    def _refuse(self, n: int = 1) -> None:
        """Count ``n`` frames that found no room (after :meth:`stop`: as after-stop frames)."""
        if self._stopping:
            self._after_stop += n
        else:
            self._dropped_queue += n

    def extend_received(self, msgs: Sequence[can.Message]) -> None:
        """Queue many received frames at once (a trigger's pre-trigger buffer); never blocks.

        As many as fit are queued, in order; the rest are counted in ``dropped_queue``.
        """
        self._extend(self._q, msgs)

    def extend_sent(self, msgs: Sequence[can.Message]) -> None:
        """Queue many sent frames (direction tx) at once; never blocks (overflow counted)."""
        self._extend(self._qtx, msgs)

    def _extend(self, q: collections.deque[can.Message], msgs: Sequence[can.Message]) -> None:
        room = max(0, self._room - len(q))
        if len(msgs) <= room:
            q.extend(msgs)
        else:
            q.extend(msgs[:room])
            self._refuse(len(msgs) - room)
        self._queued_many()

    def _queued_many(self) -> None:
        """Called after :meth:`extend_received` / :meth:`extend_sent` queued a batch."""

    def on_error(self, exc: Exception) -> None:
        """A Notifier error: recorded as an event (the recording continues)."""
        if self._stopping:
            log.error("%s: bus error after stop(): %s", type(self).__name__, exc)
            return
        self.add_event("notifier_error", time.time(), error=f"{type(exc).__name__}: {exc}")

    # ---------------------------------------------------------------- user API
    def add_event(self, name: str, timestamp_s: float, **data: Any) -> None:
        """A test step or marker on ``/events`` at ``timestamp_s`` [s] (frame clock).

        ``data`` is stored as :func:`hisrig.jsondoc.to_jsonable` makes it (taken now).
        """
        self._command_after_stop_check()
        self._post("event", (str(name), float(timestamp_s), to_jsonable(data)))

    def add_bus_state(self, state: Any, timestamp_s: float) -> None:
        """A bus-state change (e.g. ``can.BusState.ERROR``): an event, counted in the losses."""
        self._command_after_stop_check()
        self._post("bus_state", (str(getattr(state, "name", state)), float(timestamp_s)))

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """A metadata record (written soon; repeated in rotated files)."""
        self._command_after_stop_check()
        self._post("metadata", (str(name), {str(k): str(v) for k, v in data.items()}))

    def add_attachment(self, name: str, data: bytes, media_type: str) -> None:
        """An attachment (written soon; repeated in rotated files)."""
        self._command_after_stop_check()
        self._post("attachment", (str(name), bytes(data), str(media_type)))

    def _command_after_stop_check(self) -> None:
        if self._stopping:
            raise RecordingError("the recording is stopped: events, metadata and attachments cannot be added")

    @abstractmethod
    def _post(self, kind: str, args: tuple[Any, ...]) -> None:
        """Hand the command ``(kind, args)`` to the back end, in order with the others."""
