"""SensorStream contract on ``virtual`` and ``hisrig_sim``; drop, gap and timing statistics."""

from __future__ import annotations

import itertools
import time
import uuid
from collections.abc import Callable
from typing import Any

import can
import pytest

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.sensors import BusClock, SensorStream
from hisrig.errors import FrameDecodeError
from hisrig.frames import ActuatorStatus, SensorFrame

pytestmark = pytest.mark.timeout(60)
CODEC = FrameCodec()


def test_contract_recv_decodes_canonical_signals(bus_pair: Any) -> None:
    stream = SensorStream(bus_pair.bus, CODEC)
    bus_pair.emit(50)
    frames = list(stream.iter_frames(timeout=0.5, max_frames=50))
    assert len(frames) == 50
    for f in frames:
        assert isinstance(f, SensorFrame)
        assert f.arbitration_id in bus_pair.far_ids
        assert set(f.signals) == set(CODEC.layout(f.arbitration_id).value_names)
        assert "alive_counter" not in f.signals
    ts = [f.timestamp for f in frames]
    assert ts == sorted(ts)
    st = stream.stats
    assert st.frames >= 50 and st.missing == 0 and st.gaps == 0 and st.decode_errors == 0
    last = stream.clock.last
    assert last is not None and (last == pytest.approx(ts[-1]) or last >= ts[-1])
    assert isinstance(frames[-1], SensorFrame)
    assert set(stream.latest) >= set(frames[-1].signals)


def test_virtual_gaps_duplicates_and_unknown_ids() -> None:
    channel = uuid.uuid4().hex
    with can.Bus(channel, interface="virtual") as bus, can.Bus(channel, interface="virtual") as far:
        for c in [0, 1, 2, 5, 6, 6, 7, 200]:
            far.send(CODEC.encode_signals("RIG_OIL", {"oil_temperature": 40.0, "alive_counter": c}))
        far.send(can.Message(arbitration_id=0x7FF, data=b"\x00", is_extended_id=False))
        far.send(can.Message(arbitration_id=0x100, data=bytes(3), is_extended_id=False))  # bad DLC
        stream = SensorStream(bus, CODEC, errors="count")
        frames = list(stream.iter_frames(timeout=0.2))
        assert len(frames) == 8
        assert isinstance(frames[0], SensorFrame)
        assert frames[0].signals == {"oil_temperature": 40.0}
        st = stream.stats
        oil = st.per_id[0x180]
        assert (oil.frames, oil.gaps, oil.missing, oil.duplicates) == (8, 2, 2 + 192, 1)
        assert st.unknown == 1 and st.decode_errors == 1 and st.missing == 194
        d = st.to_dict()
        assert d["per_id"]["0x180"]["missing"] == 194 and d["unknown"] == 1


def test_strict_stream_raises_with_the_id() -> None:
    channel = uuid.uuid4().hex
    with can.Bus(channel, interface="virtual") as bus, can.Bus(channel, interface="virtual") as far:
        far.send(can.Message(arbitration_id=0x321, data=b"\x00", is_extended_id=False))
        far.send(can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False))
        stream = SensorStream(bus, CODEC)
        with pytest.raises(FrameDecodeError, match="0x321"):
            stream.recv(timeout=0.5)
        with pytest.raises(FrameDecodeError, match="expected dlc=7, got dlc=8"):
            stream.recv(timeout=0.5)
        assert stream.recv(timeout=0.05) is None


def test_timing_statistics_from_timestamps() -> None:
    stream = SensorStream(None, CODEC)
    t = 100.0
    for c in range(20):
        dt = 0.004 if c == 10 else 0.001  # one late frame (4 cycles)
        t += dt
        msg = CODEC.encode_signals(
            "RIG_ROAD", {"road_left": 0.0, "road_right": 0.0, "actuator_force": 0.0, "alive_counter": c}
        )
        msg.timestamp = t
        stream.on_message_received(msg)
    s = stream.stats.per_id[0x100]
    assert s.frames == 20 and s.late == 1 and s.missing == 0
    assert s.max_interval_s == pytest.approx(0.004)
    assert s.mean_interval_s == pytest.approx((t - 100.001) / 19)
    assert stream.latest_time("road_left") == pytest.approx(t)
    with pytest.raises(ValueError, match="no bus"):
        stream.recv()
    stream.reset_stats()
    assert stream.stats.frames == 0


