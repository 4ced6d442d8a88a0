"""Record CAN frames to MCAP from a separate process: :class:`McapProcessWriter`.

A drop-in for :class:`~hisrig.io.mcap_writer.McapCanWriter` (same keyword arguments for a file
path, same listener and user API) whose encoding, loss accounting, compression and disk I/O run
in a child process, so that the receive thread never waits for a writer thread's GIL.

Why: with the writer in a thread of the recording process, a receive call waits whenever that
thread holds the GIL, and when the OS preempts the writer thread while it holds the GIL (other
processes on the machine, both threads on one core) the receive thread waits a whole scheduler
tick.  Pinning and a short switch interval only shrink that; the fix is structural.

Data path::

    receive thread (recording process)            child process (forkserver)
    ---------------------------------             --------------------------
    on_message_received: deque.append             loop: read head, drain the pipe,
    every push_frames frames (or push_age_s):       copy ring[tail:head], advance tail,
      messages_to_frames (vectorised)  --ring-->    McapCanWriter.extend_frames -> its thread
      copy into the shared ring, publish head       (accounting, zstd, file, rotation)
    new channel values, events, metadata,
    attachments, stats, stop  -------------pipe-->  applied in order

* The ring is a shared memory block (``memfd`` on Linux, an unlinked temporary file elsewhere:
  nothing named to leak, the kernel frees it with the last user, even after SIGKILL) holding a
  header of int64 counters and ``ring_frames`` :data:`~hisrig.io.frames.FRAME_DTYPE` records.
  One producer (the parent, under a lock it only ever *tries* on the receive path), one consumer
  (the child): records are written, then ``head`` is published; the child reads ``head``,
  copies ``[tail, head)``, then advances ``tail``.  A full ring refuses frames and counts them in
  ``dropped_queue`` (written into the file's loss records); it never waits.
* Everything a frame depends on (a new channel value) is sent over the pipe before the frames
  are published; the child reads ``head`` first, then drains the pipe.
* An idle flusher thread in the parent pushes frames pending longer than ``2 * push_age_s``
  (a quiet or slow bus) and watches the child; otherwise it holds the GIL for microseconds per
  tick.  The receive path itself only appends and, every ``push_frames`` frames, pushes (it
  never reads a clock, and it only ever *tries* the push lock).
* Parent killed (SIGKILL): the child sees the pipe's EOF, drains the ring and finishes the file
  (footer, summary, loss records): only the frames still pending in the parent (at most about
  ``2 * push_age_s``) are lost.  Child died: every later frame counts as ``dropped_queue`` and
  :meth:`McapProcessWriter.stop` raises :class:`~hisrig.errors.RecordingError` saying what
  happened.  The child ignores SIGINT (Ctrl-C reaches the parent, which stops it in order) and
  finishes its file on SIGTERM.

The child is started from a ``forkserver`` (safe with threads in the recording process; the
server preloads this module, so a start costs a fork and the writer's set-up, not an interpreter
start-up; the first start in a process also starts the server).
The child does not import the recording process's main script (see :func:`_start_without_main`),
so it runs no user code and an unguarded script is not re-run.
"""

from __future__ import annotations

import atexit
import dataclasses
import itertools
import logging
import mmap
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import tempfile
import threading
import time
import types
import weakref
from collections.abc import Mapping
from multiprocessing import reduction
from pathlib import Path
from typing import Any, Final

import can
import numpy as np

from hisrig.errors import RecordingError
from hisrig.io.frames import DIRECTION_TX, FRAME_DTYPE, ChannelTable, timestamps_to_ns
from hisrig.io.losses import LossAccount
from hisrig.io.mcap_writer import McapCanWriter, failure_message
from hisrig.io.messages import convert_messages
from hisrig.io.writer_front import QueueingWriter
from hisrig.model.params import RigParams

__all__ = ["McapProcessWriter", "start_method"]

log = logging.getLogger(__name__)

# header of the shared block: int64 slots, one 64-byte cache line each
_HEAD: Final = 0  # frames published by the parent (monotonic count)
_TAIL: Final = 8  # frames taken by the child
_STATUS: Final = 16  # child: _STARTING, _RUNNING, _FAILED, _FINISHED
_DROPPED: Final = 24  # parent: frames refused (full ring, dead child), cumulative
_INVALID: Final = 32  # parent: messages that could not be converted, cumulative
_FILE_SIZE: Final = 40  # child: size of the current file [bytes]
_QUEUED: Final = 48  # child: frames in its writer's queue
_FLUSHED: Final = 56  # child: time of the newest frame flushed to the file [ns], -1 before any
_HEADER_BYTES: Final = 4096
_STARTING, _RUNNING, _FAILED, _FINISHED = 0, 1, 2, 3

_INF: Final = float("inf")
_CHILD_QUEUE_FRAMES: Final = 65536
"""The child copies from the ring only while its writer holds fewer frames than this: the ring
stays the bound (and the place where an overload is counted)."""


