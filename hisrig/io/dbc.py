"""The rig's DBC codec: message layouts, scalar encoding/decoding and vectorised decoding.

cantools *reads the DBC layout* (start bit, length, byte order, sign, scale, offset, range, float
type) into :class:`DbcLayout`; everything else is computed here from that layout:

* **vectorised**: :func:`decode_message` decodes whole frame arrays with numpy (recordings);
* **scalar**: :class:`MessageCodec` encodes and decodes one frame with generated straight-line
  Python code when every signal is a little-endian integer and the message is not multiplexed
  (the drivers and the simulated bus), and falls back to cantools' own codec otherwise.  Its
  rows (:attr:`SignalLayout.raw_bounds`) also feed the simulated bus's numba DAQ kernel.

Vectorised conventions:

* a frame whose data length differs from the DBC message length is counted as *wrong DLC*; its
  signals whose bits lie beyond the frame's valid bytes decode to NaN (never garbage);
* remote and error frames are not decoded;
* multiplexed messages: multiplexed signals are NaN in rows where the multiplexer value does not
  select them.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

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
    minimum: float | None = None
    """Smallest physical value the DBC allows (None: the raw range's)."""
    maximum: float | None = None
    """Largest physical value the DBC allows (None: the raw range's)."""
    integral: bool = False
    """Scale and offset are integers in the DBC: decoded values are integers (as cantools gives them)."""

    @property
    def raw_bounds(self) -> tuple[int, int]:
        """The raw integers a saturating encoder clamps to: the signal's bit range within
        ``[minimum, maximum]``."""
        lo = -(1 << (self.length - 1)) if self.signed else 0
        hi = (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1
        if self.minimum is not None:
            lo = max(lo, math.ceil(round((self.minimum - self.offset) / self.scale, 9)))
        if self.maximum is not None:
            hi = min(hi, math.floor(round((self.maximum - self.offset) / self.scale, 9)))
        return lo, hi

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
    value_names: tuple[str, ...] = field(init=False, repr=False, compare=False)
    """Names of the signals that carry values: every signal but the alive counter."""
    has_alive_counter: bool = field(init=False, repr=False, compare=False)
    """True when the message carries ``alive_counter``."""

    def __post_init__(self) -> None:
        names = tuple(s.name for s in self.signals)
        object.__setattr__(self, "value_names", tuple(n for n in names if n != ALIVE_COUNTER))
        object.__setattr__(self, "has_alive_counter", ALIVE_COUNTER in names)

    def signal(self, name: str) -> SignalLayout:
        """The signal called ``name``."""
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"{name!r} is not a signal of {self.name}")

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Names of every signal, in DBC order (the alive counter included)."""
        return tuple(s.name for s in self.signals)

    @property
    def units(self) -> dict[str, str]:
        """Unit of each signal (DBC unit strings, ``""`` when none)."""
        return {s.name: s.unit for s in self.signals}

    @property
    def compilable(self) -> bool:
        """True when :class:`MessageCodec` generates its code: every signal a little-endian
        integer, no multiplexing."""
        return all(
            s.little_endian and not s.is_float and s.multiplexer_ids is None and not s.is_multiplexer
            for s in self.signals
        )


class DbcLayout:
    """The messages of a CAN database, keyed by ``(frame_id, extended)``.

    Parameters
    ----------
    source : path or str
        A ``.dbc`` file path, or the DBC text itself.

    Attributes
    ----------
    messages : dict
        ``(frame_id, extended)`` -> :class:`MessageLayout`.
    database : cantools.database.Database
        The parsed database (its per-message codec is :class:`MessageCodec`'s fallback).
    """

    def __init__(self, source: str | os.PathLike[str] | bytes) -> None:
        import cantools

        try:
            if isinstance(source, bytes):
                db = cantools.database.load_string(source.decode("utf-8", "replace"), database_format="dbc")
                text = source.decode("utf-8", "replace")
            elif isinstance(source, os.PathLike) or (
                isinstance(source, str) and "\n" not in source and Path(source).exists()
            ):
                path = Path(source)
                text = path.read_text(encoding="utf-8", errors="replace")
                db = cantools.database.load_string(text, database_format="dbc")
            else:
                text = str(source)
                db = cantools.database.load_string(text, database_format="dbc")
        except Exception as err:  # cantools raises many types for bad input
            raise RecordingFormatError(f"cannot read the CAN database: {type(err).__name__}: {err}") from err
        self._init(db, text)

    @classmethod
    def from_database(cls, database: Any) -> DbcLayout:
        """The layout of a parsed cantools database (any format cantools reads)."""
        self = cls.__new__(cls)
        self._init(database, None)
        return self

    def _init(self, db: Any, text: str | None) -> None:
        self.database = db
        self._text = text
        self._cantools: dict[tuple[int, bool], Any] = {}
        self._codecs: dict[tuple[int, bool], MessageCodec] = {}
        msgs: dict[tuple[int, bool], MessageLayout] = {}
        for m in db.messages:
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
                    minimum=s.minimum,
                    maximum=s.maximum,
                    integral=isinstance(s.scale, int) and isinstance(s.offset, int),
                )
                for s in m.signals
            )
            ct = m.cycle_time
            key = (int(m.frame_id), bool(m.is_extended_frame))
            msgs[key] = MessageLayout(
                name=m.name,
                frame_id=int(m.frame_id),
                extended=bool(m.is_extended_frame),
                length=int(m.length),
                signals=sigs,
                cycle_time_s=ct / 1000.0 if ct else None,
            )
            self._cantools[key] = m
        self.messages = msgs

    @property
    def text(self) -> str:
        """The DBC text (written from the database when it was not read from DBC text)."""
        if self._text is None:
            self._text = str(self.database.as_dbc_string())
        return self._text

    def codec(self, msg: MessageLayout) -> MessageCodec:
        """The scalar :class:`MessageCodec` of one of this database's messages (built once)."""
        key = (msg.frame_id, msg.extended)
        codec = self._codecs.get(key)
        if codec is None:
            codec = self._codecs[key] = MessageCodec(self.messages[key], self._cantools[key])
        return codec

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
    elif isinstance(source, str) and "\n" not in source:
        raise RecordingFormatError(f"{source}: no such CAN database (DBC) file")
    else:
        text = str(source)
    key = hashlib.sha256(text.encode()).hexdigest()
    layout = _LAYOUTS.get(key)
    if layout is None:
        try:
            layout = _LAYOUTS[key] = DbcLayout(text)
        except RecordingFormatError as err:
            if isinstance(source, bytes | bytearray) or "\n" in str(source):
                raise
            raise RecordingFormatError(f"{source}: {err}") from err
        if len(_LAYOUTS) > 64:
            _LAYOUTS.pop(next(iter(_LAYOUTS)))
    return layout


# ----------------------------------------------------------------------------- scalar codec


def _generate(lines: list[str], label: str) -> Any:
    """Compile the generated function ``lines`` (it is called ``f``) and return it."""
    namespace: dict[str, Any] = {}
    exec(compile("\n".join(lines), f"<dbc {label}>", "exec"), namespace)  # noqa: S102
    return namespace["f"]


def _raw_lines(sig: SignalLayout) -> list[str]:
    """Generated lines: ``raw`` = the signal's (signed) raw integer from the little-endian ``word``."""
    lines = [f"    raw = (word >> {sig.start}) & {(1 << sig.length) - 1}"]
    if sig.signed:
        lines.append(f"    if raw >> {sig.length - 1}: raw -= {1 << sig.length}")
    return lines


def _encode_lines(sig: SignalLayout, v: str, *, saturate: bool) -> list[str]:
    """Generated lines: the raw integer of the physical value held in ``v`` ORed into ``word``.

    Rounding is cantools' (``round``, half to even); ``saturate``: NaN encodes as 0 and the raw
    value clamps to :attr:`SignalLayout.raw_bounds`.
    """
    lines = [f"    if {v} != {v}: {v} = 0.0"] if saturate else []
    if sig.scale == 1.0 and sig.offset == 0.0:
        lines.append(f"    r = round({v})")
    elif sig.scale == 1.0:
        lines.append(f"    r = round({v} - {sig.offset!r})")
    else:
        lines.append(f"    r = round(({v} - {sig.offset!r}) / {sig.scale!r})")
    if saturate:
        lo, hi = sig.raw_bounds
        lines += [f"    if r < {lo}: r = {lo}", f"    elif r > {hi}: r = {hi}"]
    lines.append(f"    word |= (r & {(1 << sig.length) - 1}) << {sig.start}")
    return lines


class MessageCodec:
    """Scalar encoder and decoder of one DBC message.

    When the message is :attr:`MessageLayout.compilable` (``compiled``), every method runs
    generated straight-line code: one ``int.from_bytes``/``to_bytes`` and a shift, mask, sign,
    scale and offset per signal, the arithmetic of cantools' ``raw * scale + offset`` and
    ``round((value - offset) / scale)`` without its per-call dispatch.  Otherwise :meth:`encode`
    and :meth:`decode` use cantools' codec of ``message`` and the generated attributes are None.

    Parameters
    ----------
    layout : MessageLayout
        The message.
    message : cantools.database.Message
        The same message as cantools parsed it (the fallback codec).

    Attributes
    ----------
    decode_exact : callable or None
        ``decode_exact(data) -> dict``: every signal of a payload of exactly ``layout.length``
        bytes; integers where the DBC scaling is integral, floats otherwise (cantools' types).
    decode_values : callable or None
        ``decode_values(data) -> (dict, alive)``: the value signals as floats
        (:attr:`MessageLayout.value_names`) and the raw alive counter (None without one), for a
        payload of exactly ``layout.length`` bytes.
    """

    __slots__ = ("_decode_floats", "_saturating", "compiled", "decode_exact", "decode_values", "layout", "message")

    def __init__(self, layout: MessageLayout, message: Any) -> None:
        self.layout = layout
        self.message = message
        self.compiled = layout.compilable and not getattr(message, "is_container", False)
        self._saturating: Callable[[Mapping[str, float], int | None], bytes] | None = None
        self._decode_floats: Callable[[bytes], dict[str, float]] | None = None
        self.decode_exact: Callable[[bytes], dict[str, float | int]] | None = None
        self.decode_values: Callable[[bytes], tuple[dict[str, float], int | None]] | None = None
        if not self.compiled:
            return
        name, n = layout.name, layout.length
        lines = ["def f(values, alive):", "    get = values.get", "    word = 0"]
        for s in layout.signals:
            if s.name == ALIVE_COUNTER:
                lines.append(f"    v = get({s.name!r}, 0.0) if alive is None else alive")
            else:
                lines.append(f"    v = get({s.name!r}, 0.0)")
            lines += _encode_lines(s, "v", saturate=True)
        lines.append(f"    return word.to_bytes({n}, 'little')")
        self._saturating = _generate(lines, f"saturating encoder {name}")
        floats = ["def f(data):", f"    word = int.from_bytes(data[:{n}], 'little')", "    out = {}"]
        exact = ["def f(data):", "    word = int.from_bytes(data, 'little')", "    out = {}"]
        values = ["def f(data):", "    word = int.from_bytes(data, 'little')", "    out = {}", "    alive = None"]
        for s in layout.signals:
            value = f"raw * {s.scale!r} + {s.offset!r}"
            floats += [*_raw_lines(s), f"    out[{s.name!r}] = {value}"]
            exact += [*_raw_lines(s), f"    out[{s.name!r}] = {f'int({value})' if s.integral else value}"]
            if s.name == ALIVE_COUNTER:
                values += [*_raw_lines(s), "    alive = raw"]
            else:
                values += [*_raw_lines(s), f"    out[{s.name!r}] = {value}"]
        self._decode_floats = _generate([*floats, "    return out"], f"decoder {name}")
        self.decode_exact = _generate([*exact, "    return out"], f"exact decoder {name}")
        self.decode_values = _generate([*values, "    return out, alive"], f"value decoder {name}")

    def encode(self, values: Mapping[str, float], alive: int | None = None) -> bytes:
        """Payload of the message; missing signals encode as 0, NaN as 0, out-of-range values saturate.

        ``alive`` (if given) is the value of the ``alive_counter`` signal.
        """
        if self._saturating is not None:
            return self._saturating(values, alive)
        if alive is not None:
            values = {**values, ALIVE_COUNTER: alive}
        phys = {}
        for s in self.message.signals:
            v = float(values.get(s.name, 0.0))
            if math.isnan(v):
                v = 0.0
            if s.minimum is not None:
                v = max(v, float(s.minimum))
            if s.maximum is not None:
                v = min(v, float(s.maximum))
            phys[s.name] = v
        return bytes(self.message.encode(phys, strict=False))

    def decode(self, data: bytes) -> dict[str, float]:
        """Physical signal values (floats) of a payload; a short one decodes the signals it holds."""
        decode = self._decode_floats
        if decode is None or len(data) < self.layout.length:
            decoded = self.message.decode(bytes(data), decode_choices=False, allow_truncated=True)
            return {k: float(v) for k, v in decoded.items()}
        return decode(bytes(data))

    def encoder(self, names: Sequence[str]) -> Callable[..., bytes]:
        """A generated ``encode(*values)`` taking every signal once, in ``names`` order: in-range
        values, cantools' rounding, no checks (the caller checks the range).

        Raises
        ------
        ValueError
            ``names`` is not every signal of the message once, or the message is not ``compiled``.
        """
        if not self.compiled:
            raise ValueError(f"{self.layout.name}: no generated encoder (not little-endian integers only)")
        if sorted(names) != sorted(self.layout.signal_names):
            raise ValueError(f"{names=}: need every signal of the message once")
        index = {name: i for i, name in enumerate(names)}
        lines = [f"def f({', '.join(f'v{i}' for i in range(len(names)))}):", "    word = 0"]
        for s in self.layout.signals:
            lines += _encode_lines(s, f"v{index[s.name]}", saturate=False)
        lines.append(f"    return word.to_bytes({self.layout.length}, 'little')")
        return cast(Callable[..., bytes], _generate(lines, f"encoder {self.layout.name}"))

    def tuple_decoder(self, names: Sequence[str]) -> Callable[[bytes], tuple[float, ...]] | None:
        """A generated ``decode(data)`` returning the physical values (floats) of ``names`` as a
        tuple (0.0 for a name the message lacks), for payloads of at least ``layout.length``
        bytes; None when the message is not ``compiled``."""
        if not self.compiled:
            return None
        by_name = {s.name: s for s in self.layout.signals}
        lines = ["def f(data):", f"    word = int.from_bytes(data[:{self.layout.length}], 'little')"]
        exprs = []
        for i, name in enumerate(names):
            s = by_name.get(name)
            if s is None:
                exprs.append("0.0")
                continue
            lines += [*_raw_lines(s), f"    v{i} = raw * {s.scale!r} + {s.offset!r}"]
            exprs.append(f"v{i}")
        lines.append(f"    return ({', '.join(exprs)},)")
        return cast(Callable[[bytes], tuple[float, ...]], _generate(lines, f"tuple decoder {self.layout.name}"))


# ----------------------------------------------------------------------------- vectorised decoding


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
    """Decode every frame of ``msg`` in ``frames`` at once.

    With ``preselected``, ``frames`` holds only data frames of ``msg`` already.
    """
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
