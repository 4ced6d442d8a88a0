"""FrameCodec: DBC round trips (hypothesis), strict errors, alive counters."""

from __future__ import annotations

import itertools
import math

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hisrig.drivers.codec import FrameCodec
from hisrig.errors import DriverInitializationError, FrameDecodeError, SetpointError
from hisrig.frames import ActuatorCommand, ActuatorState, ActuatorStatus, SensorFrame
from hisrig.model.params import load_rig, resolve_dbc_path

CODEC = FrameCodec()
DB = cantools.database.load_file(str(resolve_dbc_path(load_rig("uts-half-car"))))
MESSAGES = list(DB.messages)


def _raw_range(sig: cantools.database.can.Signal) -> tuple[int, int]:
    """Raw integers whose scaled values lie inside the DBC's [minimum, maximum]."""
    if sig.is_signed:
        lo, hi = -(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1
    else:
        lo, hi = 0, 2**sig.length - 1
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
    return lo, hi


def _signal_values(msg: cantools.database.can.Message) -> st.SearchStrategy[dict[str, float]]:
    """Physical values on the DBC grid, over each signal's whole range."""
    fields = {}
    for sig in msg.signals:
        lo, hi = _raw_range(sig)
        fields[sig.name] = st.integers(lo, hi).map(
            lambda r, s=sig: r * s.scale + s.offset if not isinstance(s.scale, int) else int(r * s.scale + s.offset)
        )
    return st.fixed_dictionaries(fields)


def _close(a: float, b: float, lsb: float) -> bool:
    return abs(a - b) <= 1e-6 * lsb + 1e-12 * max(abs(a), abs(b))


@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_signal_round_trip_on_grid(message: cantools.database.can.Message, data: st.DataObject) -> None:
    values = data.draw(_signal_values(message))
    msg = CODEC.encode_signals(message.frame_id, values)
    assert msg.dlc == message.length
    decoded = CODEC.decode_signals(msg)
    assert decoded is not None
    assert set(decoded) == set(values)
    for sig in message.signals:
        assert _close(decoded[sig.name], values[sig.name], sig.scale), (sig.name, decoded, values)


@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_signal_round_trip_within_quantisation(message: cantools.database.can.Message, data: st.DataObject) -> None:
    """Arbitrary floats inside the range come back within half an LSB."""
    values: dict[str, float] = {}
    for sig in message.signals:
        lo, hi = _raw_range(sig)
        x = data.draw(st.floats(lo * sig.scale + sig.offset, hi * sig.scale + sig.offset))
        values[sig.name] = x
    decoded = CODEC.decode_signals(CODEC.encode_signals(message.frame_id, values))
    assert decoded is not None
    for sig in message.signals:
        assert abs(decoded[sig.name] - values[sig.name]) <= 0.5 * sig.scale * (1 + 1e-6) + 1e-12, sig.name


@settings(max_examples=100, deadline=None)
@given(
    message=st.sampled_from([m for m in MESSAGES if m.name.startswith("RIG_")]),
    data=st.data(),
    ts=st.floats(0, 1e9),
)
def test_sensor_frame_round_trip(message: cantools.database.can.Message, data: st.DataObject, ts: float) -> None:
    values = data.draw(_signal_values(message))
    counter = int(values.pop("alive_counter"))
    frame = SensorFrame(ts, message.frame_id, message.name, {k: float(v) for k, v in values.items()}, counter)
    back = CODEC.decode(CODEC.encode(frame))
    assert isinstance(back, SensorFrame)
    assert back.name == frame.name and back.alive_counter == counter and back.timestamp == ts
    for name, v in frame.signals.items():
        assert _close(back.signals[name], v, CODEC.resolution(message.frame_id, name))


@settings(max_examples=150, deadline=None)
@given(
    raw=st.integers(-1_000_000, 1_000_000),
    enable=st.booleans(),
    counter=st.integers(0, 255),
    ts=st.floats(0, 1e9),
)
def test_command_round_trip(raw: int, enable: bool, counter: int, ts: float) -> None:
    cmd = ActuatorCommand(ts, raw * 1e-7, enable, counter)
    back = CODEC.decode(CODEC.encode(cmd))
    assert isinstance(back, ActuatorCommand)
    assert back.enable == enable and back.alive_counter == counter and back.timestamp == ts
    assert abs(back.setpoint - cmd.setpoint) <= 1e-13


@settings(max_examples=150, deadline=None)
@given(
    state=st.sampled_from(list(ActuatorState)),
    fault=st.integers(0, 255),
    pos_raw=st.integers(-32768, 32767),
    age_raw=st.integers(0, 65535),
    counter=st.integers(0, 255),
)
def test_status_round_trip(state: ActuatorState, fault: int, pos_raw: int, age_raw: int, counter: int) -> None:
    status = ActuatorStatus(1.5, state, fault, pos_raw * 2e-6, age_raw * 1e-4, counter)
    back = CODEC.decode(CODEC.encode(status))
    assert isinstance(back, ActuatorStatus)
    assert (back.state, back.fault, back.alive_counter) == (state, fault, counter)
    assert abs(back.position - status.position) <= 1e-12
    assert abs(back.command_age - status.command_age) <= 1e-12
    assert back.faulted == (state == ActuatorState.FAULT or fault != 0)


def test_unknown_id_names_the_id() -> None:
    msg = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
    with pytest.raises(FrameDecodeError, match="0x123"):
        CODEC.decode(msg)
    lenient = FrameCodec(allow_unknown=True)
    assert lenient.decode(msg) is None


@pytest.mark.parametrize("length", [0, 6, 8])
def test_wrong_dlc_names_expected_and_actual(length: int) -> None:
    msg = can.Message(arbitration_id=0x100, data=bytes(length), is_extended_id=False)
    with pytest.raises(FrameDecodeError, match=rf"0x100.*expected dlc=7, got dlc={length}"):
        CODEC.decode(msg)


def test_dlc_mismatch_opt_out() -> None:
    lenient = FrameCodec(allow_dlc_mismatch=True)
    good = CODEC.encode_signals(
        "RIG_ROAD",
        {"road_left": 0.001, "road_right": -0.002, "actuator_force": 10, "alive_counter": 3},
    )
    longer = can.Message(arbitration_id=0x100, data=bytes(good.data) + b"\xff", is_extended_id=False)
    frame = lenient.decode(longer)
    assert isinstance(frame, SensorFrame)
    assert frame.signals["road_left"] == pytest.approx(0.001)
    assert frame.alive_counter == 3


def test_error_and_remote_frames_rejected() -> None:
    err = can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes(7), is_extended_id=False)
    with pytest.raises(FrameDecodeError, match="error frame"):
        CODEC.decode(err)
    rtr = can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=7, is_extended_id=False)
    with pytest.raises(FrameDecodeError, match="remote frame"):
        CODEC.decode(rtr)


