"""Frame record: hypothesis round trips of every field (encode/decode, MCAP write/read)."""

from __future__ import annotations

import json

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hisrig.io.frames import (
    FRAME_DTYPE,
    RECORD_SIZE,
    ChannelTable,
    decode_batch,
    dtype_from_schema,
    encode_batch,
    frame_bits,
    schema_json,
    timestamps_to_ns,
)
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.messages import frames_to_messages, messages_to_frames


@st.composite
def messages(draw):
    fd = draw(st.booleans())
    remote = (not fd) and draw(st.booleans())
    error = (not remote) and draw(st.booleans())
    ext = draw(st.booleans())
    n = draw(st.sampled_from([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64] if fd else range(9)))
    data = b"" if remote else draw(st.binary(min_size=n, max_size=n))
    dlc = n if not remote else draw(st.integers(0, 8))
    ns = draw(st.one_of(st.integers(0, 2**52), st.integers(1_600_000_000 * 10**9, 1_900_000_000 * 10**9)))
    return can.Message(
        timestamp=ns / 10**9,
        arbitration_id=draw(st.integers(0, 0x1FFFFFFF if ext else 0x7FF)),
        is_extended_id=ext,
        is_remote_frame=remote,
        is_error_frame=error,
        channel=draw(st.sampled_from([None, 0, 1, 7, "can0", "rig0", "vcan1"])),
        dlc=dlc,
        data=bytearray(data),
        is_fd=fd,
        is_rx=draw(st.booleans()),
        bitrate_switch=fd and draw(st.booleans()),
        error_state_indicator=fd and draw(st.booleans()),
        check=False,
    )


@settings(max_examples=60, deadline=None)
@given(st.lists(messages(), min_size=1, max_size=40))
def test_encode_decode_round_trip_every_field(same, msgs):
    table = ChannelTable()
    frames = messages_to_frames(msgs, table)
    blob = encode_batch(frames)
    assert len(blob) == RECORD_SIZE * len(msgs)
    back = list(frames_to_messages(decode_batch(blob), ChannelTable(table.values)))
    for a, b in zip(msgs, back, strict=True):
        assert same(a, b) == []


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(messages(), min_size=1, max_size=300))
def test_mcap_write_read_round_trip_every_field(tmp_path, same, msgs):
    from hisrig.io.mcap_can import McapCanReader

    path = tmp_path / "h.mcap"
    with McapCanWriter(path, batch_frames=7) as w:  # several batches
        for m in msgs:
            w.on_message_received(m)
    back = list(McapCanReader(path))
    assert len(back) == len(msgs)
    for a, b in zip(msgs, back, strict=True):
        assert same(a, b) == []


@given(st.floats(1.0e8, 2.0e9, allow_nan=False))
def test_epoch_float_timestamps_round_trip_bit_exact(t):
    ns = int(timestamps_to_ns([t])[0])
    assert ns / 10**9 == t


def test_non_finite_timestamp_is_refused():
    with pytest.raises(ValueError, match="not finite"):
        timestamps_to_ns([0.0, float("nan")])


def test_schema_describes_the_record_for_foreign_readers():
    layout = json.loads(schema_json())
    assert layout["record_size"] == RECORD_SIZE == FRAME_DTYPE.itemsize
    dt = dtype_from_schema(schema_json())
    assert dt == FRAME_DTYPE
    names = {f["name"] for f in layout["fields"]}
    assert {
        "timestamp_ns",
        "arbitration_id",
        "flags",
        "dlc",
        "data",
        "channel",
        "direction",
    } <= names
    assert set(layout["flag_bits"]) == {"extended", "remote", "error", "fd", "brs", "esi"}


def test_bad_messages_name_the_field():
    with pytest.raises(ValueError, match="arbitration_id"):
        messages_to_frames([can.Message(arbitration_id=-1, check=False)], ChannelTable())
    with pytest.raises(ValueError, match=r"dlc=65|65 bytes"):
        messages_to_frames([can.Message(data=bytes(65), is_fd=True, check=False)], ChannelTable())


def test_frame_bits_match_acquisition_arithmetic():
    fr = messages_to_frames(
        [
            can.Message(arbitration_id=1, is_extended_id=False, data=bytes(8)),
            can.Message(arbitration_id=1, is_extended_id=True, data=bytes(8)),
            can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(64)),
            can.Message(
                arbitration_id=1,
                is_extended_id=False,
                is_fd=True,
                bitrate_switch=True,
                data=bytes(64),
            ),
        ],
        ChannelTable(),
    )
    bits = frame_bits(fr, data_bitrate_ratio=5.0)
    np.testing.assert_allclose(bits, [111, 131, 30 + 549, 30 + 549 / 5])
