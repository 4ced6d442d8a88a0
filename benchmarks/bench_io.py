"""Recording benchmarks: hisrig MCAP against python-can BLF and cantools, measured in one run.

Run with ``python benchmarks/bench_io.py [--frames N]`` (about a minute).  Prints, for the same
synthetic rig frames (the DBC's sensor messages, encoded with cantools):

1. write throughput, frames/s into ``McapProcessWriter`` (hisrig's default recorder: the
   receive thread converts, a child process encodes, compresses and writes) vs
   ``can.BLFWriter`` (target >= 2x), each timed from the first ``on_message_received`` to the
   end of ``stop()``; the construction (for the process writer: the child's start and the file's
   opening) is timed separately and printed; ``McapCanWriter`` (the writer thread) as a
   reference row;
2. file size, bytes/frame vs BLF (target <= 1x);
3. recording -> DataFrame of physical signals: ``open_recording(mcap).signals()`` vs
   ``BLFReader`` + cantools ``decode_message`` per frame (target >= 20x);
4. receive-path stall: per-call latency of ``on_message_received`` while recording, hisrig vs
   the thread writer and BLFWriter (target < 1 ms), p50/p99/p99.9/p99.99/max, without added
   load ("as is": whatever else runs on the machine, see the load average printed), under a
   defined CPU load (``--load-procs`` busy competing processes, default 1 on this 2-core
   machine), and under that load with real-time priority ("loaded+RT");
5. the live view (``record --live``, needs foxglove-sdk and websockets; ``--live-only`` runs
   only this): the process writer alone (the anchor, same run) vs the writer plus a
   :class:`~hisrig.drivers.live_view.LiveView` fed by the same calls, without a viewer and with a
   WebSocket viewer subscribed to every topic (in another process, as Foxglove is): write
   frames/s, receive-path stall per call and the publisher's messages/s (vs the 1 Mbit/s bus
   limit), with the frames back to back (the worst case for the GIL) and paced at a rig's rate
   (``--live-rate``, the receive thread sleeping in between as it waits in ``recv``).

What the stall benchmark measures: the caller (standing in for the Notifier's receive thread)
calls ``on_message_received`` for every frame back to back, as fast as it can, while the writer
records.  A call's latency is its own work plus any wait for the GIL while another thread of the
process holds it, plus any time the OS does not run the calling thread at all.  Back-to-back
calls are the worst case for GIL contention (a real receive thread mostly waits in ``recv`` with
the GIL released).

* The thread writer (``McapCanWriter``): calls are a deque append, but the receive thread waits
  whenever the writer thread holds the GIL (bounded by its switch interval), and when the OS
  preempts the writer thread *while it holds the GIL* the receive thread waits a whole scheduler
  tick (4 ms here): its max stays at 3.6-6 ms even on a quiet machine.
* The process writer (``McapProcessWriter``): no busy second thread in the recording process;
  every 256th call converts and publishes 256 frames (about 0.3-0.4 ms, the p99.9 column), the
  others are an append.  What remains above that is the OS preempting the receive thread
  itself, which a call notices only while it runs: the calls spend about 1.7 us/frame of
  conversion work, so under CPU contention they are hit more often than the thread writer's
  0.2 us appends (the "> 1 ms" column), each hit costing a time slice.  The child runs at
  nice 19 so that it is not what preempts the receive thread.
* Reference rows: "no writer" (a deque append, no second thread: the OS and gc alone) and
  "loaded+RT" (the same load, the receive thread and the writer thread at ``SCHED_FIFO``
  priority, when the OS allows it).  A full ``gc`` pass is avoided as in a recording session
  (``gc.freeze()`` after set-up).  The load average is printed at the start and the end.

Measured on this shared 2-vCPU machine (Python 3.11, 150k frames, 7 runs of this script while
other jobs used the machine: load average 1.1-3.2; absolute numbers vary by +-30 % between runs):

=============================================  ==================================================
quantity                                       hisrig (process writer) / thread writer / anchor
=============================================  ==================================================
write frames/s vs BLFWriter                    1.73-2.27x (2.26-2.27x in the last runs) / 2.33-2.41x
CPU us/frame incl. the child                   2.4-2.8 / 1.7 / BLF 4.0
bytes/frame vs BLF                             0.97x (11.23 B) / 0.97x
recording -> DataFrame vs cantools             31-41x
stall max "as is" [ms] (median of 3)           0.55, 0.72, 0.95 in 3 of 7 runs (0 calls > 1 ms);
                                               3.6-4.5 in 3 (2-23 calls > 1 ms), 12 at load 3.2 /
                                               thread writer 3.8-6.4 in every run
stall max "loaded" / "loaded+RT" [ms]          2.8-3.4 / 0.57-0.65;  thread 4.1-5.2 / 0.65-0.74
stall p99.9 [ms]                               0.36-0.39 (the push calls) / 0.001-0.02
process writer construction [ms]               70-76 with a rig (child: rig TOML + DBC parse),
                                               12 without; first in a process 0.43-0.97 s
                                               (starts the forkserver); thread writer 4-12
=============================================  ==================================================

On the quiet machine (load average 0.8-1.0, no other job, two runs after the last changes):
stall max "as is" 0.95 and 0.79 ms (0 calls > 1 ms; p99.99 0.44-0.63 ms), thread writer 3.9 ms;
write 2.31x and 2.26x BLF.

So the process writer meets the "as is" stall target when the machine is not contended and
removes the GIL-holder stalls the thread writer always shows, but when other jobs keep a core
busy the OS preempting the receive thread itself (not the GIL) is what exceeds 1 ms, more often
the more work the calls do; real-time priority ("loaded+RT", ``hisrig record --rt-priority``)
is the remedy for that.  Its throughput is bounded by the receive thread's conversion
(about 1.7 us/frame), about that of the whole thread writer: the child's parallel work only
pays when a core is free.

Ratios are against anchors measured in the same run (docs/acquisition.md §7); absolute numbers depend
on the machine.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import gc
import multiprocessing
import multiprocessing.process
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pandas as pd

from hisrig.io import open_recording
from hisrig.io.mcap_process import McapProcessWriter
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.rt_tuning import set_realtime_priority
from hisrig.model.params import load_rig, resolve_dbc_path

NAMES = ("RIG_ROAD", "RIG_BODY_DISP", "RIG_BODY_ACC", "RIG_PRESS_LEFT", "RIG_PRESS_RIGHT")


def make_frames(db: cantools.database.Database, n: int) -> list[can.Message]:
    """``n`` sensor frames of a 1 kHz rig (5 frames per cycle), noisy signals, alive counters."""
    rng = np.random.default_rng(1)
    msgs = []
    cycles = n // len(NAMES)
    for k in range(cycles):
        t = 1.7e9 + k * 1e-3
        for j, name in enumerate(NAMES):
            m = db.get_message_by_name(name)
            vals = {}
            for s in m.signals:
                if s.name == "alive_counter":
                    vals[s.name] = k % 256
                elif s.name.startswith("pressure"):
                    vals[s.name] = 2.0e6 + 2e4 * np.sin(2 * np.pi * 2.0 * k * 1e-3) + rng.normal(0, 300)
                elif s.name.startswith("body_acc"):
                    vals[s.name] = 3.0 * np.sin(2 * np.pi * 1.3 * k * 1e-3) + rng.normal(0, 0.05)
                elif s.name == "actuator_force":
                    vals[s.name] = round(800 * np.sin(2 * np.pi * 1.3 * k * 1e-3) + rng.normal(0, 3))
                else:
                    vals[s.name] = 0.01 * np.sin(2 * np.pi * 1.3 * k * 1e-3) + rng.normal(0, 2e-6)
            msgs.append(
                can.Message(
                    timestamp=t + j * 25e-6,
                    arbitration_id=m.frame_id,
                    is_extended_id=False,
                    data=m.encode(vals),
                    channel=0,
                )
            )
    return msgs


def time_writer(
    make, msgs: list[can.Message], latencies: bool = False, rate: float | None = None
) -> tuple[float, np.ndarray, float, float]:
    """Wall time from the first ``on_message_received`` to the end of ``stop()``, per-call
    latencies [ns] (if asked), CPU time (this process's threads plus, for the process writer,
    its child's) and the construction time [s] (not in the wall time).  With ``rate``
    [frames/s] the calls are paced (frame ``i`` at ``i / rate`` s; sleeping in between, as a
    receive thread waits in ``recv``) instead of back to back."""
    gc.collect()
    lat = np.empty(len(msgs), dtype=np.int64) if latencies else np.empty(0, dtype=np.int64)
    pc = time.perf_counter_ns
    t_make = time.perf_counter()
    w = make()
    t_make = time.perf_counter() - t_make
    pid = getattr(w, "pid", None)
    c0 = time.process_time() + _child_cpu(pid)
    t0 = time.perf_counter()
    cb = w.on_message_received
    if rate is not None:
        for i, m in enumerate(msgs):
            wait = t0 + i / rate - time.perf_counter()
            if wait > 2e-4:
                time.sleep(wait)
            a = pc()
            cb(m)
            lat[i] = pc() - a
    elif latencies:
        for i, m in enumerate(msgs):
            a = pc()
            cb(m)
            lat[i] = pc() - a
    else:
        for m in msgs:
            cb(m)
    w.stop()
    wall = time.perf_counter() - t0
    c_child = float(w.stats["writer_process"]["cpu_s"]) if pid is not None else 0.0  # its total, at its end
    return wall, lat, time.process_time() + c_child - c0, t_make


def _child_cpu(pid: int | None) -> float:
    """CPU time [s] of process ``pid`` so far (0 for None or a finished process)."""
    if pid is None:
        return 0.0
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


RT_RECEIVE, RT_WRITER = 20, 10
"""SCHED_FIFO priorities of the receive (benchmark) thread and the writer thread in the +RT run."""


class NullListener:
    """No writer thread, no work: a deque append.  Its stalls are the OS's and the gc's alone."""

    def __init__(self) -> None:
        self.q: collections.deque[can.Message] = collections.deque()
        self.on_message_received = self.q.append

    def stop(self) -> None:
        self.q.clear()


def _spin() -> None:  # pragma: no cover - runs in the load processes
    x = 0
    while True:
        x += 1


def start_load(n: int) -> list[multiprocessing.process.BaseProcess]:
    """``n`` busy processes (pure-Python spin loops) competing for the CPU."""
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_spin, daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
    time.sleep(0.5)  # let them start spinning
    return procs


def stop_load(procs: list[multiprocessing.process.BaseProcess]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        p.join()


@contextlib.contextmanager
def gc_pause_log() -> Iterator[list[float]]:
    """Durations [s] of the generation-2 gc passes while the block runs (all threads)."""
    pauses: list[float] = []
    t0 = [0.0]

    def cb(phase: str, info: dict[str, int]) -> None:
        if info.get("generation") != 2:
            return
        if phase == "start":
            t0[0] = time.perf_counter()
        else:
            pauses.append(time.perf_counter() - t0[0])

    gc.callbacks.append(cb)
    try:
        yield pauses
    finally:
        gc.callbacks.remove(cb)


def min_max_of(k: int, run: Callable[[], np.ndarray]) -> np.ndarray:
    """The latencies of the run whose max is the median of ``k`` runs."""
    runs = sorted((run() for _ in range(k)), key=lambda lat: int(lat.max()))
    return runs[len(runs) // 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--stall-repeat", type=int, default=3, help="stall runs per condition (median by max)")
    ap.add_argument("--load-procs", type=int, default=1, help="busy competing processes for the loaded stall run")
    ap.add_argument("--no-gc-freeze", action="store_true", help="leave the prebuilt frames to the gc")
    ap.add_argument("--no-rt", action="store_true", help="skip the loaded run at SCHED_FIFO priority")
    ap.add_argument("--live-only", action="store_true", help="only the live-view section")
    ap.add_argument("--no-live", action="store_true", help="skip the live-view section")
    ap.add_argument("--live-rate", type=float, default=7000.0, help="paced live-view run: frames/s [7000]")
    ap.add_argument("--live-paced-s", type=float, default=4.0, help="paced live-view run: length [s] [4]")
    args = ap.parse_args()
    la0 = os.getloadavg()
    rig = load_rig()
    dbc = resolve_dbc_path(rig)
    db = cantools.database.load_file(str(dbc))
    print(f"building {args.frames} frames ...", flush=True)
    msgs = make_frames(db, args.frames)
    if not args.no_gc_freeze:
        gc.freeze()  # as a RecordingSession does after set-up; the prebuilt frames are not garbage
    n = len(msgs)
    if args.live_only:
        with tempfile.TemporaryDirectory() as d:
            live_section(args, rig, msgs, Path(d))
        return
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        blf, mc = tmp / "x.blf", tmp / "x.mcap"

        def blf_writer():
            return can.BLFWriter(str(blf))

        thread_mc = tmp / "thread.mcap"

        def mcap_writer() -> McapProcessWriter:
            return McapProcessWriter(mc, rig=rig, queue_size=n + 1)

        def thread_writer() -> McapCanWriter:
            return McapCanWriter(thread_mc, rig=rig, queue_size=n + 1)

        t0 = time.perf_counter()
        mcap_writer().stop()  # the first start in a process also starts the forkserver
        first_start = time.perf_counter() - t0
        runs: dict[str, list[tuple[float, np.ndarray, float, float]]] = {"blf": [], "mcap": [], "thread": []}
        for _ in range(args.repeat):
            runs["blf"].append(time_writer(blf_writer, msgs))
            runs["mcap"].append(time_writer(mcap_writer, msgs))
            runs["thread"].append(time_writer(thread_writer, msgs))

        def med(key: str, i: int) -> float:
            return statistics.median(r[i] for r in runs[key])

        fps_blf, fps_mc, fps_thread = n / med("blf", 0), n / med("mcap", 0), n / med("thread", 0)
        cpu_blf, cpu_mc, cpu_thread = (med(k, 2) / n * 1e6 for k in ("blf", "mcap", "thread"))
        make_blf, make_mc, make_thread = (med(k, 3) for k in ("blf", "mcap", "thread"))
        size_blf, size_mc = blf.stat().st_size / n, mc.stat().st_size / n
        size_thread = thread_mc.stat().st_size / n
        raw = tmp / "raw.mcap"

        def raw_writer() -> McapProcessWriter:
            return McapProcessWriter(raw, rig=rig, queue_size=n + 1, decode_signals=False)

        time_writer(raw_writer, msgs)
        size_raw = raw.stat().st_size / n
        with open_recording(mc) as rec:
            assert len(rec.frames) == n and rec.losses["dropped"] == 0

        # recording -> DataFrame of physical signals
        def anchor_decode() -> pd.DataFrame:
            rows: dict[int, list] = {}
            with can.BLFReader(str(blf)) as r:
                for m in r:
                    d = db.decode_message(m.arbitration_id, m.data)
                    d["time"] = m.timestamp
                    rows.setdefault(m.arbitration_id, []).append(d)
            return pd.concat([pd.DataFrame(v).set_index("time") for v in rows.values()], axis=1)

        def hisrig_decode() -> pd.DataFrame:
            with open_recording(mc) as rec:
                return rec.signals()

        t_anchor, t_ours = [], []
        for _ in range(args.repeat):
            gc.collect()
            t0 = time.perf_counter()
            a = anchor_decode()
            t_anchor.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            b = hisrig_decode()
            t_ours.append(time.perf_counter() - t0)
        assert len(b) == n // len(NAMES) and len(a) >= len(b)
        dec_anchor, dec_ours = statistics.median(t_anchor), statistics.median(t_ours)

        # receive-path stalls while recording: as is, then under a defined CPU load
        stalls: dict[str, dict[str, np.ndarray]] = {}
        gc_pauses: dict[str, list[float]] = {}
        conditions = ["as is", "loaded"]
        if not args.no_rt and set_realtime_priority(RT_RECEIVE, "benchmark receive thread"):
            set_realtime_priority(None)
            conditions.append("loaded+RT")
        for cond in conditions:
            procs = start_load(args.load_procs) if cond.startswith("loaded") else []
            rt = cond.endswith("+RT")

            def mcap_stall_writer(prio: int | None = RT_WRITER if rt else None) -> McapProcessWriter:
                return McapProcessWriter(mc, rig=rig, queue_size=n + 1, thread_priority=prio)

            def thread_stall_writer(prio: int | None = RT_WRITER if rt else None) -> McapCanWriter:
                return McapCanWriter(thread_mc, rig=rig, queue_size=n + 1, thread_priority=prio)

            try:
                if rt:
                    set_realtime_priority(RT_RECEIVE, "benchmark receive thread")
                with gc_pause_log() as pauses:
                    lat_blf = min_max_of(args.stall_repeat, lambda: time_writer(blf_writer, msgs, latencies=True)[1])
                    lat_mc = min_max_of(
                        args.stall_repeat, lambda: time_writer(mcap_stall_writer, msgs, latencies=True)[1]
                    )
                    lat_thread = min_max_of(
                        args.stall_repeat, lambda: time_writer(thread_stall_writer, msgs, latencies=True)[1]
                    )
                    lat_null = min_max_of(args.stall_repeat, lambda: time_writer(NullListener, msgs, latencies=True)[1])
            finally:
                if rt:
                    set_realtime_priority(None)
                stop_load(procs)
            stalls[cond] = {"hisrig": lat_mc, "thread writer": lat_thread, "BLF": lat_blf, "no writer": lat_null}
            gc_pauses[cond] = pauses

    def q(lat: np.ndarray, p: float) -> float:
        return float(np.percentile(lat, p)) / 1e6

    def row(name: str, ours: str, anchor: str, ratio: str = "", target: str = "") -> None:
        print(f"{name:46s} {ours:>12s} {anchor:>12s} {ratio:>9s}  {target}")

    print(f"\nframes: {n} (rig sensor frames, 1 kHz x 5 ids, 7-byte payloads), repeat {args.repeat}")
    print("anchors: python-can BLFWriter/BLFReader, cantools decode_message, same run\n")
    row("benchmark", "hisrig", "anchor", "ratio", "target")
    row(
        "write frames/s (McapProcessWriter vs BLFWriter)",
        f"{fps_mc:,.0f}",
        f"{fps_blf:,.0f}",
        f"{fps_mc / fps_blf:.2f}x",
        ">= 2x",
    )
    row(
        "  thread writer (McapCanWriter) vs BLFWriter",
        f"{fps_thread:,.0f}",
        f"{fps_blf:,.0f}",
        f"{fps_thread / fps_blf:.2f}x",
    )
    row(
        "  CPU us/frame, all threads+child (anchor/hisrig)",
        f"{cpu_mc:.3f}",
        f"{cpu_blf:.3f}",
        f"{cpu_blf / cpu_mc:.2f}x",
    )
    row(
        "  CPU us/frame, thread writer (anchor/thread)",
        f"{cpu_thread:.3f}",
        f"{cpu_blf:.3f}",
        f"{cpu_blf / cpu_thread:.2f}x",
    )
    row(
        "  construction [ms] (not timed above)",
        f"{make_mc * 1e3:.1f}",
        f"{make_blf * 1e3:.1f}",
        "",
        f"thread writer {make_thread * 1e3:.1f} ms; first process start {first_start * 1e3:.0f} ms",
    )
    row("bytes/frame (MCAP vs BLF)", f"{size_mc:.2f}", f"{size_blf:.2f}", f"{size_mc / size_blf:.2f}x", "<= 1x")
    row("  thread writer", f"{size_thread:.2f}", f"{size_blf:.2f}", f"{size_thread / size_blf:.2f}x")
    row(
        "  frames only (no /signals preview topics)",
        f"{size_raw:.2f}",
        f"{size_blf:.2f}",
        f"{size_raw / size_blf:.2f}x",
    )
    row(
        "recording -> DataFrame [s] (vs cantools)",
        f"{dec_ours:.4f}",
        f"{dec_anchor:.4f}",
        f"{dec_anchor / dec_ours:.1f}x",
        ">= 20x",
    )
    print(
        f"\nreceive-path stall, per on_message_received call [ms] while recording {n} frames back to back"
        f" (median run of {args.stall_repeat} by max); loaded = {args.load_procs} busy competing process(es)"
    )
    print(f"{'':26s} {'p50':>8s} {'p99':>8s} {'p99.9':>8s} {'p99.99':>8s} {'max':>8s} {'> 1 ms':>7s}  target")
    for cond, per in stalls.items():
        for who, lat in per.items():
            print(
                f"{cond + ' ' + who:26s} {q(lat, 50):8.4f} {q(lat, 99):8.4f} {q(lat, 99.9):8.4f} {q(lat, 99.99):8.4f}"
                f" {lat.max() / 1e6:8.3f} {int(np.sum(lat > 1e6)):7d}  {'< 1 ms' if who == 'hisrig' else ''}"
            )
        p = gc_pauses[cond]
        print(
            f"{'':26s} gc passes of generation 2 during these runs: {len(p)}, longest {max(p, default=0) * 1e3:.2f} ms"
        )
    la1 = os.getloadavg()
    print(
        f"load average at start {la0[0]:.2f} {la0[1]:.2f} {la0[2]:.2f}, at end {la1[0]:.2f} {la1[1]:.2f} {la1[2]:.2f}"
    )
    bus_limit = 7407.0
    print(
        f"\nMCAP write throughput / 1 Mbit/s worst-case bus limit ({bus_limit:.0f} frames/s): {fps_mc / bus_limit:.0f}x"
    )
    if not args.no_live:
        with tempfile.TemporaryDirectory() as d:
            live_section(args, rig, msgs, Path(d))


class _Tee:
    """The writer, then the live view, on each call (as a session's gate does)."""

    def __init__(self, writer: McapProcessWriter, live: object) -> None:
        self.writer, self.live = writer, live
        w, v = writer.on_message_received, live.on_message_received  # type: ignore[attr-defined]

        def both(m: can.Message) -> None:
            w(m)
            v(m)

        self.on_message_received = both
        self.stats = writer.stats
        self.pid = writer.pid

    def stop(self) -> None:
        self.writer.stop()
        self.stats = self.writer.stats


def _viewer(url: str, n_topics: int, ready: Any, counts: Any) -> None:  # pragma: no cover - a child process
    """A Foxglove WebSocket viewer (another process, as Foxglove is): subscribe to every channel,
    read until the end event."""
    import json
    import struct

    from websockets.sync.client import connect

    from hisrig.drivers.live_view import END_EVENT

    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        chans: dict[int, str] = {}
        while len(chans) < n_topics:
            doc = json.loads(ws.recv())
            if doc["op"] == "advertise":
                chans.update({c["id"]: c["topic"] for c in doc["channels"]})
        subs = [{"id": i, "channelId": c} for i, c in enumerate(sorted(chans))]
        events = next(s["id"] for s in subs if chans[s["channelId"]] == "/events")
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        ready.set()
        while True:
            data = ws.recv()
            if isinstance(data, bytes) and data[0] == 1:
                counts.value += 1
                if struct.unpack_from("<I", data, 1)[0] == events and END_EVENT.encode() in data:
                    return


def _q(lat: np.ndarray, p: float) -> float:
    return float(np.percentile(lat, p)) / 1e6


def live_section(args: argparse.Namespace, rig: object, msgs: list[can.Message], tmp: Path) -> None:
    """Write throughput and receive stall with a live view off, on without a viewer, on with one:
    frames back to back, then paced at ``--live-rate``."""
    q = _q
    try:
        import foxglove  # noqa: F401
        import websockets  # noqa: F401
    except ImportError as err:
        print(f"\nlive view: skipped ({err}; pip install 'hisrig[live]' websockets)")
        return
    from hisrig.drivers.codec import FrameCodec
    from hisrig.drivers.live_view import LiveView

    codec = FrameCodec()
    ctx = multiprocessing.get_context("spawn")
    out = tmp / "live.mcap"
    n_paced = min(len(msgs), round(args.live_rate * args.live_paced_s))
    for rate, frames in ((None, msgs), (args.live_rate, msgs[:n_paced])):
        n = len(frames)
        results: dict[str, list[tuple[float, np.ndarray, dict]]] = {}
        for cond in ("writer only", "+ live, no viewer", "+ live, viewer"):
            results[cond] = []
            for _ in range(args.stall_repeat):
                view: LiveView | None = None
                client: multiprocessing.process.BaseProcess | None = None
                counts = ctx.Value("q", 0)
                if cond != "writer only":
                    view = LiveView(codec, port=0, queue_size=n + 1)
                    if cond == "+ live, viewer":
                        ready = ctx.Event()
                        client = ctx.Process(target=_viewer, args=(view.url, len(view.topics.schemas), ready, counts))
                        client.start()
                        ready.wait(60)
                        assert view.wait_for_subscribers(timeout=60)

                def make(v: LiveView | None = view, size: int = n + 1) -> object:
                    w = McapProcessWriter(out, rig=rig, queue_size=size)
                    return w if v is None else _Tee(w, v)

                t0 = time.perf_counter()
                wall, lat, _, _ = time_writer(make, frames, latencies=True, rate=rate)
                stats: dict = {}
                if view is not None:
                    stats = view.close(linger_s=60)
                    stats["publish_s"] = time.perf_counter() - t0
                if client is not None:
                    client.join(120)
                    stats["received"] = counts.value
                results[cond].append((wall, lat, stats))
        how = "back to back" if rate is None else f"paced at {rate:,.0f} frames/s"
        print(f"\nlive view: {n} frames {how} into McapProcessWriter (anchor: the writer alone, same run); "
              f"median run of {args.stall_repeat} by stall max")
        print(f"{'':22s} {'frames/s':>10s} {'ratio':>6s} {'p99':>8s} {'p99.9':>8s} {'p99.99':>8s} {'max':>7s} "
              f"{'> 1 ms':>6s} {'dropped':>7s} {'published/s':>11s} {'received':>9s}")
        base = None
        for cond, runs in results.items():
            wall, lat, st = sorted(runs, key=lambda r: int(r[1].max()))[len(runs) // 2]
            fps = n / wall
            base = fps if base is None else base
            pub = sum(st.get("published", {}).values())
            pub_rate = f"{pub / st['publish_s']:,.0f}" if st and pub > 1 else "-"
            print(f"{cond:22s} {fps:10,.0f} {fps / base:5.2f}x {q(lat, 99):8.4f} {q(lat, 99.9):8.4f} "
                  f"{q(lat, 99.99):8.4f} {lat.max() / 1e6:7.3f} {int(np.sum(lat > 1e6)):6d} "
                  f"{st.get('dropped_queue', '-')!s:>7s} {pub_rate:>11s} {st.get('received', '-')!s:>9s}")
    print("(stalls in ms per on_message_received; published/s: the publisher's rate over the whole run, "
          "first frame to its last message; the 1 Mbit/s bus carries at most 7407 frames/s)")


if __name__ == "__main__":
    main()