def test_unknown_actuator_state_rejected() -> None:
    msg = CODEC.encode_signals(
        "ACT_STATUS",
        {
            "actuator_state": 7,
            "actuator_fault": 0,
            "actuator_position": 0.0,
            "actuator_command_age": 0.0,
            "alive_counter": 0,
        },
    )
    with pytest.raises(FrameDecodeError, match="actuator_state=7"):
        CODEC.decode(msg)


def test_encode_command_increments_alive_counter_and_wraps() -> None:
    codec = FrameCodec()
    counters = [codec.decode(codec.encode_command(0.0, True)).alive_counter for _ in range(300)]  # type: ignore[union-attr]
    assert counters[:3] == [0, 1, 2]
    assert counters[255] == 255 and counters[256] == 0
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(counters))


def test_encode_command_out_of_range() -> None:
    with pytest.raises(SetpointError, match=r"setpoint=0\.2"):
        CODEC.encode_command(0.2, True)


def test_encode_missing_signal_names_message() -> None:
    with pytest.raises(ValueError, match="RIG_ROAD"):
        CODEC.encode_signals("RIG_ROAD", {"road_left": 0.0})


def test_layouts_from_dbc() -> None:
    assert CODEC.command_id == 0x50 and CODEC.status_id == 0x60
    assert CODEC.cycle_time_s("ACT_CMD") == pytest.approx(0.002)
    assert CODEC.cycle_time_s(0x60) == pytest.approx(0.010)
    assert CODEC.cycle_time_s("RIG_ROAD") == pytest.approx(0.001)
    assert set(CODEC.sensor_ids) == {0x100, 0x101, 0x102, 0x103, 0x104, 0x180}
    assert "pressure_right_bottom" in CODEC.sensor_signals and "alive_counter" not in CODEC.sensor_signals
    with pytest.raises(FrameDecodeError, match="NOPE"):
        CODEC.layout("NOPE")


