"""Benchmark of the simulated rig: real-time factor with every sensor sampled at 1 kHz.

Run ``python benchmarks/bench_sim.py``.  Prints

- JIT compile time (cold: a fresh numba cache directory, in a subprocess) and the warm start with
  the on-disk cache, reported separately from the run times;
- for three loops, the real-time factor RTF = simulated seconds / wall seconds and integration
  steps per second:
  ``bulk``      one ``advance`` over the whole record (no sampling; the integrator's ceiling),
  ``sampled``   ``advance`` by 1 ms then ``read_sensors()`` (what the simulated CAN bus does),
  ``forced``    as ``sampled`` plus a sine pad target every 1 ms (a forced-vibration test);
- the sampling overhead ratio sampled/bulk wall time (anchor: the bulk loop of the same run);
- the per-tick cost of the simulated bus's sampling path: CPU time per 1 ms tick of
  ``advance_and_read(t, out)`` against the two calls ``advance(t)`` + ``read_sensor_array(out)``
  (the anchor, measured in the same run, interleaved), over 5000 ticks, median of 5, for the rig
  at rest (what ``bench_simbus.py`` drives) and for a 2 mm 2 Hz sine pad target set every tick
  (that ``set_pad_target`` call is in both loops).

Target: RTF >= 20 for ``sampled`` and ``forced`` on a 2-core machine; per-tick sampling path
<= 11 µs at rest.  The last measured values are in the README's *Benchmarks* section.
"""

from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

SNIPPET = (
    "import time; t0 = time.perf_counter();"
    "from hisrig.model.params import load_rig; from hisrig.sim import RigSimulator;"
    "s = RigSimulator(load_rig('uts-half-car')); t1 = time.perf_counter(); s.advance(1e-3);"
    "print(time.perf_counter() - t1)"
)


def _first_advance_seconds(cache_dir: str | None) -> float:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", SNIPPET], capture_output=True, text=True, env=env, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    """Run the benchmark and print the results."""
    from hisrig.model.params import load_rig
    from hisrig.sim import RigSimulator

    with tempfile.TemporaryDirectory() as tmp:
        cold = _first_advance_seconds(tmp)
    _first_advance_seconds(None)  # make sure the default cache is populated
    warm = _first_advance_seconds(None)
    print(f"JIT compile (cold cache): {cold:8.2f} s")
    print(f"first advance, cached   : {warm:8.3f} s")

    rig = load_rig("uts-half-car")
    duration = 10.0
    n = int(duration * 1000)
    w = 2 * math.pi * 2.0

    def bulk(sim: RigSimulator) -> None:
        sim.set_pad_target(left=0.002)
        sim.advance(duration)

    def sampled(sim: RigSimulator) -> None:
        sim.set_pad_target(left=0.002)
        for k in range(1, n + 1):
            sim.advance(k * 1e-3)
            sim.read_sensors()

    def forced(sim: RigSimulator) -> None:
        for k in range(1, n + 1):
            sim.set_pad_target(left=0.002 * math.sin(w * k * 1e-3))
            sim.advance(k * 1e-3)
            sim.read_sensors()

    results: dict[str, tuple[float, float]] = {}
    for name, loop in (("bulk", bulk), ("sampled", sampled), ("forced", forced)):
        best_wall = best_cpu = math.inf
        for _ in range(3):  # best of three: other processes share this machine
            sim = RigSimulator(rig)
            t0, c0 = time.perf_counter(), time.process_time()
            loop(sim)
            best_wall = min(best_wall, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        results[name] = (best_wall, best_cpu)

    steps = duration / sim.time_step
    print(
        f"time step {sim.time_step:g} s, {sim.network.node_c0.size} fluid nodes, "
        f"{sim.network.link_a.size} line segments x {sim.network.fr_b.size} friction terms, "
        f"{sim.network.valve_a.size} valves; {duration:g} s simulated per loop"
    )
    print(f"{'loop':>8}  {'wall [s]':>9}  {'RTF':>7}  {'steps/s':>10}  {'cpu [s]':>8}  {'RTF(cpu)':>8}")
    for name, (wall, cpu) in results.items():
        print(
            f"{name:>8}  {wall:9.3f}  {duration / wall:7.1f}  {steps / wall:10.3e}  {cpu:8.3f}  {duration / cpu:8.1f}"
        )
    ratio = results["sampled"][0] / results["bulk"][0]
    print(f"sampling overhead (sampled / bulk wall time): {ratio:.2f}")
    rtf = min(duration / results["sampled"][0], duration / results["forced"][0])
    print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"target RTF >= 20 (wall) with 1 kHz sampling: {'met' if rtf >= 20 else 'NOT met'} (worst {rtf:.1f})")
    bench_sampling_path()


TICKS = 5000
TICK_TARGET_US = 11.0


def bench_sampling_path(repeat: int = 5) -> None:
    """Per-tick CPU time of ``advance_and_read`` vs ``advance`` + ``read_sensor_array`` (see the docstring)."""
    import numpy as np

    from hisrig.model.params import load_rig
    from hisrig.sim import SENSOR_SIGNALS, RigSimulator

    rig = load_rig("uts-half-car")
    w = 2 * math.pi * 2.0

    def two_calls(sim: RigSimulator, out: np.ndarray, forced: bool) -> float:
        advance, read = sim.advance, sim.read_sensor_array
        c0 = time.process_time()
        if forced:
            for k in range(1, TICKS + 1):
                sim.set_pad_target(left=0.002 * math.sin(w * k * 1e-3))
                advance(k * 1e-3)
                read(out)
        else:
            for k in range(1, TICKS + 1):
                advance(k * 1e-3)
                read(out)
        return time.process_time() - c0

    def one_call(sim: RigSimulator, out: np.ndarray, forced: bool) -> float:
        advance_and_read = sim.advance_and_read
        c0 = time.process_time()
        if forced:
            for k in range(1, TICKS + 1):
                sim.set_pad_target(left=0.002 * math.sin(w * k * 1e-3))
                advance_and_read(k * 1e-3, out)
        else:
            for k in range(1, TICKS + 1):
                advance_and_read(k * 1e-3, out)
        return time.process_time() - c0

    print(f"sampling path per 1 ms tick ({TICKS} ticks, CPU time, median of {repeat}, interleaved):")
    print(f"{'rig':>14}  {'advance+read [us]':>17}  {'advance_and_read [us]':>21}  {'ratio':>6}")
    for label, forced in (("at rest", False), ("sine target", True)):
        times: dict[str, list[float]] = {"two": [], "one": []}
        for _ in range(repeat):
            for name, loop in (("two", two_calls), ("one", one_call)):
                sim = RigSimulator(rig, seed=0)
                out = np.zeros(len(SENSOR_SIGNALS))
                sim.advance_and_read(0.0, out)  # compiled and loaded outside the timing
                times[name].append(loop(sim, out, forced) / TICKS * 1e6)
        two, one = statistics.median(times["two"]), statistics.median(times["one"])
        print(f"{label:>14}  {two:17.2f}  {one:21.2f}  {one / two:6.2f}")
        if not forced:
            verdict = "met" if one <= TICK_TARGET_US else "NOT met"
            rest = f"target <= {TICK_TARGET_US:g} us per tick at rest: {verdict} ({one:.2f} us)"
    print(rest)


if __name__ == "__main__":
    main()
