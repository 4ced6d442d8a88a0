"""The live view: decoded signals, actuator state and test events served to Foxglove while recording.

:class:`LiveView` is a ``can.Listener`` (plus ``add_event``) that a
:class:`~hisrig.drivers.session.RecordingSession` (``taps=``), :func:`~hisrig.drivers.recorded.replay_to_bus`
(``listener=``) or a :class:`~hisrig.drivers.socketcand.SocketcandServer` (``tap=``) feeds, and a
Foxglove WebSocket server (foxglove-sdk, the ``[live]`` extra) on ``ws://HOST:PORT`` whose topics
are those of :class:`~hisrig.drivers.live_topics.LiveTopics`.

The receive path never waits on a viewer: a frame is appended to a bounded queue, or, when the
queue holds ``queue_size`` frames, refused and counted (``dropped_queue``; the recording is not
affected: the live view sees the frames after the writer has them).  A publisher thread takes
the frames in order, decodes those of the topics a viewer subscribes to (nothing is decoded for
no one) and logs them with the frame's time as the message's log time.  Events are queued
whatever the queue holds (they are few).  Past this process, the SDK keeps up to ``backlog``
messages per viewer and drops a slow viewer's oldest ones (not counted here).

:meth:`LiveView.close` publishes what the queue still holds, then one ``live_view_end`` event on
``/events`` with the counters (a viewer has everything once it has that event), and keeps
serving up to ``linger_s`` until no viewer is subscribed.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Iterable
from typing import Any, Self

import can

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.live_topics import LiveTopics
from hisrig.drivers.socketcand import check_loopback
from hisrig.errors import DriverInitializationError, FrameDecodeError
from hisrig.io.losses import LossAccount
from hisrig.io.rt_tuning import SwitchInterval
from hisrig.jsondoc import to_jsonable

__all__ = ["DEFAULT_PORT", "END_EVENT", "INSTALL_HINT", "LiveView", "WithEvents", "parse_address"]

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
"""Foxglove's default WebSocket port."""
END_EVENT = "live_view_end"
"""Name of the last event a live view publishes (its ``data``: :attr:`LiveView.stats`)."""
INSTALL_HINT = "the live view needs foxglove-sdk: pip install 'hisrig[live]' (or pip install foxglove-sdk)"

_POLL_S = 0.002  # how long the publisher waits for an empty queue to fill [s] (latency, not correctness)


