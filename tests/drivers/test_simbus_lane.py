"""recv's fast lane and the other compiled shortcuts of the simulated bus are exact.

* lane messages (built with ``object.__new__``) equal constructor-built ones and python-can's
  writers and hisrig's MCAP writer take them;
* the lane closes properly (shutdown, filters, send in the middle of a tick);
* the generated decoder equals the per-signal loop and cantools;
* the compiled stuff-bit count equals :func:`hisrig.drivers.bus_timing.classic_frame_bits`;
* ``RigSimulator.read_sensor_array`` writes exactly ``read_sensor_values``.
"""

from __future__ import annotations

import io
import math
import time
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from hisrig.drivers.bus_timing import _classic_exact_stuff, _classic_header
from hisrig.drivers.simbus import SimulatedRigBus
from hisrig.io.dbc import dbc_layout
from hisrig.model.params import load_rig, resolve_dbc_path


def _open_lane(bus: Any) -> list[can.Message]:
    """Read until recv's fast lane is open (the rest of a DAQ tick prepared); the frames read."""
    out: list[can.Message] = []
    for _ in range(50):
        msg = bus.recv(timeout=0.05)
        assert msg is not None
        out.append(msg)
        if bus._ready:
            return out
    raise AssertionError("the fast lane never opened")


def _lane_messages(bus: Any, n: int) -> list[can.Message]:
    out: list[can.Message] = []
    while len(out) < n:
        msg = bus.recv(timeout=0.05)
        assert msg is not None
        out.append(msg)
    return out


