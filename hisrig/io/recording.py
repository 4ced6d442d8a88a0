"""Recordings opened for analysis: frames as a NumPy structured array, SI signals as pandas.

:func:`open_recording` returns a :class:`McapRecording` for ``.mcap`` files and a
:class:`LogRecording` for python-can logs (.blf .asc .trc .csv .log, optionally .gz).

Signals and their time base
---------------------------
Every DBC message is decoded on its own frame timestamps (:meth:`Recording.signal_series`).
:meth:`Recording.signals` aligns them onto one time base: the timestamps of the message with the
most frames in the window (the fastest; ties: lowest id), period ``T`` (median).  Each signal
takes the value of its latest frame at or before ``t + T/2`` (so the frames of one sensor cycle,
sent within half a period, share a row), and NaN before its first frame or where that frame is
older than 1.5 of its own median period (a dropped frame shows as NaN rather than a held value).

Damage
------
Truncated or damaged MCAP files are read by default: completed chunks are streamed in file order,
reading stops cleanly at the first truncated record, a damaged chunk is skipped, and what was lost
is reported by a :class:`~hisrig.errors.HisrigWarning` and in :attr:`Recording.losses`.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Self

import numpy as np
import numpy.typing as npt

from hisrig.errors import FrameDecodeError, HisrigWarning, RecordingFormatError
from hisrig.io.dbc import (
    ALIVE_COUNTER,
    DbcLayout,
    DecodedMessage,
    dbc_layout,
    decode_message,
)
from hisrig.io.frames import (
    FLAG_BRS,
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FRAME_DTYPE,
    FRAMES_TOPIC,
    SCHEMA_NAME,
    ChannelTable,
    FrameArray,
    dtype_from_schema,
    frame_bits,
    timestamps_to_ns,
)
from hisrig.io.losses import LossAccount, id_label
from hisrig.io.mcapfile import McapScan
from hisrig.model.params import RigParams

BATCH_SPAN_MARGIN_NS = 2_000_000_000
"""Range reads start this much before ``start_s`` [ns]: a batch message is stamped with its first
frame and spans at most a few batch periods."""

MCAP_SUFFIXES = (".mcap",)
CAN_LOG_SUFFIXES = (".blf", ".asc", ".trc", ".csv", ".log")


class Recording:
    """Common behaviour of recordings (see :func:`open_recording`).

    Parameters
    ----------
    path : Path
        The recording file.
    dbc : path, optional
        CAN database for decoding (default: the attached one, else the rig's / embedded one).
    """

    path: Path

    def __init__(self, path: Path, dbc: str | os.PathLike[str] | None = None) -> None:
        self.path = path
        self._dbc_override = dbc
        self._dbc: DbcLayout | None = None
        self._dbc_loaded = False
        self._frames: FrameArray | None = None
        self._stats: FrameStats | None = None

    # -- overridden ----------------------------------------------------------------
    def frames_between(self, start_ns: int | None = None, end_ns: int | None = None) -> FrameArray:
        """Frames with ``start_ns <= timestamp_ns < end_ns`` (all when None)."""
        raise NotImplementedError

    @property
    def channel_names(self) -> list[Any]:
        """python-can channel value of each channel index."""
        raise NotImplementedError

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name."""
        return {}

    @property
    def events(self) -> list[dict[str, Any]]:
        """Events (``name``, ``timestamp_s``, ``data``) in time order."""
        return []

    @property
    def attachments(self) -> dict[str, tuple[str, bytes]]:
        """Attachments: name -> (media type, data)."""
        return {}

    @property
    def rig(self) -> RigParams | None:
        """The rig the recording was made on (from the ``rig.toml`` attachment), or None."""
        return None

    def _writer_losses(self) -> dict[str, Any]:
        return {}

    def stats(self) -> FrameStats:
        """Frame statistics of the whole recording (computed once, in constant memory for MCAP)."""
        if self._stats is None:
            st = FrameStats(self.dbc, segments=self.segment_starts())
            for part in self._frame_parts():
                st.update(part)
            self._stats = st
        return self._stats

    def segment_starts(self) -> list[int]:
        """Times [ns] where the recording resumes after a gap on purpose (trigger windows).

        These are the ``segment_start`` events; alive-counter gaps across them are not losses.
        """
        out = []
        for e in self.events:
            if e.get("name") == "segment_start":
                try:
                    out.append(int((e.get("data") or {})["timestamp_ns"]))
                except (KeyError, TypeError, ValueError):
                    continue
        return sorted(out)

    def _frame_parts(self) -> Iterator[FrameArray]:
        yield self.frames

    def _file_damage(self) -> dict[str, Any]:
        return {
            "truncated": False,
            "complete": True,
            "lost_chunks": 0,
            "lost_bytes": 0,
            "lost_batches": 0,
            "lost_time_s": 0.0,
            "lost_spans_s": [],
            "salvaged_bytes": 0,
            "problems": [],
            "recovered_from": None,
        }

    def close(self) -> None:
        """Release the file."""

    def __enter__(self) -> Self:
        """The recording itself (the file is already open)."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Release the file (:meth:`close`)."""
        self.close()

    # -- shared --------------------------------------------------------------------
    @property
    def frames(self) -> FrameArray:
        """Every frame (:data:`~hisrig.io.frames.FRAME_DTYPE`), in file order."""
        if self._frames is None:
            self._frames = self.frames_between()
        return self._frames

    def _embedded_dbc(self) -> bytes | None:
        return None

    @property
    def dbc(self) -> DbcLayout | None:
        """The CAN database: ``dbc=``, else the attached one, else the rig's (embedded)."""
        if not self._dbc_loaded:
            self._dbc_loaded = True
            if self._dbc_override is not None:
                self._dbc = dbc_layout(self._dbc_override)
                own = self._embedded_dbc()
                if own is not None:
                    from hisrig.io.dbc_check import warn_foreign_dbc

                    warn_foreign_dbc(self.path, dbc_layout(own), self._dbc, self._dbc_override)
            else:
                blob = self._embedded_dbc()
                if blob is not None:
                    self._dbc = dbc_layout(blob)
                else:
                    from hisrig.model.params import default_rig, resolve_dbc_path

                    rig = self.rig or default_rig()
                    self._dbc = dbc_layout(resolve_dbc_path(rig))
        return self._dbc

    def decode(
        self,
        start_s: float | None = None,
        end_s: float | None = None,
        *,
        frames: FrameArray | None = None,
        channel: Any = None,
    ) -> dict[str, DecodedMessage]:
        """Every DBC message in the window decoded on its own timestamps, by message name.

        Raises
        ------
        FrameDecodeError
            When the recording has data frames but none of their ids is in the DBC.
        """
        if frames is None:
            frames = self.frames_between(_to_ns(start_s), _to_ns(end_s))
        if channel is not None:
            names = self.channel_names
            if channel in names:
                idx = names.index(channel)
            elif isinstance(channel, int) and 0 <= channel < len(names):
                idx = channel
            else:
                raise ValueError(f"channel={channel!r}: not a channel of the recording ({names})")
            frames = frames[frames["channel"] == idx]
        dbc = self.dbc
        if dbc is None:
            raise FrameDecodeError(f"{self.path}: no CAN database to decode signals with")
        out: dict[str, DecodedMessage] = {}
        flags = frames["flags"]
        data = (flags & (FLAG_ERROR | FLAG_REMOTE)) == 0
        keys = frames["arbitration_id"].astype(np.int64) | (((flags & FLAG_EXTENDED) != 0).astype(np.int64) << 32)
        keys[~data] = -1
        order = np.argsort(keys, kind="stable")  # group the frames by id once
        sorted_keys = keys[order]
        for m in dbc.messages.values():
            k = m.frame_id | (int(m.extended) << 32)
            lo, hi = np.searchsorted(sorted_keys, [k, k + 1])
            if hi > lo:
                out[m.name] = decode_message(frames[order[lo:hi]], m, preselected=True)
        if not out and np.any(data):
            ids = sorted(
                {
                    id_label(int(i), bool(e))
                    for i, e in zip(
                        frames["arbitration_id"][data][:100000],
                        (frames["flags"][data][:100000] & FLAG_EXTENDED) != 0,
                        strict=True,
                    )
                }
            )
            raise FrameDecodeError(
                f"{self.path}: the DBC does not match the log: none of the log's frame ids "
                f"({', '.join(ids[:20])}{' ...' if len(ids) > 20 else ''}) is in the DBC "
                f"({dbc.describe_ids()})"
            )
        return out

    def signal_series(
        self,
        start_s: float | None = None,
        end_s: float | None = None,
        *,
        include_counters: bool = False,
        channel: Any = None,
    ) -> dict[str, Any]:
        """Each signal as a pandas Series on its own frame timestamps [s], in SI units.

        With ``channel``, only the frames of that bus (by name or index).
        """
        import pandas as pd

        decoded = self.decode(start_s, end_s, channel=channel)
        names = _column_names(decoded, include_counters)
        out: dict[str, Any] = {}
        for mname, d in decoded.items():
            idx = pd.Index(d.timestamp_ns / 1e9, name="time")
            for sname, v in d.values.items():
                col = names.get((mname, sname))
                if col is not None:
                    out[col] = pd.Series(v, index=idx, name=col)
        return out

    def signals(
        self,
        start_s: float | None = None,
        end_s: float | None = None,
        *,
        include_counters: bool = False,
        channel: Any = None,
    ) -> Any:
        """Decoded SI signals aligned on one time base (see the module docstring).

        Parameters
        ----------
        start_s, end_s : float, optional
            Window of frame timestamps [s] (``start_s <= t < end_s``); read lazily by chunk.
        include_counters : bool
            Also return the alive counters (as ``<MESSAGE>.alive_counter``).
        channel : str or int, optional
            Only the frames of this bus (channel name as recorded, or channel index); default:
            all buses (the same id on two buses then interleaves: pass ``channel``).

        Returns
        -------
        pandas.DataFrame
            Index ``time`` [s]; one column per signal (canonical names); ``df.attrs["units"]``.
        """
        import pandas as pd

        decoded = self.decode(start_s, end_s, channel=channel)
        names = _column_names(decoded, include_counters)
        units = {}
        if not decoded:
            return pd.DataFrame(index=pd.Index([], name="time", dtype=float))
        base_name = max(decoded, key=lambda k: (len(decoded[k].timestamp_ns), -decoded[k].message.frame_id))
        tb = decoded[base_name].timestamp_ns
        order = np.argsort(tb, kind="stable")
        tb = tb[order]
        period = float(np.median(np.diff(tb))) if len(tb) > 1 else 0.0
        cols: dict[str, npt.NDArray[np.float64]] = {}
        for mname, d in decoded.items():
            t = d.timestamp_ns
            o = np.argsort(t, kind="stable")
            t = t[o]
            own = float(np.median(np.diff(t))) if len(t) > 1 else np.inf
            if mname == base_name:
                idx = np.arange(len(t))
                ok = np.ones(len(t), dtype=bool)
            else:
                idx = np.searchsorted(t, tb + period / 2.0, side="right") - 1
                ok = idx >= 0
                idx = np.clip(idx, 0, None)
                ok &= (tb - t[idx]) <= 1.5 * own
            for sname, v in d.values.items():
                col = names.get((mname, sname))
                if col is None:
                    continue
                vv = v[o][idx].astype(np.float64)
                vv[~ok] = np.nan
                cols[col] = vv
                units[col] = d.message.signal(sname).unit
        df = pd.DataFrame(cols, index=pd.Index(tb / 1e9, name="time"))
        df.attrs["units"] = units
        df.attrs["base_message"] = base_name
        return df

    # -- statistics ----------------------------------------------------------------
    @property
    def losses(self) -> dict[str, Any]:
        """Everything known to be lost or suspicious (reads all frames).

        The keys of :meth:`hisrig.io.losses.LossAccount.to_dict` (the one accounting the
        writer and live views use too), counted over the frames read, with what only the writer
        saw taken from the file's loss record (``dropped_queue``: receive-queue overflows,
        ``invalid_frames``, ``bus_state_changes``), and ``file_damage`` (truncation, lost
        chunks/bytes/batches, problem descriptions, and a recovered file's record of what its
        source lost).  ``dropped``: frames known to be missing (queue overflows + alive-counter
        gaps).
        """
        st = self.stats()
        out: dict[str, Any] = st.loss.merged(self._writer_losses())
        del out["frames"]
        out["file_damage"] = self._file_damage()
        return out

    def info(self, *, bitrate: float | None = None, data_bitrate: float | None = None) -> dict[str, Any]:
        """Summary for ``hisrig info``.

        The keys of docs/contract.md §4 (``frames``, ``duration_s``, ``dropped``, ``topics``,
        ``metadata``), plus ``rates_hz`` per id, ``bus_load_percent`` (mean),
        ``bus_load_peak_percent`` (busiest 100 ms window, None for shorter recordings),
        ``losses`` and ``attachments``.
        """
        st = self.stats()
        duration = (st.t_max - st.t_min) / 1e9 if st.t_min is not None and st.t_max is not None else 0.0
        if bitrate is None:
            b = self.metadata.get("hisrig", {}).get("bitrate") or self.metadata.get("rig", {}).get("bitrate")
            rig = self.rig
            bitrate = float(b) if b else (float(rig.can.bitrate) if rig is not None else 1e6)
        ratio = (data_bitrate / bitrate) if data_bitrate else 1.0
        dbc = self.dbc
        per_id: dict[str, Any] = {}
        for k, c in sorted(st.counts.items()):
            fid, ext = k & 0xFFFFFFFF, bool(k >> 32)
            m = dbc.messages.get((fid, ext)) if dbc is not None else None
            per_id[id_label(fid, ext)] = {
                "name": m.name if m else None,
                "frames": c,
                "rate_hz": c / duration if duration > 0 else None,
            }
        load = 100.0 * st.bits(ratio) / (bitrate * duration) if duration > 0 else None
        window_s = LOAD_WINDOW_NS / 1e9
        peak = (
            100.0 * st.peak_bits_per_window(ratio) / (bitrate * window_s)
            if st.frames and duration >= window_s
            else None
        )
        losses = self.losses
        return {
            "path": str(self.path),
            "format": self.path.suffix.lower().lstrip("."),
            "frames": st.frames,
            "duration_s": duration,
            "dropped": int(losses["dropped"]),
            "start_s": st.t_min / 1e9 if st.t_min is not None else None,
            "end_s": st.t_max / 1e9 if st.t_max is not None else None,
            "topics": self.topics(),
            "metadata": self.metadata,
            "channels": [str(c) for c in self.channel_names],
            "rates_hz": per_id,
            "bitrate": bitrate,
            "bus_load_percent": load,
            "bus_load_peak_percent": peak,
            "losses": losses,
            "attachments": {k: {"media_type": v[0], "bytes": len(v[1])} for k, v in self.attachments.items()},
            "events": len(self.events),
        }

    def topics(self) -> dict[str, Any]:
        """Per topic: message count, message encoding and schema name."""
        return {
            FRAMES_TOPIC: {
                "messages": len(self.frames),
                "encoding": "python-can log",
                "schema": None,
                "frames": len(self.frames),
            }
        }


def _frames_in(frames: FrameArray, start_ns: int | None, end_ns: int | None) -> FrameArray:
    """The frames with ``start_ns <= timestamp_ns < end_ns`` [ns] (None: no bound; both None: ``frames``)."""
    if start_ns is None and end_ns is None:
        return frames
    t = frames["timestamp_ns"]
    sel = np.ones(len(frames), dtype=bool)
    if start_ns is not None:
        sel &= t >= start_ns
    if end_ns is not None:
        sel &= t < end_ns
    return frames[sel]


def _to_ns(t_s: float | None) -> int | None:
    if t_s is None:
        return None
    if not np.isfinite(t_s):
        raise ValueError(f"time {t_s!r}: not finite")
    return int(timestamps_to_ns(np.array([float(t_s)]))[0])  # the writer's exact conversion


def _column_names(decoded: dict[str, DecodedMessage], include_counters: bool) -> dict[tuple[str, str], str]:
    count: dict[str, int] = {}
    for d in decoded.values():
        for s in d.values:
            count[s] = count.get(s, 0) + 1
    out: dict[tuple[str, str], str] = {}
    for mname, d in decoded.items():
        for s in d.values:
            if s == ALIVE_COUNTER:
                if include_counters:
                    out[(mname, s)] = f"{mname}.{s}"
                continue
            out[(mname, s)] = s if count[s] == 1 else f"{mname}.{s}"
    return out


LOAD_WINDOW_NS = 100_000_000
"""Window of the peak bus load [ns] (100 ms)."""


def _add_per_window(acc: dict[int, float], win: npt.NDArray[np.int64], bits: npt.NDArray[np.float64]) -> None:
    lo = int(win.min())
    per = np.bincount((win - lo).astype(np.intp), weights=bits)
    for i in np.flatnonzero(per).tolist():
        acc[lo + i] = acc.get(lo + i, 0.0) + float(per[i])


class FrameStats:
    """Statistics accumulated over frame arrays fed in file order (constant memory).

    Frame counts per id, time span, bus bits, and the losses (:attr:`loss`, a
    :class:`~hisrig.io.losses.LossAccount`: error frames, unknown ids, wrong DLCs, alive-counter
    gaps), continued across :meth:`update` calls.
    """

    def __init__(self, dbc: DbcLayout | None, *, segments: list[int] | None = None) -> None:
        self.dbc = dbc
        self.frames = 0
        self.t_min: int | None = None
        self.t_max: int | None = None
        self.counts: dict[int, int] = {}
        self.bits_nominal = 0.0
        self.bits_brs_data = 0.0
        # bus bits per LOAD_WINDOW_NS window (absolute window index): peak bus load
        self.window_bits: dict[int, float] = {}
        self.window_brs_bits: dict[int, float] = {}
        self.loss = LossAccount(dbc, segments=segments or ())

    def peak_bits_per_window(self, data_bitrate_ratio: float = 1.0) -> float:
        """Bus bits of the busiest LOAD_WINDOW_NS window (data phase of BRS frames as in :meth:`bits`)."""
        if not self.window_bits:
            return 0.0
        f = 1.0 - 1.0 / data_bitrate_ratio
        return max(b - self.window_brs_bits.get(w, 0.0) * f for w, b in self.window_bits.items())

    def bits(self, data_bitrate_ratio: float = 1.0) -> float:
        """Bus bits of all frames (data phase of bit-rate-switched FD frames at the data rate)."""
        return self.bits_nominal - self.bits_brs_data * (1.0 - 1.0 / data_bitrate_ratio)

    def update(self, frames: FrameArray) -> None:
        """Account for the next frames of the recording."""
        if len(frames) == 0:
            return
        self.frames += len(frames)
        t = frames["timestamp_ns"]
        lo, hi = int(t.min()), int(t.max())
        self.t_min = lo if self.t_min is None else min(self.t_min, lo)
        self.t_max = hi if self.t_max is None else max(self.t_max, hi)
        flags = frames["flags"]
        bits = frame_bits(frames)
        self.bits_nominal += float(bits.sum())
        win = t // LOAD_WINDOW_NS
        _add_per_window(self.window_bits, win, bits)
        brs = ((flags & FLAG_BRS) != 0) & ((flags & FLAG_FD) != 0) & ((flags & FLAG_ERROR) == 0)
        if brs.any():
            n = frames["length"][brs].astype(np.float64)
            data_bits = 5.0 + 8.0 * n + np.where(n <= 16, 27.0, 32.0)
            self.bits_brs_data += float(np.sum(data_bits))
            _add_per_window(self.window_brs_bits, win[brs], data_bits)
        keys = frames["arbitration_id"].astype(np.int64) | (((flags & FLAG_EXTENDED) != 0).astype(np.int64) << 32)
        uniq, cnt = np.unique(keys, return_counts=True)
        for k, c in zip(uniq.tolist(), cnt.tolist(), strict=True):
            self.counts[k] = self.counts.get(k, 0) + c
        self.loss.update(frames)

    @property
    def error_frames(self) -> int:
        """Error frames seen."""
        return self.loss.error_frames


# ============================================================================ MCAP


class McapRecording(Recording):
    """A hisrig MCAP recording (or any MCAP file with a ``/can/frames`` topic).

    Read tolerantly: a truncated or damaged file yields what is intact
    (docs/acquisition.md §5), with the damage in :attr:`losses`.

    Parameters
    ----------
    path : path
        The ``.mcap`` file.
    dbc : path, optional
        CAN database for decoding (default: the attached one, else the rig's / embedded one).
    warn : bool
        Warn (:class:`~hisrig.errors.HisrigWarning`) about damage found while reading.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        dbc: str | os.PathLike[str] | None = None,
        warn: bool = True,
    ) -> None:
        super().__init__(Path(path), dbc)
        self._scan = McapScan.open(self.path)
        self._warn = warn
        self._warned = 0
        self._full_pass = False
        self._last_writer_losses: dict[str, Any] | None = None
        self._events: list[dict[str, Any]] | None = None
        self._table_values: dict[int, Any] = {}
        self._sequences: list[int] = []
        self._topic_counts: dict[int, int] = {}
        self._rig: RigParams | None = None
        self._rig_loaded = False
        self._check_warn()

    @property
    def problems(self) -> list[str]:
        """Damage found so far."""
        return self._scan.problems

    @property
    def recovered_from(self) -> dict[str, Any] | None:
        """What the recording this one was recovered from lost (``hisrig recover``'s
        ``hisrig.recovered`` record: source, frames, lost chunks/bytes/spans/time, problems),
        None for a file that was not recovered."""
        rec = self.metadata.get("hisrig.recovered")
        if rec is None:
            return None
        out: dict[str, Any] = {"source": rec.get("source")}
        for k in ("messages", "frames", "lost_chunks", "lost_bytes", "salvaged_bytes", "salvaged_frames",
                  "lost_record_bytes"):
            try:
                out[k] = int(rec[k])
            except (KeyError, ValueError):
                out[k] = None
        try:
            out["lost_time_s"] = float(rec["lost_time_s"])
            out["lost_spans_s"] = [[a / 1e9, b / 1e9] for a, b in json.loads(rec["lost_spans_ns"])]
        except (KeyError, ValueError, TypeError):
            out["lost_time_s"], out["lost_spans_s"] = None, []
        out["was_complete"] = rec.get("was_complete") == "true"
        out["problems"] = [p for p in rec.get("problems", "").split("\n") if p]
        return out

    def damage_summary(self) -> str:
        """One line on what was lost (here, or by the recording this one was recovered from)."""
        s = self._scan
        if s.problems:
            return (
                f"damaged or truncated recording: {len(s.problems)} problem(s), "
                f"{s.lost_chunks} chunk(s) and {s.lost_bytes} bytes lost; first: {s.problems[0]}"
            )
        r = self.recovered_from
        if r is not None and (r["problems"] or not r["was_complete"]):
            time_s = "unknown" if r["lost_time_s"] is None else f"{r['lost_time_s']:.3f} s"
            cut = f", {r['lost_record_bytes']} record bytes of a cut-off chunk" if r["lost_record_bytes"] else ""
            return (
                f"recovered from the damaged recording {r['source']}: {time_s} of log time lost "
                f"({r['lost_chunks']} chunk(s) and {r['lost_bytes']} bytes of the file{cut}); first: "
                f"{r['problems'][0] if r['problems'] else 'not closed'}"
            )
        return "intact"

    def _check_warn(self) -> None:
        if not self._warn:
            return
        n = len(self._scan.problems)
        if n > self._warned or (self._warned == 0 and self.damage_summary() != "intact"):
            self._warned = max(n, 1)
            warnings.warn(f"{self.path}: {self.damage_summary()}", HisrigWarning, stacklevel=3)

    def close(self) -> None:
        """Release the memory map."""
        try:
            self._scan.close()
        except BufferError:  # a caller still holds a view; released with the object
            pass

    def _frame_channels(self) -> dict[int, np.dtype[Any]]:
        out: dict[int, np.dtype[Any]] = {}
        for cid, ch in self._scan.channels.items():
            if ch.topic == FRAMES_TOPIC:
                schema = self._scan.schemas.get(ch.schema_id)
                if schema is None or schema.name != SCHEMA_NAME:
                    continue
                dt = dtype_from_schema(schema.data)
                if dt.itemsize != FRAME_DTYPE.itemsize or dt.names != FRAME_DTYPE.names:
                    raise RecordingFormatError(f"{self.path}: frame schema layout differs from {SCHEMA_NAME}")
                out[cid] = dt
        return out

    def iter_frame_batches(
        self,
        start_ns: int | None = None,
        end_ns: int | None = None,
        *,
        raw: bool = False,
        gather: bool = False,
    ) -> Iterator[tuple[Any, Any]]:
        """``(frames, ChannelTable)`` per batch message in file order (frames exactly in range)."""
        scan = self._scan
        # a gathering pass (whole file) also collects events, losses, topic counts, sequences
        full = gather and start_ns is None and end_ns is None
        lo = None if start_ns is None else start_ns - BATCH_SPAN_MARGIN_NS
        fch = self._frame_channels()
        table = ChannelTable()
        table.values = [self._table_values[i] for i in sorted(self._table_values)]
        if full:
            self._sequences = []
            self._topic_counts = {}
            self._events = []
        ids = None
        if not full and fch:
            ids = set(fch) | {c for c, ch in scan.channels.items() if ch.topic == "/can/channels"}
        for m in scan.iter_messages(start_ns=lo, end_ns=end_ns, channel_ids=ids):
            if full:
                self._topic_counts[m.channel_id] = self._topic_counts.get(m.channel_id, 0) + 1
            if not fch:
                fch = self._frame_channels()
            dt = fch.get(m.channel_id)
            if dt is not None:
                if full:
                    self._sequences.append(m.sequence)
                if len(m.data) % dt.itemsize:
                    scan.problems.append(f"frame batch at log time {m.log_time} has a partial record")
                    continue
                if raw:  # the caller filters by time
                    yield m.data, table
                    continue
                yield _frames_in(np.frombuffer(bytes(m.data), dtype=FRAME_DTYPE), start_ns, end_ns), table
                continue
            ch = scan.channels.get(m.channel_id)
            if ch is None:
                continue
            if ch.topic == "/can/channels":
                try:
                    doc = json.loads(bytes(m.data))
                    v = ChannelTable.value_from_json(doc)
                    i = int(doc["index"])
                except (ValueError, KeyError, TypeError):
                    scan.problems.append(f"bad /can/channels message at log time {m.log_time}")
                    continue
                self._table_values[i] = v
                while len(table.values) <= i:
                    table.values.append(len(table.values))
                table.values[i] = v
            elif full and ch.topic == "/events":
                try:
                    self._events.append(json.loads(bytes(m.data)))  # type: ignore[union-attr]
                except ValueError:
                    scan.problems.append(f"bad /events message at log time {m.log_time}")
            elif full and ch.topic == "/hisrig/losses":
                try:
                    self._last_writer_losses = json.loads(bytes(m.data))
                except ValueError:
                    scan.problems.append(f"bad /hisrig/losses message at log time {m.log_time}")
        if full:
            self._full_pass = True
        self._check_warn()

    def frames_between(self, start_ns: int | None = None, end_ns: int | None = None) -> FrameArray:
        """Frames in ``[start_ns, end_ns)``; chunks outside the window are not decompressed."""
        blobs = [bytes(b) for b, _ in self.iter_frame_batches(start_ns, end_ns, raw=True)]
        return _frames_in(_join_frames(blobs), start_ns, end_ns)

    def _ensure_full(self) -> None:
        if not self._full_pass:
            for _ in self._frame_parts():
                pass

    def _frame_parts(self) -> Iterator[FrameArray]:
        """The frames in parts of about 16k (the first whole pass also gathers events etc.)."""
        gather = not self._full_pass
        blobs: list[bytes] = []
        size = 0
        for b, _ in self.iter_frame_batches(raw=True, gather=gather):
            blobs.append(bytes(b))
            size += len(b)
            if size >= 16384 * FRAME_DTYPE.itemsize:
                yield _join_frames(blobs)
                blobs, size = [], 0
        if blobs:
            yield _join_frames(blobs)

    @property
    def channel_names(self) -> list[Any]:
        """python-can channel value of each channel index (from ``/can/channels``)."""
        self._ensure_full()
        return [self._table_values[i] for i in sorted(self._table_values)]

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (records of one name merged in file order)."""
        out: dict[str, dict[str, str]] = {}
        for name, data in self._scan.metadata:
            out.setdefault(name, {}).update(data)
        return out

    @property
    def events(self) -> list[dict[str, Any]]:
        """The ``/events`` messages (``name``, ``timestamp_s``, ``data``) in time order."""
        self._ensure_full()
        return sorted(self._events or [], key=lambda e: e.get("timestamp_s", 0.0))

    @property
    def attachments(self) -> dict[str, tuple[str, bytes]]:
        """Attachments: name -> (media type, data)."""
        return {a.name: (a.media_type, a.data) for a in self._scan.attachments}

    def _embedded_dbc(self) -> bytes | None:
        for a in self._scan.attachments:
            if a.name.lower().endswith(".dbc"):
                return a.data
        return None

    @property
    def rig(self) -> RigParams | None:
        """The rig of the ``rig.toml`` attachment, or None (an invalid one warns)."""
        if not self._rig_loaded:
            self._rig_loaded = True
            for a in self._scan.attachments:
                if a.name == "rig.toml":
                    from hisrig.errors import RigFileError
                    from hisrig.io._rigtoml import rig_from_toml

                    try:
                        self._rig = rig_from_toml(a.data.decode("utf-8"))
                    except (RigFileError, UnicodeDecodeError) as err:
                        warnings.warn(
                            f"{self.path}: the attached rig.toml is not a valid rig: {err}",
                            HisrigWarning,
                            stacklevel=2,
                        )
        return self._rig

    def _writer_losses(self) -> dict[str, Any]:
        self._ensure_full()
        final = self.metadata.get("hisrig.losses")
        if final:
            out: dict[str, Any] = {}
            for k, v in final.items():
                try:
                    out[k] = json.loads(v)
                except ValueError:
                    out[k] = v
            return out
        return dict(self._last_writer_losses or {})

    def _file_damage(self) -> dict[str, Any]:
        self._ensure_full()
        s = self._scan
        seq = np.asarray(self._sequences, dtype=np.int64)
        lost_batches = 0
        if len(seq) > 1:
            d = np.diff(np.sort(seq))
            lost_batches = sum(int(g) - 1 for g in d[d > 1])
        return {
            "truncated": s.truncated,
            "complete": s.complete,
            "lost_chunks": s.lost_chunks,
            "lost_bytes": s.lost_bytes,
            "lost_batches": lost_batches,
            "lost_time_s": sum(b - a for a, b in s.lost_spans) / 1e9,
            "lost_spans_s": [[a / 1e9, b / 1e9] for a, b in s.lost_spans],
            "salvaged_bytes": s.salvaged_bytes,
            "lost_record_bytes": s.lost_record_bytes,
            "problems": list(s.problems),
            "recovered_from": self.recovered_from,
        }

    def topics(self) -> dict[str, Any]:
        """Per topic: message count, message encoding and schema name."""
        self._ensure_full()
        out: dict[str, Any] = {}
        for cid, ch in sorted(self._scan.channels.items()):
            schema = self._scan.schemas.get(ch.schema_id)
            entry: dict[str, Any] = {
                "messages": self._topic_counts.get(cid, 0),
                "encoding": ch.message_encoding,
                "schema": schema.name if schema else None,
            }
            if ch.topic == FRAMES_TOPIC:
                entry["frames"] = self.stats().frames
            out[ch.topic] = entry
        return out


def _join_frames(blobs: list[bytes]) -> FrameArray:
    out = np.empty(sum(map(len, blobs)) // FRAME_DTYPE.itemsize, dtype=FRAME_DTYPE)
    u8 = out.view(np.uint8)
    pos = 0
    for b in blobs:
        u8[pos : pos + len(b)] = np.frombuffer(b, dtype=np.uint8)
        pos += len(b)
    return out


# ============================================================================ python-can logs


class LogRecording(Recording):
    """A python-can log read whole with python-can's reader for its suffix.

    Parameters
    ----------
    path : path
        ``.blf .asc .trc .csv .log``, optionally ``.gz``.
    dbc : path, optional
        CAN database for decoding (default: the rig's / embedded one).
    """

    def __init__(self, path: str | os.PathLike[str], *, dbc: str | os.PathLike[str] | None = None) -> None:
        super().__init__(Path(path), dbc)
        from hisrig.io.canlog import read_can_log

        self._all, self._table = read_can_log(self.path)

    def frames_between(self, start_ns: int | None = None, end_ns: int | None = None) -> FrameArray:
        """Frames with ``start_ns <= timestamp_ns < end_ns`` (all when None)."""
        return _frames_in(self._all, start_ns, end_ns)

    @property
    def channel_names(self) -> list[Any]:
        """python-can channel value of each channel index, in order of first appearance."""
        return list(self._table.values)


def open_recording(path: str | os.PathLike[str], *, dbc: str | os.PathLike[str] | None = None) -> Recording:
    """Open a recording: MCAP (tolerant of truncation and damage) or any python-can log.

    Parameters
    ----------
    path : path
        ``.mcap``, or ``.blf .asc .trc .csv .log`` (optionally ``.gz``).
    dbc : path, optional
        CAN database for decoding (default: the attached one, else the rig's / embedded one).

    Raises
    ------
    RecordingFormatError
        Unknown suffix, not an MCAP file, or unreadable log.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"recording {str(p)!r} does not exist")
    suffixes = [s.lower() for s in p.suffixes]
    suffix = (
        suffixes[-2] if suffixes and suffixes[-1] == ".gz" and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
    )
    if suffix in MCAP_SUFFIXES:
        return McapRecording(p, dbc=dbc)
    if suffix in CAN_LOG_SUFFIXES:
        return LogRecording(p, dbc=dbc)
    raise RecordingFormatError(
        f"recording {str(p)!r}: unknown suffix {suffix!r} (expected .mcap, .blf, .asc, .trc, .csv, .log)"
    )
