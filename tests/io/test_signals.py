"""Vectorised DBC decoding against cantools, alignment, bad input (wrong DLC, unknown ids...)."""

from __future__ import annotations

import can
import cantools
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hisrig.errors import FrameDecodeError
from hisrig.io import open_recording
from hisrig.io.dbc import DbcLayout, decode_message
from hisrig.io.frames import ChannelTable
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.mcapfile import McapScan
from hisrig.io.messages import messages_to_frames

SYNTHETIC_DBC = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 291 BIG: 8 A
 SG_ be_u12 : 7|12@0+ (0.5,1) [0|0] "" A
 SG_ be_s20 : 27|20@0- (0.001,-2) [0|0] "" A
 SG_ le_s7 : 57|7@1- (1,0) [0|0] "" A
BO_ 2147484228 FLOATS: 8 A
 SG_ f32 : 0|32@1- (1,0) [0|0] "" A
 SG_ f32b : 39|32@0- (2,0) [0|0] "" A
BO_ 1024 WIDE: 8 A
 SG_ u64 : 0|64@1+ (1,0) [0|0] "" A
BO_ 1025 FD64: 64 A
 SG_ far_le : 490|17@1- (0.25,3) [0|0] "" A
 SG_ far_be : 300|13@0+ (1,0) [0|0] "" A
BO_ 1026 MUX: 8 A
 SG_ sel M : 0|8@1+ (1,0) [0|0] "" A
 SG_ a m0 : 8|16@1- (1,0) [0|0] "" A
 SG_ b m1 : 8|16@1+ (1,0) [0|0] "" A
