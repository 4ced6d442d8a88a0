"""socketcand server: protocol framing, python-can's client in-process, and ``hisrig sim-server``."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import can
import cantools
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)

from hisrig.drivers.socketcand import RECV_CHUNK, SocketcandServer, _pack_slots, format_frame, parse_send
from hisrig.model.params import load_rig, resolve_dbc_path

pytestmark = pytest.mark.timeout(120)

DB = cantools.database.load_file(str(resolve_dbc_path(load_rig())))
CMD = DB.get_message_by_name("ACT_CMD")


def test_frame_lines_round_trip_through_python_can_parser() -> None:
    for msg in [
        can.Message(timestamp=12.3456789, arbitration_id=0x101, data=bytes(range(7)), is_extended_id=False),
        can.Message(timestamp=0.000001, arbitration_id=0x1ABCDEF0, data=b"\xff", is_extended_id=True),
        can.Message(timestamp=5.0, arbitration_id=0x7FF, data=b"", is_extended_id=False),
    ]:
        line = format_frame(msg)
        back = convert_ascii_message_to_can_message(line)
        assert back is not None
        assert back.arbitration_id == msg.arbitration_id
        assert back.is_extended_id == msg.is_extended_id
        assert bytes(back.data) == bytes(msg.data)
        assert back.timestamp == pytest.approx(msg.timestamp, abs=1e-6)
    assert format_frame(can.Message(timestamp=1.5, arbitration_id=0x101, data=b"\x01\xab", is_extended_id=False)) == (
        "< frame 101 1.500000 01AB >"
    )
    err = convert_ascii_message_to_can_message(format_frame(can.Message(timestamp=2.0, is_error_frame=True)))
    assert err is not None and err.is_error_frame


def test_send_lines_from_python_can_client_parse() -> None:
    for msg in [
        can.Message(arbitration_id=0x50, data=bytes([0, 1, 0x10, 0xFF, 0, 0, 0, 9]), is_extended_id=False),
        can.Message(arbitration_id=0x12345, data=b"\x07", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    ]:
        line = convert_can_message_to_ascii_message(msg)
        got = parse_send(line[1:-1].strip())
        assert (got.arbitration_id, got.is_extended_id, bytes(got.data)) == (
            msg.arbitration_id, msg.is_extended_id, bytes(msg.data),
        )  # fmt: skip
    with pytest.raises(ValueError, match="DLC"):
        parse_send("send 050 3 1 2")
    with pytest.raises(ValueError, match="expected"):
        parse_send("frame 050")


def test_refuses_non_loopback_bind() -> None:
    bus = can.Bus("x", interface="virtual")
    try:
        with pytest.raises(ValueError, match="loopback"):
            SocketcandServer(bus, "0.0.0.0", 0)
        with pytest.raises(ValueError, match="loopback"):
            SocketcandServer(bus, "8.8.8.8", 0)
    finally:
        bus.shutdown()


def _recv_until(bus: can.BusABC, pred: Any, timeout: float = 5.0) -> can.Message:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.2)
        if msg is not None and pred(msg):
            return msg
    raise AssertionError("expected frame did not arrive")


def _wait_for(pred: Any, timeout: float = 30.0) -> None:
    """Until ``pred()`` holds (a deadline only so a broken server fails the test instead of hanging)."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("the state was not reached")
        time.sleep(0.005)


def test_slots_align_to_the_clients_reads() -> None:
    lines = [
        format_frame(
            can.Message(timestamp=i * 1e-3, arbitration_id=0x100 + i % 5, data=bytes(i % 9), is_extended_id=i % 7 == 0)
        )
        for i in range(300)
    ] + [format_frame(can.Message(timestamp=1.0, arbitration_id=0x10, data=bytes(64), is_fd=True))]
    payload, offset = _pack_slots(lines, 40 * 64)
    assert offset == 40 * 64 + len(payload)
    text = payload.decode()
    parsed = []
    stream = " " * (40 * 64) + text
    for k in range(0, len(stream), RECV_CHUNK):  # each 1024-byte read ends on a message boundary
        chunk = stream[k : k + RECV_CHUNK]
        assert chunk.count("<") == chunk.count(">"), k
        for piece in chunk.split(">")[:-1]:
            msg = convert_ascii_message_to_can_message(piece.lstrip() + ">")
            assert msg is not None
            parsed.append(msg)
    assert [bytes(m.data) for m in parsed] == [bytes(convert_ascii_message_to_can_message(x).data) for x in lines]


