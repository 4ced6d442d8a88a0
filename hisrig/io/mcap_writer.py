"""The MCAP writer of hisrig recordings: :class:`McapCanWriter`, a python-can message writer
(``can.Listener``) with a writer thread, registered for the ``.mcap`` suffix
(:mod:`hisrig.io.mcap_can`).

Topics written (all in one MCAP file, see :mod:`hisrig.io.frames` for the frame record):

=====================  =========================  ==============================================
topic                  encoding (schema)          content
=====================  =========================  ==============================================
``/can/frames``        hisrig.can_frame_batch.v1  batches of raw frames (lossless, full rate)
``/can/channels``      json (jsonschema)          bus channel index -> python-can channel value
``/signals/<MSG>``     json (jsonschema)          decoded SI signals of DBC message MSG, for
                                                  Foxglove; decimated to ``signals_rate_hz``
``/events``            json (jsonschema)          test steps, markers, bus-state changes
``/hisrig/losses``     json (jsonschema)          cumulative loss counters, every flush period
=====================  =========================  ==============================================

Metadata records: ``hisrig`` (version, host, start time, writer options), one per caller
mapping, ``hisrig.channels`` and ``hisrig.losses`` at the end.  Attachments: ``rig.toml`` (the
resolved rig) and the DBC.

Receive path: :meth:`McapCanWriter.on_message_received` only appends ``(msg, direction)`` to a
bounded deque (an overflow is counted in ``dropped_queue`` and written to the log); a writer
thread converts to records, detects alive-counter gaps, compresses (zstd) and writes, closing
the chunk at least every ``flush_period_s`` so a killed recorder loses at most that window.
The receive thread waits whenever the writer thread holds the GIL (a few ms when the OS preempts
it meanwhile); :class:`~hisrig.io.mcap_process.McapProcessWriter` runs this writer in a child
process instead, fed already converted records (:meth:`McapCanWriter.extend_frames`).
"""

from __future__ import annotations

import collections
import functools
import itertools
import json
import logging
import os
import platform
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import can
import numpy as np

from hisrig.errors import RecordingError
from hisrig.io.dbc import MessageLayout, dbc_layout, decode_message
from hisrig.io.frames import (
    DIRECTION_TX,
    FRAME_DTYPE,
    FRAMES_TOPIC,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    SCHEMA_NAME,
    ChannelTable,
    FrameArray,
    encode_batch,
    schema_json,
    timestamps_to_ns,
)
from hisrig.io.losses import LossAccount
from hisrig.io.mcapfile import McapFileWriter
from hisrig.io.messages import convert_messages
from hisrig.io.rt_tuning import SwitchInterval, set_realtime_priority
from hisrig.io.writer_front import QueueingWriter
from hisrig.model.params import RigParams

__all__ = ["MAX_BATCH_SPAN_NS", "McapCanWriter", "RotatingMcapWriter", "failure_message"]

log = logging.getLogger(__name__)

CHANNELS_TOPIC = "/can/channels"
EVENTS_TOPIC = "/events"
LOSSES_TOPIC = "/hisrig/losses"
SIGNALS_PREFIX = "/signals/"
PROFILE = "hisrig"

_EVENT_SCHEMA = {
    "title": "hisrig.event",
    "type": "object",
    "properties": {
        "name": {"type": "string"},
        "timestamp_s": {"type": "number"},
        "data": {"type": "object"},
    },
    "required": ["name", "timestamp_s"],
}
_CHANNEL_SCHEMA = {
    "title": "hisrig.can_channel",
    "type": "object",
    "properties": {
        "index": {"type": "integer"},
        "name": {"type": "string"},
        "value": {"type": ["string", "integer", "number", "null"]},
        "type": {"type": "string"},
    },
}
_LOSSES_SCHEMA = {"title": "hisrig.losses", "type": "object"}



def _signal_schema(msg: MessageLayout) -> dict[str, Any]:
    props: dict[str, Any] = {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "channel": {"type": "integer", "description": "bus channel index (several buses only)"},
    }
    for s in msg.signals:
        props[s.name] = {"type": ["number", "null"], "description": f"[{s.unit or '-'}]"}
    return {"title": f"hisrig.signals.{msg.name}", "type": "object", "properties": props}


