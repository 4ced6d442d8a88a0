"""One loss accounting: the recorder, the reader and a live view count one recording alike."""

from __future__ import annotations

import can
import pytest

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.sensors import SensorStream
from hisrig.io import open_recording
from hisrig.io.dbc import dbc_layout
from hisrig.io.frames import ChannelTable
from hisrig.io.losses import LossAccount
from hisrig.io.mcap_process import McapProcessWriter
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.messages import convert_messages

LOSS_KEYS = (
    "dropped",
    "alive_counter_missed",
    "alive_counter_repeats",
    "alive_counter_gaps",
    "error_frames",
    "unknown_ids",
    "wrong_dlc",
)


def _counter_frames(dbc_path, counters, fid=0x100, length=7):
    msgs = [
        can.Message(timestamp=k * 1e-3, arbitration_id=fid, is_extended_id=False, data=bytes([0] * (length - 1) + [c]))
        for k, c in enumerate(counters)
    ]
    frames, bad = convert_messages(msgs, ChannelTable())
    assert bad == 0
    return frames


def test_the_rule_gaps_repeats_and_wrap(dbc_path):
    # RIG_ROAD (0x100, 7 bytes) carries alive_counter in its last byte
    acc = LossAccount(dbc_layout(dbc_path))
    acc.update(_counter_frames(dbc_path, [250, 251, 252, 255, 0, 1, 1, 5]))
    assert acc.missed == {"0x100": 2 + 3} and acc.gaps == {"0x100": 2} and acc.repeats == {"0x100": 1}
    # continued across calls: 5 -> 7 is one more gap of one frame
    acc.update(_counter_frames(dbc_path, [7]))
    assert acc.missed == {"0x100": 6} and acc.dropped == 6
    acc.add(dropped_queue=3)
    assert acc.to_dict()["dropped"] == 9


def test_segments_hide_gaps_on_purpose(dbc_path):
    acc = LossAccount(dbc_layout(dbc_path), segments=[int(2.5e6)])  # between the 3rd and 4th frame
    acc.update(_counter_frames(dbc_path, [1, 2, 3, 40, 41]))
    assert acc.missed == {}


def _session_messages(db, n=400, *, back_steps=(), skip=(), dup=()):
    """Sensor frames (rx) and command frames (tx) whose transmit stamps step back at ``back_steps``."""
    road = db.get_message_by_name("RIG_ROAD")
    cmd = db.get_message_by_name("ACT_CMD")
    rx, tx = [], []
    for k in range(n):
        t = k * 2e-3
        if k not in skip:
            vals = {s.name: 0 for s in road.signals}
            vals["alive_counter"] = k % 256
            rx.append(can.Message(timestamp=t, arbitration_id=road.frame_id, is_extended_id=False,
                                  data=road.encode(vals), channel="rig0"))
            if k in dup:
                rx.append(rx[-1])
        vals = {s.name: 0 for s in cmd.signals}
        vals["alive_counter"] = k % 256
        # a transmit stamp taken before the previous send completed: up to 17 ms back
        ts = t - 17e-3 if k in back_steps else t
        tx.append(can.Message(timestamp=ts, arbitration_id=cmd.frame_id, is_extended_id=False,
                              data=cmd.encode(vals), channel="rig0", is_rx=False))
    return rx, tx


def _three_counts(tmp_path, dbc_path, rx, tx, writer_cls=McapCanWriter):
    """(writer's, reader's, live view's) loss counts of the same frames."""
    path = tmp_path / f"{writer_cls.__name__}.mcap"
    live = SensorStream(None, FrameCodec(dbc_path), errors="count")
    with writer_cls(path, dbc=dbc_path) as w:
        for r in rx:
            w.on_message_received(r)
            live.on_message_received(r)
        for t in tx:
            w.on_message_sent(t)
            live.on_message_sent(t)
    written = w.stats
    with open_recording(path) as rec:
        read = rec.losses
    shown = live.losses
    return written, read, shown