def test_python_can_client_against_in_process_server(make_toy_bus: Any, caplog: pytest.LogCaptureFixture) -> None:
    rig = make_toy_bus(realtime=True)
    with SocketcandServer(rig, "127.0.0.1", 0, channel="rig0") as server:
        assert server.host == "127.0.0.1" and server.port > 0
        # the handshake, and a wrong channel refused (raw socket: python-can leaks its socket then)
        with socket.create_connection(("127.0.0.1", server.port), timeout=60) as raw:  # a loaded host
            assert raw.recv(64) == b"< hi >"
            raw.sendall(b"< open nope >")
            assert raw.recv(256).startswith(b"< error could not open bus")
            raw.sendall(b"< rawmode >")
            assert raw.recv(256).startswith(b"< error open a channel first")
            raw.sendall(b"< echo >")
            assert raw.recv(64) == b"< echo >"
        client = can.Bus(interface="socketcand", host="127.0.0.1", port=server.port, channel="rig0")
        try:
            first = _recv_until(client, lambda m: m.arbitration_id == 0x100)
            assert first.dlc == 7 and first.channel == "rig0"
            for i in range(25):
                data = CMD.encode({"actuator_setpoint": 0.002, "enable": 1, "alive_counter": i})
                client.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
                time.sleep(0.002)
            status = _recv_until(
                client,
                lambda m: m.arbitration_id == 0x60 and DB.decode_message(0x60, m.data)["actuator_state"] != "disabled",
            )
            assert DB.decode_message(0x60, status.data)["actuator_state"] in ("enabled", "fault")
            # the server reads the sends when it gets to them: wait for that state, not a time
            _wait_for(lambda: server.stats["frames_in"] >= 25)
        finally:
            client.shutdown()
    assert server.stats["frames_in"] == 25
    assert server.stats["frames_out"] > 0
    cut = [r for r in caplog.records if "incomplete message" in r.getMessage()]
    assert len(cut) <= 2, f"{len(cut)} messages cut by the client's reads"
    assert rig.servo.commands_accepted >= 1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_sim_server_cross_process() -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hisrig", "sim-server", "--host", "127.0.0.1", "--port", "0", "--seed", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("listening on 127.0.0.1:"), (line, proc.stderr.read() if proc.poll() is not None else "")  # type: ignore[union-attr]
        port = int(line.split(":")[1].split()[0])
        client = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="rig0")
        try:
            ids = set()
            end = time.monotonic() + 30.0  # generous: a loaded machine may compile the simulator first
            while len(ids) < 6 and time.monotonic() < end:
                msg = client.recv(timeout=0.5)
                if msg is not None:
                    ids.add(msg.arbitration_id)
            assert {0x100, 0x101, 0x102, 0x103, 0x104, 0x60} <= ids
            # ACT_CMD at ~500 Hz: ACT_STATUS follows (enabled, pad moving to the setpoint)
            sent = 0
            followed = None
            end = time.monotonic() + 30.0
            while followed is None and time.monotonic() < end:
                data = CMD.encode({"actuator_setpoint": 0.002, "enable": 1, "alive_counter": sent & 0xFF})
                client.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
                sent += 1
                deadline = time.monotonic() + 0.002
                while time.monotonic() < deadline:
                    msg = client.recv(timeout=0.001)
                    if msg is not None and msg.arbitration_id == 0x60:
                        st = DB.decode_message(0x60, msg.data)
                        if st["actuator_state"] == "enabled" and abs(st["actuator_position"] - 0.002) < 5e-4:
                            followed = st
            assert followed is not None, "ACT_STATUS never showed the pad following the setpoint"
        finally:
            client.shutdown()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, err
    stats = json.loads(err.strip().splitlines()[-1])
    assert sent - 2 <= stats["server"]["frames_in"] <= sent  # the last may be in flight at SIGTERM
    assert stats["bus"]["servo_state"] in ("enabled", "fault")