def test_lane_messages_equal_constructed_ones(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    msgs = [*_open_lane(bus), *_lane_messages(bus, 40)]
    for m in msgs:
        assert type(m) is can.Message
        ref = can.Message(
            timestamp=m.timestamp, arbitration_id=m.arbitration_id, is_extended_id=False, data=bytes(m.data),
            channel="rig0", is_rx=True, check=True,
        )  # fmt: skip
        assert m.equals(ref, timestamp_delta=0.0)
        assert repr(m) == repr(ref) and str(m) == str(ref)
        assert isinstance(m.data, bytearray) and m.dlc == len(m.data)


def test_python_can_writers_take_lane_messages(make_toy_bus: Any, tmp_path: Path) -> None:
    bus = make_toy_bus()
    msgs = [*_open_lane(bus), *_lane_messages(bus, 30)]
    out = io.StringIO()
    printer = can.Printer(file=out)
    for m in msgs:
        printer.on_message_received(m)
    assert out.getvalue().count("\n") == len(msgs)
    printer.stop()
    for suffix in (".blf", ".asc", ".csv", ".log"):
        path = tmp_path / f"lane{suffix}"
        with can.Logger(str(path)) as writer:
            for m in msgs:
                writer.on_message_received(m)
        back = list(can.LogReader(str(path)))
        assert [(b.arbitration_id, bytes(b.data)) for b in back] == [(m.arbitration_id, bytes(m.data)) for m in msgs]
    mcap_can = pytest.importorskip("hisrig.io.mcap_can")
    path = tmp_path / "lane.mcap"
    with mcap_can.McapCanWriter(path) as writer:
        for m in msgs:
            writer.on_message_received(m)
    reader = mcap_can.McapCanReader(path)
    back = list(reader)
    reader.stop()
    assert [(round(b.timestamp * 1e9), b.arbitration_id, bytes(b.data)) for b in back] == [
        (round(m.timestamp * 1e9), m.arbitration_id, bytes(m.data)) for m in msgs
    ]  # MCAP stores integer ns


def test_lane_is_closed_by_shutdown_and_send(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    _open_lane(bus)
    before = bus.stats["frames_received"]
    assert before >= 1 and not bus._ready  # stats settles and closes the lane
    _open_lane(bus)
    bus.send(can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False))
    assert not bus._ready  # a frame that loses the arbitration to the lane: the general engine
    nxt = bus.recv(timeout=0.01)
    assert nxt is not None
    _open_lane(bus)
    bus.shutdown()
    with pytest.raises(can.CanOperationError):
        bus.recv(timeout=0.01)


def _two_buses(make_toy_bus: Any) -> tuple[Any, Any]:
    return make_toy_bus(), make_toy_bus(fast_paths=False)


def _key(m: can.Message) -> tuple[Any, ...]:
    return (m.timestamp, m.arbitration_id, bytes(m.data), m.is_rx, m.channel)


def test_send_inside_the_lane_is_the_event_engine(make_toy_bus: Any) -> None:
    """ACT_CMD sent in the middle of a DAQ tick goes out inside recv's fast lane: the frames after
    it are delayed by its wire time and the servo takes the command once it has passed, exactly
    as in the event-per-frame engine (counters, host log and servo state read in between)."""
    fast, general = _two_buses(make_toy_bus)
    seen = _open_lane(fast)
    assert [_key(m) for m in seen] == [_key(general.recv(timeout=0.05)) for _ in seen]
    cmd = can.Message(arbitration_id=0x50, data=bytes([0, 0, 0, 0, 1, 0, 0, 0]), is_extended_id=False)
    for bus in (fast, general):
        bus.send(cmd)
    assert fast._ready and fast._lane_host is not None  # still open, the command inside it
    assert fast.host_frames_on_wire == general.host_frames_on_wire == ()  # not on the wire yet
    assert fast.servo.commands_accepted == general.servo.commands_accepted == 0
    nxt = [bus.recv(timeout=0.05) for bus in (fast, general)]
    assert _key(nxt[0]) == _key(nxt[1]) and nxt[0].timestamp > seen[-1].timestamp
    assert fast.host_frames_on_wire == general.host_frames_on_wire == ((0x50, bytes(cmd.data)),)
    assert fast.servo.commands_accepted == general.servo.commands_accepted == 1
    # a run of commands, some sent twice in one tick (the second one takes the general engine)
    for i in range(400):
        msgs = [bus.recv(timeout=0.05) for bus in (fast, general)]
        assert _key(msgs[0]) == _key(msgs[1]), i
        if i % 3 == 0:
            for _ in range(1 + (i % 9 == 0)):
                data = bytes([i & 0xFF, 0, 0, 0, 0, 0, 0, (i // 3) & 0xFF])
                for bus in (fast, general):
                    bus.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
    assert fast.stats == general.stats
    assert fast.host_frames_on_wire == general.host_frames_on_wire
    assert fast.servo.transitions == general.servo.transitions


def test_lane_respects_short_timeouts(make_toy_bus: Any) -> None:
    """A timeout shorter than the wait for the next prepared frame returns None, as the engine does."""
    bus = make_toy_bus()
    _open_lane(bus)
    assert bus.recv(timeout=0.0) is None
    t = bus.sim_time
    nxt = bus.recv(timeout=0.01)
    assert nxt is not None and nxt.timestamp > t


def test_generated_decoders_equal_cantools() -> None:
    """The scalar codec's generated decoders (floats, cantools' types, values + alive, tuples)
    decode what cantools decodes."""
    dbc = dbc_layout(resolve_dbc_path(load_rig("uts-half-car")))
    rng = np.random.default_rng(7)
    for layout in dbc.messages.values():
        codec = dbc.codec(layout)
        assert codec.compiled and codec.decode_exact is not None and codec.decode_values is not None
        for _ in range(300):
            data = bytes(rng.integers(0, 256, layout.length, dtype=np.uint8))
            fast = codec.decode(data)
            ref = codec.message.decode(data, decode_choices=False)
            assert fast == pytest.approx(ref, rel=1e-12, abs=1e-12)
            assert all(type(v) is float for v in fast.values())
            exact = codec.decode_exact(data)
            assert exact == ref and all(type(exact[k]) is type(ref[k]) for k in ref)
            values, alive = codec.decode_values(data)
            assert values == {k: float(v) for k, v in ref.items() if k != "alive_counter"}
            assert alive == ref.get("alive_counter")
            names = (*layout.signal_names[::-1], "not_a_signal")  # any order, a missing name
            as_tuple = codec.tuple_decoder(names)
            assert as_tuple is not None
            assert as_tuple(data) == (*(fast[n] for n in names[:-1]), 0.0)


def test_compiled_stuff_count_equals_python(make_toy_bus: Any) -> None:
    from hisrig.drivers.simbus.engine import _stuff_kernel, _wire_table

    kernel = _stuff_kernel()
    if kernel is None:
        pytest.skip("numba missing")
    rng = np.random.default_rng(9)
    for _ in range(3000):
        ext = bool(rng.integers(2))
        fid = int(rng.integers(1 << 29)) if ext else int(rng.integers(1 << 11))
        n = int(rng.integers(9))
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8)) if rng.random() < 0.7 else bytes([255] * n)
        _, _, crc, packed = _classic_header(fid, ext, False, n)
        word = int.from_bytes(data, "little")
        got = kernel(word & 0xFFFFFFFF, word >> 32, n, crc, packed, _wire_table())
        assert got == _classic_exact_stuff(fid, data, ext, False, n)


def test_read_sensor_array_equals_read_sensor_values() -> None:
    sim_mod = pytest.importorskip("hisrig.sim")
    from hisrig.model.params import load_rig

    rig = load_rig("uts-half-car")
    a, b = sim_mod.RigSimulator(rig, seed=5), sim_mod.RigSimulator(rig, seed=5)
    out = np.zeros(len(sim_mod.SENSOR_SIGNALS))
    a.set_pad_target(left=0.002)
    b.set_pad_target(left=0.002)
    for k in range(1, 5000, 7):  # across a noise block refill
        a.advance(k * 1e-4)
        b.advance(k * 1e-4)
        a.read_sensor_array(out)
        assert out.tolist() == b.read_sensor_values()
    assert a.truth() == b.truth()


class _ToySource:
    t = 0.0

    def advance(self, t_end: float) -> None:
        self.t = t_end

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        pass

    def set_actuator_enabled(self, enabled: bool) -> None:
        pass

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None:
        pass

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None:
        pass

    def read_sensors(self) -> dict[str, float]:
        return {"road_left": 1e-3 * math.sin(self.t)}


def test_lane_with_a_reader_thread_and_a_sending_thread(make_toy_bus: Any) -> None:
    """A reader thread (as can.Notifier) and a thread that sends and reads stats: every frame is
    received once, in order, and the counters agree with what the reader got."""
    import threading

    bus = make_toy_bus()
    got: list[can.Message] = []
    sent = [0]
    stop = threading.Event()
    wall_end = time.monotonic() + 30.0

    def reader() -> None:
        while not stop.is_set():
            msg = bus.recv(timeout=0.002)
            if msg is not None:
                got.append(msg)
            if (bus.sim_time > 0.3 and sent[0] >= 20) or time.monotonic() > wall_end:
                return
            if bus.sim_time > 0.3:
                time.sleep(0.001)  # let the sender catch up (a loaded machine schedules unfairly)

    th = threading.Thread(target=reader)
    th.start()
    alive = 0
    next_send = 0.0
    try:
        while th.is_alive():
            if bus.sim_time >= next_send:  # ACT_CMD every 2 ms of simulated time
                data = bytes([0, 0, 0, 0, alive, 0, 0, 0])
                bus.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
                alive = (alive + 1) & 0xFF
                next_send = bus.sim_time + 0.002  # never a burst: the host queue stays short
                sent[0] += 1
            bus.stats  # noqa: B018 - settles the lane from this thread
            time.sleep(0)
    finally:
        stop.set()
        th.join()
    stamps = [m.timestamp for m in got]
    assert len(got) > 500 and stamps == sorted(stamps) and len(set(map(id, got))) == len(got)
    assert bus.stats["frames_received"] == len(got)
    assert sent[0] >= 20 and bus.stats["tx_sent"]["host"] >= sent[0] - 2


def _command_run(bus: Any, seconds: float) -> tuple[list[tuple[Any, ...]], dict[str, Any]]:
    """Frames seen by a consumer that enables, moves, sends out-of-stroke setpoints, disables."""
    cmd = bus.dbc.database.get_message_by_name("ACT_CMD")
    seen: list[tuple[Any, ...]] = []
    next_cmd, alive = 0.0, 0
    while True:
        msg = bus.recv(timeout=0.05)
        if msg is None or msg.timestamp >= seconds:
            break
        seen.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
        t = msg.timestamp
        if t >= next_cmd:
            phase = int(t / 0.05) % 4  # disabled, enabled and moving, out of stroke, disabled again
            setpoint = 0.08 if phase == 2 else 0.003 * math.sin(2 * math.pi * 7 * t)
            enable = int(phase in (1, 2))
            data = cmd.encode({"actuator_setpoint": setpoint, "enable": enable, "alive_counter": alive})
            bus.send(can.Message(arbitration_id=cmd.frame_id, data=data, is_extended_id=False))
            alive = (alive + (0 if int(t * 1000) % 17 == 0 else 1)) & 0xFF  # some repeated counters
            next_cmd += 0.002
    return seen, bus.stats


def test_lazy_servo_advance_gives_the_same_frames_as_the_eager_one() -> None:
    """With the real simulator, a command that changes nothing no longer advances it at its
    arrival: the frames, counters and final physical state stay identical."""
    pytest.importorskip("hisrig.sim")
    results = []
    for lazy in (True, False):
        with SimulatedRigBus("rig0", seed=2) as bus:
            assert bus._lazy_servo
            if not lazy:  # the eager servo node: advance at every command's arrival
                bus._lazy_servo = False
                bus.servo._sim = bus._sim
            seen, stats = _command_run(bus, 0.25)
            bus.advance(0.0015)  # to the next DAQ tick: both integrators at the same time
            sim: Any = bus.simulator
            results.append((seen, stats, sim.truth()))
    assert results[0][0] == results[1][0]
    assert results[0][1] == results[1][1]
    assert results[0][1]["servo_state"] in ("disabled", "holding", "fault")
    assert results[0][2] == results[1][2]