def _project(d):
    return {k: d[k] for k in LOSS_KEYS}


@pytest.mark.parametrize("writer_cls", [McapCanWriter, McapProcessWriter])
def test_sent_frames_whose_stamps_step_back_are_no_loss(tmp_path, db, dbc_path, writer_cls):
    """Finding: ``info`` counted ~254 missed per backward step of a sent frame's timestamp."""
    rx, tx = _session_messages(db, back_steps=(50, 51, 200, 333))
    written, read, shown = _three_counts(tmp_path, dbc_path, rx, tx, writer_cls)
    for counts in (written, read, shown):
        assert counts["alive_counter_missed"] == {}, counts
        assert counts["dropped"] == 0
    assert LossAccount.dropped_of(written) == read["dropped"] == shown["dropped"] == 0


def test_recorder_reader_and_live_view_agree_on_real_losses(tmp_path, db, dbc_path):
    rx, tx = _session_messages(db, n=700, back_steps=(10, 300), skip=(100, 101, 102, 500), dup=(600,))
    rx.append(can.Message(timestamp=0.3, is_error_frame=True, arbitration_id=0, data=b""))
    rx.append(can.Message(timestamp=0.31, arbitration_id=0x7AB, is_extended_id=False, data=b"\x01"))
    bad = rx[20]
    rx.append(can.Message(timestamp=0.32, arbitration_id=bad.arbitration_id, is_extended_id=False,
                          data=bytes(bad.data) + b"\x00", channel="rig0"))  # a wrong DLC
    written, read, shown = _three_counts(tmp_path, dbc_path, rx, tx)
    assert _project(written) == _project(read) == _project(shown)
    # 3 + 1 skipped cycles, and the wrong-DLC frame's counter 20 after 187: 88 more
    assert read["alive_counter_missed"] == {"0x100": 4 + 88}
    assert read["alive_counter_gaps"] == {"0x100": 3} and read["alive_counter_repeats"] == {"0x100": 1}
    assert read["error_frames"] == 1 and read["unknown_ids"] == {"0x7AB": 1} and read["wrong_dlc"] == {"0x100": 1}
    assert "0x050" not in read["alive_counter_missed"]  # the sent frames lost nothing


@pytest.mark.parametrize(("clock", "writer"), [("bus", "thread"), ("wall", "process")],
                         ids=["virtual", "realtime"])
def test_recorder_reader_and_live_stream_count_a_simulated_recording_alike(tmp_path, rig, clock, writer):
    """Finding: a ``--realtime`` recording had 0 dropped by ``record`` and up to 1279
    ``alive_counter_missed`` on 0x050 by ``info`` (sent frames whose stamps step back)."""
    from hisrig.drivers.programs import sine_program
    from hisrig.drivers.session import RecordingSession
    from hisrig.errors import ActuatorFault

    bus = can.Bus(interface="hisrig_sim", channel="rig0", rig=rig, seed=3, realtime=clock == "wall",
                  faults="drop:0x101=0.05,error=0.002")
    out = tmp_path / "s.mcap"
    try:
        with RecordingSession(bus, out, rig=rig, clock=clock, writer=writer) as s:
            try:
                s.run_program(sine_program(0.001, 2.0, 1.0, settle_s=0.2))
            except ActuatorFault:  # a loaded machine may starve the heartbeat: still a recording
                assert clock == "wall"
    finally:
        bus.shutdown()
    doc = s.summary.to_dict()
    with open_recording(out) as rec:
        info = rec.info()
    # one rule, one count: the recorder's (its summary and its writer), the file's, the live stream's
    assert doc["dropped"] == info["dropped"] == s.summary.stream["losses"]["dropped"]
    assert _project(doc["writer"]) == _project(info["losses"]) == _project(s.summary.stream["losses"])
    assert s.summary.stream["losses"]["frames"] == doc["writer"]["frames"] == info["frames"]
    assert info["losses"]["alive_counter_missed"].get("0x101", 0) > 0 and info["losses"]["error_frames"] > 0