SIG_VALTYPE_ 2147484228 f32 : 1;
SIG_VALTYPE_ 2147484228 f32b : 1;
"""


def _frames_from_payloads(msg, payloads):
    ms = [
        can.Message(
            timestamp=i * 1e-3,
            arbitration_id=msg.frame_id,
            is_extended_id=msg.is_extended_frame,
            is_fd=msg.length > 8,
            data=p,
        )
        for i, p in enumerate(payloads)
    ]
    return messages_to_frames(ms, ChannelTable())


def _check_against_cantools(db, layout, payloads_by_msg):
    for msg in db.messages:
        payloads = payloads_by_msg(msg)
        fr = _frames_from_payloads(msg, payloads)
        dec = decode_message(fr, layout.messages[(msg.frame_id, msg.is_extended_frame)])
        for i, p in enumerate(payloads):
            ref = msg.decode(p, decode_choices=False, scaling=True, allow_truncated=False)
            for name, v in ref.items():
                got = dec.values[name][i]
                if np.isnan(got):
                    assert np.isnan(float(v)), (msg.name, name)
                else:
                    assert got == pytest.approx(float(v), rel=1e-12, abs=1e-12), (msg.name, name, p.hex())
            if msg.is_multiplexed():
                sel = ref["sel"]
                assert np.isnan(dec.values["b" if sel == 0 else "a"][i]) or sel not in (0, 1)


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_vectorised_decode_equals_cantools_on_the_rig_dbc(db, dbc_path, data):
    layout = DbcLayout(dbc_path)
    _check_against_cantools(
        db, layout, lambda m: [data.draw(st.binary(min_size=m.length, max_size=m.length)) for _ in range(5)]
    )


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_vectorised_decode_equals_cantools_big_endian_float_fd_mux(data):
    db = cantools.database.load_string(SYNTHETIC_DBC, database_format="dbc")
    layout = DbcLayout(SYNTHETIC_DBC)

    def payloads(m):
        out = []
        for _ in range(5):
            p = bytearray(data.draw(st.binary(min_size=m.length, max_size=m.length)))
            if m.name == "MUX":
                p[0] = data.draw(st.sampled_from([0, 1]))
            if m.name == "FLOATS":  # finite floats only (NaN payloads compare unequal)
                p[0:4] = np.float32(data.draw(st.floats(-1e6, 1e6, width=32))).tobytes()
                p[4:8] = np.float32(data.draw(st.floats(-1e6, 1e6, width=32))).tobytes()[::-1]
            out.append(bytes(p))
        return out

    _check_against_cantools(db, layout, payloads)


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory, make_messages, rig):
    path = tmp_path_factory.mktemp("signals") / "s.mcap"
    msgs = make_messages(1000) + make_messages(10, rate_hz=10.0, names=("RIG_OIL",))
    msgs.sort(key=lambda m: m.timestamp)
    with McapCanWriter(path, rig=rig, chunk_size=16 * 1024, batch_frames=50) as w:
        for m in msgs:
            w.write(m)
    return path


def test_signals_are_si_and_aligned_on_the_fastest_message(rec_path, db, make_messages):
    with open_recording(rec_path) as rec:
        df = rec.signals()
    assert df.index.name == "time" and len(df) == 1000
    assert df.attrs["base_message"] == "RIG_ROAD"
    assert "alive_counter" not in df.columns
    expected_cols = {
        "road_left",
        "road_right",
        "actuator_force",
        "body_disp_left",
        "body_disp_right",
        "wheel_disp_left",
        "wheel_disp_right",
        "body_acc_left",
        "body_acc_right",
        "pressure_left_top",
        "pressure_left_bottom",
        "pressure_right_top",
        "pressure_right_bottom",
        "oil_temperature",
    }
    assert set(df.columns) == expected_cols
    # every row equals cantools' decode of the frames of that cycle
    msgs = make_messages(1000)
    for k in (0, 1, 377, 999):
        for m in msgs[5 * k : 5 * k + 5]:
            ref = db.decode_message(m.arbitration_id, m.data)
            for name, v in ref.items():
                if name != "alive_counter":
                    assert df[name].iloc[k] == pytest.approx(v, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(df.index.to_numpy(), np.arange(1000) * 1e-3, atol=1e-12)
    # 10 Hz oil temperature is held between its frames
    assert df["oil_temperature"].notna().all()
    assert df.attrs["units"]["pressure_left_top"] == "Pa"


def test_signal_series_keep_their_own_timestamps(rec_path):
    with open_recording(rec_path) as rec:
        s = rec.signal_series()
    assert len(s["road_left"]) == 1000 and len(s["oil_temperature"]) == 10
    np.testing.assert_allclose(s["body_acc_left"].index.to_numpy(), np.arange(1000) * 1e-3 + 40e-6)


def test_time_range_reads_only_the_chunks_needed(rec_path, monkeypatch):
    with open_recording(rec_path) as rec:
        full = rec.signals()
    calls = []
    original = McapScan.chunk_records

    def counting(self, chunk):
        calls.append(chunk.offset)
        return original(self, chunk)

    monkeypatch.setattr(McapScan, "chunk_records", counting)
    with open_recording(rec_path) as rec:
        n_chunks = sum(1 for b in rec._scan.blocks if not isinstance(b, tuple))
        part = rec.signals(0.2, 0.4)
    assert 0 < len(set(calls)) < n_chunks
    sel = full[(full.index >= 0.2) & (full.index < 0.4)]
    pd.testing.assert_frame_equal(part[sel.columns.drop("oil_temperature")], sel[sel.columns.drop("oil_temperature")])


def test_dropped_frame_is_nan_not_a_held_value(tmp_path, make_messages):
    msgs = [m for m in make_messages(100) if not (m.arbitration_id == 0x101 and 50 <= round(m.timestamp * 1000) <= 51)]
    path = tmp_path / "d.mcap"
    with McapCanWriter(path) as w:
        for m in msgs:
            w.on_message_received(m)
    with open_recording(path) as rec:
        df = rec.signals()
        assert rec.losses["alive_counter_missed"] == {"0x101": 2}
    assert df["body_disp_left"].isna().sum() == 1  # row 51: the last frame is 2 periods old
    assert df["road_left"].notna().all()


def test_wrong_dlc_gives_nan_and_is_counted(tmp_path, make_messages):
    msgs = make_messages(20)
    bad = msgs[5 * 7]  # RIG_ROAD of cycle 7
    assert bad.arbitration_id == 0x100
    msgs[5 * 7] = can.Message(
        timestamp=bad.timestamp, arbitration_id=0x100, is_extended_id=False, data=bad.data[:3], channel=bad.channel
    )
    path = tmp_path / "w.mcap"
    with McapCanWriter(path) as w:
        for m in msgs:
            w.on_message_received(m)
    with open_recording(path) as rec:
        s = rec.signal_series()
        assert rec.losses["wrong_dlc"] == {"0x100": 1}
    assert not np.isnan(s["road_left"].iloc[7])  # bytes 0-1 are there
    assert np.isnan(s["road_right"].iloc[7]) and np.isnan(s["actuator_force"].iloc[7])


def test_unknown_ids_are_kept_and_reported(tmp_path, make_messages):
    msgs = make_messages(20)
    msgs.append(can.Message(timestamp=0.005, arbitration_id=0x555, is_extended_id=False, data=b"\x01\x02"))
    path = tmp_path / "u.mcap"
    with McapCanWriter(path) as w:
        for m in msgs:
            w.on_message_received(m)
    with open_recording(path) as rec:
        assert len(rec.frames) == 101
        assert rec.losses["unknown_ids"] == {"0x555": 1}
        assert rec.info()["rates_hz"]["0x555"]["name"] is None
        assert len(rec.signals()) == 20


def test_dbc_that_does_not_match_is_a_clear_error(tmp_path):
    path = tmp_path / "foreign.mcap"
    with McapCanWriter(path) as w:
        for k in range(10):
            w.on_message_received(
                can.Message(timestamp=k * 1e-3, arbitration_id=0x7E8, is_extended_id=False, data=bytes(8))
            )
    with open_recording(path) as rec, pytest.raises(FrameDecodeError, match="0x7E8") as err:
        rec.signals()
    assert "RIG_ROAD" in str(err.value)


def test_python_can_log_decodes_like_mcap(tmp_path, make_messages):
    msgs = make_messages(200)
    blf = tmp_path / "x.blf"
    with can.Logger(str(blf)) as w:
        for m in msgs:
            w.on_message_received(m)
    mc = tmp_path / "x.mcap"
    with McapCanWriter(mc) as w:
        for m in msgs:
            w.on_message_received(m)
    with open_recording(blf) as a, open_recording(mc) as b:
        da, db_ = a.signals(), b.signals()
    np.testing.assert_allclose(da.to_numpy(), db_.to_numpy())
    np.testing.assert_allclose(da.index.to_numpy(), db_.index.to_numpy(), atol=1e-6)


def test_range_read_of_a_sparse_log(tmp_path):
    """Frames seconds apart (a converted log): batches never span more than 1 s, so a range
    read in the middle finds its frames."""
    msgs = [
        can.Message(timestamp=10.0 * k, arbitration_id=384, is_extended_id=False, data=bytes(3)) for k in range(300)
    ]
    path = tmp_path / "sparse.mcap"
    with McapCanWriter(path) as w:
        for m in msgs:
            w.write(m)
    with open_recording(path) as rec:
        part = rec.frames_between(1000 * 10**9, 1100 * 10**9)
        assert len(part) == 10
        assert len(rec.signal_series(1000.0, 1100.0)["oil_temperature"]) == 10


def test_two_buses_are_decoded_separately(tmp_path, make_messages):
    a = make_messages(50, channel="can0")
    b = make_messages(50, t0=0.0002, channel="can1")
    path = tmp_path / "two.mcap"
    with McapCanWriter(path) as w:
        for m in sorted(a + b, key=lambda m: m.timestamp):
            w.on_message_received(m)
    with open_recording(path) as rec:
        assert rec.channel_names == ["can0", "can1"]
        d0 = rec.signals(channel="can0")
        d1 = rec.signals(channel=1)
        assert rec.losses["alive_counter_missed"] == {}  # counted per bus
        with pytest.raises(ValueError, match="channel"):
            rec.signals(channel="can9")
    assert len(d0) == len(d1) == 50
    np.testing.assert_allclose(d1.index.to_numpy() - d0.index.to_numpy(), 0.0002, atol=1e-12)
