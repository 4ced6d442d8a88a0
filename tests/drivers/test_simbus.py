"""SimulatedRigBus mechanics: encoding, timing on the wire, arbitration, queues, faults, determinism."""

from __future__ import annotations

import itertools
import time
from collections import Counter
from typing import Any

import can
import cantools
import pytest

from hisrig.drivers.bus_timing import frame_bits, frame_duration_ns
from hisrig.drivers.simbus import FaultSpec, SimulatedRigBus, parse_faults
from hisrig.model.params import load_rig, resolve_dbc_path

DB = cantools.database.load_file(str(resolve_dbc_path(load_rig())))
CMD = DB.get_message_by_name("ACT_CMD")
SENSOR_IDS = (0x100, 0x101, 0x102, 0x103, 0x104, 0x180)


def _collect(bus: Any, duration_s: float) -> list[can.Message]:
    out = []
    while True:
        msg = bus.recv(timeout=duration_s)
        if msg is None or msg.timestamp > duration_s:
            return out
        out.append(msg)


def _cmd(setpoint: float, enable: bool, alive: int) -> can.Message:
    data = CMD.encode({"actuator_setpoint": setpoint, "enable": int(enable), "alive_counter": alive})
    return can.Message(arbitration_id=CMD.frame_id, data=data, is_extended_id=False)


# -- frames and encoding ------------------------------------------------------------------