def start_method() -> str:
    """The ``multiprocessing`` start method of the writer process: ``forkserver``, else ``spawn``."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


_ctx_lock = threading.Lock()
_ctx: Any = None


def _context() -> Any:
    global _ctx
    with _ctx_lock:
        if _ctx is None:
            ctx = multiprocessing.get_context(start_method())
            if start_method() == "forkserver":
                ctx.set_forkserver_preload([__name__])  # the server imports this module once
            _ctx = ctx
        return _ctx


def _start_without_main(proc: Any) -> None:
    """Start ``proc`` without the child re-importing the recording process's main script.

    multiprocessing's non-fork start methods prepare every child by importing the parent's
    ``__main__`` again (forkserver's own ``'__main__'`` preload has no effect on Python 3.11:
    it filters its preparation data on a key that does not exist); the writer child needs
    nothing from it, and a heavy main script (pandas, a plotting stack) made each start cost
    about 0.35 s here instead of 0.07 s.  The preparation data are taken from
    ``sys.modules["__main__"]`` while the process starts, so for those few milliseconds a bare
    stand-in module takes its place.
    """
    with _ctx_lock:
        real = sys.modules["__main__"]
        sys.modules["__main__"] = types.ModuleType("__main__")
        try:
            proc.start()
        finally:
            sys.modules["__main__"] = real


class _InheritedFd:
    """An fd passed to the child: duplicated by multiprocessing while the process starts."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (_detach_fd, (reduction.DupFd(self.fd),))


def _detach_fd(dup: Any) -> int:
    return int(dup.detach())