def test_sim_server_refuses_remote_host() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hisrig", "sim-server", "--host", "0.0.0.0", "--port", str(_free_port())],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 1
    assert "loopback" in out.stderr and out.stderr.startswith("error:")


def test_pump_failure_stops_the_server_with_the_reason() -> None:
    class Broken(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="broken")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            raise RuntimeError("simulator exploded")

    bus = Broken()
    try:
        with SocketcandServer(bus, "127.0.0.1", 0) as server:
            server.serve_forever(duration_s=5.0)
            assert isinstance(server.error, RuntimeError)
    finally:
        bus.shutdown()


def test_start_is_idempotent_so_one_pump_keeps_the_frame_order() -> None:
    """``with SocketcandServer(bus).start() as s`` used to start a second pump: frames out of order."""
    import can

    from hisrig.drivers.socketcand import SocketcandServer

    bus = can.Bus(interface="virtual", channel="idem-socketcand")
    try:
        server = SocketcandServer(bus, "127.0.0.1", 0)
        with server.start() as again:
            assert again is server
            thread = server._thread
            assert thread is not None and thread.is_alive()
            assert server.start() is server and server._thread is thread
            assert [t.name for t in threading.enumerate()].count("socketcand") == 1
    finally:
        bus.shutdown()


_CAUSES = ("heartbeat was late", "late by about", "the frames received lag the bus by", "statuses received are late")


