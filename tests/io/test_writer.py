"""McapCanWriter: python-can integration, metadata/attachments/events, loss accounting, rotation."""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from hisrig.errors import RecordingError
from hisrig.io import open_recording
from hisrig.io.mcap_writer import McapCanWriter, RotatingMcapWriter


def test_append_true_is_refused(tmp_path):
    with pytest.raises(ValueError, match="append"):
        McapCanWriter(tmp_path / "x.mcap", append=True)


def test_bad_options_are_refused(tmp_path):
    with pytest.raises(ValueError, match="flush_period_s"):
        McapCanWriter(tmp_path / "x.mcap", flush_period_s=5.0)
    with pytest.raises(ValueError, match="queue_size"):
        McapCanWriter(tmp_path / "y.mcap", queue_size=0)


def test_can_logger_and_notifier_on_a_virtual_bus(tmp_path, make_messages):
    path = tmp_path / "n.mcap"
    writer = can.Logger(str(path))
    assert isinstance(writer, McapCanWriter)
    msgs = make_messages(200)
    with (
        can.Bus("io-notifier", interface="virtual", preserve_timestamps=True) as rx,
        can.Bus("io-notifier", interface="virtual", preserve_timestamps=True) as tx,
    ):
        notifier = can.Notifier(rx, [writer])
        for m in msgs:
            tx.send(m)
        deadline = time.monotonic() + 300  # ends a hang only: the test waits for the state
        while writer.stats["frames"] + writer.stats["queued"] < len(msgs) and time.monotonic() < deadline:
            time.sleep(0.01)
        notifier.stop()  # stops the writer too
    with open_recording(path) as rec:
        assert len(rec.frames) == len(msgs)
        np.testing.assert_array_equal(rec.frames["arbitration_id"], [m.arbitration_id for m in msgs])


def test_metadata_attachments_events_rig(tmp_path, make_messages, rig, dbc_path):
    path = tmp_path / "m.mcap"
    meta = {"test": {"kind": "free-decay", "operator": "ci", "mass_configuration": "laden"}}
    with McapCanWriter(path, rig=rig, metadata=meta) as w:
        for m in make_messages(100):
            w.on_message_received(m)
        w.on_message_sent(can.Message(timestamp=0.05, arbitration_id=0x50, is_extended_id=False, data=bytes(8)))
        w.add_event("release", 0.02, offset_m=0.01)
        w.add_bus_state(can.BusState.ERROR, 0.03)
        w.add_metadata("late", {"note": "added while recording"})
        w.add_attachment("notes.txt", b"hello", "text/plain")
    with open_recording(path) as rec:
        md = rec.metadata
        assert md["test"] == meta["test"]
        for key in ("hisrig_version", "host", "start_time"):
            assert md["hisrig"][key]
        assert md["rig"]["mean_pressure"] == repr(rig.hydraulics.mean_pressure)
        assert md["late"] == {"note": "added while recording"}
        assert rec.rig == rig
        att = rec.attachments
        assert att["notes.txt"] == ("text/plain", b"hello")
        assert att[dbc_path.name][1].decode() == dbc_path.read_text()
        ev = rec.events
        assert [e["name"] for e in ev] == ["release", "bus_state"]
        assert ev[0]["data"] == {"offset_m": 0.01} and ev[1]["data"]["state"] == "ERROR"
        assert rec.losses["bus_state_changes"] == 1
        tx = rec.frames[rec.frames["direction"] == 1]
        assert len(tx) == 1 and tx["arbitration_id"][0] == 0x50


def test_alive_counter_gaps_error_frames_unknown_ids_are_counted(tmp_path, make_messages, dbc_path):
    msgs = make_messages(600, skip=(100, 101, 102, 400))  # 4 cycles lost on the "bus"
    msgs.append(can.Message(timestamp=0.3, is_error_frame=True, arbitration_id=0, data=b""))
    msgs.append(can.Message(timestamp=0.31, arbitration_id=0x7AB, is_extended_id=False, data=b"\x01"))
    path = tmp_path / "l.mcap"
    with McapCanWriter(path, batch_frames=64, dbc=dbc_path) as w:
        for m in msgs:
            w.on_message_received(m)
    st = w.stats
    assert st["alive_counter_missed"] == dict.fromkeys(("0x100", "0x101", "0x102", "0x103", "0x104"), 4)
    assert st["error_frames"] == 1 and st["unknown_ids"] == {"0x7AB": 1}
    with open_recording(path) as rec:
        losses = rec.losses
        assert losses["alive_counter_missed"]["0x100"] == 4
        assert losses["dropped"] == 5 * 4
        assert losses["unknown_ids"] == {"0x7AB": 1}
        assert losses["error_frames"] == 1
        assert len(rec.frames) == len(msgs)  # unknown ids and error frames are kept raw


