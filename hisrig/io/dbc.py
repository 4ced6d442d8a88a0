"""Vectorised DBC decoding of frame arrays with numpy.

cantools only *reads the DBC layout* here (start bit, length, byte order, sign, scale, offset,
float type); decoding runs on whole frame arrays at once (about two orders of magnitude faster
than ``Message.decode`` per frame, see ``benchmarks/bench_io.py``).

Conventions:

* a frame whose data length differs from the DBC message length is counted as *wrong DLC*; its
  signals whose bits lie beyond the frame's valid bytes decode to NaN (never garbage);
* remote and error frames are not decoded;
* multiplexed messages: multiplexed signals are NaN in rows where the multiplexer value does not
  select them.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hisrig.errors import FrameDecodeError, RecordingFormatError
from hisrig.io.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FrameArray

ALIVE_COUNTER = "alive_counter"
"""Name of the DBC signal that increments by one per frame (mod 256) in every periodic frame."""


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """Where one signal sits in the payload and how it scales to physical units."""

    name: str
    start: int
    length: int
    little_endian: bool
    signed: bool
    scale: float
    offset: float
    is_float: bool
    unit: str
    multiplexer_ids: tuple[int, ...] | None
    is_multiplexer: bool

    @property
    def bytes_needed(self) -> int:
        """Number of payload bytes the signal's bits reach into."""
        if self.little_endian:
            return (self.start + self.length - 1) // 8 + 1
        msb = 8 * (self.start // 8) + (7 - self.start % 8)
        return (msb + self.length - 1) // 8 + 1


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One DBC message."""

    name: str
    frame_id: int
    extended: bool
    length: int
    signals: tuple[SignalLayout, ...]
    cycle_time_s: float | None

    def signal(self, name: str) -> SignalLayout:
        """The signal called ``name``."""
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"{name!r} is not a signal of {self.name}")


class DbcLayout:
    """The messages of a CAN database, keyed by ``(frame_id, extended)``.

    Parameters
    ----------
    source : path or str
        A ``.dbc`` file path, or the DBC text itself.
    """

    def __init__(self, source: str | os.PathLike[str] | bytes) -> None:
        import cantools

        try:
            if isinstance(source, bytes):
                db = cantools.database.load_string(source.decode("utf-8", "replace"), database_format="dbc")
                self.text = source.decode("utf-8", "replace")
            elif isinstance(source, os.PathLike) or (
                isinstance(source, str) and "\n" not in source and Path(source).exists()
            ):
                path = Path(source)
                self.text = path.read_text(encoding="utf-8", errors="replace")
                db = cantools.database.load_string(self.text, database_format="dbc")
            else:
                self.text = str(source)
                db = cantools.database.load_string(self.text, database_format="dbc")
        except Exception as err:  # cantools raises many types for bad input
            raise RecordingFormatError(f"cannot read the CAN database: {type(err).__name__}: {err}") from err
        msgs: dict[tuple[int, bool], MessageLayout] = {}
        for m in db.messages:  # type: ignore[union-attr]
            sigs = tuple(
                SignalLayout(
                    name=s.name,
                    start=int(s.start),
                    length=int(s.length),
                    little_endian=s.byte_order == "little_endian",
                    signed=bool(s.is_signed),
                    scale=float(s.scale),
                    offset=float(s.offset),
                    is_float=bool(s.is_float),
                    unit=s.unit or "",
                    multiplexer_ids=tuple(s.multiplexer_ids) if s.multiplexer_ids else None,
                    is_multiplexer=bool(s.is_multiplexer),
                )
                for s in m.signals
            )
            ct = m.cycle_time
            msgs[(int(m.frame_id), bool(m.is_extended_frame))] = MessageLayout(
                name=m.name,
                frame_id=int(m.frame_id),
                extended=bool(m.is_extended_frame),
                length=int(m.length),
                signals=sigs,
                cycle_time_s=ct / 1000.0 if ct else None,
            )
        self.messages = msgs

    def by_name(self, name: str) -> MessageLayout:
        """The message called ``name``."""
        for m in self.messages.values():
            if m.name == name:
                return m
        raise KeyError(f"{name!r}: no such message in the DBC")

    def describe_ids(self) -> str:
        """``0x050 ACT_CMD, 0x100 RIG_ROAD, ...`` for error messages."""
        return ", ".join(f"0x{k[0]:03X} {m.name}" for k, m in sorted(self.messages.items()))


_LAYOUTS: dict[str, DbcLayout] = {}


def dbc_layout(source: str | os.PathLike[str] | bytes) -> DbcLayout:
    """:class:`DbcLayout` of a DBC file or text, parsed once per distinct text (cached)."""
    if isinstance(source, bytes):
        text = source.decode("utf-8", "replace")
    elif isinstance(source, os.PathLike) or (isinstance(source, str) and "\n" not in source and Path(source).exists()):
        text = Path(source).read_text(encoding="utf-8", errors="replace")
    else:
        text = str(source)
    key = hashlib.sha256(text.encode()).hexdigest()
    layout = _LAYOUTS.get(key)
    if layout is None:
        layout = _LAYOUTS[key] = DbcLayout(text)
        if len(_LAYOUTS) > 64:
            _LAYOUTS.pop(next(iter(_LAYOUTS)))
    return layout


def extract_raw(data: npt.NDArray[np.uint8], sig: SignalLayout) -> npt.NDArray[np.uint64]:
    """Raw unsigned integer value of ``sig`` from a ``(n, width)`` payload array."""
    n, width = data.shape
    need = sig.bytes_needed
    if need > width:
        raise ValueError(f"signal {sig.name}: needs {need} bytes, payload width is {width}")
    out = np.zeros(n, dtype=np.uint64)
    if sig.little_endian:
        b0, shift = sig.start // 8, sig.start % 8
        for k, b in enumerate(range(b0, need)):
            col = data[:, b].astype(np.uint64)
            s = 8 * k - shift
            out |= (col << np.uint64(s)) if s >= 0 else (col >> np.uint64(-s))
    else:
        msb = 8 * (sig.start // 8) + (7 - sig.start % 8)
        lsb = msb + sig.length - 1
        lsb_byte, rshift = lsb // 8, 7 - lsb % 8
        for k, b in enumerate(range(lsb_byte, msb // 8 - 1, -1)):
            col = data[:, b].astype(np.uint64)
            s = 8 * k - rshift
            out |= (col << np.uint64(s)) if s >= 0 else (col >> np.uint64(-s))
    if sig.length < 64:
        out &= np.uint64((1 << sig.length) - 1)
    return out


def physical(raw: npt.NDArray[np.uint64], sig: SignalLayout) -> npt.NDArray[np.float64]:
    """Scaled physical values of raw signal integers."""
    if sig.is_float:
        if sig.length == 32:
            v = raw.astype(np.uint32).view(np.float32).astype(np.float64)
        elif sig.length == 64:
            v = raw.view(np.float64).copy()
        else:
            raise FrameDecodeError(f"signal {sig.name}: float of {sig.length} bits")
    elif sig.signed:
        if sig.length == 64:
            v = raw.view(np.int64).astype(np.float64)
        else:
            half = np.uint64(1 << (sig.length - 1))
            iv = raw.astype(np.int64)
            iv = np.where(raw >= half, iv - (1 << sig.length), iv)
            v = iv.astype(np.float64)
    else:
        v = raw.astype(np.float64)
    if sig.scale != 1.0:
        v = v * sig.scale
    if sig.offset != 0.0:
        v = v + sig.offset
    return v


@dataclass(frozen=True, slots=True)
class DecodedMessage:
    """The decoded frames of one DBC message: per-frame timestamps and signal values."""

    message: MessageLayout
    timestamp_ns: npt.NDArray[np.int64]
    values: dict[str, npt.NDArray[np.float64]]
    wrong_dlc: int


def frames_of_message(frames: FrameArray, msg: MessageLayout) -> FrameArray:
    """The data frames (not remote/error) of ``frames`` that carry ``msg``."""
    ext = (frames["flags"] & FLAG_EXTENDED) != 0
    bad = (frames["flags"] & (FLAG_REMOTE | FLAG_ERROR)) != 0
    sel = (frames["arbitration_id"] == msg.frame_id) & (ext == msg.extended) & ~bad
    return frames[sel]


def decode_message(
    frames: FrameArray,
    msg: MessageLayout,
    *,
    include: set[str] | None = None,
    preselected: bool = False,
) -> DecodedMessage:
    """Decode every frame of ``msg`` in ``frames`` at once (``preselected``: ``frames`` holds
    only data frames of ``msg`` already)."""
    sub = frames if preselected else frames_of_message(frames, msg)
    width = max(8, msg.length, *(s.bytes_needed for s in msg.signals)) if msg.signals else 8
    data = sub["data"][:, :width]
    length = sub["length"]
    values: dict[str, Any] = {}
    mux_value: npt.NDArray[np.float64] | None = None
    for s in msg.signals:
        if s.is_multiplexer:
            mux_value = physical(extract_raw(data, s), s)
    for s in msg.signals:
        if include is not None and s.name not in include:
            continue
        v = physical(extract_raw(data, s), s)
        short = length < s.bytes_needed
        if short.any():
            v[short] = np.nan
        if s.multiplexer_ids is not None and mux_value is not None:
            v[~np.isin(mux_value, np.asarray(s.multiplexer_ids, dtype=np.float64))] = np.nan
        values[s.name] = v
    return DecodedMessage(
        msg,
        sub["timestamp_ns"].astype(np.int64),
        values,
        int(np.count_nonzero(length != msg.length)),
    )


def alive_counter_gaps(
    counter: npt.NDArray[np.integer[Any]], previous: int | None = None, modulo: int = 256
) -> tuple[int, int, int | None]:
    """Frames missed according to an alive counter that increments by one per frame.

    Returns ``(missed, repeats, last)``: ``missed`` sums ``(c[k] - c[k-1] - 1) mod m`` over
    jumps, ``repeats`` counts unchanged counters, ``last`` the final counter (for the next batch).
    """
    c = np.asarray(counter, dtype=np.int64)
    if c.size == 0:
        return 0, 0, previous
    if previous is not None:
        c = np.concatenate(([previous], c))
    d = np.diff(c) % modulo
    missed = int(np.sum((d[d != 0] - 1) % modulo))
    repeats = int(np.count_nonzero(d == 0))
    return missed, repeats, int(c[-1])