def test_stream_under_a_notifier_with_error_frames() -> None:
    channel = uuid.uuid4().hex
    seen: list[Any] = []
    with can.Bus(channel, interface="virtual") as bus, can.Bus(channel, interface="virtual") as far:
        stream = SensorStream(None, CODEC, errors="count", on_frame=seen.append)
        notifier = can.Notifier(bus, [stream])
        try:
            for c in range(10):
                far.send(CODEC.encode_signals("RIG_OIL", {"oil_temperature": 20.0 + c, "alive_counter": c}))
            far.send(can.Message(arbitration_id=0x100, is_error_frame=True, is_extended_id=False))
            deadline = time.time() + 120  # ends a hang only: the loop waits for the frames
            while stream.stats.frames < 10 and time.time() < deadline:
                time.sleep(0.01)
        finally:
            notifier.stop()
        time.sleep(0.01)
        assert stream.stats.frames == 10 and stream.stats.error_frames == 1
        assert stream.latest["oil_temperature"] == pytest.approx(29.0)
        assert len(seen) == 10


def test_hisrig_sim_drops_are_counted_exactly(make_toy_bus: Callable[..., Any]) -> None:
    bus = make_toy_bus(faults="drop:0x101=0.2", seed=3)
    stream = SensorStream(bus, CODEC, include_actuator=True)
    frames = list(stream.iter_frames(timeout=0.5, max_frames=6000))
    assert any(isinstance(f, ActuatorStatus) for f in frames)
    st = stream.stats
    disp = st.per_id[0x101]
    road = st.per_id[0x100]
    assert road.missing == 0 and road.late == 0
    assert road.mean_interval_s == pytest.approx(0.001, rel=1e-3)
    dropped = bus.stats["dropped_fault"]
    assert dropped > 100
    # every lost frame of 0x101 is seen through its alive counter (runs of 256 are improbable)
    assert disp.missing + disp.frames == road.frames or abs(disp.missing + disp.frames - road.frames) <= 1
    assert disp.missing == pytest.approx(dropped, abs=1)
    assert disp.late > 0


