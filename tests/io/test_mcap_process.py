"""McapProcessWriter: the writer in a child process, checked against McapCanWriter on the same input."""

from __future__ import annotations

import multiprocessing
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from hisrig.errors import HisrigWarning, RecordingError
from hisrig.io import open_recording
from hisrig.io.frames import DIRECTION_TX
from hisrig.io.mcap_process import McapProcessWriter
from hisrig.io.mcap_writer import McapCanWriter

pytestmark = pytest.mark.timeout(120)

# metadata values that differ between any two recordings (time, process)
VOLATILE = {"hisrig": ("start_time", "pid")}


class Chan:
    """A python-can channel object that is not a str/int (stored as its str())."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __str__(self) -> str:
        return f"Chan({self.name})"


def odd_messages() -> list[tuple[str, can.Message]]:
    """Every field varied: flags, DLC, FD payloads up to 64 B, channel kinds, rx/tx."""
    rng = np.random.default_rng(7)
    out: list[tuple[str, can.Message]] = []
    channels: list[Any] = ["can0", 1, None, Chan("a"), Chan("b"), "can0"]
    fd_lengths = [0, 1, 8, 12, 16, 20, 24, 32, 48, 64]
    t = 1.7e9
    for k in range(700):
        t += 1e-4 * (1 + k % 3)
        fd = k % 4 == 0
        n = fd_lengths[k % len(fd_lengths)] if fd else k % 9
        msg = can.Message(
            timestamp=t,
            arbitration_id=int(rng.integers(0, 0x1FFFFFFF if k % 5 == 0 else 0x7FF)),
            is_extended_id=k % 5 == 0,
            is_remote_frame=k % 37 == 1,
            is_error_frame=k % 41 == 2,
            channel=channels[k % len(channels)],
            dlc=n,
            data=bytes(rng.integers(0, 256, n, dtype=np.uint8)) if k % 37 != 1 else b"",
            is_fd=fd,
            bitrate_switch=fd and k % 8 == 0,
            error_state_indicator=fd and k % 12 == 0,
            is_rx=k % 7 != 3,
            check=False,
        )
        out.append(("sent" if k % 11 == 5 else "received", msg))
    return out


def record(writer: Any, items: list[tuple[str, can.Message]]) -> None:
    for how, m in items:
        if how == "sent":
            writer.on_message_sent(m)
        else:
            writer.on_message_received(m)


def by_direction(frames: np.ndarray) -> list[np.ndarray]:
    """rx and tx frames, each in time order: the writers batch the received and the sent queue
    at different moments, so their frames interleave differently in the file."""
    out = []
    for d in (0, DIRECTION_TX):
        sub = frames[frames["direction"] == d]
        out.append(sub[np.argsort(sub["timestamp_ns"], kind="stable")])
    return out


def both(tmp_path: Path, feed: Callable[[Any], None], **kw: Any) -> tuple[Any, Any]:
    thread = McapCanWriter(tmp_path / "thread.mcap", **kw)
    feed(thread)
    thread.stop()
    proc = McapProcessWriter(tmp_path / "process.mcap", **kw)
    feed(proc)
    proc.stop()
    return thread, proc


def stable(md: dict[str, dict[str, str]]) -> dict[str, dict[str, str]]:
    return {k: {a: b for a, b in v.items() if a not in VOLATILE.get(k, ())} for k, v in md.items()}


def test_every_field_reads_back_as_through_the_thread_writer(tmp_path):
    items = odd_messages()
    thread, proc = both(tmp_path, lambda w: record(w, items))
    with open_recording(thread.paths[0]) as a, open_recording(proc.paths[0]) as b:
        fa, fb = a.frames, b.frames
        assert len(fb) == len(items)
        for x, y in zip(by_direction(fa), by_direction(fb), strict=True):
            np.testing.assert_array_equal(x, y)
        assert a.channel_names == b.channel_names
        assert len(b.channel_names) == 5  # "can0", 1, None, Chan(a), Chan(b)
        assert a.losses == b.losses
    # the messages themselves come back (python-can reader): tx = sent, or received with is_rx False
    back = sorted(can.LogReader(str(proc.paths[0])), key=lambda m: (m.is_rx, m.timestamp))
    want = sorted((m for _, m in items), key=lambda m: (m.is_rx, m.timestamp))
    sent_ids = {id(m) for how, m in items if how == "sent"}
    want = sorted((m for _, m in items), key=lambda m: (m.is_rx and id(m) not in sent_ids, m.timestamp))
    assert len(back) == len(want)
    for got, exp in zip(back, want, strict=True):
        assert got.timestamp == exp.timestamp and got.arbitration_id == exp.arbitration_id
        assert bytes(got.data) == bytes(exp.data) and got.dlc == exp.dlc
        assert got.is_rx == (exp.is_rx and id(exp) not in sent_ids)
        for f in ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch"):
            assert getattr(got, f) == getattr(exp, f), f
        assert got.error_state_indicator == exp.error_state_indicator
        assert str(got.channel) == str(exp.channel)
    assert {str(m.channel) for m in back} == {"can0", "1", "None", "Chan(a)", "Chan(b)"}
    assert proc.stats.keys() - {"writer_process"} == thread.stats.keys()


def test_metadata_attachments_events_segments_losses_as_the_thread_writer(tmp_path, make_messages, rig):
    msgs = make_messages(600, skip=(100, 101, 102, 400))  # alive-counter gaps
    msgs.append(can.Message(timestamp=0.3, is_error_frame=True, arbitration_id=0, data=b""))
    msgs.append(can.Message(timestamp=0.31, arbitration_id=0x7AB, is_extended_id=False, data=b"\x01"))
    msgs.append(can.Message(timestamp=0.32, arbitration_id=0x100, is_extended_id=False, data=b"\x01\x02"))
    msgs.insert(10, can.Message(timestamp=float("nan"), arbitration_id=0x100, is_extended_id=False, data=bytes(7)))

    def feed(w: Any) -> None:
        for m in msgs[:2000]:
            w.on_message_received(m)
        w.add_event("release", 0.02, offset_m=0.01, arr=np.float64(2.5))
        w.add_bus_state(can.BusState.ERROR, 0.03)
        w.add_metadata("late", {"note": "added while recording"})
        w.add_attachment("notes.txt", b"hello", "text/plain")
        w.begin_segment(0.45)  # frames before it left out on purpose: no gap counted across it
        w.extend_received(msgs[2250:])
        w.on_message_sent(can.Message(timestamp=0.5, arbitration_id=0x50, is_extended_id=False, data=bytes(8)))

    meta = {"test": {"kind": "free-decay", "operator": "ci"}}
    thread, proc = both(tmp_path, feed, rig=rig, metadata=meta)
    with open_recording(thread.paths[0]) as a, open_recording(proc.paths[0]) as b:
        assert stable(a.metadata) == stable(b.metadata)
        assert b.metadata["hisrig"]["pid"] == str(proc.pid)
        assert a.attachments == b.attachments
        assert a.rig == b.rig == rig
        assert a.events == b.events
        assert [e["name"] for e in b.events] == ["release", "bus_state", "segment_start"]
        assert a.segment_starts() == b.segment_starts() and b.segment_starts()
        assert a.losses == b.losses
        assert b.losses["alive_counter_missed"]["0x100"] == 4
        assert b.losses["invalid_frames"] == 1 and b.losses["unknown_ids"] == {"0x7AB": 1}
        assert b.losses["wrong_dlc"] == {"0x100": 1} and b.losses["error_frames"] == 1
        for x, y in zip(by_direction(a.frames), by_direction(b.frames), strict=True):
            np.testing.assert_array_equal(x, y)
    st = proc.stats
    assert st["invalid_frames"] == 1 and st["dropped_queue"] == 0 and st["frames"] == len(msgs) - 250
    # how many batches the frames were cut into follows the writers' timing, not the data
    timing = {"writer_process", "batches"}
    assert {k: v for k, v in st.items() if k not in timing} == {
        k: v for k, v in thread.stats.items() if k not in timing
    }
    assert st["batches"] >= 1 and thread.stats["batches"] >= 1


@pytest.mark.parametrize("rotation", [{"max_duration_s": 1.0}, {"max_bytes": 64 * 1024, "chunk_size": 8192}])
def test_rotation_as_the_thread_writer(tmp_path, make_messages, rotation):
    msgs = make_messages(3000)  # 3 s at 1 kHz

    def feed(w: Any) -> None:
        for m in msgs:
            w.write(m)

    thread, proc = both(tmp_path, feed, batch_frames=100, **rotation)
    assert len(proc.paths) >= 2 and proc.paths[0].name == "process_000.mcap"
    files: dict[str, list[np.ndarray]] = {"thread": [], "process": []}
    for name, w in (("thread", thread), ("process", proc)):
        for p in w.paths:
            with open_recording(p) as rec:
                t = rec.frames["timestamp_ns"]
                if "max_duration_s" in rotation:
                    assert t.max() - t.min() < 1.0e9 + 0.1e9
                assert rec.metadata["hisrig"]["file_index"] == str(int(p.stem[-3:]))
                assert rec.losses["dropped"] == 0
                files[name].append(rec.frames)
    # where a file ends depends on the writer's batching; the frames do not
    np.testing.assert_array_equal(np.concatenate(files["thread"]), np.concatenate(files["process"]))
    assert sum(map(len, files["process"])) == len(msgs) == proc.stats["frames"]
    assert proc.stats["files"] == len(proc.paths)


def test_a_full_ring_refuses_and_counts_exactly(tmp_path, make_messages):
    msgs = make_messages(1000)  # 5000 frames
    path = tmp_path / "o.mcap"
    w = McapProcessWriter(path, ring_frames=1000, push_frames=100)
    os.kill(w.pid, signal.SIGSTOP)  # the child takes nothing: the ring fills
    try:
        for m in msgs:
            w.on_message_received(m)
    finally:
        os.kill(w.pid, signal.SIGCONT)
    w.stop()
    st = w.stats
    with open_recording(path) as rec:
        fr = rec.frames
        assert rec.losses["dropped_queue"] == st["dropped_queue"]
    dropped = st["dropped_queue"]
    assert dropped >= len(msgs) - 1000 - 100 and len(fr) + dropped == len(msgs) == st["frames"] + dropped
    # the first 1000 (the ring), then the frames still pending at stop() (a suffix)
    ts = np.array([round(m.timestamp * 1e9) for m in msgs])
    kept = np.concatenate((ts[:1000], ts[1000 + dropped :]))
    np.testing.assert_array_equal(fr["timestamp_ns"], kept)


def test_a_killed_child_is_reported_by_stop_and_later_frames_count_as_dropped(tmp_path, make_messages):
    msgs = make_messages(400)
    w = McapProcessWriter(tmp_path / "k.mcap", push_frames=50)
    for m in msgs[:1000]:
        w.on_message_received(m)
    os.kill(w.pid, signal.SIGKILL)
    deadline = time.monotonic() + 300  # ends a hang only: the state is what is waited for
    while w.stats["writer_process"]["alive"]:
        assert time.monotonic() < deadline, "the child's death was never noticed"
        time.sleep(0.01)  # the flusher notices within a tick
    for m in msgs[1000:]:
        w.on_message_received(m)
    assert w.stats["dropped_queue"] >= len(msgs) - 1000
    with pytest.raises(RecordingError, match="SIGKILL") as err:
        w.stop()
    m = re.search(r"(\d+) frames written .*, (\d+) frames lost", str(err.value))
    assert m is not None, str(err.value)
    assert int(m[1]) + int(m[2]) == len(msgs)  # every frame is either safe in the file or counted lost
    w.stop()  # idempotent once reported
    with pytest.raises(RecordingError, match="stopped"):
        w.add_event("late", 1.0)


def test_a_stats_reply_left_in_the_pipe_does_not_fail_stop(tmp_path, make_messages):
    """SIGTERM's SystemExit can leave a stats request unanswered (raised while stats() waits):
    stop() takes the child's stop reply, not that stray one, and the file is complete."""
    msgs = make_messages(200)
    path = tmp_path / "s.mcap"
    w = McapProcessWriter(path)
    for m in msgs:
        w.on_message_received(m)
    assert w._send(("stats", None))  # what an interrupted stats() leaves behind
    w.stop()
    with open_recording(path) as rec:
        assert len(rec.frames) == len(msgs) == w.stats["frames"]
        assert not rec.losses["file_damage"]["truncated"]