def test_queue_overflow_is_counted_and_written(tmp_path, make_messages, monkeypatch):
    gate = threading.Event()
    original = McapCanWriter._loop

    def held(self):
        gate.wait(10)
        original(self)

    monkeypatch.setattr(McapCanWriter, "_loop", held)
    msgs = make_messages(100)
    path = tmp_path / "o.mcap"
    w = McapCanWriter(path, queue_size=50)
    for m in msgs:
        w.on_message_received(m)
    assert w.stats["dropped_queue"] == len(msgs) - 50 == w.refused  # the live summary's plain read
    gate.set()
    w.stop()
    with open_recording(path) as rec:
        assert len(rec.frames) == 50
        assert rec.losses["dropped_queue"] == len(msgs) - 50
        assert rec.losses["dropped"] >= len(msgs) - 50


def test_nan_timestamp_is_a_counted_loss_not_a_crash(tmp_path, make_messages):
    msgs = make_messages(50)
    msgs.insert(10, can.Message(timestamp=float("nan"), arbitration_id=0x100, is_extended_id=False, data=bytes(7)))
    path = tmp_path / "nan.mcap"
    with McapCanWriter(path) as w:
        for m in msgs:
            w.on_message_received(m)
    assert w.stats["invalid_frames"] == 1
    with open_recording(path) as rec:
        assert len(rec.frames) == len(msgs) - 1
        assert rec.losses["invalid_frames"] == 1


def test_rotation_by_duration_and_size(tmp_path, make_messages):
    msgs = make_messages(3000)  # 3 s at 1 kHz
    w = RotatingMcapWriter(tmp_path / "rot.mcap", max_duration_s=1.0, batch_frames=100)
    for m in msgs:
        w.write(m)
    w.stop()
    names = [p.name for p in w.paths]
    assert names[:3] == ["rot_000.mcap", "rot_001.mcap", "rot_002.mcap"]
    total = 0
    for p in w.paths:
        with open_recording(p) as rec:
            t = rec.frames["timestamp_ns"]
            assert t.max() - t.min() < 1.0e9 + 0.1e9
            assert rec.metadata["hisrig"]["file_index"] == str(int(p.stem[-3:]))
            assert rec.dbc is not None
            total += len(t)
    assert total == len(msgs)
    w2 = McapCanWriter(tmp_path / "size.mcap", max_bytes=64 * 1024, batch_frames=50, chunk_size=8192)
    for m in msgs:
        w2.write(m)
    w2.stop()
    assert len(w2.paths) >= 2
    n = 0
    for p in w2.paths:
        with open_recording(p) as rec:
            n += len(rec.frames)
    assert n == len(msgs)
    with pytest.raises(ValueError, match="max_bytes"):
        RotatingMcapWriter(tmp_path / "bad.mcap")


def test_writer_failure_surfaces_in_stop(tmp_path, make_messages, monkeypatch):
    def boom(self, *args):
        raise OSError("disk full")

    monkeypatch.setattr(McapCanWriter, "_write_batch", boom)
    w = McapCanWriter(tmp_path / "f.mcap")
    for m in make_messages(10):
        w.on_message_received(m)
    with pytest.raises(RecordingError, match="disk full"):
        w.stop()


def test_recording_file_names(tmp_path):
    from datetime import UTC, datetime

    from hisrig.io.naming import recording_filename, unique_path

    when = datetime(2026, 12, 12, 15, 30, tzinfo=UTC)
    name = recording_filename("free decay", "uts-half-car", when)
    assert name == "20261212-1530_free-decay_uts-half-car.mcap"
    (tmp_path / name).write_bytes(b"")
    assert unique_path(tmp_path, name).name == "20261212-1530_free-decay_uts-half-car-2.mcap"
    with pytest.raises(ValueError, match="test"):
        recording_filename("///", "rig", when)


def test_open_recording_is_readable_within_one_flush_period(tmp_path, make_messages):
    import warnings

    from hisrig.errors import HisrigWarning

    path = tmp_path / "live.mcap"
    msgs = make_messages(200)
    w = McapCanWriter(path, flush_period_s=0.1, fsync=True)
    try:
        for m in msgs:
            w.on_message_received(m)
        deadline = time.monotonic() + 300  # ends a hang only: the loop ends when the frames are read
        n = 0
        while time.monotonic() < deadline:
            time.sleep(0.15)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                with open_recording(path) as rec:
                    n = len(rec.frames)
            if n == len(msgs):
                break
        assert n == len(msgs)  # everything flushed while the writer still runs
        assert any(issubclass(c.category, HisrigWarning) for c in caught)  # not closed yet
    finally:
        w.stop()