def _shared_block(size: int) -> tuple[int, mmap.mmap]:
    """An anonymous shared memory block: its fd and a mapping of it."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("hisrig-frame-ring", getattr(os, "MFD_CLOEXEC", 0))
    else:  # pragma: no cover - non-Linux
        with tempfile.TemporaryFile() as f:
            fd = os.dup(f.fileno())
    try:
        os.ftruncate(fd, size)
        mm = mmap.mmap(fd, size)
    except BaseException:
        os.close(fd)
        raise
    return fd, mm


_RAW: Final = np.dtype((np.void, FRAME_DTYPE.itemsize))
"""Records as opaque bytes: copying these is a memcpy (a structured assignment copies field by field)."""


def _views(mm: mmap.mmap, capacity: int) -> tuple[np.ndarray[Any, Any], np.ndarray[Any, Any]]:
    """The header's int64 slots and the ring's records (as :data:`_RAW`)."""
    hdr = np.ndarray((_HEADER_BYTES // 8,), dtype=np.int64, buffer=mm)
    ring = np.ndarray((capacity,), dtype=_RAW, buffer=mm, offset=_HEADER_BYTES)
    return hdr, ring


_live: weakref.WeakSet[McapProcessWriter] = weakref.WeakSet()


@atexit.register
def _stop_live_writers() -> None:  # pragma: no cover - interpreter exit
    """Finish writers never stopped before the interpreter exits.

    Registered so that it runs before multiprocessing's own exit handler joins the children.
    """
    for w in list(_live):
        try:
            w.stop()
        except Exception:
            log.exception("McapProcessWriter: stop() at exit failed")


class McapProcessWriter(QueueingWriter):
    """Record CAN frames into an MCAP file written by a child process.

    Parameters
    ----------
    file : path
        Output ``.mcap`` (with rotation ``<stem>_000.mcap``, ...).  A path only: the child
        opens it (use :class:`~hisrig.io.mcap_writer.McapCanWriter` for a file object).
    rig, dbc, metadata, flush_period_s, decode_signals, append, batch_frames, batch_period_s,
    compression, compression_level, fsync, max_bytes, max_duration_s, signals_rate_hz,
    bitrate, chunk_size, thread_priority
        As :class:`~hisrig.io.mcap_writer.McapCanWriter` (applied by the child's writer;
        ``thread_priority`` is its writer thread's).  Invalid values raise the same errors, from
        the constructor.
    queue_size : int
        Frames waiting in the recording process before conversion at most [frames]; the
        default ring holds as many.  Overflows are counted in ``dropped_queue``.
    gil_switch_interval_s : float or None
        The child's interpreter switch interval (default None: CPython's; the recording
        process's own interval is never changed: it has no busy second thread).
    push_frames : int
        The receive thread converts and publishes its pending frames when this many are
        pending (1..65536; default 256).
    push_age_s : float
        The idle flusher thread (ticking every ``push_age_s``, default 10 ms) pushes frames
        pending longer than twice this: at bus rates the receive thread mostly waits in
        ``recv`` with the GIL released, so the flusher's push costs it nothing; back-to-back
        calls push every ``push_frames`` themselves.  A frame reaches the child within about
        ``3 * push_age_s``.
    ring_frames : int, optional
        Capacity of the shared ring [frames] (default ``queue_size``; 88 bytes per frame).
    process_nice : int
        The child runs at this ``nice`` increment (0..19, default 10): when the CPUs are
        contended the scheduler prefers the recording process's receive thread (a receive call
        preempted by the child is a stall of a whole time slice) and gives the child, whose work
        is throughput and not latency, a smaller share.  The share must still cover the bus: what
        waits in the ring is lost if the recorder is killed, so a child that falls behind widens
        the crash-loss window beyond ``flush_period_s``.  At 10 the child's weight (110 against
        1024 per busy nice-0 task) covers a saturated 1 Mbit/s bus (7.4k frames/s x about 0.8 us
        of child CPU per frame) against more than 30 busy tasks per core; at 19 (weight 15) about
        4, and a machine loaded by 12 busy processes on 2 cores left the child 4.7 s behind after
        10 s of a 4.5k frames/s recording.  Measured with another process busy on this 2-core
        machine (150k frames back to back, 3 runs): receive calls over 1 ms 29-34 at nice 0,
        14-18 at 10, 2-4 at 19, same wall time.
    start_timeout_s : float
        How long to wait for the child to open the file [s].

    Raises
    ------
    RecordingError
        The child could not be started or could not open the file (its error is chained).
    """

    def __init__(
        self,
        file: str | os.PathLike[str],
        *,
        rig: RigParams | None = None,
        dbc: str | os.PathLike[str] | None = None,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        queue_size: int = 200_000,
        gil_switch_interval_s: float | None = None,
        push_frames: int = 256,
        push_age_s: float = 0.01,
        ring_frames: int | None = None,
        process_nice: int = 10,
        start_timeout_s: float = 60.0,
        **writer_options: Any,
    ) -> None:
        self._stopped = True  # until the child runs (__del__ / stop() have nothing to do)
        if not isinstance(file, str | os.PathLike):
            raise TypeError(f"file={file!r}: McapProcessWriter needs a path (McapCanWriter takes file objects)")
        if writer_options.get("append"):
            raise ValueError("append=True: MCAP recordings cannot be appended to; write a new file")
        if queue_size < 1:
            raise ValueError(f"{queue_size=}: must be >= 1")
        if not 1 <= push_frames <= 65536:
            raise ValueError(f"{push_frames=}: must lie in 1..65536")
        if not 0 <= process_nice <= 19:
            raise ValueError(f"{process_nice=}: must lie in 0..19")
        if not 0 < push_age_s <= 0.1:
            raise ValueError(f"{push_age_s=}: must lie in (0, 0.1] s")
        capacity = int(queue_size if ring_frames is None else ring_frames)
        if capacity < 1:
            raise ValueError(f"{ring_frames=}: must be >= 1")
        self._base = Path(file)
        self._init_queues(queue_size)  # _room: 0 once stopping: the receive path compares with it
        self._push_at = int(push_frames)
        self._push_age = float(push_age_s)
        self._cap = capacity
        options: dict[str, Any] = dict(writer_options)
        options.update(queue_size=self._qmax, gil_switch_interval_s=gil_switch_interval_s, metadata=metadata)
        if dbc is None and rig is not None:
            from hisrig.model.params import resolve_dbc_path

            dbc = resolve_dbc_path(rig)
        options["dbc"] = None if dbc is None else str(dbc)
        rig_doc = None
        if rig is not None:  # RigParams does not pickle: its TOML and source cross instead
            from hisrig.io._rigtoml import rig_to_toml

            rig_doc = (rig_to_toml(rig), rig.source)

        self._t_due = _INF  # when the oldest pending frame must be pushed (monotonic [s])
        self._push_lock = threading.Lock()  # the receive path only ever tries it
        self._send_lock = threading.Lock()  # one pipe writer at a time
        self._request_lock = threading.Lock()  # one request/response at a time
        self._proc_lock = threading.Lock()  # Process.poll from one thread at a time
        self._channels = ChannelTable()
        self._channels_sent = 0
        self._head = 0
        self._invalid = 0
        self._ticks = 0
        self._child_gone = False  # no more frames are published (child died or failed)
        self._pipe_broken = False
        self._failure: str | None = None
        self._last_stats: dict[str, Any] = {}
        self._paths: list[Path] = []
        self.startup_s = 0.0
        """Wall time the constructor waited for the child to start and open the file [s]."""

        t0 = time.perf_counter()
        ctx = _context()
        fd, mm = _shared_block(_HEADER_BYTES + capacity * FRAME_DTYPE.itemsize)
        self._mm: mmap.mmap | None = mm
        self._hdr, self._ring = _views(mm, capacity)
        self._hdr[_FLUSHED] = -1
        self._conn, child_conn = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(
            target=_child_main,
            args=(child_conn, _InheritedFd(fd), capacity, str(self._base), rig_doc, options, process_nice),
            name=f"McapProcessWriter-{self._base.name}",
            daemon=True,
        )
        try:
            _start_without_main(self._proc)
        except Exception as err:
            child_conn.close()
            os.close(fd)
            self._release()
            raise RecordingError(f"cannot start the writer process for {str(self._base)!r}: {err}") from err
        except BaseException:  # SIGTERM's SystemExit, Ctrl-C: not a failed start (no fallback); passed on
            child_conn.close()
            os.close(fd)
            self._abort_start()
            raise
        child_conn.close()
        os.close(fd)  # the child has its own copy; the mapping keeps the block
        try:
            reply = self._wait_reply(start_timeout_s)
        except BaseException:  # interrupted while the child starts: it must not write on alone
            self._abort_start()
            raise
        if reply is None or reply[0] != "ready":
            self._abort_start()
            if reply is not None and reply[0] == "error":
                exc = reply[1]
                if isinstance(exc, ValueError | TypeError | RecordingError | OSError):
                    raise exc
                raise RecordingError(f"writer process for {str(self._base)!r} failed to start: {exc}") from exc
            raise RecordingError(
                f"writer process for {str(self._base)!r} did not start within {start_timeout_s} s"
                f" ({self._exit_description()})"
            )
        self._paths = [Path(p) for p in reply[2]]
        self.pid: int = int(reply[1])
        """The child's process id."""
        self.startup_s = time.perf_counter() - t0
        self._stopped = False
        _live.add(self)
        self._flusher_stop = threading.Event()
        self._flusher = threading.Thread(
            target=_flusher_main,
            args=(weakref.ref(self), self._flusher_stop, self._push_age),
            name="McapProcessWriter-flusher",
            daemon=True,
        )
        self._flusher.start()

    # ---------------------------------------------------------------- receive path
    def on_message_received(self, msg: can.Message) -> None:
        """Queue a received frame (``direction`` from ``msg.is_rx``); never blocks.

        Every ``push_frames`` frames the call converts and publishes them (about 0.3 ms);
        frames that wait longer than ``2 * push_age_s`` are pushed by the idle flusher.
        """
        q = self._q
        n = len(q)
        if n >= self._room:  # _room: the queue size; 0 once stopping
            self._refuse()
            return
        q.append(msg)
        if n + 1 >= self._push_at:
            self._push_now()
        elif n == 0 and self._t_due == _INF:
            self._t_due = time.monotonic() + self._push_age

    def on_message_sent(self, msg: can.Message) -> None:
        """Queue a frame hisrig sent (direction tx); never blocks."""
        q = self._qtx
        n = len(q)
        if n >= self._room:
            self._refuse()
            return
        q.append(msg)
        if n + 1 >= self._push_at:
            self._push_now()
        elif n == 0 and self._t_due == _INF:
            self._t_due = time.monotonic() + self._push_age

    def _queued_many(self) -> None:
        if self._t_due == _INF:
            self._t_due = time.monotonic()  # pushed (in slices) by the next calls or the flusher
        self._push_now()

    def _push_now(self) -> None:
        """Push one slice if nobody else is pushing (never waits for the lock)."""
        lock = self._push_lock
        if lock.acquire(blocking=False):
            try:
                self._push(self._push_at)
            finally:
                lock.release()

    def _push(self, limit: int, *, wait: bool = False) -> None:
        """Convert up to ``limit`` pending frames (rx first, then tx) and publish them.

        Caller holds ``_push_lock``.  ``wait``: wait for ring room instead of refusing.
        """
        q, qtx = self._q, self._qtx
        self._t_due = _INF  # frames appended from now on set a new due time
        n = min(len(q), limit)
        ntx = min(len(qtx), max(0, limit - n))
        rx = list(itertools.starmap(q.popleft, itertools.repeat((), n)))
        tx = list(itertools.starmap(qtx.popleft, itertools.repeat((), ntx)))
        if q or qtx:
            self._t_due = time.monotonic()  # more pending: the next call pushes again
        try:
            if rx:
                self._publish(rx, None, wait)
        except BaseException:  # e.g. SIGTERM's SystemExit: the tx frames go back, not lost
            if tx:
                qtx.extendleft(reversed(tx))
            raise
        if tx:
            self._publish(tx, DIRECTION_TX, wait)

    def _publish(self, items: list[can.Message], direction: int | None, wait: bool) -> None:
        try:
            frames, bad = convert_messages(items, self._channels, direction)
        except BaseException:  # e.g. SIGTERM's SystemExit mid-conversion: back to the front, in order
            (self._qtx if direction == DIRECTION_TX else self._q).extendleft(reversed(items))
            raise
        if bad:
            self._invalid += bad
            self._hdr[_INVALID] = self._invalid
        values = self._channels.values
        while self._channels_sent < len(values):  # before the frames that refer to them
            if not self._send(("channel", values[self._channels_sent])):
                break
            self._channels_sent += 1
        k = len(frames)
        i = 0
        hdr, ring, cap = self._hdr, self._ring, self._cap
        frames = frames.view(_RAW)
        while i < k:
            if self._child_gone:
                self._dropped_queue += k - i
                break
            head = self._head
            m = min(k - i, cap - (head - int(hdr[_TAIL])))
            if m <= 0:
                if wait and self._wait_for_room():
                    continue
                self._dropped_queue += k - i
                break
            s = head % cap
            first = min(m, cap - s)
            ring[s : s + first] = frames[i : i + first]
            if m > first:
                ring[: m - first] = frames[i + first : i + m]
            self._head = head + m
            hdr[_HEAD] = self._head  # publish after the records are in place
            i += m
        if self._dropped_queue:
            hdr[_DROPPED] = self._dropped_queue

    def _wait_for_room(self) -> bool:
        """Sleep a little while the child is alive; False once it is gone."""
        if self._check_child():
            time.sleep(0.001)
            return True
        return False

    def write(self, msg: can.Message, *, direction: int | None = None) -> None:
        """Queue a frame for offline conversion: waits for room instead of dropping.

        ``direction`` :data:`~hisrig.io.frames.DIRECTION_TX` forces tx; else ``msg.is_rx`` counts.
        """
        if self._stopping:
            raise RecordingError("write() after stop()")
        if self._child_gone:
            raise RecordingError(f"recording failed: {self._failure_text()}")
        q = self._qtx if direction == DIRECTION_TX else self._q
        q.append(msg)
        if len(q) >= self._push_at:
            with self._push_lock:
                self._push(self._push_at * 16, wait=True)
        elif self._t_due == _INF:
            self._t_due = time.monotonic() + self._push_age

    def begin_segment(self, timestamp_s: float) -> None:
        """Frames from ``timestamp_s`` [s] on follow a gap on purpose (a trigger window opens).

        Alive-counter accounting does not count the frames left out before it as lost.
        """
        self._command_after_stop_check()
        timestamps_to_ns([timestamp_s])  # the same ValueError as McapCanWriter for a bad time
        self._send(("segment", float(timestamp_s)))

    # ---------------------------------------------------------------- user API
    def _post(self, kind: str, args: tuple[Any, ...]) -> None:
        self._send((kind, args))  # applied by the child, in order

    @property
    def paths(self) -> list[Path]:
        """The files written so far (several with rotation)."""
        if not self._stopped:
            self._request_stats()
        return list(self._paths)

    @property
    def stats(self) -> dict[str, Any]:
        """Counters, as :attr:`McapCanWriter.stats`, plus ``writer_process``.

        Frames written, ``dropped_queue``, queue depth, batches, files, losses; ``writer_process``
        holds the child's pid, whether it is alive and its CPU time [s].
        """
        if not self._stopped:
            self._request_stats()
        return self._merged_stats()

    @property
    def flushed_ns(self) -> int | None:
        """Time [ns] of the newest frame the child flushed to the file (None before any)."""
        v = int(self._hdr[_FLUSHED]) if not self._stopped else -1
        return None if v < 0 else v

    @property
    def error(self) -> BaseException | None:
        """Why the writer can no longer write (None while it is healthy); :meth:`stop` raises it."""
        if not self._child_gone and not self._stopped and int(self._hdr[_STATUS]) == _FAILED:
            self._check_child()
        return RecordingError(self._failure_text()) if self._child_gone else None

    def file_size(self) -> int:
        """Size of the current file [bytes] (python-can's SizedMessageWriter protocol)."""
        if self._stopped:
            return int(self._last_stats.get("file_size", 0))
        return int(self._hdr[_FILE_SIZE])

    def stop(self) -> None:
        """Push everything pending, let the child write and finish the file, end it (idempotent).

        Raises
        ------
        RecordingError
            The child failed or died; the message says how, and the frames lost since.
        """
        if self._stopped:
            return
        self._stopping = True
        self._room = 0  # after _stopping: a refused frame counts as after-stop, not as a drop
        _live.discard(self)
        self._flusher_stop.set()
        if self._flusher is not threading.current_thread():
            self._flusher.join()
        # A signal between a receive call's lock acquire and its try can strand the lock (a
        # SystemExit there): after a short wait, drain without it (its holder is gone).
        locked = self._push_lock.acquire(timeout=2.0)
        try:
            while self._q or self._qtx:
                self._push(65536, wait=True)
        finally:
            if locked:
                self._push_lock.release()
        reply = None
        with self._request_lock:  # a stats request in flight gets its own reply, not ours
            if self._send(("stop", None)):
                reply = self._wait_reply(None)
                while reply is not None and reply[0] == "stats":  # (a stray one, never ours)
                    reply = self._wait_reply(None)
        with self._proc_lock:
            self._proc.join(10.0)
            if self._proc.is_alive():  # pragma: no cover - a hung child
                self._proc.kill()
                self._proc.join(10.0)
        self._stopped = True
        tail = int(self._hdr[_TAIL])
        if self._head > tail:  # published, never taken by the child
            self._dropped_queue += self._head - tail
            self._head = tail
        error: BaseException | None = None
        if reply is not None and reply[0] in ("stopped", "error"):
            self._last_stats = dict(reply[2])
            self._paths = [Path(p) for p in reply[3]]
            if reply[0] == "error":
                error = reply[1]
                self._failure = f"the writer failed: {type(error).__name__}: {error}"
        elif self._failure is None:
            self._failure = f"the writer process ended without finishing the file ({self._exit_description()})"
        self._release()
        if self._failure is not None:
            name = str(self._paths[-1] if self._paths else self._base)
            cause = error if isinstance(error, OSError) else RecordingError(self._failure)
            raise RecordingError(failure_message(name, cause, self._merged_stats())) from error

    def __del__(self) -> None:  # pragma: no cover - best effort
        """Stop a writer that was never stopped (best effort; logs a failure)."""
        if not getattr(self, "_stopped", True):
            try:
                self.stop()
            except Exception:
                log.exception("McapProcessWriter: stop() at garbage collection failed")

    # ---------------------------------------------------------------- child supervision
    def _send(self, msg: tuple[str, Any]) -> bool:
        """Send a command to the child; False (and the child marked gone) when it cannot."""
        if self._pipe_broken:
            return False
        try:
            with self._send_lock:
                self._conn.send(msg)
        except (OSError, EOFError, ValueError) as err:
            self._pipe_broken = True
            self._mark_gone(f"the writer process stopped listening ({err}; {self._exit_description()})")
            return False
        return True

    def _proc_alive(self) -> bool:
        with self._proc_lock:
            return bool(self._proc.is_alive())

    def _wait_reply(self, timeout: float | None) -> tuple[Any, ...] | None:
        """The child's next message; None when it died or did not answer within ``timeout``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                if self._conn.poll(0.05):
                    return tuple(self._conn.recv())
            except (OSError, EOFError):
                return None
            if not self._proc_alive():
                try:
                    return tuple(self._conn.recv()) if self._conn.poll(0) else None
                except (OSError, EOFError):
                    return None
            if deadline is not None and time.monotonic() > deadline:
                return None

    def _request_stats(self) -> None:
        if self._child_gone or self._stopping:
            return
        with self._request_lock:
            if not self._send(("stats", None)):
                return
            reply = self._wait_reply(10.0)
        if reply is not None and reply[0] == "stats":
            self._last_stats = dict(reply[1])
            self._paths = [Path(p) for p in reply[2]]

    def _merged_stats(self) -> dict[str, Any]:
        s = dict(self._last_stats)
        applied = int(s.pop("upstream_dropped", 0))
        applied_invalid = int(s.pop("upstream_invalid", 0))
        s.pop("file_size", None)
        cpu = s.pop("process_cpu_s", None)
        s.setdefault("frames", 0)
        s["dropped_queue"] = int(s.get("dropped_queue", 0)) - applied + self._dropped_queue
        s["dropped"] = LossAccount.dropped_of(s)
        s["dropped_after_stop"] = int(s.get("dropped_after_stop", 0)) + self._after_stop
        s["invalid_frames"] = int(s.get("invalid_frames", 0)) - applied_invalid + self._invalid
        in_ring = 0 if self._stopped else max(0, self._head - int(self._hdr[_TAIL]))
        child_q = 0 if self._stopped or self._child_gone else int(self._hdr[_QUEUED])
        s["queued"] = len(self._q) + len(self._qtx) + in_ring + child_q
        # the child counts what it took from the ring (a killed child may not have reported its
        # last takes: the ring's tail says how many it took); the rest is here (pending, in the
        # ring, refused: a full ring, a failed or dead child; not convertible)
        taken = self._head if self._stopped else int(self._hdr[_TAIL])  # stop() sets head to the tail
        s["frames_received"] = (
            max(int(s.get("frames_received", 0)) - applied, taken)
            + self._dropped_queue
            + self._invalid
            + len(self._q)
            + len(self._qtx)
            + in_ring
        )
        s.setdefault("frames_flushed", 0)
        s.setdefault("batches", 0)
        s["files"] = len(self._paths)
        s["writer_process"] = {
            "pid": getattr(self, "pid", None),
            "alive": not self._child_gone and not self._stopped,
            "cpu_s": cpu,  # the child's CPU time [s] at its last report (None before any)
        }
        return s

    def _check_child(self) -> bool:
        """True while the child runs and its writer has not failed.

        Called from any thread but the receive path, which only reads ``_child_gone``.
        """
        if self._child_gone:
            return False
        alive = self._proc_alive()
        status = int(self._hdr[_STATUS])
        if status == _FINISHED:
            self._mark_gone(f"the writer process finished its file early (SIGTERM?; {self._exit_description()})")
        elif not alive:
            self._mark_gone(f"the writer process died ({self._exit_description()})")
        elif status == _FAILED:
            self._mark_gone("the writer failed")
        return not self._child_gone

    def _mark_gone(self, why: str) -> None:
        if not self._child_gone:
            self._child_gone = True
            self._failure = self._failure or why
            # reported once, by stop() (an error line with the counts); a log line here would
            # be a second one
            log.info("McapProcessWriter %s: %s; later frames are counted as dropped", self._base, why)

    def _failure_text(self) -> str:
        return self._failure or "the writer process is gone"

    def _exit_description(self) -> str:
        code = self._proc.exitcode
        if code is None and self._proc.pid is not None:
            # a broken pipe or a dead heartbeat: the child is usually dying; let it be reaped,
            # so the report names the signal (a hung child stays "still running")
            self._proc.join(2.0)
            code = self._proc.exitcode
        if code is None:
            return f"pid {self._proc.pid} still running"
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = str(-code)
            return f"pid {self._proc.pid} killed by signal {name}"
        return f"pid {self._proc.pid} exited with status {code}"

    def _abort_start(self) -> None:
        with self._proc_lock:
            if self._proc.pid is not None:  # started
                if self._proc.is_alive():
                    self._proc.kill()
                self._proc.join(10.0)
        self._release()

    def _release(self) -> None:
        for close in (getattr(self, "_conn", None), getattr(self, "_proc", None)):
            if close is not None:
                try:
                    close.close()
                except (OSError, ValueError):
                    pass
        self._ring = np.zeros(0, dtype=_RAW)
        self._hdr = np.zeros(_HEADER_BYTES // 8, dtype=np.int64)
        mm = getattr(self, "_mm", None)
        if mm is not None:
            self._mm = None
            try:
                mm.close()
            except BufferError:  # pragma: no cover - a view still exported somewhere
                pass

    def _flusher_tick(self) -> None:
        """Idle flusher: watch the child; push frames left pending when the bus went quiet."""
        self._ticks += 1
        if self._child_gone:
            return
        if self._ticks % 10 == 0:  # Process.is_alive builds a selector: about 30 us of GIL
            if not self._check_child():
                return
        elif int(self._hdr[_STATUS]) != _RUNNING:
            self._check_child()
            return
        if not (self._q or self._qtx):
            return
        now = time.monotonic()
        due = self._t_due
        if due == _INF:
            self._t_due = now + self._push_age  # appended while a push reset the due time
        elif now >= due + self._push_age:
            if not self._push_lock.acquire(timeout=0.5):  # busy, or stranded (see stop)
                return
            try:
                left = len(self._q) + len(self._qtx)
                while left > 0 and not self._stopping:
                    self._push(self._push_at)
                    left -= self._push_at
                    time.sleep(0)  # the receive thread may want the GIL between slices
            finally:
                self._push_lock.release()


def _flusher_main(ref: weakref.ref[McapProcessWriter], stop: threading.Event, tick_s: float) -> None:
    while not stop.wait(tick_s):
        w = ref()
        if w is None:
            return
        try:
            w._flusher_tick()
        except Exception:
            log.exception("McapProcessWriter flusher")
        del w


# ============================================================================ child process


def _child_main(
    conn: multiprocessing.connection.Connection,
    fd: int,
    capacity: int,
    path: str,
    rig_doc: tuple[str, str | None] | None,
    options: dict[str, Any],
    nice: int,
) -> None:
    """The writer process: ring and pipe -> McapCanWriter."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the parent stops us in order
    terminated = [False]

    def _on_term(signum: int, frame: Any) -> None:
        terminated[0] = True

    signal.signal(signal.SIGTERM, _on_term)
    if nice:
        try:
            os.nice(nice)
        except OSError as err:  # pragma: no cover - a refusal is harmless
            log.warning("McapProcessWriter child: nice(%d) refused: %s", nice, err)
    mm = mmap.mmap(fd, _HEADER_BYTES + capacity * FRAME_DTYPE.itemsize)
    os.close(fd)
    hdr, ring = _views(mm, capacity)
    try:
        rig = None
        if rig_doc is not None:
            from hisrig.io._rigtoml import rig_from_toml

            rig = dataclasses.replace(rig_from_toml(rig_doc[0]), source=rig_doc[1])
        writer = McapCanWriter(path, rig=rig, **options)
    except BaseException as err:  # noqa: BLE001 - reported to the parent, which raises it
        try:
            conn.send(("error", err))
        except Exception:  # noqa: BLE001 - an unpicklable error
            conn.send(("error", RecordingError(f"{type(err).__name__}: {err}")))
        conn.close()
        return
    hdr[_STATUS] = _RUNNING
    conn.send(("ready", os.getpid(), [str(p) for p in writer.paths]))
    _ChildLoop(conn, hdr, ring, writer, terminated).run()