def test_a_failing_child_writer_is_reported_by_stop(tmp_path, make_messages):
    sub = tmp_path / "gone"
    sub.mkdir()
    w = McapProcessWriter(sub / "r.mcap", max_bytes=4096, chunk_size=4096, batch_frames=20)
    shutil.rmtree(sub)  # the first file stays open; the next one cannot be created
    for m in make_messages(600):
        w.on_message_received(m)
    with pytest.raises(RecordingError, match="No such file"):
        w.stop()
    assert w.stats["frames"] < 3000  # written before the failure


def test_start_errors_are_the_thread_writers(tmp_path):
    with pytest.raises(ValueError, match="append"):
        McapProcessWriter(tmp_path / "x.mcap", append=True)
    with pytest.raises(ValueError, match="flush_period_s"):
        McapProcessWriter(tmp_path / "x.mcap", flush_period_s=5.0)
    with pytest.raises(OSError):
        McapProcessWriter(tmp_path / "missing" / "x.mcap")
    with open(os.devnull, "wb") as f, pytest.raises(TypeError, match="path"):
        McapProcessWriter(f)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="push_frames"):
        McapProcessWriter(tmp_path / "x.mcap", push_frames=0)


def test_low_rate_frames_reach_the_file_without_further_calls(tmp_path, make_messages):
    path = tmp_path / "slow.mcap"
    w = McapProcessWriter(path, flush_period_s=0.1)
    msgs = make_messages(3)
    for m in msgs:
        w.on_message_received(m)  # 15 frames, far below push_frames: only the flusher pushes them
    deadline = time.monotonic() + 300  # ends a hang only: the test waits for the state
    n = 0
    while n < len(msgs) and time.monotonic() < deadline:
        time.sleep(0.05)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HisrigWarning)  # the file is still open (no footer)
            with open_recording(path) as rec:
                n = len(rec.frames)
    assert n == len(msgs)
    w.stop()