def test_virtual_time_recv_ignores_the_wall_clock(
    make_toy_bus: Callable[..., Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """On a virtual-time bus the timeout is bus time: a wall clock that races ahead (a starved or
    compiling host) never ends the wait while the bus still delivers frames."""
    from hisrig.drivers import sensors

    wall = iter(range(0, 10**9, 1000))  # every reading of the wall clock is 1000 s later
    monkeypatch.setattr(sensors.time, "perf_counter", lambda: float(next(wall)))
    bus = make_toy_bus()
    assert bus.timeouts_in_bus_time
    stream = SensorStream(bus, CODEC)
    frames = [stream.recv(timeout=0.01) for _ in range(50)]
    assert all(isinstance(f, SensorFrame) for f in frames)


def test_sensor_rate_and_oil_period_on_hisrig_sim(make_toy_bus: Callable[..., Any]) -> None:
    bus = make_toy_bus()
    stream = SensorStream(bus, CODEC)
    for _ in stream.iter_frames(timeout=0.5, max_frames=6 * 1000):
        pass
    st = stream.stats
    assert st.per_id[0x180].mean_interval_s == pytest.approx(0.1, rel=1e-3)
    assert st.per_id[0x104].mean_interval_s == pytest.approx(0.001, rel=1e-3)
    assert st.missing == 0 and st.decode_errors == 0


def test_bus_clock() -> None:
    clock = BusClock()
    assert clock.last is None
    assert abs(clock.now() - time.time()) < 1.0
    clock.update(5.0)
    clock.update(4.0)  # never goes back
    assert clock.last == 5.0 and clock.now(extrapolate=False) == 5.0
    assert clock.now() >= 5.0


def test_bus_clock_follows_the_least_delayed_frames(monkeypatch: pytest.MonkeyPatch) -> None:
    """Frames that arrive late (a batch over a network) neither pull the estimate back nor make
    ``now()`` decrease; a slower bus clock is followed at ``DECAY``."""
    from hisrig.drivers import sensors

    perf = [100.0]
    monkeypatch.setattr(sensors.time, "perf_counter", lambda: perf[0])
    clock = BusClock()
    clock.update(5.0)  # on time: bus - wall = -95
    perf[0] = 100.010
    clock.update(5.005)  # arrived 5 ms after it was stamped
    assert clock.now() == pytest.approx(5.010 - clock.DECAY * 0.010)
    perf[0] = 100.011
    clock.update(5.011)  # on time again
    assert clock.now() == pytest.approx(5.011)
    seen = [clock.now()]
    for k in range(1, 200):  # the bus stops (a stalled server): now() still never goes back
        perf[0] = 100.011 + 0.001 * k
        clock.update(5.011 + 0.0001 * k)  # its clock creeps at a tenth of the wall clock
        seen.append(clock.now())
    assert all(b >= a for a, b in itertools.pairwise(seen))
    assert seen[-1] == pytest.approx(5.011 + 0.199 * (1 - clock.DECAY))


def test_stream_option_errors() -> None:
    with pytest.raises(ValueError, match="errors="):
        SensorStream(None, CODEC, errors="ignore")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="late_factor"):
        SensorStream(None, CODEC, late_factor=1.0)


def test_stream_over_socketcand_loopback(make_toy_bus: Callable[..., Any]) -> None:
    """The same stream on python-can's socketcand client, served by hisrig's loopback server."""
    from hisrig.drivers.socketcand import SocketcandServer

    sim = make_toy_bus(realtime=True)
    with SocketcandServer(sim).start() as server:
        client = can.Bus(interface="socketcand", host="127.0.0.1", port=server.port, channel="rig0")
        try:
            stream = SensorStream(client, CODEC)
            frames = list(stream.iter_frames(timeout=2.0, max_frames=600))
        finally:
            client.shutdown()
        server_dropped = server.stats["dropped"]
    assert len(frames) == 600
    st = stream.stats
    assert st.decode_errors == 0 and st.unknown == 0
    assert st.per_id[0x100].frames >= 90
    # No silent loss.  On a loaded machine the paced rig may outrun its reader, and its bounded
    # queues then drop frames -- counted, as on a real adapter (a run under load lost one
    # RIG_ROAD frame and the old "missing == 0" failed).  Every frame the stream misses must
    # be one the bus or the server counted; with nothing counted, nothing may be missing.
    sim_stats = sim.stats
    counted = sim_stats["rx_overflow"] + sum(sim_stats["tx_dropped"].values()) + server_dropped
    assert sim_stats["dropped_fault"] == 0
    assert st.missing <= counted, f"{st.missing} frames missing, {counted} counted ({sim_stats}, {server_dropped=})"
    assert isinstance(frames[-1], SensorFrame)
    assert set(frames[-1].signals) <= set(CODEC.sensor_signals)


@pytest.mark.hardware
def test_stream_on_real_adapter() -> None:
    """``-m hardware`` with HISRIG_CAN_INTERFACE / HISRIG_CAN_CHANNEL [/ HISRIG_CAN_BITRATE] set."""
    import os

    iface = os.environ.get("HISRIG_CAN_INTERFACE")
    channel = os.environ.get("HISRIG_CAN_CHANNEL")
    if not iface or not channel:
        pytest.skip("set HISRIG_CAN_INTERFACE and HISRIG_CAN_CHANNEL")
    kwargs: dict[str, Any] = {}
    if os.environ.get("HISRIG_CAN_BITRATE"):
        kwargs["bitrate"] = int(os.environ["HISRIG_CAN_BITRATE"])
    with can.Bus(channel, interface=iface, **kwargs) as bus:
        stream = SensorStream(bus, CODEC, errors="count")
        frames = list(stream.iter_frames(timeout=1.0, max_frames=5000))
    assert frames, "no sensor frames from the rig"
    st = stream.stats
    assert st.decode_errors == 0
    for s in st.per_id.values():
        cycle = CODEC.layout(s.arbitration_id).cycle_time_s
        if cycle and s.frames > 10:
            assert s.mean_interval_s == pytest.approx(cycle, rel=0.05)
