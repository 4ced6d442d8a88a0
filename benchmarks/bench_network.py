"""The simulated rig driven by another process: ``hisrig sim-server`` -> socketcand -> ``hisrig record``.

Run: ``python benchmarks/bench_network.py`` (the table), or ``python benchmarks/bench_network.py
--runs 20`` (that many consecutive network-path sine tests, one table row each).  Everything runs
as the CLI a user would type, in subprocesses of the interpreter running this script (so
``PYTHONPATH`` picks the checkout measured), each with one competing busy process
(``python -c "while 1: pass"``) unless ``--no-busy``.

1. ACT_CMD heartbeat (2 ms) of a sine test, in-process (``record --simulated --realtime``)
   against over the network (``sim-server`` + ``record -i socketcand``): rate [Hz] and interval
   p99 / max [ms] as the commander sent them, the servo's watchdog faults, and the losses by
   ``record`` and by ``info`` (``alive_counter_missed`` included), and the channels ``info``
   lists.
2. Frames received per second by python-can's socketcand client (a bare ``recv`` loop in its own
   process) from ``sim-server --speed S``, against the rate the server offered and the 1 Mbit/s
   worst case (8-byte standard frames with worst-case stuffing, and 0-byte ones).
3. Where a received frame's time goes: the per-frame cost of the server's formatting, python-can's
   parsing and hisrig's ``SensorStream``, one after the other in this process.

Targets: with one competing busy process, the heartbeat at 500 Hz +- 1 % with no interval over
the servo's watchdog (50 ms), no watchdog fault, nothing lost by ``record`` nor by ``info``, and
only the bus channel in ``info``'s channels; the client receives what the server offers.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

PY = sys.executable
RT: dict[str, list[str]] = {"server": [], "record": []}  # --rt-priority flags, when asked for
SINE = ["--test", "sine", "--amplitude", "0.002", "--frequency", "2", "--duration", "4"]
WATCHDOG_S = 0.05


@contextlib.contextmanager
def _busy(enabled: bool) -> Iterator[None]:
    """One competing CPU-bound process while the block runs."""
    proc = subprocess.Popen([PY, "-c", "while 1: pass"]) if enabled else None
    try:
        yield
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def _sim_server(*extra: str) -> Iterator[tuple[int, dict[str, Any]]]:
    """A ``hisrig sim-server`` on a free port; yields (port, stats filled in on exit)."""
    proc = subprocess.Popen(
        [PY, "-m", "hisrig", "sim-server", "--port", "0", "--duration", "60", *RT["server"], *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stats: dict[str, Any] = {}
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line.startswith("listening on"):
            raise RuntimeError(f"sim-server did not start: {line!r} {proc.stderr.read() if proc.stderr else ''}")
        port = int(line.split()[2].rsplit(":", 1)[1])
        yield port, stats
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=20)
        for text in reversed(err.strip().splitlines()):
            with contextlib.suppress(ValueError):
                stats.update(json.loads(text))
                break


def _record(out: Path, bus: list[str]) -> dict[str, Any]:
    """One ``hisrig record`` sine test and ``hisrig info`` of its file, as a table row."""
    proc = subprocess.run(
        [PY, "-m", "hisrig", "record", *bus, *SINE, *RT["record"], "--out", str(out), "--json", "--no-progress"],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    row: dict[str, Any] = {"rc": proc.returncode}
    errors = [x for x in proc.stderr.splitlines() if x.startswith("error:")]
    row["error"] = errors[-1] if errors else None
    if proc.returncode == 0:
        doc = json.loads(proc.stdout)
        act = doc.get("actuator") or {}
        mean = act.get("interval_mean_s") or float("nan")
        row.update(
            rate_hz=1.0 / mean,
            p99_ms=1e3 * act.get("interval_p99_s", float("nan")),
            max_ms=1e3 * act.get("interval_max_s", float("nan")),
            overruns=act.get("overruns"),
            fault=act.get("fault"),
            record_dropped=doc.get("dropped"),
        )
    if out.exists():
        info = subprocess.run(
            [PY, "-m", "hisrig", "info", str(out), "--json"], check=False, capture_output=True, text=True, timeout=120
        )
        if info.returncode == 0:
            d = json.loads(info.stdout)
            row.update(
                info_dropped=d.get("dropped"),
                alive_missed=sum((d.get("losses", {}).get("alive_counter_missed") or {}).values()),
                channels=",".join(str(c) for c in d.get("channels", [])),
                cmd_rate_hz=(d.get("rates_hz", {}).get("0x050") or {}).get("rate_hz"),
            )
    row["watchdog"] = "watchdog" in f"{row.get('error')} {row.get('fault')}"
    return row


def network_run(tmp: Path, k: int, busy: bool) -> dict[str, Any]:
    """A network-path sine test: sim-server, then record over python-can's socketcand client."""
    with _busy(busy), _sim_server() as (port, stats):
        row = _record(
            tmp / f"net{k}.mcap",
            ["-i", "socketcand", "-c", "rig0", "--bus-kwargs", "host=127.0.0.1", f"port={port}"],
        )
    server = stats.get("server", {})
    row["server_stalls"] = server.get("stalls")
    return row