def parse_address(text: str, *, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``(host, port)`` of ``[HOST:]PORT`` (``PORT`` alone: ``default_host``; ``[::1]:PORT`` for IPv6).

    Raises
    ------
    ValueError
        Not ``[HOST:]PORT`` with an integer port in 0..65535 (0: a free port).
    """
    host, sep, port_text = str(text).rpartition(":")
    if not sep:
        host = default_host
    host = host.strip("[]") or default_host
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"{text!r}: expected [HOST:]PORT with an integer port (0..65535)") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"{text!r}: the port must lie in 0..65535 (0: a free one)")
    return host, port


def _json(message: dict[str, Any]) -> str:
    """``message`` as JSON text; non-finite numbers as ``null`` (:func:`hisrig.jsondoc.to_jsonable`)."""
    try:
        return json.dumps(message, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return json.dumps(to_jsonable(message), separators=(",", ":"))


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError as err:
        raise DriverInitializationError(INSTALL_HINT) from err
    return foxglove


class _Subscriptions:
    """The server's subscription callbacks (foxglove ``ServerListener``): who reads which channel."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.by_client: dict[int, set[int]] = {}

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.cond:
            self.by_client.setdefault(int(client.id), set()).add(int(channel.id))
            self.cond.notify_all()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.cond:
            chans = self.by_client.get(int(client.id))
            if chans is not None:
                chans.discard(int(channel.id))
                if not chans:
                    del self.by_client[int(client.id)]
            self.cond.notify_all()

    def channels(self) -> set[int]:
        """Channel ids with at least one subscriber (call with ``cond`` held)."""
        return set().union(*self.by_client.values()) if self.by_client else set()


class LiveView(can.Listener):
    """Serve decoded frames and events over the Foxglove WebSocket protocol.

    Parameters
    ----------
    codec : FrameCodec
        The rig's codec (its DBC names the topics and decodes the frames).
    host : str
        Bind address; loopback only unless ``allow_remote``.
    port : int
        TCP port, 0 for a free one (:attr:`port` says which).
    allow_remote : bool
        Permit a non-loopback ``host`` (anyone who reaches it sees the rig's signals).
    queue_size : int
        Frames the queue to the publisher holds before frames are refused [frames].
    backlog : int, optional
        Messages the server buffers per viewer before it drops that viewer's oldest (default
        ``queue_size``).
    name : str
        Server name shown by Foxglove.
    gil_switch_interval_s : float or None
        While the live view runs, :func:`sys.setswitchinterval` at most this [s]
        (:class:`~hisrig.io.rt_tuning.SwitchInterval`, as the thread writer does): a receive
        thread that wakes while the publisher holds the GIL gets it after this long, not after
        the interpreter's 5 ms.  None leaves the interval alone.

    Raises
    ------
    DriverInitializationError
        foxglove-sdk is not installed (the message says how to install it).
    ValueError
        A non-loopback host without ``allow_remote``, a bad port or queue size, or an address
        the server cannot listen on.
    """

    def __init__(
        self,
        codec: FrameCodec,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        allow_remote: bool = False,
        queue_size: int = 65536,
        backlog: int | None = None,
        name: str = "hisrig",
        gil_switch_interval_s: float | None = 2e-4,
    ) -> None:
        foxglove = _foxglove()
        if not allow_remote:
            check_loopback(host, serves="the live view serves", override="--live-allow-remote / allow_remote=True")
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"{port=}: must lie in 0..65535 (0: a free one)")
        if int(queue_size) < 1:
            raise ValueError(f"{queue_size=}: must be >= 1 frame")
        self.topics = LiveTopics(codec)
        self._qmax = int(queue_size)
        self._q: collections.deque[Any] = collections.deque()
        self._dropped_rx = 0  # receive thread only
        self._dropped_tx = 0  # the thread that sends (the heartbeat), only
        self._taken = 0
        self._published: dict[str, int] = dict.fromkeys(self.topics.schemas, 0)
        self._unsubscribed = 0
        self._undecodable = 0
        self._unknown = 0
        self._events = 0
        self._subs = _Subscriptions()
        self._ctx = foxglove.Context()
        self._channels = {
            topic: foxglove.Channel(topic, schema=schema, context=self._ctx)
            for topic, schema in self.topics.schemas.items()
        }
        self._topic_by_id = {ch.id(): topic for topic, ch in self._channels.items()}
        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=int(port),
                context=self._ctx,
                server_listener=self._subs,
                message_backlog_size=int(backlog if backlog is not None else queue_size),
            )
        except Exception as err:  # the SDK raises RuntimeError / OSError kinds for a bind failure
            raise ValueError(f"cannot serve the live view on {host}:{port}: {err}") from err
        self.host = host
        self.port = int(self._server.port)
        self._closing = False
        self._closed = False
        self._pause = threading.Event()
        self._parked = threading.Event()
        self._resume = threading.Event()
        self._switch = SwitchInterval(gil_switch_interval_s) if gil_switch_interval_s is not None else None
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    # -- the receive path (never waits) ------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        """Queue a received frame, or count it in ``dropped_queue`` when the queue is full."""
        q = self._q
        if len(q) < self._qmax:
            q.append(msg)
        else:
            self._dropped_rx += 1

    def on_message_sent(self, msg: can.Message) -> None:
        """Queue a frame hisrig sent (the actuator command), or count it when the queue is full."""
        q = self._q
        if len(q) < self._qmax:
            q.append(msg)
        else:
            self._dropped_tx += 1

    def add_event(self, name: str, timestamp_s: float, **data: Any) -> None:
        """Queue an event ``name`` at ``timestamp_s`` [s] (bus clock) for ``/events``; never refused."""
        self._q.append((str(name), float(timestamp_s), data))

    # -- state ------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """``ws://HOST:PORT`` (what Foxglove's *Open connection → Foxglove WebSocket* takes)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: ``frames`` offered, ``dropped_queue`` (refused, queue full), ``dropped``
        (:meth:`LossAccount.dropped_of`), ``published`` per topic, ``unsubscribed`` (frames of
        topics nobody read, not decoded), ``undecodable``, ``unknown_ids``, ``events``."""
        dropped = self._dropped_rx + self._dropped_tx
        losses = {"dropped_queue": dropped}
        return {
            "url": self.url,
            "frames": self._taken + sum(not isinstance(i, tuple) for i in list(self._q)) + dropped,
            "dropped_queue": dropped,
            "dropped": LossAccount.dropped_of(losses),
            "published": dict(self._published),
            "unsubscribed": self._unsubscribed,
            "undecodable": self._undecodable,
            "unknown_ids": self._unknown,
            "events": self._events,
            "queue_size": self._qmax,
        }

    def subscribed_topics(self) -> set[str]:
        """Topics with at least one subscribed viewer now."""
        with self._subs.cond:
            return {self._topic_by_id[c] for c in self._subs.channels() if c in self._topic_by_id}

    def wait_for_subscribers(self, topics: Iterable[str] | None = None, timeout: float | None = None) -> bool:
        """Wait until every topic of ``topics`` (default: all) has a subscribed viewer; True when
        they have, False after ``timeout`` [s] (wall clock)."""
        want = set(self.topics.schemas if topics is None else topics)
        unknown = want - set(self._channels)
        if unknown:
            raise ValueError(f"not topics of the live view: {sorted(unknown)}")
        ids = {self._channels[t].id() for t in want}
        with self._subs.cond:
            return self._subs.cond.wait_for(lambda: ids <= self._subs.channels(), timeout)

    # -- test hooks ------------------------------------------------------------------------------
    def pause(self) -> None:
        """Stop publishing (frames queue up, then are refused); returns once the publisher is parked."""
        self._resume.clear()
        self._parked.clear()
        self._pause.set()
        while not self._parked.wait(1.0):
            if not self._thread.is_alive():
                return

    def resume(self) -> None:
        """Publish again after :meth:`pause`."""
        self._pause.clear()
        self._resume.set()

    # -- the publisher -------------------------------------------------------------------------
    def _run(self) -> None:
        q = self._q
        while True:
            if self._pause.is_set():
                self._parked.set()
                self._resume.wait()
                continue
            if not q:
                if self._closing:
                    return
                time.sleep(_POLL_S)
                continue
            item = q.popleft()
            try:
                if isinstance(item, tuple):
                    self._publish_event(*item)
                else:
                    self._publish_frame(item)
            except Exception:  # a viewer problem must never end the publisher
                log.exception("live view: publishing failed")

    def _publish_frame(self, msg: can.Message) -> None:
        self._taken += 1
        self._last_t = msg.timestamp
        topic = self.topics.topic_of(msg.arbitration_id)
        if topic is None:
            self._unknown += 1
            return
        ch = self._channels[topic]
        if not ch.has_sinks():
            self._unsubscribed += 1
            return
        try:
            out = self.topics.frame(msg)
        except FrameDecodeError:
            self._undecodable += 1
            return
        if out is None:
            self._undecodable += 1
            return
        _, t_ns, message = out
        ch.log(_json(message), log_time=t_ns)
        self._published[topic] += 1

    def _publish_event(self, name: str, t_s: float, data: dict[str, Any]) -> None:
        self._events += 1
        topic, t_ns, message = self.topics.event(name, t_s, data)
        self._channels[topic].log(_json(message), log_time=t_ns)
        self._published[topic] += 1

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self, linger_s: float = 0.0, *, timestamp_s: float | None = None) -> dict[str, Any]:
        """Publish what is queued and the ``live_view_end`` event, serve up to ``linger_s`` [s]
        more until no viewer is subscribed, stop the server; returns :attr:`stats` (idempotent).

        ``timestamp_s`` is the end event's time [s] (default: the last frame's).
        """
        if self._closed:
            return self._final
        self.resume()
        self._closing = True
        self._thread.join()
        stats = self.stats
        t = timestamp_s if timestamp_s is not None else self._last_t
        self._publish_event(END_EVENT, t, stats)
        stats = self.stats
        try:
            if linger_s > 0:
                with self._subs.cond:
                    self._subs.cond.wait_for(lambda: not self._subs.by_client, linger_s)
        finally:
            self._server.stop()
            if self._switch is not None:
                self._switch.release()
            self._closed = True
            self._final = stats
        return stats

    _final: dict[str, Any]
    _last_t = 0.0  # the newest published frame's time [s]

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop(self) -> None:
        """``can.Listener.stop``: :meth:`close` without lingering."""
        self.close()


class WithEvents(can.Listener):
    """Forwards frames to ``view`` and, before each, the ``events`` (a recording's ``/events``:
    ``name``, ``timestamp_s``, ``data``) due by the frame's time: a replay's live view shows its
    test steps where they happened (once, on the first loop)."""

    def __init__(self, view: LiveView, events: Iterable[dict[str, Any]]) -> None:
        self.view = view
        self._events = sorted(events, key=lambda e: float(e.get("timestamp_s", 0.0)))
        self._next = 0

    def on_message_received(self, msg: can.Message) -> None:
        events, i = self._events, self._next
        while i < len(events) and float(events[i].get("timestamp_s", 0.0)) <= msg.timestamp:
            e = events[i]
            self.view.add_event(str(e.get("name", "")), float(e.get("timestamp_s", 0.0)), **dict(e.get("data") or {}))
            i += 1
        self._next = i
        self.view.on_message_received(msg)

    def flush(self) -> None:
        """Queue the events after the last frame (at the end of the replay)."""
        for e in self._events[self._next :]:
            self.view.add_event(str(e.get("name", "")), float(e.get("timestamp_s", 0.0)), **dict(e.get("data") or {}))
        self._next = len(self._events)