class _ChildLoop:
    def __init__(
        self,
        conn: multiprocessing.connection.Connection,
        hdr: np.ndarray[Any, Any],
        ring: np.ndarray[Any, Any],
        writer: McapCanWriter,
        terminated: list[bool],
    ) -> None:
        self.conn, self.hdr, self.ring, self.writer = conn, hdr, ring, writer
        self.terminated = terminated
        self.values: list[Any] = []
        self.tail = 0
        self.dropped_seen = 0
        self.invalid_seen = 0
        self.stop_requested = False
        self.orphan = False

    def stats(self) -> dict[str, Any]:
        s = self.writer.stats
        s["upstream_dropped"] = self.dropped_seen
        s["upstream_invalid"] = self.invalid_seen
        s["file_size"] = self.writer.file_size()
        s["process_cpu_s"] = time.process_time()
        return s

    def command(self, kind: str, arg: Any) -> None:
        w = self.writer
        if kind == "channel":
            self.values.append(arg)
        elif kind == "event":
            name, ts, data = arg
            w.add_event(name, ts, **data)
        elif kind == "bus_state":
            w.add_bus_state(*arg)
        elif kind == "metadata":
            w.add_metadata(*arg)
        elif kind == "attachment":
            w.add_attachment(*arg)
        elif kind == "segment":
            w.begin_segment(arg)
        elif kind == "stats":
            self.conn.send(("stats", self.stats(), [str(p) for p in w.paths]))
        elif kind == "stop":
            self.stop_requested = True
        else:  # pragma: no cover - a programming error
            raise RecordingError(f"unknown writer command {kind!r}")

    def drain_pipe(self) -> None:
        conn = self.conn
        while not self.stop_requested and not self.orphan:
            try:
                if not conn.poll(0):
                    return
                kind, arg = conn.recv()
            except (EOFError, OSError):
                self.orphan = True  # the recording process is gone: finish the file
                return
            self.command(kind, arg)

    def take_frames(self, head: int, final: bool) -> bool:
        """Copy published frames to the writer; True when some were taken."""
        w, hdr, ring = self.writer, self.hdr, self.ring
        d, v = int(hdr[_DROPPED]), int(hdr[_INVALID])
        if d > self.dropped_seen or v > self.invalid_seen:
            w.add_upstream_losses(dropped_queue=d - self.dropped_seen, invalid_frames=v - self.invalid_seen)
            self.dropped_seen, self.invalid_seen = d, v
        n = min(head - self.tail, 16384, _CHILD_QUEUE_FRAMES - w.queued, w.room)
        if n <= 0 or w.error is not None:
            return False
        cap = len(ring)
        s = self.tail % cap
        first = min(n, cap - s)
        part = ring[s : s + first]
        raw = np.concatenate((part, ring[: n - first])) if n > first else part.copy()
        w.extend_frames(raw.view(FRAME_DTYPE), channels=self.values)
        self.tail += n
        hdr[_TAIL] = self.tail  # after the copy: the parent may overwrite these slots now
        return True

    def run(self) -> None:
        w, hdr = self.writer, self.hdr
        loop_error: BaseException | None = None
        try:
            self.loop()
        except BaseException as err:
            loop_error = err
            hdr[_STATUS] = _FAILED
            log.exception("McapProcessWriter child loop failed")
        try:
            w.stop()
        except Exception as err:  # noqa: BLE001 - reported to the parent
            hdr[_STATUS] = _FAILED
            # the cause (a full disk's OSError), not stop()'s message around it: the parent
            # words the one failure line itself, with the counts of both processes
            cause = err.__cause__ if isinstance(err, RecordingError) and err.__cause__ is not None else err
            self.reply(("error", loop_error or cause))
            return
        if loop_error is not None:
            self.reply(("error", loop_error))
            return
        hdr[_STATUS] = _FINISHED
        self.reply(("stopped", None))
        if self.orphan:
            log.warning("McapProcessWriter child: the recording process is gone; %s finished", w.paths[-1])

    def loop(self) -> None:
        w, hdr = self.writer, self.hdr
        idle_head = 0
        while True:
            head = int(hdr[_HEAD])  # first: every command a published frame depends on is sent
            self.drain_pipe()
            ending = self.stop_requested or self.orphan or self.terminated[0]
            if ending:
                head = int(hdr[_HEAD])
            took = self.take_frames(head, ending)
            hdr[_FILE_SIZE] = w.file_size()
            hdr[_QUEUED] = w.queued
            flushed = w.flushed_ns
            hdr[_FLUSHED] = -1 if flushed is None else flushed
            if w.error is not None:
                hdr[_STATUS] = _FAILED
                if not ending:
                    time.sleep(0.01)
                    continue
            if ending and (self.tail >= head or w.error is not None):
                return
            if not took:
                # frames flowing: look again soon; idle: rarely (fewer wake-ups that could
                # preempt the receive thread)
                time.sleep(0.002 if head > idle_head else 0.005)
            idle_head = head

    def reply(self, head: tuple[str, Any]) -> None:
        if self.orphan:
            return
        msg = (*head, self.stats(), [str(p) for p in self.writer.paths])
        try:
            try:
                self.conn.send(msg)
            except Exception:  # noqa: BLE001 - an unpicklable error object
                self.conn.send((msg[0], RecordingError(str(msg[1])), *msg[2:]))
        except OSError:
            pass