def in_process_run(tmp: Path, k: int, busy: bool) -> dict[str, Any]:
    """The same sine test on the simulated rig in the recording process, paced to the wall clock."""
    with _busy(busy):
        return _record(tmp / f"inproc{k}.mcap", ["--simulated", "--realtime"])


_CLIENT = r"""
import sys, time, can
bus = can.Bus(interface="socketcand", host="127.0.0.1", port=int(sys.argv[1]), channel="rig0")
n, first, end, now = 0, None, None, 0.0
try:
    while True:
        msg = bus.recv(timeout=2.0)
        if msg is None:
            break
        now = time.perf_counter()
        if first is None:  # count from 0.5 s after the first frame: no start-up backlog
            first, end = now + 0.5, now + 0.5 + float(sys.argv[2])
        if now >= first:
            n += 1
        if now >= end:
            break
finally:
    bus.shutdown()
print(n / (now - first) if first is not None and now > first else 0.0)
"""


def throughput(speed: float, seconds: float, busy: bool) -> dict[str, float]:
    """Frames/s python-can's client received, and the rate the server wrote, at ``--speed speed``."""
    with _busy(busy), _sim_server("--speed", str(speed)) as (port, stats):
        t0 = time.perf_counter()
        out = subprocess.run([PY, "-c", _CLIENT, str(port), str(seconds)], check=False, capture_output=True, text=True, timeout=120)
        wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    server = stats.get("server", {})
    return {
        "speed": speed,
        "received_per_s": float(out.stdout.strip()),
        "offered_per_s": 5110.0 * speed,  # 5 sensor ids at 1 kHz, status at 100 Hz, oil at 10 Hz
        "server_dropped": float(server.get("dropped", 0)),
        "wall_s": wall,
    }


def stage_costs(n: int = 20_000) -> dict[str, float]:
    """Per-frame cost [us] of each stage a received frame goes through in ``hisrig record`` over
    socketcand, measured here one after the other on the same frames (the rig's sensor ids)."""
    import can
    from can.interfaces.socketcand.socketcand import convert_ascii_message_to_can_message

    from hisrig.drivers.codec import FrameCodec
    from hisrig.drivers.sensors import SensorStream
    from hisrig.drivers.socketcand import format_frame
    from hisrig.model.params import default_rig

    codec = FrameCodec.from_rig(default_rig())
    ids = [0x100, 0x101, 0x102, 0x103, 0x104]
    msgs = [
        can.Message(timestamp=1.0 + k * 2e-4, arbitration_id=ids[k % 5], data=bytes(7), is_extended_id=False)
        for k in range(n)
    ]
    out: dict[str, float] = {}
    t = time.perf_counter()
    lines = [format_frame(m) for m in msgs]
    out["server: format_frame"] = (time.perf_counter() - t) / n * 1e6
    t = time.perf_counter()
    for line in lines:
        convert_ascii_message_to_can_message(line)
    out["client: python-can socketcand parse"] = (time.perf_counter() - t) / n * 1e6
    stream = SensorStream(None, codec, errors="count")
    t = time.perf_counter()
    for m in msgs:
        stream.process(m)
    out["record: SensorStream.process (decode, stats)"] = (time.perf_counter() - t) / n * 1e6
    return out


def _fmt(v: Any, spec: str) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def print_header(title: str) -> None:
    print(f"\n{title}")
    print(
        f"{'run':>3} {'rc':>2} {'rate Hz':>8} {'p99 ms':>7} {'max ms':>7} {'overrun':>7} {'wdog':>4} "
        f"{'rec drop':>8} {'info drop':>9} {'alive':>5} {'stall':>5}  channels",
        flush=True,
    )


