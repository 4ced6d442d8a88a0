"""Driver benchmarks: heartbeat timing (own thread vs python-can send_periodic), decode, overhead.

Run: ``python benchmarks/bench_drivers.py``.  Everything is measured in this run; ratios compare
hisrig's path with an anchor measured alongside.

1. ACT_CMD heartbeat (2 ms) on python-can's ``virtual`` bus: the commander's own deadline thread
   against ``bus.send_periodic(..., modifier_callback=...)`` (the python-can anchor), both with
   the same per-cycle work (encode setpoint + alive counter), idle and with a CPU-bound Python
   thread competing for the GIL.  Reported: interval mean/std/p99/max at the receiver.
2. Decode: ``FrameCodec.decode`` (typed records) against ``cantools Database.decode_message``.
3. Virtual-time recording loop: frames/s of ``RecordingSession.pump`` (stream stats + a writer
   double + commander) against a bare ``bus.recv`` loop on the same simulated (toy) rig.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "drivers"))

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.codec import FrameCodec
from hisrig.drivers.limits import ActuatorLimits
from hisrig.frames import ActuatorState, ActuatorStatus

CODEC = FrameCodec()
PERIOD = 0.002
RUN_S = 3.0


class _Receiver:
    """Collects arrival times of ACT_CMD on a virtual bus and answers with ACT_STATUS."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(channel, interface="virtual")
        self.arrivals: list[float] = []
        self._stop = threading.Event()
        self._codec = FrameCodec()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_status = time.perf_counter()
        state = ActuatorState.DISABLED
        n = 0
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.0005)
            now = time.perf_counter()
            if msg is not None and msg.arbitration_id == self._codec.command_id:
                self.arrivals.append(now)
                state = ActuatorState.ENABLED if msg.data[4] & 1 else ActuatorState.HOLDING
            if now >= next_status:
                next_status += 0.01
                out = self._codec.encode(ActuatorStatus(0.0, state, 0, 0.0, 0.0, n % 256))
                n += 1
                self.bus.send(out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()


def _stats(arrivals: list[float]) -> dict[str, float]:
    iv = np.diff(np.asarray(arrivals))
    iv = iv[5:]  # start-up
    return {
        "n": float(iv.size),
        "mean_ms": 1e3 * float(iv.mean()),
        "std_ms": 1e3 * float(iv.std()),
        "p99_ms": 1e3 * float(np.percentile(iv, 99)),
        "max_ms": 1e3 * float(iv.max()),
        "late_gt_4ms": float(np.sum(iv > 0.004)),
    }


def _busy(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(1000):
            x += i * i
    del x


def heartbeat_commander(load: bool) -> dict[str, float]:
    channel = uuid.uuid4().hex
    rx = _Receiver(channel)
    stop = threading.Event()
    if load:
        threading.Thread(target=_busy, args=(stop,), daemon=True).start()
    with can.Bus(channel, interface="virtual") as bus:
        cmd = ActuatorCommander(bus, CODEC, limits=ActuatorLimits(status_timeout_s=0.5))
        with cmd:
            t = np.arange(int(RUN_S / PERIOD)) * PERIOD
            cmd.play(0.001 * np.sin(2 * np.pi * 2 * t))
            cmd.wait()
        own = cmd.stats
    stop.set()
    rx.close()
    out = _stats(rx.arrivals)
    out["sender_std_ms"] = 1e3 * own.interval_std_s
    out["overruns"] = float(own.overruns)
    return out


def heartbeat_send_periodic(load: bool, switch_interval: float | None = None) -> dict[str, float]:
    saved = sys.getswitchinterval()
    if switch_interval is not None:
        sys.setswitchinterval(switch_interval)
    try:
        return _send_periodic(load)
    finally:
        sys.setswitchinterval(saved)


def _send_periodic(load: bool) -> dict[str, float]:
    channel = uuid.uuid4().hex
    rx = _Receiver(channel)
    stop = threading.Event()
    if load:
        threading.Thread(target=_busy, args=(stop,), daemon=True).start()
    codec = FrameCodec()
    k = [0]

    def modify(msg: can.Message) -> None:  # same per-cycle work: next setpoint + alive counter
        x = 0.001 * math.sin(2 * math.pi * 2 * k[0] * PERIOD)
        k[0] += 1
        msg.data = codec.encode_command(x, True).data

    with can.Bus(channel, interface="virtual") as bus:
        task = bus.send_periodic(codec.encode_command(0.0, True), PERIOD, modifier_callback=modify)
        time.sleep(RUN_S)
        task.stop()
    stop.set()
    rx.close()
    return _stats(rx.arrivals)


def decode_ratio(n: int = 50_000) -> tuple[float, float]:
    import cantools

    from hisrig.model.params import load_rig, resolve_dbc_path

    db = cantools.database.load_file(str(resolve_dbc_path(load_rig())))
    msgs = [
        CODEC.encode_signals(
            "RIG_ROAD", {"road_left": 1e-3, "road_right": -1e-3, "actuator_force": 12, "alive_counter": i % 256}
        )
        for i in range(256)
    ]
    t0 = time.perf_counter()
    for i in range(n):
        m = msgs[i & 255]
        db.decode_message(m.arbitration_id, m.data)
    t_anchor = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(n):
        CODEC.decode(msgs[i & 255])
    t_ours = time.perf_counter() - t0
    return n / t_anchor, n / t_ours


def virtual_time_loop(sim_s: float = 1.0) -> tuple[float, float]:
    from conftest import toy_bus
    from test_session import WriterDouble

    from hisrig.drivers.session import RecordingSession
    from hisrig.model.params import load_rig

    bus = toy_bus()
    n = 0
    t0 = time.perf_counter()
    while (m := bus.recv(timeout=0.1)) is not None and m.timestamp < sim_s:
        n += 1
    t_bare = time.perf_counter() - t0
    bus.shutdown()
    bare = n / t_bare

    bus = toy_bus()
    with RecordingSession(bus, "/dev/null", rig=load_rig(), clock="bus", writer_factory=WriterDouble) as s:
        t0 = time.perf_counter()
        with s.commander() as cmd:
            cmd.play(np.zeros(int(sim_s / PERIOD)))
            cmd.wait()
        t_ours = time.perf_counter() - t0
    frames = s.summary.frames_rx if s.summary else 0
    bus.shutdown()
    return bare, frames / t_ours


def _row(name: str, d: dict[str, Any]) -> str:
    return (
        f"{name:<52} mean {d['mean_ms']:.3f} ms  std {d['std_ms']:.3f}  p99 {d['p99_ms']:.3f}  "
        f"max {d['max_ms']:.2f}  >4ms {int(d['late_gt_4ms'])}/{int(d['n'])}"
    )


def main() -> int:
    rounds = 3
    print(
        f"ACT_CMD heartbeat, period {PERIOD * 1e3:.0f} ms, {RUN_S:.0f} s per run, {rounds} rounds "
        f"(alternating), receiver-side intervals; load average {os.getloadavg()[0]:.1f}"
    )
    results: dict[tuple[str, bool], list[dict[str, float]]] = {}
    for _ in range(rounds):
        for load in (False, True):
            results.setdefault(("own", load), []).append(heartbeat_commander(load))
            results.setdefault(("periodic", load), []).append(heartbeat_send_periodic(load))
            results.setdefault(("periodic_si", load), []).append(heartbeat_send_periodic(load, switch_interval=0.0005))
    for load in (False, True):
        tag = "loaded" if load else "idle"
        for key, name in (
            ("own", "commander thread"),
            ("periodic", "python-can send_periodic"),
            ("periodic_si", "send_periodic + switchinterval 0.5ms"),
        ):
            runs = results[(key, load)]
            med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
            med["max_ms"] = max(r["max_ms"] for r in runs)
            print(_row(f"{name} ({tag}), median", med))
    for load in (False, True):
        own = float(np.median([r["std_ms"] for r in results[("own", load)]]))
        per = float(np.median([r["std_ms"] for r in results[("periodic", load)]]))
        own99 = float(np.median([r["p99_ms"] for r in results[("own", load)]]))
        per99 = float(np.median([r["p99_ms"] for r in results[("periodic", load)]]))
        tag = "loaded" if load else "idle"
        print(
            f"jitter ratio send_periodic/commander ({tag}): std {per / own:.2f}x, "
            f"p99-2ms {(per99 - 2) / max(1e-6, own99 - 2):.2f}x"
        )
    anchor, ours = decode_ratio()
    print(
        f"decode: cantools decode_message {anchor:,.0f} frames/s, FrameCodec.decode {ours:,.0f} "
        f"frames/s (typed SensorFrame records), ratio {ours / anchor:.2f}"
    )
    bare, ours = virtual_time_loop()
    print(
        f"virtual-time loop (toy rig): bare recv {bare:,.0f} frames/s, session+commander "
        f"{ours:,.0f} frames/s, overhead ratio {bare / ours:.2f}x "
        f"({ours / 6200:.1f}x faster than real time at ~6.2k frames/s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