def test_a_notifier_on_a_virtual_bus_and_no_leftovers(tmp_path, make_messages):
    path = tmp_path / "n.mcap"
    msgs = make_messages(300)
    with (
        can.Bus("proc-notifier", interface="virtual", preserve_timestamps=True) as rx,
        can.Bus("proc-notifier", interface="virtual", preserve_timestamps=True) as tx,
        McapProcessWriter(path) as writer,
    ):
        notifier = can.Notifier(rx, [writer])
        for m in msgs:
            tx.send(m)
        deadline = time.monotonic() + 300  # ends a hang only
        while writer.stats["frames"] < len(msgs) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert writer.file_size() > 0
        notifier.stop()  # stops the writer too
    pid = writer.pid
    assert not any(p.pid == pid for p in multiprocessing.active_children())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # reaped (by the forkserver), not a zombie
    with open_recording(path) as rec:
        assert len(rec.frames) == len(msgs) and rec.losses["dropped"] == 0


PARENT = textwrap.dedent(
    """
    import sys, time, can
    from hisrig.io.mcap_process import McapProcessWriter
    if __name__ == "__main__":
        w = McapProcessWriter(sys.argv[1], flush_period_s=float(sys.argv[2]))
        print("ready", w.pid, flush=True)
        rate = 2000.0
        t0 = time.perf_counter()
        k = 0
        while True:
            m = can.Message(timestamp=time.time(), arbitration_id=0x100, is_extended_id=False,
                            data=k.to_bytes(8, "little"))
            w.on_message_received(m)
            k += 1
            if k % 20 == 0:
                delay = t0 + k / rate - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
    """
)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_of_the_recording_process_leaves_a_finished_file(tmp_path):
    flush_period_s = 1.0
    path = tmp_path / "killed.mcap"
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(path), str(flush_period_s)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None
        word, child = proc.stdout.readline().split()
        assert word == "ready"
        time.sleep(2.0)
        t_kill = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    deadline = time.monotonic() + 300  # ends a hang only
    while time.monotonic() < deadline:  # the orphaned child drains the ring and finishes the file
        try:
            os.kill(int(child), 0)
        except ProcessLookupError:
            break
        time.sleep(0.02)
    else:
        pytest.fail("the writer process outlived its recorder by 20 s")
    with warnings.catch_warnings():
        warnings.simplefilter("error", HisrigWarning)  # finished: no damage to report
        with open_recording(path) as rec:
            fr = rec.frames
            assert rec.losses["file_damage"]["complete"]
    counters = fr["data"][:, :8].copy().view("<u8").ravel()
    np.testing.assert_array_equal(counters, np.arange(len(fr)))  # a gap-free prefix
    t_last = fr["timestamp_ns"][-1] / 1e9
    assert t_kill - t_last < flush_period_s + 0.35, (t_kill - t_last, len(fr))
    assert len(fr) > 2000 * (2.0 - flush_period_s - 0.5)


