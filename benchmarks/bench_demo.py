"""Benchmark of the demo's budget: simulator, bus + recording overhead, analysis, projected demo time.

Run ``python benchmarks/bench_demo.py``.  Every cost is CPU time of this process, printed as a
ratio against the anchor measured in the same run: the bare simulator (``RigSimulator.advance``)
per simulated second.  The projection divides the default plan's rig time over two workers.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path


def _cpu(fn):  # type: ignore[no-untyped-def]
    t = time.process_time()
    w = time.perf_counter()
    out = fn()
    return time.process_time() - t, time.perf_counter() - w, out


def main() -> None:
    from hisrig.campaign import load_plan, parse_plan
    from hisrig.campaign.analysis import analyse_test
    from hisrig.campaign.runner import record_test, recording_name
    from hisrig.model.params import load_rig
    from hisrig.sim import RigSimulator

    rig = load_rig("uts-half-car")
    sim = RigSimulator(rig, seed=0)
    sim.set_pad_target(left=0.0)
    sim.advance(0.2)  # compile / warm up
    t_sim = 5.0

    def drive() -> None:
        # what the simulated bus does without CAN: a 1 kHz loop of pad target, physics, sensors
        import math

        t0 = sim.t
        for k in range(int(t_sim * 1000)):
            sim.set_pad_target(left=0.003 * math.sin(2 * math.pi * 3.0 * k * 1e-3))
            sim.advance(t0 + (k + 1) * 1e-3)
            sim.read_sensors()

    anchor, _, _ = _cpu(drive)
    per_s = anchor / t_sim
    print(f"anchor: simulator driven at 1 kHz with sensor reads, no CAN: {per_s:.3f} CPU-s per simulated s")

    plan = parse_plan(
        '[[tests]]\nname = "r"\nkind = "random"\namplitude = 0.005\nduration = 8.0\n'
        '[[tests]]\nname = "fd"\nkind = "free-decay"\nduration = 4.0\n[tests.conditions]\nmean_pressure = 10e5\n'
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        rows = []
        for test in plan.tests:
            final = out / recording_name(test, 1767225600.0)
            job = {"rig": plan.rig_name, "overrides": dict(test.overrides), "spec": test.to_dict(), "seed": 0,
                   "simulated": True, "start_time": 1767225600.0, "partial": str(final) + ".partial.mcap",
                   "final": str(final), "metadata": {}}
            cpu, wall, _summary = _cpu(lambda job=job: record_test(job))
            rig_s = test.planned_duration_s
            rows.append((test.name, rig_s, cpu))
            print(f"record {test.kind:10s} {rig_s:5.1f} rig-s: {cpu / rig_s:.3f} CPU-s per rig-s = "
                  f"{cpu / rig_s / per_s:.2f} x anchor (bus + MCAP overhead included), wall {wall:.1f} s")
            entry = {"name": test.name, "kind": test.kind, "spec": test.to_dict()}
            cpu_a, wall_a, res = _cpu(lambda final=final, entry=entry: analyse_test(
                {"path": str(final), "entry": entry, "rig": plan.rig_name, "simulated": True}))
            assert res.error is None, res.error
            print(f"analyse {test.kind:10s}: {cpu_a:.2f} CPU-s = {cpu_a / (per_s * rig_s):.2f} x the anchor's "
                  f"cost of its rig time (wall {wall_a:.1f} s)")
        rec_per_s = sum(c for _, _, c in rows) / sum(s for _, s, _ in rows)
    demo = load_plan("default")
    projected = demo.planned_duration_s * rec_per_s / 2.0
    print(f"default plan: {demo.planned_duration_s:.0f} rig-s -> about {projected:.0f} s of recording on 2 workers "
          f"({projected / (demo.planned_duration_s * per_s / 2.0):.2f} x the bare-simulator anchor)")


if __name__ == "__main__":
    main()