class McapCanWriter(QueueingWriter):
    """Record CAN frames into an MCAP file from a non-blocking receive path.

    Parameters
    ----------
    file : path or binary file
        Output ``.mcap``.  With rotation: ``<stem>_000.mcap``, ``<stem>_001.mcap``, ...
    rig : RigParams, optional
        Attached as ``rig.toml``; its DBC is used unless ``dbc`` is given.
    dbc : path, optional
        CAN database: attached, used for ``/signals/*`` and alive-counter loss accounting.
    metadata : mapping of name -> mapping of str -> str, optional
        Metadata records (test kind, parameters, operator, mass configuration, ...).
    flush_period_s : float
        The crash-loss window [s] (0 < value <= 1): the open chunk is flushed every half of it,
        of the wall clock and of the frames' own time (virtual time runs faster than the wall
        clock), so a killed recorder loses less than this much recorded time.
    queue_size : int
        Capacity of the receive queue [frames]; overflowing frames are counted, not stored.
    decode_signals : bool
        Write ``/signals/<MESSAGE>`` JSON topics (needs a DBC).
    append : bool
        Must be False (MCAP files cannot be appended); True raises ValueError.
    batch_frames : int
        Frames per ``/can/frames`` message at most.
    batch_period_s : float
        A batch is written at least this often [s].
    compression : {"zstd", "lz4", ""}
    compression_level : int
    fsync : bool
        ``os.fsync`` after every flush.
    max_bytes : int, optional
        Rotate to a new file when the current one reaches this size [bytes].
    max_duration_s : float, optional
        Rotate to a new file when its frames span this long [s].
    signals_rate_hz : float or None
        Rate of the decoded ``/signals/*`` preview messages per DBC message [Hz] (default 10:
        a Foxglove preview; the raw frames hold every sample); None writes every frame.
    bitrate : int, optional
        Nominal bit rate [bit/s] stored in the metadata (bus-load statistics); default: the rig's.
    chunk_size : int
        A chunk is also closed when its uncompressed size exceeds this [bytes].
    gil_switch_interval_s : float or None
        While the writer runs, the interpreter's thread switch interval
        (:func:`sys.setswitchinterval`) is lowered to this [s] (default 0.2 ms) and restored by
        :meth:`stop` when the last such writer stops.  This bounds how long the receive thread
        waits for the GIL while the writer thread converts and accounts frames (CPython's
        default of 5 ms lets one writer slice stall the receive path for up to 5 ms).  None
        leaves the interval alone.  Measured (``benchmarks/bench_io.py``, receive and writer
        threads at real-time priority so that the OS is out of the picture): 0.2 ms keeps every
        receive call under 1 ms (max 0.66-0.88 ms); 1 ms and 5 ms give a lower p99.99 but
        single stalls of about 2 ms.  The price of 0.2 ms is GIL hand-over work: about 10 %
        more CPU per frame while both threads are busy.
    thread_priority : int, optional
        Run the writer thread with the real-time policy ``SCHED_FIFO`` at this priority
        (Linux, 1..99, needs CAP_SYS_NICE; keep it below the receive thread's).  On a loaded
        machine the OS scheduler, not the GIL, makes the long receive-path stalls (a woken
        thread waits for a core for a time slice); real-time priority for both threads
        removes that (``benchmarks/bench_io.py``).  A refusal by the OS is logged, not raised.
    """

    def __init__(
        self,
        file: str | os.PathLike[str] | IO[bytes],
        *,
        rig: RigParams | None = None,
        dbc: str | os.PathLike[str] | None = None,
        metadata: Mapping[str, Mapping[str, Any]] | None = None,
        flush_period_s: float = 1.0,
        queue_size: int = 200_000,
        decode_signals: bool = True,
        append: bool = False,
        batch_frames: int = 256,
        batch_period_s: float = 0.01,
        compression: str = "zstd",
        compression_level: int = 1,
        fsync: bool = False,
        max_bytes: int | None = None,
        max_duration_s: float | None = None,
        signals_rate_hz: float | None = 10.0,
        bitrate: int | None = None,
        chunk_size: int = 4 << 20,
        gil_switch_interval_s: float | None = 2e-4,
        thread_priority: int | None = None,
        **kwargs: Any,
    ) -> None:
        if append:
            raise ValueError("append=True: MCAP recordings cannot be appended to; write a new file")
        if not 0 < flush_period_s <= 1.0:
            raise ValueError(f"{flush_period_s=}: must lie in (0, 1] s")
        if queue_size < 1:
            raise ValueError(f"{queue_size=}: must be >= 1")
        if not 1 <= batch_frames <= 65536:
            raise ValueError(f"{batch_frames=}: must lie in 1..65536")
        if max_bytes is not None and max_bytes < 4096:
            raise ValueError(f"{max_bytes=}: must be >= 4096")
        if max_duration_s is not None and max_duration_s <= 0:
            raise ValueError(f"{max_duration_s=}: must be > 0")
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"{compression=}: expected 'zstd', 'lz4' or ''")
        if gil_switch_interval_s is not None and not 1e-6 <= gil_switch_interval_s <= 0.1:
            raise ValueError(f"{gil_switch_interval_s=}: must lie in [1e-6, 0.1] s or be None")
        if thread_priority is not None and not 1 <= thread_priority <= 99:
            raise ValueError(f"{thread_priority=}: must lie in 1..99 (SCHED_FIFO) or be None")
        self._priority = thread_priority
        for k, v in kwargs.items():
            log.debug("McapCanWriter: ignoring option %s=%r", k, v)
        self._rotating = max_bytes is not None or max_duration_s is not None
        if not isinstance(file, str | os.PathLike):
            if self._rotating:
                raise ValueError("rotation needs a file path, not a file object")
            self._base: Path | None = None
            self._ext_stream: IO[bytes] | None = file
        else:
            self._base = Path(file)
            self._ext_stream = None
        self._rig = rig
        self._dbc_path: Path | None = None
        if dbc is not None:
            self._dbc_path = Path(dbc)
        elif rig is not None:
            from hisrig.model.params import resolve_dbc_path

            self._dbc_path = resolve_dbc_path(rig)
        self._dbc = dbc_layout(self._dbc_path) if self._dbc_path is not None else None
        self._user_metadata = {str(k): {str(a): str(b) for a, b in v.items()} for k, v in (metadata or {}).items()}
        self._flush_period = float(flush_period_s)
        self._half_period_ns = int(self._flush_period * 5e8)  # a chunk closes every half period
        self._init_queues(queue_size)
        self._decode = bool(decode_signals) and self._dbc is not None
        self._batch = int(batch_frames)
        self._batch_period = float(batch_period_s)
        self._compression = compression
        self._level = int(compression_level)
        self._chunk_size = int(chunk_size)
        self._fsync = bool(fsync)
        self._max_bytes = max_bytes
        self._max_duration_ns = None if max_duration_s is None else int(max_duration_s * 1e9)
        self._sig_period_ns = None if signals_rate_hz is None else max(1, int(1e9 / signals_rate_hz))
        self._bitrate = bitrate if bitrate is not None else (rig.can.bitrate if rig is not None else None)
        self._start_wall = datetime.now(UTC)

        self._cmds: collections.deque[tuple[str, tuple[Any, ...]]] = collections.deque()
        # already converted records (extend_frames) with the channel values their indexes refer to
        self._qf: collections.deque[tuple[FrameArray, tuple[Any, ...]]] = collections.deque()
        self._qf_in = 0  # frames queued in _qf: incremented by the producer only
        self._qf_out = 0  # ... and taken by the writer thread only
        self._taken = 0  # messages taken from the queues by the writer thread
        self._durable_frames = 0  # frames written and flushed (they survive a crash)
        self._durable_offset: int | None = None  # file size at the last flush [bytes]
        self._flushed_ns: int | None = None  # newest frame time flushed [ns]
        self._stopped = False
        self._error: BaseException | None = None

        # state owned by the writer thread
        self._channels = ChannelTable()
        self._channels_written = 0
        self._frames = 0
        self._batches = 0
        self._loss = LossAccount(self._dbc)  # the one loss accounting (hisrig.io.losses)
        self._sig_bucket: dict[tuple[int, bool], int] = {}
        self._acct: list[FrameArray] = []
        self._attachments: list[tuple[str, bytes, str]] = []
        self._extra_metadata: list[tuple[str, dict[str, str]]] = []
        self._paths: list[Path] = []
        self._file_t0: int | None = None
        self._t_first: int | None = None
        self._t_last: int | None = None
        self._file_index = 0
        self._f: IO[bytes] | None = None
        self._w: McapFileWriter | None = None
        self._open_file()
        self._switch = SwitchInterval(gil_switch_interval_s) if gil_switch_interval_s is not None else None
        self._thread = threading.Thread(target=self._run, name="McapCanWriter", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- receive path
    def on_message_received(self, msg: can.Message) -> None:
        """Queue a received frame (``direction`` from ``msg.is_rx``); never blocks."""
        q = self._q
        if len(q) < self._room:  # _room: the queue size; 0 once stopping or failed
            q.append(msg)
        else:
            self._refuse()

    def on_message_sent(self, msg: can.Message) -> None:
        """Queue a frame hisrig sent (direction tx); never blocks."""
        q = self._qtx
        if len(q) < self._room:
            q.append(msg)
        else:
            self._refuse()

    def extend_frames(self, frames: FrameArray, direction: int | None = None, channels: Sequence[Any] = ()) -> int:
        """Queue already converted :data:`FRAME_DTYPE` records; never blocks.

        The writer loop skips :func:`messages_to_frames` for them (a recorder that converts
        elsewhere, e.g. :class:`~hisrig.io.mcap_process.McapProcessWriter`'s receive thread).

        Parameters
        ----------
        frames : FrameArray
            Records, in order (copied: the caller may reuse its buffer).
        direction : int, optional
            Overrides the records' ``direction`` field (``DIRECTION_RX`` / ``DIRECTION_TX``).
        channels : sequence
            The channel values the records' ``channel`` indexes refer to (index i -> value i);
            values beyond the writer's table are added at the same indexes.

        Returns
        -------
        int
            Frames queued; the rest (no room: ``queue_size``) are counted in ``dropped_queue``.
        """
        if frames.dtype != FRAME_DTYPE:
            raise ValueError(f"frames.dtype={frames.dtype!r}: expected FRAME_DTYPE")
        n = min(len(frames), self.room)
        if n < len(frames):
            self._refuse(len(frames) - n)
        if n == 0:
            return 0
        part = frames[:n].copy()
        if direction is not None:
            part["direction"] = direction
        self._qf_in += n
        self._qf.append((part, tuple(channels)))
        return n

    @property
    def error(self) -> BaseException | None:
        """The writer thread's failure (None while it is healthy); :meth:`stop` raises it."""
        return self._error

    @property
    def queued(self) -> int:
        """Frames waiting for the writer thread (messages and :meth:`extend_frames` records)."""
        return len(self._q) + len(self._qtx) + self._qf_in - self._qf_out

    @property
    def room(self) -> int:
        """Frames :meth:`extend_frames` would take now (``queue_size`` minus :attr:`queued`;
        0 once stopping or failed)."""
        return max(0, self._room - self.queued)

    def add_upstream_losses(self, *, dropped_queue: int = 0, invalid_frames: int = 0) -> None:
        """Count frames lost before they reached this writer (a full ring in a recording
        process, messages that could not be converted there) in ``dropped_queue`` /
        ``invalid_frames``, so the file's loss records include them."""
        if dropped_queue < 0 or invalid_frames < 0:
            raise ValueError(f"{dropped_queue=}, {invalid_frames=}: must be >= 0")
        self._dropped_queue += int(dropped_queue)  # this writer's producer is the only caller
        if invalid_frames:
            self._cmds.append(("upstream_invalid", (int(invalid_frames),)))  # the account's thread

    def begin_segment(self, timestamp_s: float) -> None:
        """Frames from ``timestamp_s`` [s] on follow a gap on purpose (a trigger window opens).

        Alive-counter accounting does not count the frames left out before it as lost.
        """
        ns = int(timestamps_to_ns([timestamp_s])[0])
        self._loss.begin_segment(ns)  # now: frames accounted from here on see it
        self.add_event("segment_start", timestamp_s, timestamp_ns=ns)

    def write(self, msg: can.Message, *, direction: int | None = None) -> None:
        """Queue a frame for offline conversion: waits for room instead of dropping.

        ``direction`` :data:`~hisrig.io.frames.DIRECTION_TX` forces tx; else ``msg.is_rx`` counts.
        """
        if self._stopping:
            raise RecordingError("write() after stop()")
        q = self._qtx if direction == DIRECTION_TX else self._q
        while len(q) >= self._qmax:
            if self._error is not None:
                raise RecordingError(f"recording failed: {self._error}") from self._error
            time.sleep(0.001)
        q.append(msg)

    # ---------------------------------------------------------------- user API
    def _post(self, kind: str, args: tuple[Any, ...]) -> None:
        self._cmds.append((kind, args))  # applied by the writer thread, in order

    @property
    def paths(self) -> list[Path]:
        """The files written so far (several with rotation)."""
        return list(self._paths)

    @property
    def flushed_ns(self) -> int | None:
        """Time [ns] of the newest frame flushed to the file (None before the first flush of
        frames): what a crash now would keep."""
        return self._flushed_ns

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: frames written, ``dropped_queue``, queue depth, batches, losses, and
        ``frames_received`` (offered while recording, refused ones included) and
        ``frames_flushed`` (safe in the file)."""
        queued = self.queued
        return {
            "frames": self._frames,
            "dropped_queue": self._dropped_queue,
            "dropped_after_stop": self._after_stop,
            "queued": queued,
            "batches": self._batches,
            "files": len(self._paths),
            **self._losses(),
            "frames_received": self._taken + self._qf_out + queued + self._dropped_queue,
            "frames_flushed": self._durable_frames,
        }

    def file_size(self) -> int:
        """Size of the current file [bytes] (python-can's SizedMessageWriter protocol)."""
        w = self._w
        try:
            return w.tell() if w is not None else 0
        except (ValueError, OSError):  # closed by the writer thread meanwhile (rotation, failure)
            return 0

    def stop(self) -> None:
        """Drain the queue, write everything, finish the file (idempotent)."""
        if self._stopped:
            return
        self._stopping = True
        self._room = 0  # after _stopping: a refused frame counts as after-stop, not as a drop
        self._thread.join()
        self._stopped = True
        if self._switch is not None:
            self._switch.release()
        err = self._error
        if err is None:
            try:
                self._close_file()
            except Exception as exc:  # noqa: BLE001 - any failure surfaces as RecordingError
                err = exc
                self._salvage()
        if err is not None:
            raise RecordingError(failure_message(self._current_name(), err, self.stats)) from err

    def __del__(self) -> None:  # pragma: no cover - best effort
        if not getattr(self, "_stopped", True) and hasattr(self, "_thread"):  # not half-constructed
            try:
                self.stop()
            except Exception:
                log.exception("McapCanWriter: stop() at garbage collection failed")

    # ---------------------------------------------------------------- writer thread
    def _current_name(self) -> str:
        return str(self._paths[-1]) if self._paths else "<stream>"

    def _next_path(self) -> Path:
        assert self._base is not None
        if not self._rotating:
            return self._base
        return self._base.with_name(f"{self._base.stem}_{self._file_index:03d}{self._base.suffix or '.mcap'}")

    def _open_file(self) -> None:
        if self._ext_stream is not None:
            self._f = self._ext_stream
            self._paths.append(Path(getattr(self._ext_stream, "name", "<stream>")))
        else:
            path = self._next_path()
            # unbuffered: a failed write (disk full) leaves no bytes behind in a buffer, so the
            # file can be cut back to its last flush (see _salvage)
            self._f = open(path, "wb", buffering=0)  # noqa: SIM115 - closed in _close_file
            self._paths.append(path)
        from hisrig._version import __version__

        w = self._w = McapFileWriter(
            self._f,
            compression=self._compression,
            level=self._level,
            chunk_size=self._chunk_size,
            profile=PROFILE,
            library=f"hisrig/{__version__}",
        )
        self._channels_written = 0
        self._file_t0 = None
        sid = w.add_schema(SCHEMA_NAME, SCHEMA_ENCODING, schema_json())
        self._ch_frames = w.add_channel(FRAMES_TOPIC, MESSAGE_ENCODING, sid, {"record_size": str(FRAME_DTYPE.itemsize)})

        def json_channel(topic: str, schema: dict[str, Any]) -> int:
            s = w.add_schema(str(schema.get("title", topic)), "jsonschema", json.dumps(schema).encode())
            return w.add_channel(topic, "json", s)

        self._ch_channels = json_channel(CHANNELS_TOPIC, _CHANNEL_SCHEMA)
        self._ch_events = json_channel(EVENTS_TOPIC, _EVENT_SCHEMA)
        self._ch_losses = json_channel(LOSSES_TOPIC, _LOSSES_SCHEMA)
        self._ch_signals: dict[tuple[int, bool], int] = {}
        if self._decode and self._dbc is not None:
            for key, m in sorted(self._dbc.messages.items()):
                self._ch_signals[key] = json_channel(SIGNALS_PREFIX + m.name, _signal_schema(m))
        meta = {
            "hisrig_version": __version__,
            **_host_info(),
            "start_time": self._start_wall.isoformat(),
            "pid": str(os.getpid()),
            "flush_period_s": repr(self._flush_period),
            "queue_size": str(self._qmax),
            "frame_schema": SCHEMA_NAME,
            "file_index": str(self._file_index),
        }
        if self._bitrate:
            meta["bitrate"] = str(int(self._bitrate))
        if self._dbc_path is not None:
            meta["dbc"] = self._dbc_path.name
        w.add_metadata("hisrig", meta)
        if self._rig is not None:
            from hisrig.io._rigtoml import rig_to_toml

            r = self._rig
            w.add_metadata(
                "rig",
                {
                    "name": r.name,
                    "source": str(r.source),
                    "arrangement": r.hydraulics.arrangement,
                    "mean_pressure": repr(r.hydraulics.mean_pressure),
                    "sprung_mass": repr(r.vehicle.sprung_mass),
                    "bitrate": str(r.can.bitrate),
                },
            )
            w.add_attachment("rig.toml", rig_to_toml(r).encode(), "application/toml")
        for name, data in self._user_metadata.items():
            w.add_metadata(name, data)
        if self._dbc is not None and self._dbc_path is not None:
            w.add_attachment(self._dbc_path.name, self._dbc.text.encode(), "application/x-dbc")
        for name, data in self._extra_metadata:
            w.add_metadata(name, data)
        for name, blob, media in self._attachments:
            w.add_attachment(name, blob, media)
        for i in range(len(self._channels.values)):
            self._write_channel(i, 0)
        w.flush(fsync=self._fsync)
        self._mark_durable()

    def _close_file(self) -> None:
        w = self._w
        if w is None:
            return
        self._write_losses(self._t_last or 0)
        w.add_metadata(
            "hisrig.channels",
            {str(i): json.dumps(self._channels.to_json(i)) for i in range(len(self._channels.values))},
        )
        w.add_metadata("hisrig.losses", {k: json.dumps(v) for k, v in self._losses().items()})
        w.finish()
        if self._f is not None:
            if self._ext_stream is None:
                self._f.close()
            else:
                self._f.flush()
        self._mark_durable(file_open=False)
        self._w = None

    def _flush(self) -> None:
        """Account, write the loss record, close the chunk and flush: what is written is safe."""
        self._run_accounting()
        self._write_losses(self._t_last or 0)
        assert self._w is not None
        self._w.flush(fsync=self._fsync)
        self._mark_durable()

    def _mark_durable(self, *, file_open: bool = True) -> None:
        """Everything written so far reached the OS: remember the frames, their newest time and
        the file offset (where :meth:`_salvage` cuts a failed file back to)."""
        self._durable_frames = self._frames
        if self._t_last is not None:
            self._flushed_ns = self._t_last
        self._durable_offset = None
        if file_open and self._w is not None:
            try:
                self._durable_offset = self._w.tell()
            except (OSError, ValueError):
                pass

    def _salvage(self) -> None:
        """After a write failure: cut the file back to its last flush (no partial record stays,
        the space of the failed chunk is freed) and close it; the file reads as a recording
        that was not closed, and ``hisrig recover`` makes it whole."""
        f, off = self._f, self._durable_offset
        if f is None:
            return
        try:
            if off is not None and hasattr(f, "truncate"):
                f.truncate(off)
        except (OSError, ValueError) as err:
            log.debug("McapCanWriter: cannot cut %s back to byte %s: %s", self._current_name(), off, err)
        if self._ext_stream is None:
            try:
                f.close()
            except OSError:
                pass

    def _losses(self) -> dict[str, Any]:
        # the account is the writer thread's; the queue overflows are counted by the receive path
        return {
            **self._loss.merged({"dropped_queue": self._dropped_queue}),
            "frames": self._frames,
        }

    def _write_channel(self, i: int, t_ns: int) -> None:
        assert self._w is not None
        self._w.add_message(self._ch_channels, max(t_ns, 0), json.dumps(self._channels.to_json(i)).encode())

    def _write_losses(self, t_ns: int) -> None:
        assert self._w is not None
        doc = {"time_s": t_ns / 1e9, **self._losses()}
        self._w.add_message(self._ch_losses, max(t_ns, 0), json.dumps(doc).encode())

    def _run(self) -> None:
        if self._priority is not None:
            set_realtime_priority(self._priority, "McapCanWriter thread")
        try:
            self._loop()
        except BaseException as err:  # reported once, by stop(); the receive path counts drops
            self._error = err
            self._qmax = 0
            self._room = 0
            log.debug("McapCanWriter thread failed", exc_info=True)
            self._salvage()

    def _loop(self) -> None:
        q, qtx, cmds, qf = self._q, self._qtx, self._cmds, self._qf
        pending: list[can.Message] = []
        pending_tx: list[can.Message] = []
        pending_frames: list[FrameArray] = []
        n_pf = 0
        t_batch = t_flush = time.monotonic()
        # a chunk is closed every half flush period of the wall clock AND of the data's own
        # clock: a killed recorder loses less than a period of data also when the data runs
        # faster than the wall clock (virtual time) or a starved writer falls behind
        half_s = self._flush_period / 2
        left = 0
        while True:
            stopping = self._stopping
            producing = len(q) > left  # frames arrived since the last pass: a live receiver
            n = min(len(q), _PASS_FRAMES - len(pending))
            if n:
                pending.extend(itertools.starmap(q.popleft, itertools.repeat((), n)))
                self._taken += n
            while qtx:
                pending_tx.append(qtx.popleft())
                self._taken += 1
            while qf and n_pf < _PASS_FRAMES * 16:
                arr, chans = qf.popleft()
                self._channels.extend_values(chans)
                pending_frames.append(arr)
                n_pf += len(arr)
                self._qf_out += len(arr)
            now = time.monotonic()
            if (pending or pending_tx or pending_frames) and (
                len(pending) + len(pending_tx) + n_pf >= self._batch or now - t_batch >= self._batch_period or stopping
            ):
                self._write_batch(pending, pending_tx, pending_frames)
                pending, pending_tx, pending_frames = [], [], []
                n_pf = 0
                t_batch = now
            while cmds:
                self._command(*cmds.popleft())
            if (
                now - t_flush >= half_s
                or self._data_due()
                or (stopping and not q and not qtx and not qf and not pending and not pending_tx and not cmds)
            ):
                self._flush()
                t_flush = now
                if stopping and not q and not qtx and not qf and not cmds:
                    return
            elif sum(map(len, self._acct)) >= 32768:
                self._run_accounting()
            left = len(q)
            if not q and not qf:
                time.sleep(0.002)
            elif producing and self._switch is None:
                # with the default 5 ms switch interval, offer the GIL between passes; a lowered
                # interval hands it over by itself (an extra yield only costs hand-overs)
                time.sleep(0)

    def _command(self, kind: str, args: tuple[Any, ...]) -> None:
        w = self._w
        assert w is not None
        if kind == "event":
            name, ts, data = args
            t_ns = int(timestamps_to_ns([ts])[0])
            doc = {"name": name, "timestamp_s": ts, "data": data}
            w.add_message(self._ch_events, max(t_ns, 0), json.dumps(doc).encode())
        elif kind == "bus_state":
            state, ts = args
            self._loss.add(bus_state_changes=1)
            t_ns = int(timestamps_to_ns([ts])[0])
            doc = {"name": "bus_state", "timestamp_s": ts, "data": {"state": state}}
            w.add_message(self._ch_events, max(t_ns, 0), json.dumps(doc).encode())
        elif kind == "metadata":
            self._extra_metadata.append(args)
            w.add_metadata(*args)
        elif kind == "attachment":
            self._attachments.append(args)
            w.add_attachment(args[0], args[1], args[2])
        elif kind == "upstream_invalid":
            self._loss.add(invalid_frames=args[0])

    def _to_frames(self, items: list[can.Message], direction: int | None) -> FrameArray:
        frames, bad = convert_messages(items, self._channels, direction)
        self._loss.add(invalid_frames=bad)
        return frames

    def _write_batch(
        self,
        items: list[can.Message],
        tx: list[can.Message] | None = None,
        pre: list[FrameArray] | None = None,
    ) -> None:
        parts = [self._to_frames(items, None)] if items or not (tx or pre) else []
        if tx:
            parts.append(self._to_frames(tx, DIRECTION_TX))
        if pre:
            parts.extend(pre)
        frames = parts[0] if len(parts) == 1 else np.concatenate(parts)
        if len(frames) > self._batch and ((self._rotating and pre) or self._crosses_flush(frames)):
            # records come in large blocks, or span much frame time (frames faster than the
            # wall clock): check rotation and the data-time flush per /can/frames message, as
            # a thread converting messages pass by pass would at least
            for i in range(0, len(frames), self._batch):
                self._write_frames(frames[i : i + self._batch])
                if self._data_due():
                    self._flush()
        else:
            self._write_frames(frames)

    def _crosses_flush(self, frames: FrameArray) -> bool:
        """``frames`` reach the time of the next data-time flush."""
        ref = self._flushed_ns if self._flushed_ns is not None else self._t_first
        t = frames["timestamp_ns"]
        return int(t.max()) - (int(t.min()) if ref is None else ref) >= self._half_period_ns

    def _data_due(self) -> bool:
        """Half a flush period of frame time written since the last flush."""
        t_last, flushed = self._t_last, self._flushed_ns
        if t_last is None:
            return False
        ref = self._t_first if flushed is None else flushed
        return ref is not None and t_last - ref >= self._half_period_ns

    def _write_frames(self, frames: FrameArray) -> None:
        if len(frames) == 0:
            return
        assert self._w is not None
        t = frames["timestamp_ns"]
        t0, t1 = int(t.min()), int(t.max())
        if self._rotating and self._file_t0 is not None:
            too_big = self._max_bytes is not None and self._w.tell() >= self._max_bytes
            too_long = self._max_duration_ns is not None and t1 - self._file_t0 >= self._max_duration_ns
            if too_big or too_long:
                self._run_accounting()
                self._close_file()
                self._file_index += 1
                self._open_file()
        if self._file_t0 is None:
            self._file_t0 = t0
        self._t_first = t0 if self._t_first is None else min(self._t_first, t0)
        self._t_last = t1 if self._t_last is None else max(self._t_last, t1)
        while self._channels_written < len(self._channels.values):
            self._write_channel(self._channels_written, t0)
            self._channels_written += 1
        monotonic = t1 - t0 < MAX_BATCH_SPAN_NS and bool(np.all(t[1:] >= t[:-1]))
        for i in range(0, len(frames), self._batch):
            batch = frames[i : i + self._batch]
            parts = [batch] if monotonic else _split_span(batch)  # in time order: no split, first = min
            for part in parts:
                t_part = int(part["timestamp_ns"][0]) if monotonic else int(part["timestamp_ns"].min())
                self._w.add_message(self._ch_frames, max(t_part, 0), encode_batch(part), sequence=self._batches)
                self._batches += 1
        self._frames += len(frames)
        self._acct.append(frames)

    def _run_accounting(self) -> None:
        """Loss accounting and decoded-signal messages for the batches written since last time
        (amortised over many batches: numpy's per-call overhead dominates small batches)."""
        if not self._acct:
            return
        frames = np.concatenate(self._acct) if len(self._acct) > 1 else self._acct[0]
        self._acct = []
        self._account(frames)

    def _account(self, frames: FrameArray) -> None:
        groups = self._loss.update(frames)
        if not self._decode or self._dbc is None:
            return
        for k, rows in groups:
            key = (k & 0xFFFFFFFF, bool(k >> 32))
            if key in self._ch_signals:
                self._write_signals(frames, rows, self._dbc.messages[key])

    def _write_signals(self, frames: FrameArray, rows: Any, msg: MessageLayout) -> None:
        assert self._w is not None
        key = (msg.frame_id, msg.extended)
        t = frames["timestamp_ns"][rows]
        if self._sig_period_ns is not None:
            bucket = t // self._sig_period_ns
            step = np.diff(bucket)
            if len(step) == 0 or step.min() >= 0:  # in time order (the usual case): no sort
                first = np.concatenate(([0], np.flatnonzero(step) + 1))
            else:
                _, first = np.unique(bucket, return_index=True)
            last_bucket = self._sig_bucket.get(key)
            first = first[bucket[first] != last_bucket] if last_bucket is not None else first
            if len(first) == 0:
                return
            self._sig_bucket[key] = int(bucket[first[-1]])
            rows = rows[first]
        sub = frames[rows]
        dec = decode_message(sub, msg, preselected=True)
        chan = sub["channel"].tolist()
        multi_channel = len(self._channels.values) > 1
        ch = self._ch_signals[key]
        # hand-built JSON, one string column per signal (finite floats print as valid JSON
        # numbers via repr, NaN/inf as null)
        strcols = []
        for name, v in dec.values.items():
            k = f",{json.dumps(name)}:"
            sv = [k + repr(x) for x in v.tolist()]
            for i in np.flatnonzero(~np.isfinite(v)).tolist():
                sv[i] = k + "null"
            strcols.append(sv)
        ts = dec.timestamp_ns.tolist()
        if multi_channel:
            heads = [
                f'{{"timestamp":{{"sec":{t // 1_000_000_000},"nsec":{t % 1_000_000_000}}},"channel":{c}'
                for t, c in zip(ts, chan, strict=True)
            ]
        else:
            heads = [f'{{"timestamp":{{"sec":{t // 1_000_000_000},"nsec":{t % 1_000_000_000}}}' for t in ts]
        docs = [(head + "".join(vals) + "}").encode() for head, *vals in zip(heads, *strcols, strict=True)]
        self._w.add_messages(ch, [max(0, t) for t in ts], docs)


def failure_message(name: str, err: BaseException, stats: Mapping[str, Any]) -> str:
    """The one line that reports a failed recording: the cause, the frames safe in the file
    and the frames lost (received but not written: queued, refused, in the failed chunk)."""
    saved = int(stats.get("frames_flushed", 0))
    lost = max(0, int(stats.get("frames_received", 0)) - saved)
    cause = f"{err.strerror} (errno {err.errno})" if isinstance(err, OSError) and err.strerror else str(err)
    return (
        f"recording {name} failed: {cause}; {saved} frames written (readable; "
        f"'hisrig recover' makes the file whole), {lost} frames lost"
    )



_PASS_FRAMES = 1024
"""Frames converted per writer pass (then the GIL is offered to the receive thread)."""

MAX_BATCH_SPAN_NS = 1_000_000_000
"""A ``/can/frames`` message never spans more frame time than this [ns] (its log_time is its
first frame's), so time-range reads need only look this far back."""


def _split_span(frames: FrameArray) -> list[FrameArray]:
    """``frames`` cut into runs whose timestamps lie within one MAX_BATCH_SPAN_NS bucket."""
    t = frames["timestamp_ns"]
    t0 = int(t.min())
    if int(t.max()) - t0 < MAX_BATCH_SPAN_NS:
        return [frames]
    bucket = (t - t0) // MAX_BATCH_SPAN_NS
    cuts = (np.flatnonzero(np.diff(bucket)) + 1).tolist()
    return [frames[a:b] for a, b in zip([0, *cuts], [*cuts, len(frames)], strict=True)]


@functools.cache
def _host_info() -> dict[str, str]:
    return {"host": socket.gethostname(), "platform": platform.platform(), "python": platform.python_version()}


class RotatingMcapWriter(McapCanWriter):
    """:class:`McapCanWriter` that rotates by size and/or duration (``<stem>_NNN.mcap``).

    Parameters
    ----------
    file : path
        Base name; files are ``<stem>_000.mcap``, ``<stem>_001.mcap``, ...
    max_bytes, max_duration_s
        At least one of them: rotate when the current file reaches this size [bytes] or its
        frames span this duration [s].
    **kwargs
        As :class:`McapCanWriter`.
    """

    def __init__(
        self,
        file: str | os.PathLike[str],
        *,
        max_bytes: int | None = None,
        max_duration_s: float | None = None,
        **kwargs: Any,
    ) -> None:
        if max_bytes is None and max_duration_s is None:
            raise ValueError("RotatingMcapWriter needs max_bytes and/or max_duration_s")
        super().__init__(file, max_bytes=max_bytes, max_duration_s=max_duration_s, **kwargs)


# ============================================================================ reader
