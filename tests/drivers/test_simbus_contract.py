"""Bus contract: the same checks on python-can's ``virtual`` interface and on ``hisrig_sim``."""

from __future__ import annotations

from typing import Any

import can
import pytest

BusPair = Any  # the fixture's type lives in conftest.py


def _first(bus: can.BusABC, timeout: float = 1.0) -> can.Message:
    msg = bus.recv(timeout=timeout)
    assert msg is not None, "no frame arrived"
    return msg


def test_recv_returns_far_frames(bus_pair: BusPair) -> None:
    bus_pair.emit(3)
    msgs = [_first(bus_pair.bus) for _ in range(3)]
    for msg in msgs:
        assert isinstance(msg, can.Message)
        assert msg.arbitration_id in bus_pair.far_ids
        assert msg.is_rx
        assert isinstance(msg.timestamp, float)
        assert not msg.is_error_frame
    stamps = [m.timestamp for m in msgs]
    assert stamps == sorted(stamps)


def test_send_reaches_far_node(bus_pair: BusPair) -> None:
    data = bytes([0, 0, 0, 0, 0, 0, 0, 1])
    bus_pair.bus.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
    got = bus_pair.far_received()
    assert (0x50, data) in got


def test_recv_timeout_returns_none(bus_pair: BusPair) -> None:
    bus_pair.bus.set_filters([{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])
    bus_pair.emit(2)
    assert bus_pair.bus.recv(timeout=0.05) is None
    assert bus_pair.bus.recv(timeout=0) is None


def test_filters_select_ids(bus_pair: BusPair) -> None:
    wanted = min(bus_pair.far_ids)
    bus_pair.bus.set_filters([{"can_id": wanted, "can_mask": 0x7FF}])
    bus_pair.emit(5)
    msgs = [_first(bus_pair.bus) for _ in range(3)]
    assert {m.arbitration_id for m in msgs} == {wanted}
    bus_pair.bus.set_filters(None)
    bus_pair.emit(1)
    assert _first(bus_pair.bus).arbitration_id in bus_pair.far_ids


def test_shutdown_is_idempotent_and_closes(bus_pair: BusPair) -> None:
    bus = bus_pair.open()
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=0x50, data=bytes(8), is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        bus.recv(timeout=0)


def test_context_manager(bus_pair: BusPair) -> None:
    with bus_pair.open() as bus:
        bus.send(can.Message(arbitration_id=0x7F0, data=b"\x01", is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        bus.recv(timeout=0)


def test_notifier_and_buffered_reader(bus_pair: BusPair) -> None:
    reader = can.BufferedReader()
    notifier = can.Notifier(bus_pair.bus, [reader], timeout=0.05)
    try:
        bus_pair.emit(3)
        msg = reader.get_message(timeout=2.0)
        assert msg is not None and msg.arbitration_id in bus_pair.far_ids
    finally:
        notifier.stop()
    assert notifier.exception is None


def test_logger_and_printer(bus_pair: BusPair, tmp_path: Any) -> None:
    path = tmp_path / "log.asc"
    text = tmp_path / "printed.txt"
    reader = can.BufferedReader()
    logger = can.Logger(path)
    printer = can.Printer(file=text)
    notifier = can.Notifier(bus_pair.bus, [logger, printer, reader], timeout=0.05)
    try:
        bus_pair.emit(5)
        for _ in range(5):
            assert reader.get_message(timeout=2.0) is not None
    finally:
        notifier.stop()
        logger.stop()
        printer.stop()
    logged = list(can.LogReader(path))
    assert len(logged) >= 5
    assert all(m.arbitration_id in bus_pair.far_ids for m in logged)
    lines = text.read_text().splitlines()
    assert len(lines) >= 5