def test_sensor_frames_rates_counters_and_decoding(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    msgs = _collect(bus, 0.2)
    counts = Counter(m.arbitration_id for m in msgs)
    for fid in SENSOR_IDS[:5]:
        assert counts[fid] == 200  # 1 kHz
    assert counts[0x180] == 2  # 100 ms
    assert counts[0x60] == 20  # ACT_STATUS every 10 ms
    for fid in SENSOR_IDS:
        frames = [m for m in msgs if m.arbitration_id == fid]
        alive = [DB.decode_message(fid, m.data)["alive_counter"] for m in frames]
        assert alive == [i % 256 for i in range(len(frames))]
        assert all(m.dlc == DB.get_message_by_frame_id(fid).length for m in frames)
    # the DAQ frames carry the source's values, quantised by the DBC scaling
    last = {m.arbitration_id: DB.decode_message(m.arbitration_id, m.data) for m in msgs}
    assert last[0x180]["oil_temperature"] == pytest.approx(25.0, abs=0.1)
    assert last[0x103]["pressure_left_top"] == pytest.approx(20e5, abs=2e4)
    assert last[0x60]["actuator_state"] == "disabled"


def test_fast_encoder_matches_cantools(make_toy_bus: Any, toy_source: Any) -> None:
    bus = make_toy_bus()
    src = toy_source(3)
    for _ in range(50):
        src.advance(src.t + 0.0137)
        values = src.read_sensors()
        for p in bus._periodic:
            codec = p.codec
            data = codec.encode(values, 17)
            msg = codec.message
            wanted = {s.name: values.get(s.name, 0.0) for s in msg.signals}
            wanted["alive_counter"] = 17
            assert data == msg.encode(wanted), msg.name
            decoded = codec.decode(data)
            ref = msg.decode(data, decode_choices=False)
            assert decoded == pytest.approx(ref)


def test_out_of_range_values_saturate(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    codec = bus.dbc.codec(bus.dbc.by_name("RIG_ROAD"))
    data = codec.encode({"road_left": 1.0, "road_right": -1.0, "actuator_force": float("nan")}, 0)
    got = DB.decode_message(0x100, data)
    assert got["road_left"] == pytest.approx(0.065534)
    assert got["road_right"] == pytest.approx(-0.065536)
    assert got["actuator_force"] == 0


# -- the wire --------------------------------------------------------------------------------


def _durations_ok(msgs: list[can.Message], bitrate: int, stuffing: str = "exact") -> None:
    for prev, msg in itertools.pairwise(msgs):
        bits = frame_bits(msg.arbitration_id, bytes(msg.data), stuffing=stuffing)  # type: ignore[arg-type]
        dur = frame_duration_ns(bits, bitrate) * 1e-9
        assert msg.timestamp - prev.timestamp >= dur - 1e-12, (prev, msg)


def test_frames_never_overlap_and_take_their_bit_time(make_toy_bus: Any) -> None:
    bus = make_toy_bus(bitrate=250_000, sensor_rate_hz=200.0)
    msgs = _collect(bus, 0.05)
    _durations_ok(msgs, 250_000)
    # back to back within a DAQ burst: exactly one frame time apart
    burst = [m for m in msgs if 0.010 <= m.timestamp < 0.013 and m.arbitration_id in SENSOR_IDS[:5]]
    assert [m.arbitration_id for m in burst] == list(SENSOR_IDS[:5])
    for prev, msg in itertools.pairwise(burst):
        bits = frame_bits(msg.arbitration_id, bytes(msg.data))
        assert msg.timestamp - prev.timestamp == pytest.approx(bits.total * 4e-6, abs=1e-9)


def test_worst_case_stuffing_mode(make_toy_bus: Any) -> None:
    bus = make_toy_bus(stuffing="worst")
    msgs = _collect(bus, 0.01)
    first = next(m for m in msgs if m.arbitration_id == 0x100)
    assert first.timestamp == pytest.approx(
        frame_bits(0x100, bytes(7), stuffing="worst").total * 1e-6 - 3e-6 + _status_time(msgs)
    )


def _status_time(msgs: list[can.Message]) -> float:
    status = msgs[0]
    assert status.arbitration_id == 0x60  # lowest id at t = 0 wins arbitration
    return status.timestamp + 3e-6


def test_overload_delivers_wire_capacity_without_starving_low_ids(make_toy_bus: Any) -> None:
    # 5 frames x 3 kHz = 15k frames/s offered to a 1 Mbit/s bus that carries about 8k/s
    bus = make_toy_bus(sensor_rate_hz=3000.0)
    duration = 0.5
    sent = 0
    received = []
    while bus.sim_time < duration:
        msg = bus.recv(timeout=0.1)
        assert msg is not None
        received.append(msg)
        if bus.sim_time >= 0.002 * sent:  # ACT_CMD at 500 Hz from hisrig
            bus.send(_cmd(0.0, False, sent % 256))
            sent += 1
    stats = bus.stats
    assert stats["bus_load"] == pytest.approx(1.0, abs=0.01)
    # the wire was never idle: the frames' own bit times add up to the elapsed time
    frames = [(m.arbitration_id, bytes(m.data)) for m in received] + list(bus.host_frames_on_wire)
    busy = sum(frame_duration_ns(frame_bits(fid, data), 1_000_000) for fid, data in frames) * 1e-9
    assert busy == pytest.approx(stats["sim_time_s"], abs=2e-4)
    assert stats["frames_on_wire"] / stats["sim_time_s"] > 8000  # about 1e6 / 115 bits
    per_id = stats["per_id"]
    assert per_id[0x60] == pytest.approx(100 * duration, abs=2)  # status never starved
    assert per_id[0x100] == pytest.approx(3000 * duration, abs=3)  # lowest sensor id at full rate
    assert per_id[0x101] == pytest.approx(3000 * duration, abs=3)
    assert per_id.get(0x104, 0) < 0.5 * 3000 * duration  # the highest ids lose
    assert stats["tx_dropped"]["daq"] > 0
    assert stats["tx_dropped"]["host"] == 0
    assert sent - 1 <= sum(1 for fid, _ in bus.host_frames_on_wire if fid == 0x50) <= sent
    offered = 5 * 3000 * duration + 100 * duration + sent + 5
    assert stats["frames_on_wire"] + stats["tx_dropped"]["daq"] == pytest.approx(offered, abs=40)


def test_bounded_rx_queue_counts_overflow(make_toy_bus: Any) -> None:
    bus = make_toy_bus(rx_queue_size=10)
    bus.advance(0.01)
    stats = bus.stats
    assert stats["frames_received"] == 10
    assert stats["rx_overflow"] == stats["frames_on_wire"] - 10 > 0


def test_host_tx_queue_full_raises(make_toy_bus: Any) -> None:
    bus = make_toy_bus(tx_queue_size=4)
    for i in range(4):
        bus.send(_cmd(0.0, False, i))
    with pytest.raises(can.CanOperationError, match="transmit queue full"):
        bus.send(_cmd(0.0, False, 4))
    assert bus.stats["tx_rejected"] == 1
    bus.advance(0.01)
    assert len(bus.host_frames_on_wire) == 4


def test_host_frames_win_arbitration_and_echo(make_toy_bus: Any) -> None:
    bus = make_toy_bus(receive_own_messages=True)
    bus.advance(0.0009)  # just before the 1 ms DAQ burst
    bus.send(_cmd(0.0, False, 0))
    bus.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
    msgs = _collect(bus, 0.003)
    ids = [m.arbitration_id for m in msgs if m.timestamp > 0.0009]
    assert ids.index(0x50) < ids.index(0x100)  # 0x50 wins over the sensor burst
    echo = next(m for m in msgs if m.arbitration_id == 0x50)
    assert not echo.is_rx
    assert ids.index(0x7FF) > ids.index(0x104)  # 0x7FF loses to every sensor frame


def test_extended_and_fd_frames(make_toy_bus: Any) -> None:
    bus = make_toy_bus(fd=True, data_bitrate=5_000_000, receive_own_messages=True)
    bus.set_filters([{"can_id": 0x1ABCDE, "can_mask": 0x1FFFFFFF, "extended": True}])
    bus.send(
        can.Message(
            arbitration_id=0x1ABCDE,
            data=bytes(64),
            is_extended_id=True,
            is_fd=True,
            bitrate_switch=True,
        )
    )
    msg = bus.recv(timeout=0.01)
    assert msg is not None and msg.is_fd and msg.is_extended_id and len(msg.data) == 64
    classic = make_toy_bus()
    with pytest.raises(can.CanOperationError, match="CAN FD"):
        classic.send(can.Message(arbitration_id=1, data=bytes(12), is_fd=True))


# -- time --------------------------------------------------------------------------------------


def test_same_seed_same_frames_bit_identical(make_toy_bus: Any) -> None:
    def run(seed: int) -> list[tuple[float, int, bytes]]:
        bus = make_toy_bus(seed=seed, faults="drop=0.01,error=0.001")
        out = []
        while (msg := bus.recv(timeout=1.0)) is not None and msg.timestamp <= 0.5:
            out.append((msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_error_frame))
            if len(out) % 40 == 0:
                bus.send(_cmd(0.001 * (len(out) % 5), True, (len(out) // 40) % 256))
        return out

    a, b, c = run(1), run(1), run(2)
    assert len(a) > 2500
    assert a == b
    assert a != c
    data_a = [x[2] for x in a if x[1] == 0x102]
    data_c = [x[2] for x in c if x[1] == 0x102]
    assert data_a != data_c  # different noise


def test_virtual_recv_timeout_is_simulated_time(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    bus.set_filters([{"can_id": 0x7FF, "can_mask": 0x7FF}])
    t0 = time.perf_counter()
    assert bus.recv(timeout=2.0) is None
    assert bus.sim_time == pytest.approx(2.0)
    assert time.perf_counter() - t0 < 30.0  # 2 s simulated go much faster than 2 s ... on any machine


def test_realtime_pacing_follows_the_clock(make_toy_bus: Any) -> None:
    """The paced bus never runs ahead of the wall clock; it may lag behind it (a starved host),
    and then every second it lags is counted as clock slip: simulated time plus slip is the
    wall time since the bus started, from either side."""
    before = time.perf_counter()
    bus = make_toy_bus(realtime=True)
    created = time.perf_counter()
    msgs = []
    while time.perf_counter() - created < 0.3:
        msg = bus.recv(timeout=0.1)
        if msg is not None:
            msgs.append(msg)
    asked = time.perf_counter()
    sim = bus.sim_time  # runs the simulation up to the clock
    answered = time.perf_counter()
    slip = bus.stats["clock_slip_s"]
    assert msgs
    assert msgs[-1].timestamp <= answered - before  # never ahead of the clock
    assert sim <= answered - before + 1e-6
    assert sim + slip >= asked - created - 1e-6  # behind only by what was counted


def test_start_time_offsets_timestamps(make_toy_bus: Any) -> None:
    bus = make_toy_bus(start_time=1_700_000_000.0)
    msg = bus.recv(timeout=0.01)
    assert msg is not None and msg.timestamp == pytest.approx(1_700_000_000.0 + 123e-6, abs=1e-5)


# -- faults ----------------------------------------------------------------------------------


def test_fault_spec_parsing() -> None:
    spec = parse_faults("drop=0.01, drop:0x101=0.5, error=0.001, silent=0x102@2.0-3.5, silent=daq@4, busoff=5")
    assert spec == FaultSpec(
        drop=0.01,
        drop_ids={0x101: 0.5},
        error=0.001,
        silent=((0x102, 2.0, 3.5), ("daq", 4.0, None)),
        bus_off=((5.0, None),),
    )
    assert parse_faults({"drop": 0.1, "silent": [(0x101, 1.0, None)]}).silent == ((0x101, 1.0, None),)
    assert parse_faults("silent:0x060@0.3-").silent == ((0x60, 0.3, None),)
    assert not parse_faults(None).any
    for bad, match in [("drop=2", "probability"), ("bogus=1", "unknown fault"), ("silent=0x1", "ID@START"),
                       ("silent=zz@1", "frame id"), ("busoff=3-2", "after the start"), ("drop", "KEY=VALUE")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            parse_faults(bad)
    with pytest.raises(ValueError, match="unknown key"):
        parse_faults({"dropp": 0.1})


def test_drop_fault_by_id_gaps_alive_counter(make_toy_bus: Any) -> None:
    bus = make_toy_bus(faults="drop:0x101=0.3")
    msgs = _collect(bus, 0.5)
    counters = [DB.decode_message(0x101, m.data)["alive_counter"] for m in msgs if m.arbitration_id == 0x101]
    assert 250 < len(counters) < 450
    gaps = sum((b - a) % 256 - 1 for a, b in itertools.pairwise(counters))
    assert gaps + len(counters) == pytest.approx(500, abs=1)
    leading = counters[0]  # frames lost before the first one received
    assert 0 <= bus.stats["dropped_fault"] - gaps - leading <= 2  # + the ones after the last
    assert Counter(m.arbitration_id for m in msgs)[0x100] == 500


def test_error_frames_are_delivered_and_frames_retransmitted(make_toy_bus: Any) -> None:
    bus = make_toy_bus(faults="error=0.05")
    msgs = _collect(bus, 0.2)
    errors = [m for m in msgs if m.is_error_frame]
    assert errors and bus.stats["error_frames"] == len(errors)
    assert bus.stats["retransmissions"] == len(errors)
    assert Counter(m.arbitration_id for m in msgs if not m.is_error_frame)[0x100] == 200  # nothing lost


def test_silent_sensor_node_and_window(make_toy_bus: Any) -> None:
    bus = make_toy_bus(faults="silent=0x102@0.1-0.2,silent=daq@0.3")
    msgs = _collect(bus, 0.4)
    t102 = [m.timestamp for m in msgs if m.arbitration_id == 0x102]
    assert not any(0.1005 < t < 0.2 for t in t102)
    assert any(0.2 < t < 0.3 for t in t102)
    assert not any(m.arbitration_id in SENSOR_IDS and m.timestamp > 0.3011 for m in msgs)
    assert any(m.arbitration_id == 0x60 and m.timestamp > 0.3 for m in msgs)  # the servo still talks


def test_bus_off_window(make_toy_bus: Any) -> None:
    bus = make_toy_bus(faults="busoff=0.05-0.1")
    bus.advance(0.04)
    assert bus.stats["frames_received"] > 200 and bus.state is can.BusState.ACTIVE
    bus.advance(0.02)
    assert bus.state is can.BusState.ERROR
    with pytest.raises(can.CanOperationError, match="bus-off"):
        bus.send(_cmd(0.0, False, 0))
    while bus.recv(timeout=0) is not None:  # what arrived before the bus-off
        pass
    msg = bus.recv(timeout=1.0)
    assert msg is not None and msg.timestamp > 0.1
    assert bus.state is can.BusState.ACTIVE
    assert bus.stats["bus_off_lost"] > 200


def test_blocking_recv_on_a_dead_bus_raises_instead_of_hanging(make_toy_bus: Any) -> None:
    bus = make_toy_bus(faults="busoff=0.0", max_block_s=0.5)
    from hisrig.errors import DriverTimeoutError

    with pytest.raises(DriverTimeoutError, match="simulated time"):
        bus.recv()


# -- free decay hooks, construction --------------------------------------------------------


def test_free_decay_hooks_forward_at_sim_time(make_toy_bus: Any) -> None:
    bus = make_toy_bus()
    bus.advance(0.25)
    bus.apply_body_force(500.0, 0.01, roll_arm_m=0.1)
    bus.release_from(0.01, 0.002)
    sim = bus.simulator
    assert sim.forces == [(pytest.approx(0.25), 500.0, 0.01)]
    assert sim.releases == [(pytest.approx(0.25), 0.01, 0.002)]


def test_constructor_validation(toy_source: Any) -> None:
    for kwargs, match in [({"sensor_rate_hz": 0}, "sensor_rate_hz"), ({"stuffing": "x"}, "stuffing"),
                          ({"tx_queue_size": 0}, "tx_queue_size"), ({"realtime": -1.0}, "realtime"),
                          ({"faults": "drop=7"}, "probability"), ({"servo": {"watchdog": 1}}, "unknown setting")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            SimulatedRigBus("rig0", simulator=toy_source(0), **kwargs)


def test_can_bus_entry_point_and_overrides(toy_source: Any) -> None:
    with can.Bus("rig0", interface="hisrig_sim", simulator=toy_source(0), overrides=["can.bitrate=500000"]) as bus:
        assert isinstance(bus, SimulatedRigBus)
        assert bus.bitrate == 500_000
        assert bus.rig.can.bitrate == 500_000
        msg = bus.recv(timeout=0.01)
        assert msg is not None and msg.channel == "rig0"


def test_real_simulator_same_seed_bit_identical() -> None:
    pytest.importorskip("hisrig.sim")

    def run(seed: int) -> list[tuple[float, int, bytes]]:
        with SimulatedRigBus("rig0", seed=seed) as bus:
            out = []
            while (msg := bus.recv(timeout=1.0)) is not None and msg.timestamp <= 0.5:
                out.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
                if msg.arbitration_id == 0x104 and len(out) % 10 == 0:
                    bus.send(_cmd(0.002 * min(1.0, msg.timestamp * 5), True, (len(out) // 10) & 0xFF))
            return out

    a, b, c = run(7), run(7), run(8)
    assert len(a) > 2500 and a == b
    press_a = [x[2] for x in a if x[1] == 0x103]
    press_c = [x[2] for x in c if x[1] == 0x103]
    assert press_a != press_c  # the sensor noise differs with the seed
    # exact stuffing: the payload (noise) moves frames on the wire by whole bit times
    assert [x[1] for x in a[:50]] == [x[1] for x in c[:50]]


def test_fast_message_equals_constructor() -> None:
    from hisrig.drivers._message import message as _message

    fast = _message(1.25, 0x101, False, b"\x01\x02", "rig0", True, False, False)
    ref = can.Message(
        timestamp=1.25, arbitration_id=0x101, is_extended_id=False, data=b"\x01\x02", channel="rig0", is_rx=True
    )
    assert fast.equals(ref, timestamp_delta=0.0)
    assert repr(fast) == repr(ref) and str(fast) == str(ref)


def test_speed_factor_paces_faster_than_the_clock(make_toy_bus: Any) -> None:
    bus = make_toy_bus(realtime=20.0, max_lag_s=None)  # strict: a loaded machine must not slip
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 0.2:
        bus.recv(timeout=0.05)
    wall = time.perf_counter() - t0
    assert bus.sim_time == pytest.approx(20.0 * wall, rel=0.25)
    with pytest.raises(can.CanOperationError, match="virtual time"):
        bus.advance(0.1)


def test_drivers_package_import_is_light() -> None:
    import subprocess
    import sys

    code = "import sys, hisrig.drivers; print('can' in sys.modules, 'cantools' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_paced_bus_waits_for_a_stalled_host_or_drops_when_strict(make_toy_bus: Any) -> None:
    tolerant = make_toy_bus(realtime=True)
    strict = make_toy_bus(realtime=True, max_lag_s=None, rx_queue_size=100)
    tolerant.recv(timeout=0.01)
    strict.recv(timeout=0.01)
    time.sleep(0.5)  # the host stalls
    tolerant.recv(timeout=0.01)
    strict.recv(timeout=0.01)
    slow, fast = tolerant.stats, strict.stats
    assert slow["clock_slip_s"] > 0.2 and slow["rx_overflow"] == 0
    assert fast["clock_slip_s"] == 0.0 and fast["rx_overflow"] > 1000


def test_remote_frames_keep_their_length(make_toy_bus: Any) -> None:
    bus = make_toy_bus(receive_own_messages=True)
    bus.set_filters([{"can_id": 0x321, "can_mask": 0x7FF}])
    bus.send(can.Message(arbitration_id=0x321, is_remote_frame=True, dlc=6, is_extended_id=False))
    msg = bus.recv(timeout=0.01)
    assert msg is not None and msg.is_remote_frame and msg.dlc == 6 and len(msg.data) == 0
