"""Benchmark of the simulated rig bus (``hisrig_sim``) against python-can's ``virtual`` interface.

Measured in the same run (medians of ``--repeat`` runs, the consumer variants interleaved):

* anchor: python-can ``virtual`` send + recv throughput (one sender bus, one receiver bus) [frames/s];
* anchor: the bare simulator at 1 kHz (``RigSimulator.advance_and_read``, as the bus samples it),
  real-time factor;
* **the benchmark**: ``hisrig_sim`` in virtual time with every sensor frame on the bus at 1 kHz
  (5 frames per ms + ACT_STATUS every 10 ms + oil temperature), read by a consumer that receives
  every frame with ``recv()`` and sends the ACT_CMD heartbeat every 2 ms through hisrig's own
  :meth:`FrameCodec.encode_command` (what the actuator commander sends: the alive counter and the
  payload encoded per frame): real-time factor per CPU second and per wall-clock second, frames
  per second, with exact and with worst-case stuffing;
* references: the same with a read-only consumer, with the heartbeat encoded by cantools and a
  ``can.Message`` per frame, and with the bus on a toy signal source (the bus machinery alone);
* CPU time per simulated second split by differences of runs: the physics alone, the sensor
  stream (the read-only consumer minus the physics), the ACT_CMD cycle on the bus side (the same
  frame sent every 2 ms, built once, minus the read-only run) and the consumer's encoding (the
  benchmark minus that).

The machine is shared, so the headline is per second of this process's CPU time
(``time.process_time``); on a quiet machine the wall-clock figure is the same.

Target: real-time factor >= 20 per CPU second; the last measured values are in the README's
*Benchmarks* section.  Usage::

    python benchmarks/bench_simbus.py [--seconds 2.0] [--repeat 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
import uuid
from typing import Any, cast

import can
import cantools

from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.simbus import SimulatedRigBus
from hisrig.model.params import load_rig, resolve_dbc_path

TARGET_RTF = 20.0


def bench_virtual(n: int) -> float:
    """python-can virtual: frames/s for send on one bus + recv on another."""
    channel = f"bench-{uuid.uuid4().hex}"
    tx = can.Bus(channel, interface="virtual")
    rx = can.Bus(channel, interface="virtual")
    msg = can.Message(arbitration_id=0x101, data=bytes(range(7)), is_extended_id=False)
    try:
        t0 = time.perf_counter()
        for _ in range(n):
            tx.send(msg)
            rx.recv(timeout=1.0)
        return n / (time.perf_counter() - t0)
    finally:
        tx.shutdown()
        rx.shutdown()


def bench_physics(seconds: float) -> float:
    """Bare simulator at 1 kHz sampling: simulated seconds per wall second."""
    from hisrig.sim import RigSimulator

    sim = RigSimulator(load_rig(), seed=0)
    sim.advance(0.01)  # compile / warm up
    n = round(seconds * 1000)
    t0 = time.perf_counter()
    base = sim.t
    for i in range(1, n + 1):
        sim.advance(base + i * 1e-3)
        sim.read_sensors()
    return seconds / (time.perf_counter() - t0)


def bench_physics_cpu(seconds: float) -> float:
    """As :func:`bench_physics`, per second of process CPU time, sampled as the bus samples
    (``advance_and_read``)."""
    import numpy as np

    from hisrig.sim import SENSOR_SIGNALS, RigSimulator

    sim = RigSimulator(load_rig(), seed=0)
    sim.advance(0.01)
    base = sim.t
    out = np.zeros(len(SENSOR_SIGNALS))
    c0 = time.process_time()
    for i in range(1, round(seconds * 1000) + 1):
        sim.advance_and_read(base + i * 1e-3, out)
    return seconds / (time.process_time() - c0)


class _Toy:
    """Constant-ish signal source: the bus machinery alone."""

    def __init__(self) -> None:
        self.t = 0.0
        self._k = 0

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
        self._k += 1
        s = math.sin(self._k * 0.01)
        return {
            "road_left": 1e-3 * s, "road_right": 0.0, "actuator_force": 100 * s,
            "body_disp_left": 2e-3 * s, "body_disp_right": -2e-3 * s, "body_acc_left": s,
            "body_acc_right": -s, "wheel_disp_left": 1e-3 * s, "wheel_disp_right": 0.0,
            "pressure_left_top": 20e5 + 1e4 * s, "pressure_left_bottom": 20e5 - 1e4 * s,
            "pressure_right_top": 20e5, "pressure_right_bottom": 20e5, "oil_temperature": 25.0,
            "actuator_position": 1e-3 * s,
        }  # fmt: skip


def bench_simbus(
    seconds: float, *, stuffing: str = "exact", toy: bool = False, commands: str = "codec"
) -> tuple[float, float, dict[str, Any]]:
    """Virtual-time consumer loop: returns (real-time factor, frames/s, bus stats).

    ``commands``: ``"codec"`` (the benchmark: ACT_CMD every 2 ms from hisrig's own
    :meth:`FrameCodec.encode_command`, as the actuator commander sends it, setpoint and alive
    counter encoded per frame), ``"cantools"`` (the same with a plain cantools ``encode`` and a
    ``can.Message`` per frame: a consumer that does not use hisrig's codec), ``"prebuilt"`` (the
    same frame sent every 2 ms, built once: the bus's share of the command cycle) or ``"none"``
    (a consumer that only reads).
    The bus stats carry ``cpu_rtf``: simulated seconds per second of this process's CPU time
    (insensitive to other load on the machine).
    """
    db = cast(cantools.database.can.Database, cantools.database.load_file(str(resolve_dbc_path(load_rig()))))
    cmd = db.get_message_by_name("ACT_CMD")
    codec = FrameCodec.from_rig(load_rig())
    prebuilt = can.Message(
        arbitration_id=0x50,
        data=cmd.encode({"actuator_setpoint": 0.0, "enable": 0, "alive_counter": 0}),
        is_extended_id=False,
    )
    kwargs: dict[str, Any] = {"simulator": _Toy()} if toy else {}
    with SimulatedRigBus("rig0", seed=0, stuffing=stuffing, **kwargs) as bus:  # type: ignore[arg-type]
        bus.advance(0.01)  # warm up
        while bus.recv(timeout=0) is not None:
            pass
        t_start = bus.sim_time
        t_end = t_start + seconds
        next_cmd = t_start
        alive = 0
        frames = 0
        t0 = time.perf_counter()
        c0 = time.process_time()
        sends = commands != "none"
        while True:
            msg = bus.recv(timeout=1.0)
            frames += 1
            if msg is None or msg.timestamp >= t_end:
                break
            if sends and msg.timestamp >= next_cmd:
                if commands == "codec":
                    bus.send(codec.encode_command(0.0, False, timestamp=msg.timestamp))
                elif commands == "cantools":
                    data = cmd.encode({"actuator_setpoint": 0.0, "enable": 0, "alive_counter": alive})
                    bus.send(can.Message(arbitration_id=0x50, data=data, is_extended_id=False))
                else:
                    bus.send(prebuilt)
                alive = (alive + 1) & 0xFF
                next_cmd += 0.002
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        stats = bus.stats
        stats["cpu_rtf"] = seconds / cpu
        return seconds / wall, frames / wall, stats


class _Const(_Toy):
    """A source whose sample costs nothing (one fixed dict): the bus's own cost."""

    def __init__(self) -> None:
        super().__init__()
        self._sample = _Toy().read_sensors()

    def read_sensors(self) -> dict[str, float]:
        return self._sample


def bench_bus_only_cpu(seconds: float) -> tuple[float, float]:
    """Read-only consumer on a constant source: (CPU ms per simulated s, CPU us per frame)."""
    with SimulatedRigBus("rig0", seed=0, simulator=_Const()) as bus:  # type: ignore[arg-type]
        bus.advance(0.01)
        while bus.recv(timeout=0) is not None:
            pass
        t_start = bus.sim_time
        t_end = t_start + seconds
        frames = 0
        c0 = time.process_time()
        while (msg := bus.recv(timeout=1.0)) is not None and msg.timestamp < t_end:
            frames += 1
        cpu = time.process_time() - c0
        return 1e3 * cpu / (bus.sim_time - t_start), 1e6 * cpu / frames


def bench_consumer_cpu(seconds: float) -> float:
    """The benchmark consumer's own work per simulated second (ACT_CMD encoding at 500 Hz) [ms]."""
    db = cast(cantools.database.can.Database, cantools.database.load_file(str(resolve_dbc_path(load_rig()))))
    cmd = db.get_message_by_name("ACT_CMD")
    n = round(seconds * 500)
    c0 = time.process_time()
    for alive in range(n):
        data = cmd.encode({"actuator_setpoint": 0.0, "enable": 0, "alive_counter": alive & 0xFF})
        can.Message(arbitration_id=0x50, data=data, is_extended_id=False)
    return 1e3 * (time.process_time() - c0) / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per run")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    def med(f: Any, *a: Any, **k: Any) -> Any:
        results = [f(*a, **k) for _ in range(args.repeat)]
        if isinstance(results[0], tuple):
            return (*(statistics.median(r[i] for r in results) for i in range(2)), results[-1][2])
        return statistics.median(results)

    la0 = os.getloadavg()[0]
    virtual_fps = med(bench_virtual, 20_000)
    physics_rtf = med(bench_physics, args.seconds)
    physics_cpu_rtf = med(bench_physics_cpu, args.seconds)
    bench_simbus(0.5)  # warm-up: numba's cache, the DBC
    # the consumer variants interleaved, so that a change of the machine's load hits all alike
    modes = ("codec", "none", "prebuilt", "cantools")
    runs: dict[str, list[tuple[float, float, dict[str, Any]]]] = {m: [] for m in modes}
    for _ in range(args.repeat):
        for m in modes:
            runs[m].append(bench_simbus(args.seconds, commands=m))

    def cpu_ms(mode: str) -> float:
        return statistics.median(1e3 / r[2]["cpu_rtf"] for r in runs[mode])

    rtf = statistics.median(r[0] for r in runs["codec"])
    fps = statistics.median(r[1] for r in runs["codec"])
    stats = runs["codec"][-1][2]
    total_ms = cpu_ms("codec")
    cpu_rtf = 1e3 / total_ms
    read_only_ms = cpu_ms("none")
    prebuilt_ms = cpu_ms("prebuilt")
    cantools_ms = cpu_ms("cantools")
    rtf_worst, fps_worst, _ = med(bench_simbus, args.seconds, stuffing="worst")
    rtf_toy, fps_toy, _ = med(bench_simbus, args.seconds, toy=True)
    bus_runs = [bench_bus_only_cpu(args.seconds) for _ in range(args.repeat)]
    bus_ms = statistics.median(r[0] for r in bus_runs)
    bus_us_frame = statistics.median(r[1] for r in bus_runs)
    consumer_ms = med(bench_consumer_cpu, args.seconds)
    physics_ms = 1e3 / physics_cpu_rtf
    frames_rx = stats["frames_received"] / stats["sim_time_s"]
    cpu_us_frame = 1e3 * total_ms / frames_rx
    offered = stats["frames_on_wire"] / stats["sim_time_s"]
    result = {
        "anchor_virtual_send_recv_fps": virtual_fps,
        "anchor_physics_only_rtf": physics_rtf,
        "anchor_physics_only_cpu_rtf": physics_cpu_rtf,
        "simbus_cpu_rtf": cpu_rtf,
        "simbus_cpu_rtf_read_only": 1e3 / read_only_ms,
        "simbus_cpu_rtf_cantools_consumer": 1e3 / cantools_ms,
        "simbus_cpu_us_per_frame": cpu_us_frame,
        "cpu_ms_per_sim_s_total": total_ms,
        "cpu_ms_per_sim_s_physics_only": physics_ms,
        "cpu_ms_per_sim_s_sensor_stream": read_only_ms - physics_ms,
        "cpu_ms_per_sim_s_command_cycle_bus": prebuilt_ms - read_only_ms,
        "cpu_ms_per_sim_s_consumer_encoding": total_ms - prebuilt_ms,
        "cpu_ms_per_sim_s_read_only_consumer": read_only_ms,
        "cpu_ms_per_sim_s_cantools_consumer": cantools_ms,
        "cpu_ms_per_sim_s_bus_only": bus_ms,
        "cpu_us_per_frame_bus_only": bus_us_frame,
        "cpu_ms_per_sim_s_cantools_encoding_alone": consumer_ms,
        "simbus_rtf": rtf,
        "simbus_fps": fps,
        "simbus_rtf_worst_stuffing": rtf_worst,
        "simbus_fps_worst_stuffing": fps_worst,
        "simbus_toy_source_rtf": rtf_toy,
        "simbus_toy_source_fps": fps_toy,
        "bus_frames_per_sim_second": offered,
        "bus_load": stats["bus_load"],
        "ratio_simbus_fps_to_virtual_fps": fps / virtual_fps,
        "ratio_simbus_rtf_to_physics_rtf": rtf / physics_rtf,
        "target_rtf": TARGET_RTF,
        "meets_target": cpu_rtf >= TARGET_RTF,
        "load_average_1min_start": la0,
        "load_average_1min": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"python-can virtual send+recv (anchor):    {virtual_fps:10.0f} frames/s")
    print(f"RigSimulator alone at 1 kHz (anchor):      {physics_rtf:10.1f} x real time")
    print("hisrig_sim, every sensor frame at 1 kHz received, ACT_CMD at 500 Hz from hisrig's codec (the benchmark):")
    print(f"  per process CPU second (load-free):      {cpu_rtf:10.1f} x real time   (target >= {TARGET_RTF:.0f})")
    print(f"  per wall-clock second:                   {rtf:10.1f} x real time, {fps:8.0f} frames/s")
    print(
        f"  CPU per simulated second: total {total_ms:.1f} ms ({cpu_us_frame:.1f} us/frame) = "
        f"physics {physics_ms:.1f} + sensor stream {read_only_ms - physics_ms:.1f} "
        f"+ ACT_CMD cycle (bus side) {prebuilt_ms - read_only_ms:.1f} + consumer's encoding "
        f"{total_ms - prebuilt_ms:.1f}"
    )
    print(
        f"  the same with a read-only consumer:      {1e3 / read_only_ms:10.1f} x  ({read_only_ms:.1f} ms); "
        f"with ACT_CMD encoded by cantools: {1e3 / cantools_ms:.1f} x ({cantools_ms:.1f} ms)"
    )
    print(
        f"  (bus with a constant source, read only: {bus_ms:.1f} ms, {bus_us_frame:.1f} us/frame; "
        f"cantools encoding of ACT_CMD alone: {consumer_ms:.1f} ms)"
    )
    print(f"hisrig_sim, worst-case stuffing:           {rtf_worst:10.1f} x real time, {fps_worst:8.0f} frames/s")
    print(f"hisrig_sim, toy source (bus only):         {rtf_toy:10.1f} x real time, {fps_toy:8.0f} frames/s")
    print(f"bus: {offered:.0f} frames per simulated second, load {stats['bus_load']:.1%}")
    print(f"ratio simbus frames/s : virtual frames/s = {fps / virtual_fps:.2f}")
    print(f"ratio simbus RTF : physics-only RTF     = {rtf / physics_rtf:.2f}")
    print(
        f"target >= {TARGET_RTF:.0f}x real time per CPU second: "
        f"{'met' if cpu_rtf >= TARGET_RTF else 'NOT met'}"
        f"  (1-min load average {la0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, {os.cpu_count()} CPUs)"
    )


if __name__ == "__main__":
    main()
