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

One pump thread reads the bus and fans frames out to every client in raw mode through a bounded
queue per client (a client that cannot keep up loses frames, counted in
:attr:`SocketcandServer.stats`); each client has a reader thread that forwards its ``send``
commands to the bus.

The server binds loopback only: any other address raises ``ValueError`` unless
``allow_remote=True``.
"""

from __future__ import annotations

import ipaddress
import logging
import queue
import socket
import threading
import time
from collections.abc import Callable
from typing import Any, Self

import can

__all__ = ["SocketcandServer", "format_frame", "parse_send"]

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


_RAW = object()
"""Queue marker: the ``rawmode`` reply has been queued; stream frames after it."""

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


def _check_loopback(host: str) -> None:
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise ValueError(f"{host=}: cannot resolve: {err}") from err
    for info in infos:
        if not ipaddress.ip_address(info[4][0]).is_loopback:
            raise ValueError(
                f"{host=} is not a loopback address: the simulated rig serves 127.0.0.1 only "
                "(pass allow_remote=True / --allow-remote to override deliberately)"
            )


class _Client:
    def __init__(self, sock: socket.socket, addr: Any, queue_size: int) -> None:
        self.sock = sock
        self.addr = addr
        self.queue: queue.Queue[str | object | None] = queue.Queue(maxsize=queue_size)
        self.raw = threading.Event()
        self.closed = threading.Event()
        self.dropped = 0

    def close(self) -> None:
        if not self.closed.is_set():
            self.closed.set()
            try:
                self.queue.put_nowait(None)
            except queue.Full:
                pass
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
        The bus to serve; for :class:`~hisrig.drivers.simbus.SimulatedRigBus` use a paced one
        (``realtime=True`` or a speed factor).
    host : str
        Address to bind; loopback only unless ``allow_remote``.
    port : int
        TCP port; 0 picks a free one (see :attr:`port`).
    channel : str
        The channel name clients must ``open``.
    allow_remote : bool
        Permit a non-loopback bind address.
    client_queue_size : int
        Frames buffered per client before frames are dropped for it.
    stream_delay_s : float
        Pause between the ``rawmode`` reply and the first frame (see the module docstring).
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
    ) -> None:
        if not allow_remote:
            _check_loopback(host)
        if not 0 <= port <= 65535:
            raise ValueError(f"{port=}: must lie in 0..65535")
        self._bus = bus
        self._channel = channel
        self._queue_size = client_queue_size
        self._stream_delay = stream_delay_s
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.listen(8)
        self._sock.settimeout(0.2)
        self.host, self.port = self._sock.getsockname()[:2]
        self._clients: list[_Client] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._stopped = False
        self._threads: list[threading.Thread] = []
        self.stats: dict[str, int] = {"clients": 0, "frames_out": 0, "frames_in": 0, "dropped": 0,
                                      "bad_commands": 0}  # fmt: skip
        self.on_error: Callable[[BaseException], None] | None = None
        self.error: BaseException | None = None  # why the pump stopped, if it failed

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> Self:
        """Start the accept and pump threads; returns self.

        Idempotent: ``with server.start():`` must not start a second pump (two pumps reading one
        bus would interleave its frames out of order).
        """
        if self._threads:
            return self
        for target, name in ((self._accept_loop, "accept"), (self._pump_loop, "pump")):
            t = threading.Thread(target=target, name=f"socketcand-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        """Close every client and the listening socket, and join the threads (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.close()
        self._sock.close()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)

    def __enter__(self) -> Self:
        """Start serving (:meth:`start`)."""
        return self.start()

    def __exit__(self, *exc: object) -> None:
        """Stop serving and close every client (:meth:`stop`)."""
        self.stop()

    def serve_forever(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Block until ``stop`` is set, ``duration_s`` passed, or the pump failed."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set():
            if stop is not None and stop.is_set():
                break
            if end is not None and time.monotonic() >= end:
                break
            time.sleep(0.05)

    # -- threads --------------------------------------------------------------------------
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, addr = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, addr, self._queue_size)
            with self._lock:
                self._clients.append(client)
                self.stats["clients"] += 1
            for target, name in ((self._client_reader, "reader"), (self._client_writer, "writer")):
                t = threading.Thread(target=target, args=(client,), name=f"socketcand-{name}", daemon=True)
                t.start()
                self._threads.append(t)

    def _pump_loop(self) -> None:
        bus = self._bus
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except Exception as err:  # noqa: BLE001 - the bus died: stop serving, and say why
                if self._stop.is_set():
                    break
                log.error("socketcand pump: %s", err)
                self.error = err
                if self.on_error:
                    self.on_error(err)
                self._stop.set()
                break
            if msg is None:
                continue
            line = format_frame(msg)
            with self._lock:
                clients = [c for c in self._clients if c.raw.is_set() and not c.closed.is_set()]
            for c in clients:
                try:
                    c.queue.put_nowait(line)
                except queue.Full:
                    c.dropped += 1
                    self.stats["dropped"] += 1

    def _client_writer(self, client: _Client) -> None:
        offset = 0  # bytes sent since raw mode began (for the slot alignment)
        while not client.closed.is_set():
            try:
                item = client.queue.get(timeout=0.2)
            except queue.Empty:
                continue
            if item is None:
                break
            lines = [item]
            while len(lines) < 512 and lines[-1] is not _RAW:
                try:
                    nxt = client.queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    client.closed.set()
                    break
                lines.append(nxt)
            start_raw = lines[-1] is _RAW
            if start_raw:
                lines.pop()
            text = [x for x in lines if isinstance(x, str)]
            if client.raw.is_set():
                payload, offset = _pack_slots(text, offset)
            else:
                payload = "".join(text).encode("ascii")
            try:
                if payload:
                    client.sock.sendall(payload)
            except OSError:
                break
            self.stats["frames_out"] += sum(1 for x in text if x.startswith("< frame"))
            if start_raw:  # the rawmode reply is out on its own: stream after a pause
                time.sleep(self._stream_delay)
                offset = 0
                client.raw.set()
        self._drop_client(client)

    def _reply(self, client: _Client, text: str) -> None:
        try:
            client.queue.put(text, timeout=1.0)
        except queue.Full:
            client.dropped += 1

    def _client_reader(self, client: _Client) -> None:
        self._reply(client, "< hi >")
        buffer = ""
        opened = False
        try:
            while not client.closed.is_set() and not self._stop.is_set():
                try:
                    chunk = client.sock.recv(4096)
                except OSError:
                    break
                if not chunk:
                    break
                buffer += chunk.decode("ascii", errors="replace")
                while True:
                    start = buffer.find("<")
                    end = buffer.find(">", start + 1)
                    if start < 0:
                        buffer = ""
                        break
                    if end < 0:
                        buffer = buffer[start:]
                        if len(buffer) > 4096:
                            buffer = ""
                        break
                    body = buffer[start + 1 : end].strip()
                    buffer = buffer[end + 1 :]
                    opened = self._command(client, body, opened)
        finally:
            client.close()
            self._drop_client(client)

    def _command(self, client: _Client, body: str, opened: bool) -> bool:
        word = body.split(" ", 1)[0]
        if word == "open":
            channel = body[4:].strip()
            if channel != self._channel:
                self._reply(
                    client,
                    f"< error could not open bus {_safe(channel)!r} (serving {self._channel!r}) >",
                )
                return opened
            self._reply(client, "< ok >")
            return True
        if word == "echo":
            self._reply(client, "< echo >")
            return opened
        if not opened:
            self.stats["bad_commands"] += 1
            self._reply(client, "< error open a channel first >")
            return opened
        if word == "rawmode":
            self._reply(client, "< ok >")
            client.queue.put(_RAW)  # the writer switches to raw mode once the reply is sent
            return opened
        if word == "send":
            try:
                msg = parse_send(body)
                self._bus.send(msg)
                self.stats["frames_in"] += 1
            except (ValueError, can.CanError) as err:
                self.stats["bad_commands"] += 1
                self._reply(client, f"< error {_safe(str(err))} >")
            return opened
        self.stats["bad_commands"] += 1
        self._reply(client, f"< error unknown command '{word}' >")
        return opened

    def _drop_client(self, client: _Client) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