def test_adding_to_a_stopped_recording_is_an_error(tmp_path):
    w = McapCanWriter(tmp_path / "s.mcap")
    w.on_error(RuntimeError("bus hiccup"))  # recorded as an event
    w.stop()
    with pytest.raises(RecordingError, match="stopped"):
        w.add_event("late", 1.0)
    with pytest.raises(RecordingError, match="stopped"):
        w.add_metadata("late", {"a": "b"})
    w.on_message_received(can.Message(arbitration_id=1))
    assert w.stats["dropped_after_stop"] == 1
    with open_recording(tmp_path / "s.mcap") as rec:
        assert [e["name"] for e in rec.events] == ["notifier_error"]


def test_switch_interval_is_lowered_while_writers_run_and_restored(tmp_path):
    import sys

    before = sys.getswitchinterval()
    a = McapCanWriter(tmp_path / "a.mcap", gil_switch_interval_s=3e-4)
    assert sys.getswitchinterval() == pytest.approx(min(before, 3e-4))
    b = McapCanWriter(tmp_path / "b.mcap", gil_switch_interval_s=1e-4)
    assert sys.getswitchinterval() == pytest.approx(min(before, 1e-4))
    b.stop()
    assert sys.getswitchinterval() == pytest.approx(min(before, 3e-4))
    a.stop()
    a.stop()  # idempotent: the share is released once
    assert sys.getswitchinterval() == pytest.approx(before)
    with McapCanWriter(tmp_path / "c.mcap", gil_switch_interval_s=None):
        assert sys.getswitchinterval() == pytest.approx(before)
    with pytest.raises(ValueError, match="gil_switch_interval_s"):
        McapCanWriter(tmp_path / "d.mcap", gil_switch_interval_s=1.0)


def test_batches_mixing_flags_directions_and_channels_keep_every_field(tmp_path):
    from hisrig.io.frames import ChannelTable
    from hisrig.io.messages import messages_to_frames

    msgs = [
        can.Message(timestamp=1.0, arbitration_id=0x10, is_extended_id=False, data=b"\x01\x02", channel="can0"),
        can.Message(timestamp=1.1, arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x03", channel=1, is_rx=False),
        can.Message(
            timestamp=1.2,
            arbitration_id=0x11,
            is_extended_id=False,
            is_remote_frame=True,
            dlc=4,
            channel="can0",
            check=False,
        ),
        can.Message(
            timestamp=1.3,
            arbitration_id=0x12,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(12)),
        ),
        can.Message(timestamp=1.4, arbitration_id=0x13, is_extended_id=False, is_error_frame=True, dlc=15, check=False),
    ]
    table = ChannelTable()
    fr = messages_to_frames(msgs, table)
    assert fr["flags"].tolist() == [0, 1, 2, 8 | 16, 4]
    assert fr["direction"].tolist() == [0, 1, 0, 0, 0]
    assert fr["dlc"].tolist() == [2, 1, 4, 12, 15]
    assert fr["length"].tolist() == [2, 1, 0, 12, 0]
    assert [table.value(c) for c in fr["channel"].tolist()] == ["can0", 1, "can0", None, None]
    assert bytes(fr["data"][3, :12]) == bytes(range(12))
    assert messages_to_frames(msgs, ChannelTable(), direction=1)["direction"].tolist() == [1] * 5


def test_bulk_queueing_counts_what_does_not_fit(tmp_path, make_messages):
    msgs = make_messages(50)[:50]
    w = McapCanWriter(tmp_path / "bulk.mcap", queue_size=10_000)
    w._room = 20  # as if the queue had room for 20 frames only
    w.extend_received(msgs[:30])
    w._room = w._qmax
    w.extend_sent(msgs[30:])
    w.stop()
    assert w.stats["dropped_queue"] == 10 and w.stats["frames"] == 40
    w.extend_received(msgs)  # after stop: counted, not queued
    assert w.stats["dropped_after_stop"] == 50


def test_mcap_file_writer_bulk_messages_and_large_ones_round_trip(tmp_path):
    from mcap.reader import make_reader

    from hisrig.io.mcapfile import McapFileWriter

    path = tmp_path / "raw.mcap"
    with open(path, "wb") as f:
        w = McapFileWriter(f, chunk_size=4096)
        sid = w.add_schema("s", "jsonschema", b"{}")
        cid = w.add_channel("/t", "json", sid)
        w.add_messages(cid, [3, 1, 2], [b'{"a":1}', b'{"a":2}', b'{"a":3}'])
        big = b'"' + b"x" * (3 << 20) + b'"'  # larger than the chunk buffer's slack
        w.add_message(cid, 5, big)
        w.add_messages(cid, [7] * 100, [b"{}"] * 100)
        w.finish()
    with open(path, "rb") as f:
        got = [(m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert got[:4] == [(3, b'{"a":1}'), (1, b'{"a":2}'), (2, b'{"a":3}'), (5, big)]
    assert len(got) == 104