def test_bad_dbc_path(tmp_path: object) -> None:
    with pytest.raises(DriverInitializationError, match="cannot load"):
        FrameCodec("/nonexistent/file.dbc")


@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@settings(max_examples=80, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_precompiled_decoder_matches_cantools(message: cantools.database.can.Message, payload: bytes) -> None:
    data = payload[: message.length]
    msg = can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False)
    ours = CODEC.decode_signals(msg)
    ref = message.decode(data, decode_choices=False, scaling=True)
    assert ours == ref
    assert all(type(ours[k]) is type(ref[k]) for k in ref)  # type: ignore[index]
    if message.name.startswith("RIG_"):
        frame = CODEC.decode(msg)
        assert isinstance(frame, SensorFrame)
        assert frame.alive_counter == ref["alive_counter"]
        assert frame.signals == {k: float(v) for k, v in ref.items() if k != "alive_counter"}


@settings(max_examples=150, deadline=None)
@given(setpoint=st.floats(-0.1, 0.1), enable=st.booleans())
def test_precompiled_command_encoder_matches_cantools(setpoint: float, enable: bool) -> None:
    codec = FrameCodec()
    msg = codec.encode_command(setpoint, enable)
    ref = DB.get_message_by_name("ACT_CMD").encode(
        {"actuator_setpoint": setpoint, "enable": int(enable), "alive_counter": 0}, strict=True
    )
    assert bytes(msg.data) == ref
    assert msg.arbitration_id == 0x50 and msg.dlc == 8 and not msg.is_extended_id


@settings(max_examples=200, deadline=None)
@given(setpoint=st.floats(-0.1, 0.1), enable=st.booleans(), alive=st.integers(0, 255))
def test_generated_command_encoder_equals_cantools(setpoint: float, enable: bool, alive: int) -> None:
    """encode_command's straight-line encoder (any argument order) gives cantools' payload."""
    codec = CODEC.message_codec("ACT_CMD")
    assert codec.compiled
    encode = codec.encoder(("actuator_setpoint", "enable", "alive_counter"))
    reverse = codec.encoder(("alive_counter", "enable", "actuator_setpoint"))
    values = {"actuator_setpoint": setpoint, "enable": int(enable), "alive_counter": alive}
    ref = DB.get_message_by_name("ACT_CMD").encode(values, strict=True)
    assert encode(setpoint, int(enable), alive) == reverse(alive, int(enable), setpoint) == ref


def test_command_encoder_needs_every_signal_once() -> None:
    with pytest.raises(ValueError, match="every signal"):
        CODEC.message_codec("ACT_CMD").encoder(("actuator_setpoint", "enable"))


def test_command_message_equals_a_constructed_one() -> None:
    """encode_command's message (slots set directly) is the one can.Message(...) builds."""
    codec = FrameCodec()
    for setpoint, enable in ((0.0, False), (0.0123, True), (-0.04, True)):
        msg = codec.encode_command(setpoint, enable, timestamp=12.5)
        ref = can.Message(
            timestamp=12.5, arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(msg.data), dlc=8
        )
        assert type(msg) is can.Message and msg.equals(ref, timestamp_delta=0.0)
        assert repr(msg) == repr(ref) and str(msg) == str(ref)
        assert isinstance(msg.data, bytearray) and msg.channel is None and msg.is_rx
        assert all(getattr(msg, a) == getattr(ref, a) for a in can.Message.__slots__ if a != "__weakref__")