@pytest.mark.timeout(600)  # three interpreters start and read a simulator's JIT cache: slow on a loaded host
def test_record_over_socketcand_completes_clean_or_ends_safe_naming_the_cause(tmp_path: Any) -> None:
    """Another process drives the rig: ``hisrig record -i socketcand`` against ``hisrig sim-server``.

    Either state is allowed, so a loaded machine cannot fail it: the sine test completes (then
    ``record`` and ``info`` count the same losses: none unless the host was starved), or the
    actuator goes safe and the error names which side was late.  Either way every frame of the recording, sent ones included,
    carries the bus channel, and the servo ends disabled.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    server = subprocess.Popen(
        [sys.executable, "-m", "hisrig", "sim-server", "--port", "0", "--seed", "3", "--duration", "120"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    out = tmp_path / "s.mcap"
    try:
        assert server.stdout is not None
        line = server.stdout.readline()
        assert line.startswith("listening on 127.0.0.1:"), line
        port = line.split(":")[1].split()[0]
        rec = subprocess.run(
            [sys.executable, "-m", "hisrig", "record", "-i", "socketcand", "-c", "rig0", "--bus-kwargs",
             "host=127.0.0.1", f"port={port}", "--test", "sine", "--amplitude", "0.002", "--frequency", "2",
             "--duration", "1", "--out", str(out), "--json", "--no-progress"],
            check=False, capture_output=True, text=True, timeout=400, env=env,
        )  # fmt: skip
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            _, err = server.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            raise
    stats = json.loads(err.strip().splitlines()[-1])
    assert stats["bus"]["servo_state"] in ("holding", "disabled"), stats["bus"]
    info = json.loads(
        subprocess.run(
            [sys.executable, "-m", "hisrig", "info", str(out), "--json"],
            check=True, capture_output=True, text=True, timeout=300, env=env,
        ).stdout
    )  # fmt: skip
    assert info["channels"] == ["rig0"]  # sent frames carry the channel too (was "rig0, None")
    if rec.returncode == 0:
        doc = json.loads(rec.stdout)
        assert doc["actuator"]["fault"] is None and doc["actuator"]["frames_sent"] > 0
        # A starved host may lose frames on the way (the simulated DAQ's transmit queue behind a
        # burst of late commands, the server's client backlog, the recorder's queue): then record
        # and info count the same loss by the one rule; an unloaded run loses nothing.
        assert doc["dropped"] == info["dropped"], (doc["dropped"], info["losses"], stats)
        if info["dropped"] == 0:
            assert info["losses"]["alive_counter_missed"] == {}, info["losses"]
    else:
        errors = [x for x in rec.stderr.splitlines() if x.startswith("error:")]
        assert len(errors) == 1 and "Traceback" not in rec.stderr, rec.stderr
        assert any(c in errors[0] for c in _CAUSES), errors[0]


class _FullQueueBus(can.BusABC):
    """Refuses sends (transmit queue full) while ``full`` is set; keeps the frames it took."""

    def __init__(self) -> None:
        super().__init__(channel="full")
        self.full = threading.Event()
        self.full.set()
        self.taken: list[int] = []
        self.refusals = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.full.is_set():
            self.refusals += 1
            raise can.CanOperationError("transmit queue full")
        self.taken.append(msg.data[0])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        time.sleep(min(timeout or 0.0, 0.001))
        return None, False


def _open_raw(port: int) -> socket.socket:
    raw = socket.create_connection(("127.0.0.1", port), timeout=10)
    assert raw.recv(64) == b"< hi >"
    raw.sendall(b"< open rig0 >")
    assert raw.recv(64) == b"< ok >"
    raw.sendall(b"< rawmode >")
    assert raw.recv(64) == b"< ok >"
    return raw


def test_frames_a_full_bus_refuses_wait_in_order_then_go_out() -> None:
    """A burst of sends (after a stall) larger than the bus's transmit queue is not lost."""
    bus = _FullQueueBus()
    try:
        server = SocketcandServer(bus, "127.0.0.1", 0, channel="rig0", send_retry_s=60.0)
        with server, _open_raw(server.port) as raw:
            raw.sendall(b"".join(f"< send 050 1 {k:x} >".encode() for k in range(5)))
            _wait_for(lambda: bus.refusals >= 2)  # the server read them and the bus refused
            assert server.stats["frames_in"] == 0
            bus.full.clear()
            _wait_for(lambda: server.stats["frames_in"] == 5)
        assert bus.taken == [0, 1, 2, 3, 4] and server.stats["send_refused"] == 0
    finally:
        bus.shutdown()


def test_a_frame_the_bus_keeps_refusing_is_counted_as_refused() -> None:
    bus = _FullQueueBus()
    try:
        server = SocketcandServer(bus, "127.0.0.1", 0, channel="rig0", send_retry_s=0.0)
        with server, _open_raw(server.port) as raw:
            raw.sendall(b"< send 050 1 7 >< send 050 1 8 >")
            _wait_for(lambda: server.stats["send_refused"] == 2)
        assert bus.taken == [] and server.stats["frames_in"] == 0 and server.stats["bad_commands"] == 0
    finally:
        bus.shutdown()


def test_sim_server_runs_the_rig_before_it_listens(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """"listening" comes after the simulated rig's first ticks (its compiled code loaded)."""
    from hisrig.cli import main as cli_main
    from hisrig.drivers.socketcand import SocketcandServer

    seen: list[float] = []
    start = SocketcandServer.start

    def start_after_warm_up(self: SocketcandServer) -> SocketcandServer:
        seen.append(self._bus.sim_time)  # type: ignore[attr-defined]
        return start(self)

    monkeypatch.setattr(SocketcandServer, "start", start_after_warm_up)
    assert cli_main(["sim-server", "--host", "127.0.0.1", "--port", "0", "--duration", "0"]) == 0
    assert capsys.readouterr().out.startswith("listening on 127.0.0.1:")
    assert len(seen) == 1 and seen[0] > 0.0, seen