def test_a_signal_while_the_child_starts_is_passed_on_and_the_child_ended(tmp_path, monkeypatch):
    """SIGTERM's SystemExit (or Ctrl-C) during the start is not a failed start: it propagates
    (no fallback writer swallows it) and the half-started child does not write on alone."""
    import hisrig.io.mcap_process as mp

    real = mp.McapProcessWriter._wait_reply

    def interrupted(self, timeout):
        real(self, timeout)  # the child is up
        raise SystemExit(143)

    monkeypatch.setattr(mp.McapProcessWriter, "_wait_reply", interrupted)
    with pytest.raises(SystemExit):
        McapProcessWriter(tmp_path / "t.mcap")
    assert not [p for p in multiprocessing.active_children() if p.name.startswith("McapProcessWriter")]
    monkeypatch.setattr(mp, "_start_without_main", lambda proc: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        McapProcessWriter(tmp_path / "k.mcap")


def test_frames_of_an_interrupted_push_are_not_lost(tmp_path, make_messages, monkeypatch):
    """A SystemExit inside a push (SIGTERM in virtual time, where the receive path runs in the
    main thread) puts the frames it had taken back: stop() writes them all."""
    import hisrig.io.mcap_process as mp

    msgs = make_messages(60)  # 300 frames
    w = McapProcessWriter(tmp_path / "i.mcap", push_frames=100)
    real = mp.convert_messages
    calls = [0]

    def convert(*a, **k):
        calls[0] += 1
        if calls[0] == 2:
            raise SystemExit(143)
        return real(*a, **k)

    monkeypatch.setattr(mp, "convert_messages", convert)
    handed = 0
    with pytest.raises(SystemExit):
        for m in msgs:
            handed += 1
            w.on_message_received(m)
    for m in msgs[handed:]:
        w.on_message_received(m)
    w.stop()
    with open_recording(tmp_path / "i.mcap") as rec:
        assert len(rec.frames) == len(msgs) and rec.losses["dropped_queue"] == 0
        np.testing.assert_array_equal(rec.frames["timestamp_ns"], [round(m.timestamp * 1e9) for m in msgs])


def test_the_child_takes_only_what_its_writer_has_room_for(tmp_path, make_messages):
    """A ring larger than the writer's queue: frames wait in the ring (the bound), none lost."""
    msgs = make_messages(1000)  # 5000 frames back to back
    path = tmp_path / "q.mcap"
    w = McapProcessWriter(path, queue_size=300, ring_frames=20000)
    for m in msgs:
        w.on_message_received(m)
    w.stop()
    with open_recording(path) as rec:
        assert len(rec.frames) + w.stats["dropped_queue"] == len(msgs)
        assert len(rec.frames) == len(msgs)


def test_stop_finishes_with_a_stranded_push_lock(tmp_path, make_messages):
    """A SystemExit between a receive call's lock acquire and its try leaves the push lock held
    by nobody: stop() still drains, finishes the file and returns."""
    msgs = make_messages(20)
    w = McapProcessWriter(tmp_path / "l.mcap", push_frames=1000)
    for m in msgs:
        w.on_message_received(m)
    assert w._push_lock.acquire(blocking=False)  # stranded
    w.stop()
    with open_recording(tmp_path / "l.mcap") as rec:
        assert len(rec.frames) == len(msgs)
