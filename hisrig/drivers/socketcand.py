"""A socketcand server (raw mode) for a python-can bus on loopback: cross-process tests, no AF_CAN.

The protocol is the subset that python-can's client ``can.interfaces.socketcand`` speaks
(ASCII, one command per ``< ... >``):

=========================================  =================================================
server -> client on connect                ``< hi >``
client ``< open CHANNEL >``                ``< ok >`` (or ``< error ... >`` for another channel)
client ``< rawmode >``                     ``< ok >``; from then on every frame of the bus as
                                           ``< frame ID SECS.USECS DATA >`` (ID 3 hex digits for
                                           a standard id, 8 for an extended one; DATA hex, no
                                           spaces) and error frames as ``< error ID SECS.USECS >``
client ``< send ID DLC B0 B1 ... >``       the frame goes on the bus (bytes in hex)
client ``< echo >``                        ``< echo >``
=========================================  =================================================

python-can's client reads the replies to ``open`` and ``rawmode`` with one ``recv`` each and
compares them literally, so the server sends the ``rawmode`` reply on its own and waits
``stream_delay_s`` (20 ms) before it streams frames to that client.  In raw mode the lines are
padded into 64-byte slots aligned to the client's 1024-byte reads (:data:`SLOT`).

One thread serves everything (an event loop on ``select``): it reads the clients' commands and
forwards their ``send`` frames to the bus, reads the bus and writes every frame it has ready to
each client in raw mode in one batch, without blocking (a client that cannot keep up has a
bounded backlog and then loses frames, counted in :attr:`SocketcandServer.stats`).  One thread
means no hand-over between threads per frame and one place that decides the order of commands
and frames.  With ``pace`` the server also paces a virtual-time simulated rig to the wall clock.

The server binds loopback only: any other address raises ``ValueError`` unless
``allow_remote=True``.
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from typing import Any, Self

import can

__all__ = ["SocketcandServer", "check_loopback", "format_frame", "parse_send"]

log = logging.getLogger(__name__)


def format_frame(msg: can.Message) -> str:
    """The socketcand raw-mode line of one received frame."""
    ts = max(0.0, float(msg.timestamp))
    secs = int(ts)
    usecs = min(999_999, round((ts - secs) * 1e6))
    if msg.is_error_frame:
        return f"< error {msg.arbitration_id & 0x1FFFFFFF:08X} {secs}.{usecs:06d} >"
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = bytes(msg.data).hex().upper()
    # python-can's parser splits on spaces and needs a (possibly empty) third field
    return f"< frame {can_id} {secs}.{usecs:06d} {data} >"


def parse_send(body: str) -> can.Message:
    """A :class:`can.Message` from the inside of ``< send ID DLC B0 ... >``."""
    parts = body.split()
    if len(parts) < 3 or parts[0] != "send":
        raise ValueError(f"{body!r}: expected 'send ID DLC [BYTES...]'")
    id_text = parts[1]
    can_id = int(id_text, 16)
    extended = len(id_text) > 3 or can_id > 0x7FF
    dlc = int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:])
    if len(data) != dlc:
        raise ValueError(f"{body!r}: DLC {dlc} but {len(data)} data bytes")
    return can.Message(
        arbitration_id=can_id,
        is_extended_id=extended,
        data=data,
        dlc=dlc,
        is_fd=dlc > 8,
        is_rx=False,
    )


SLOT = 64
"""Raw-mode lines are padded with spaces to multiples of this many bytes, and no line straddles a
multiple of :data:`RECV_CHUNK`: python-can's client reads 1024 bytes at a time and logs a warning
for every message cut in two, so aligned slots keep its log quiet.  Spaces inside ``< ... >``
before the ``>`` and between messages are ignored by its parser."""
RECV_CHUNK = 1024


def _pack_slots(lines: list[str], offset: int) -> tuple[bytes, int]:
    """Pad ``lines`` into aligned slots (see :data:`SLOT`); returns the bytes and the new offset."""
    out = []
    for line in lines:
        n = len(line)
        size = -(-n // SLOT) * SLOT
        room = RECV_CHUNK - offset % RECV_CHUNK
        if size > room:  # would straddle a chunk boundary: fill up to it first
            out.append(" " * room)
            offset += room
        out.append(line[:-1] + " " * (size - n) + ">" if size > n else line)
        offset += size
    return "".join(out).encode("ascii"), offset


def _safe(text: str) -> str:
    return text.replace("<", "(").replace(">", ")")


def check_loopback(
    host: str,
    *,
    serves: str = "the simulated rig serves",
    override: str = "allow_remote=True / --allow-remote",
) -> None:
    """Refuse a bind address ``host`` that is not a loopback address.

    Raises
    ------
    ValueError
        ``host`` does not resolve, or resolves to a non-loopback address (the message says that
        ``serves`` 127.0.0.1 only and names the ``override``).
    """
    try:
        infos = socket.getaddrinfo(host, None, 0, socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise ValueError(f"{host=}: cannot resolve: {err}") from err
    for info in infos:
        if not ipaddress.ip_address(info[4][0]).is_loopback:
            raise ValueError(
                f"{host=} is not a loopback address: {serves} 127.0.0.1 only "
                f"(pass {override} to override deliberately)"
            )


class _Client:
    """One connection: its non-blocking socket, the command text read so far, the bytes not yet
    written, and where it stands in the handshake."""

    def __init__(self, sock: socket.socket, addr: Any, capacity_bytes: int) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.addr = addr
        self.capacity = capacity_bytes
        self.inbuf = ""
        self.out = bytearray()
        self.opened = False
        self.raw_at: float | None = None  # perf_counter time from which frames stream
        self.raw = False
        self.offset = 0  # bytes sent since raw mode began (for the slot alignment)
        self.closed = False
        self.dropped = 0

    def write(self, data: bytes) -> None:
        """Send what the socket takes now; keep the rest for when it is writable again."""
        if self.out:
            self.out += data
            return
        try:
            n = self.sock.send(data)
        except BlockingIOError:
            n = 0
        if n < len(data):
            self.out += data[n:]

    def flush(self) -> None:
        n = self.sock.send(self.out)
        del self.out[:n]

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.sock.close()


class SocketcandServer:
    """Serve a bus over the socketcand protocol on loopback.

    Parameters
    ----------
    bus : can.BusABC
        The bus to serve.  A bus on the wall clock (a real adapter, python-can's ``virtual``, a
        paced :class:`~hisrig.drivers.simbus.SimulatedRigBus`) is relayed as it delivers; a
        virtual-time simulated rig (``realtime=False``) needs ``pace``.
    host : str
        Address to bind; loopback only unless ``allow_remote``.
    port : int
        TCP port; 0 picks a free one (see :attr:`port`).
    channel : str
        The channel name clients must ``open``.
    allow_remote : bool
        Permit a non-loopback bind address.
    client_queue_size : int
        Frames buffered per client (as :data:`SLOT`-byte lines) before frames are dropped for it.
    stream_delay_s : float
        Pause between the ``rawmode`` reply and the first frame (see the module docstring).
    pace : float, optional
        Serve a virtual-time bus (whose ``recv`` timeouts are simulated seconds) paced to the
        wall clock at this many simulated seconds per wall second: the server reads the bus
        until the next frame lies in the future, writes what it has read and waits until then
        (for that, or for a command).  The simulation then advances only while this server
        runs, so a stall of this process never looks like a silence of its clients.
    max_lag_s : float
        With ``pace``: when the server falls behind the wall clock by more than this [s] (this
        process was not scheduled), the simulation waits for it (a clock slip, counted in
        :attr:`stats` and logged) instead of racing through the backlog.  Keep it below the
        watchdog times of the simulated nodes: commands that arrived during the stall are
        applied after it, so the stall shows as a command gap up to this long.
    realtime_priority : int, optional
        Run the server thread at ``SCHED_FIFO`` priority ``realtime_priority`` (Linux, 1..99,
        needs CAP_SYS_NICE; a refusal is logged and it runs at normal priority): a simulated
        rig that keeps real time on a loaded host.
    send_retry_s : float
        A client's frame that the bus refuses with :class:`can.CanOperationError` (its transmit
        queue is full) is offered again, in order, for up to this long [s]; then it is refused
        (``stats["send_refused"]``).
    tap : can.Listener, optional
        Given every frame read from the bus (``on_message_received``) and every client frame the
        bus accepted (``on_message_sent``), on the server thread: it must not wait (a
        :class:`~hisrig.drivers.live_view.LiveView` queues or drops).
    """

    def __init__(
        self,
        bus: can.BusABC,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        channel: str = "rig0",
        allow_remote: bool = False,
        client_queue_size: int = 20_000,
        stream_delay_s: float = 0.02,
        pace: float | None = None,
        max_lag_s: float = 0.02,
        realtime_priority: int | None = None,
        send_retry_s: float = 0.05,
        tap: Any = None,
    ) -> None:
        if not allow_remote:
            check_loopback(host)
        if not 0 <= port <= 65535:
            raise ValueError(f"{port=}: must lie in 0..65535")
        if pace is not None and not (math.isfinite(pace) and pace > 0):
            raise ValueError(f"{pace=}: must be a speed factor > 0")
        if not max_lag_s > 0:
            raise ValueError(f"{max_lag_s=}: must be > 0 s (math.inf: never wait)")
        self._bus = bus
        self._channel = channel
        self._capacity = client_queue_size * SLOT
        self._stream_delay = stream_delay_s
        if realtime_priority is not None and not 1 <= realtime_priority <= 99:
            raise ValueError(f"{realtime_priority=} must lie in 1..99 (SCHED_FIFO) or be None")
        self._pace = pace
        self._max_lag = float(max_lag_s)
        self._realtime_priority = realtime_priority
        self._batch = 4096  # frames per write at most
        self._send_retry_s = float(send_retry_s)
        self._tap = tap
        self._pending: collections.deque[tuple[can.Message, _Client, float]] = collections.deque()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.listen(8)
        self._sock.setblocking(False)
        self.host, self.port = self._sock.getsockname()[:2]
        self._clients: dict[int, _Client] = {}  # by socket file descriptor
        self._stop = threading.Event()
        self._stopped = False
        self._thread: threading.Thread | None = None
        self.stats: dict[str, int] = {"clients": 0, "frames_out": 0, "frames_in": 0, "dropped": 0,
                                      "bad_commands": 0, "send_refused": 0, "stalls": 0, "slip_us": 0,
                                      "longest_stall_us": 0}  # fmt: skip
        self.on_error: Callable[[BaseException], None] | None = None
        self.error: BaseException | None = None  # why the server stopped, if the bus failed
        # pacing state (pace only)
        self._wall0 = 0.0
        self._t0: float | None = None  # timestamp of the first frame (simulated time at _wall0)
        self._t = 0.0  # simulated time read so far, relative to _t0 [s]
        self._held: tuple[can.Message | None, float] | None = None  # read, not yet due: (msg, due)

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> Self:
        """Start the server thread; returns self.

        Idempotent: ``with server.start():`` must not start a second one (two readers of one bus
        would interleave its frames out of order).
        """
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="socketcand", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Close every client and the listening socket, and join the thread (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        for c in list(self._clients.values()):
            c.close()
        self._clients.clear()
        self._sock.close()

    def __enter__(self) -> Self:
        """Start serving (:meth:`start`)."""
        return self.start()

    def __exit__(self, *exc: object) -> None:
        """Stop serving and close every client (:meth:`stop`)."""
        self.stop()

    def serve_forever(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Block until ``stop`` is set, ``duration_s`` passed, or the bus failed."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set():
            if stop is not None and stop.is_set():
                break
            if end is not None and time.monotonic() >= end:
                break
            time.sleep(0.05)

    # -- the event loop -------------------------------------------------------------------
    def _serve(self) -> None:
        if self._realtime_priority is not None:
            from hisrig.io.rt_tuning import set_realtime_priority

            set_realtime_priority(self._realtime_priority, "socketcand server thread")
        try:
            while not self._stop.is_set():
                lines, wait = self._read_bus()
                if self._pending:  # the bus moved on: frames it refused may fit now
                    self._send_pending()
                    if self._pending:
                        wait = min(wait, 0.0005)
                if lines:
                    self._fan_out(lines)
                self._poll_sockets(wait)
        except Exception as err:  # noqa: BLE001 - the bus died: stop serving, and say why
            if not self._stop.is_set():
                log.error("socketcand: %s", err)
                self.error = err
                if self.on_error:
                    self.on_error(err)
                self._stop.set()
        finally:
            if self.error is None:
                self._drain_clients()
            for c in list(self._clients.values()):
                c.close()

    def _drain_clients(self) -> None:
        """On stop: the commands the clients sent before it (still in the sockets' buffers) go to
        the bus, as far as it takes them now; a client that closed first lost none of its frames."""
        for c in list(self._clients.values()):
            try:
                while not c.closed and self._read_client(c):
                    pass
            except OSError:
                self._drop(c)
        if self._pending:
            try:
                self._send_pending()
            except can.CanError as err:  # the bus went away meanwhile
                log.warning("socketcand: %d frames not sent at stop: %s", len(self._pending), err)

    def _poll_sockets(self, wait: float) -> None:
        """Wait up to ``wait`` [s] for a connection, a command or a writable backlog; serve them."""
        clients = self._clients
        readable = [self._sock, *(c.sock for c in clients.values())]
        writable = [c.sock for c in clients.values() if c.out]
        try:
            r, w, _ = select.select(readable, writable, [], max(0.0, wait))
        except (OSError, ValueError):  # a socket closed under us (stop)
            if self._stop.is_set():
                return
            raise
        for sock in w:
            c = clients.get(sock.fileno())
            if c is not None:
                try:
                    c.flush()
                except OSError:
                    self._drop(c)
        for sock in r:
            if sock is self._sock:
                self._accept()
                continue
            c = clients.get(sock.fileno())
            if c is not None:
                self._read_client(c)

    def _accept(self) -> None:
        try:
            sock, addr = self._sock.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, addr, self._capacity)
        self._clients[sock.fileno()] = client
        self.stats["clients"] += 1
        client.write(b"< hi >")

    def _read_client(self, client: _Client) -> bool:
        """Serve the commands of one read from ``client``; False when nothing was there (or it closed)."""
        try:
            chunk = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(client)
            return False
        buffer = client.inbuf + chunk.decode("ascii", errors="replace")
        while True:
            start = buffer.find("<")
            if start < 0:
                buffer = ""
                break
            end = buffer.find(">", start + 1)
            if end < 0:
                buffer = buffer[start:]
                if len(buffer) > 4096:
                    buffer = ""
                break
            body = buffer[start + 1 : end].strip()
            buffer = buffer[end + 1 :]
            self._command(client, body)
        client.inbuf = buffer
        return True

    def _drop(self, client: _Client) -> None:
        if not client.closed:
            self._clients.pop(client.sock.fileno(), None)
            client.close()

    def _read_bus(self) -> tuple[list[str], float]:
        """Frames to write now, and how long [s] the loop may wait before reading the bus again."""
        if self._pace is None:
            return self._read_wall_bus()
        return self._read_paced_bus()

    def _read_wall_bus(self) -> tuple[list[str], float]:
        bus = self._bus
        msg = bus.recv(timeout=0.001 if self._clients else 0.02)
        if msg is None:
            return [], 0.0
        tap = self._tap
        # every frame the bus has ready goes out in one batch (the rig's DAQ sends its sensor
        # frames back to back)
        lines = [format_frame(msg)]
        if tap is not None:
            tap.on_message_received(msg)
        while len(lines) < self._batch:
            msg = bus.recv(timeout=0.0)
            if msg is None:
                break
            lines.append(format_frame(msg))
            if tap is not None:
                tap.on_message_received(msg)
        return lines, 0.0

    def _read_paced_bus(self) -> tuple[list[str], float]:
        bus = self._bus
        assert self._pace is not None
        speed = self._pace
        step = 0.01  # simulated seconds a read may advance a silent bus
        grain = 0.0005  # frames due this close [s] go out with the ones before (fewer wake-ups)
        lines: list[str] = []
        # catching up (after a stall), read a few milliseconds of frames at a time and look at
        # the sockets in between: commands that arrived meanwhile apply close to their time
        while len(lines) < 32:
            if self._held is None:
                msg = bus.recv(timeout=step)
                if msg is not None:
                    if self._t0 is None:  # the clock starts with the first frame (after any JIT)
                        self._t0 = msg.timestamp
                        self._wall0 = time.perf_counter()
                    self._t = max(self._t, msg.timestamp - self._t0)
                elif self._t0 is None:
                    continue
                else:
                    self._t += step
                self._held = (msg, self._wall0 + self._t / speed)
            msg, due = self._held
            now = time.perf_counter()
            lag = now - due
            if lag > self._max_lag:
                self._slip(lag)  # the frame is due now, max_lag late
            elif due > now + grain:  # the next frame lies in the future: write what is due, then wait
                return lines, due - now
            self._held = None
            if msg is not None:
                lines.append(format_frame(msg))
                if self._tap is not None:
                    self._tap.on_message_received(msg)
        return lines, 0.0

    def _slip(self, lag: float) -> None:
        """This process was not scheduled for ``lag`` [s]: the simulated rig waits (the clock slips)."""
        slip = lag - self._max_lag
        self._wall0 += slip
        if self._held is not None:
            self._held = (self._held[0], self._held[1] + slip)
        st = self.stats
        st["stalls"] += 1
        st["slip_us"] += round(slip * 1e6)
        st["longest_stall_us"] = max(st["longest_stall_us"], round(lag * 1e6))
        n = st["stalls"]
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning(
                "socketcand: this process was not scheduled for %.1f ms at simulated t=%.3f s (%d stalls "
                "so far): the simulated rig waited %.1f ms",
                lag * 1e3, self._t, n, slip * 1e3,
            )  # fmt: skip

    def _fan_out(self, lines: list[str]) -> None:
        now = time.perf_counter()
        for c in list(self._clients.values()):
            if not c.raw:
                if c.raw_at is None or now < c.raw_at:
                    continue
                c.raw = True  # the rawmode reply went out on its own: stream from here
                c.offset = 0
            room = c.capacity - len(c.out)
            batch = lines
            if room < len(lines) * SLOT:  # a client that cannot keep up loses the newest frames
                keep = max(0, room // SLOT)
                lost = len(lines) - keep
                c.dropped += lost
                self.stats["dropped"] += lost
                batch = lines[:keep]
                if not batch:
                    continue
            payload, c.offset = _pack_slots(batch, c.offset)
            try:
                c.write(payload)
            except OSError:
                self._drop(c)
                continue
            self.stats["frames_out"] += len(batch)

    def _send_pending(self) -> None:
        """Put the clients' frames on the bus in the order they came.  A bus whose transmit queue
        is full (after this process stalled, the frames read at once exceed it) gets them as it
        drains; a frame it still refuses after ``send_retry_s`` is refused (counted, logged)."""
        pending = self._pending
        while pending:
            msg, client, deadline = pending[0]
            try:
                self._bus.send(msg)
            except can.CanOperationError as err:
                if time.perf_counter() < deadline:
                    return  # try again when the bus has moved on
                pending.popleft()
                self._refuse(client, err)
                continue
            except can.CanError as err:
                pending.popleft()
                self._refuse(client, err)
                continue
            pending.popleft()
            self.stats["frames_in"] += 1
            if self._tap is not None:
                self._tap.on_message_sent(msg)

    def _refuse(self, client: _Client, err: Exception, counter: str = "send_refused") -> None:
        """A ``send`` not done: counted under ``counter``, and told to the client (logged in raw mode)."""
        self.stats[counter] += 1
        if client.raw_at is not None:
            # in raw mode ``< error ... >`` is an error frame: a text there breaks clients
            # (python-can's parses the id and fails); socketcand itself only logs it
            n = self.stats[counter]
            if n in (1, 10, 100, 1000) or n % 10_000 == 0:
                log.warning("socketcand: %s (%d so far): %s", counter.replace("_", " "), n, err)
        elif not client.closed:
            self._reply(client, f"< error {_safe(str(err))} >")

    def _reply(self, client: _Client, text: str) -> None:
        try:
            client.write(text.encode("ascii"))
        except OSError:
            self._drop(client)

    def _command(self, client: _Client, body: str) -> None:
        word = body.split(" ", 1)[0]
        if word == "open":
            channel = body[4:].strip()
            if channel != self._channel:
                self._reply(
                    client,
                    f"< error could not open bus {_safe(channel)!r} (serving {self._channel!r}) >",
                )
                return
            self._reply(client, "< ok >")
            client.opened = True
            return
        if word == "echo":
            self._reply(client, "< echo >")
            return
        if not client.opened:
            self.stats["bad_commands"] += 1
            self._reply(client, "< error open a channel first >")
            return
        if word == "rawmode":
            self._reply(client, "< ok >")
            if client.raw_at is None:
                client.raw_at = time.perf_counter() + self._stream_delay
            return
        if word == "send":
            try:
                msg = parse_send(body)
            except ValueError as err:
                self._refuse(client, err, "bad_commands")
                return
            self._pending.append((msg, client, time.perf_counter() + self._send_retry_s))
            self._send_pending()
            return
        self.stats["bad_commands"] += 1
        self._reply(client, f"< error unknown command '{word}' >")