def print_row(k: int, r: dict[str, Any]) -> None:
    print(
        f"{k:>3} {r['rc']:>2} {_fmt(r.get('rate_hz'), '8.1f'):>8} {_fmt(r.get('p99_ms'), '7.2f'):>7} "
        f"{_fmt(r.get('max_ms'), '7.2f'):>7} {_fmt(r.get('overruns'), 'd'):>7} {int(r['watchdog']):>4} "
        f"{_fmt(r.get('record_dropped'), 'd'):>8} {_fmt(r.get('info_dropped'), 'd'):>9} "
        f"{_fmt(r.get('alive_missed'), 'd'):>5} {_fmt(r.get('server_stalls'), 'd'):>5}  {r.get('channels', '-')}  "
        f"(load {os.getloadavg()[0]:.1f})",
        flush=True,
    )
    if r.get("error"):
        print(f"      {r['error']}", flush=True)


def print_summary(rows: list[dict[str, Any]]) -> None:
    ok = [r for r in rows if r.get("rate_hz") is not None]
    rates = [r["rate_hz"] for r in ok]
    print(
        f"    summary: {len(rows)} runs, {sum(r['watchdog'] for r in rows)} watchdog faults, "
        f"{sum(r['rc'] != 0 for r in rows)} failed; rate "
        + (f"{min(rates):.1f}..{max(rates):.1f} Hz" if rates else "-")
        + f" (500 +- 1 %: {sum(495 <= x <= 505 for x in rates)}/{len(rows)}); worst max interval "
        + (f"{max(r['max_ms'] for r in ok):.2f} ms" if ok else "-")
        + f" (watchdog {WATCHDOG_S * 1e3:.0f} ms); losses by record "
        f"{sum(r.get('record_dropped') or 0 for r in ok)}, by info {sum(r.get('info_dropped') or 0 for r in rows)}",
        flush=True,
    )


def run_rows(title: str, n: int, run: Any, tmp: Path, busy: bool) -> None:
    print_header(title)
    rows = []
    for k in range(n):
        rows.append(run(tmp, k, busy))
        print_row(k, rows[-1])
    print_summary(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=0, help="only this many consecutive network-path sine tests")
    ap.add_argument("--repeat", type=int, default=3, help="sine tests per path in the table [3]")
    ap.add_argument("--no-busy", action="store_true", help="no competing busy process")
    ap.add_argument(
        "--rt-priority", type=int, metavar="N",
        help="sim-server at SCHED_FIFO N+10, record at N (its heartbeat N+1; needs CAP_SYS_NICE)",
    )  # fmt: skip
    ap.add_argument(
        "--rt-record-only", action="store_true",
        help="--rt-priority for record only (a sim-server without the option: an older checkout)",
    )  # fmt: skip
    args = ap.parse_args()
    busy = not args.no_busy
    if args.rt_priority is not None and not args.rt_record_only:
        RT["server"] = ["--rt-priority", str(args.rt_priority + 10)]
    if args.rt_priority is not None:
        RT["record"] = ["--rt-priority", str(args.rt_priority)]
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, busy competitor: {busy}, real-time priority: {args.rt_priority}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.runs:
            run_rows(f"{args.runs} consecutive network-path sine tests", args.runs, network_run, tmp, busy)
            print(f"load after: {os.getloadavg()[0]:.1f}")
            return 0
        run_rows("1a. heartbeat in-process (record --simulated --realtime)", args.repeat, in_process_run, tmp, busy)
        run_rows("1b. heartbeat over the network (sim-server + record -i socketcand)", args.repeat, network_run, tmp, busy)
        from hisrig.drivers.bus_timing import classic_frame_bits

        worst8 = 1e6 / classic_frame_bits(0x100, bytes(8), stuffing="worst")
        worst0 = 1e6 / classic_frame_bits(0x100, b"", stuffing="worst")
        print(f"\n2. frames/s received by python-can's socketcand client (1 Mbit/s worst case: {worst8:.0f} "
              f"8-byte frames/s, {worst0:.0f} 0-byte)")
        print(f"{'speed':>5} {'offered/s':>9} {'received/s':>10} {'vs 8-byte worst':>15} {'server dropped':>14}", flush=True)
        for speed in (1.0, 2.0, 4.0):
            r = throughput(speed, 3.0, busy)
            print(f"{speed:>5.0f} {r['offered_per_s']:>9.0f} {r['received_per_s']:>10.0f} "
                  f"{r['received_per_s'] / worst8:>15.2f} {r['server_dropped']:>14.0f}", flush=True)
        print("\n3. where a received frame's time goes (per frame, this process, same frames)")
        for name, us in stage_costs().items():
            print(f"{name:<48} {us:7.2f} us  (x 5110 frames/s = {us * 5110 / 1e4:5.1f} % of a core)")
        print(f"load after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
