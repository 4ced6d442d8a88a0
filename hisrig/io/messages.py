"""python-can messages as hisrig frame records (:data:`~hisrig.io.frames.FRAME_DTYPE`) and back.

:func:`messages_to_frames` converts a batch in one vectorised pass (what the writers' receive
paths and the log readers use); :func:`convert_messages` is the same that leaves out, and counts,
messages that cannot be stored; :func:`frames_to_messages` builds :class:`can.Message` again.
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Iterator, Sequence
from typing import Any, Final

import can
import numpy as np

from hisrig.errors import RecordingError
from hisrig.io.frames import (
    DIRECTION_RX,
    DIRECTION_TX,
    FLAG_BRS,
    FLAG_ERROR,
    FLAG_ESI,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FRAME_DTYPE,
    ChannelTable,
    FrameArray,
    timestamps_to_ns,
)

__all__ = ["convert_messages", "frames_to_messages", "messages_to_frames"]

log = logging.getLogger(__name__)

_G_TS = operator.attrgetter("timestamp")
_G_ID = operator.attrgetter("arbitration_id")
_G_DLC = operator.attrgetter("dlc")
_G_DATA = operator.attrgetter("data")
_G_CHAN = operator.attrgetter("channel")
_G_KIND = operator.attrgetter(
    "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch", "error_state_indicator", "is_rx"
)
_KIND_BITS: Final = (FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_FD, FLAG_BRS, FLAG_ESI)


def _kind_code(kind: tuple[Any, ...]) -> tuple[int, int]:
    """Flag bits and direction of one ``_G_KIND`` tuple."""
    f = 0
    for v, bit in zip(kind[:6], _KIND_BITS, strict=True):
        if v:
            f |= bit
    return f, DIRECTION_RX if kind[6] else DIRECTION_TX


_KIND_CODES: dict[tuple[Any, ...], tuple[int, int]] = {}
"""Memo of :func:`_kind_code` (a flag tuple's flags and direction; a handful of tuples occur)."""


def messages_to_frames(
    items: Sequence[can.Message],
    channels: ChannelTable,
    direction: int | None = None,
) -> FrameArray:
    """Records of python-can messages (direction from ``msg.is_rx`` unless ``direction`` is
    given).  Raises ValueError naming a bad field.

    One C-level pass per attribute (``list(map(attrgetter))``), no per-frame Python code and
    flags and direction from one tuple per frame, filled as scalars when a batch shares them.  The DLC is stored as given; it is only
    converted separately when it differs from the payload length somewhere in the batch.
    """
    n = len(items)
    out = np.zeros(n, dtype=FRAME_DTYPE)
    if n == 0:
        return out
    # range checks on the Python lists (min/max over a list: no numpy call per check)
    try:
        out["timestamp_ns"] = timestamps_to_ns(np.array(list(map(_G_TS, items)), dtype=np.float64))
        id_list = list(map(_G_ID, items))
        if min(id_list) < 0 or max(id_list) > 0x1FFFFFFF:
            bad = next(i for i, v in enumerate(id_list) if not 0 <= v <= 0x1FFFFFFF)
            raise ValueError(f"arbitration_id={id_list[bad]}: outside 0..0x1FFFFFFF")
        ids = np.array(id_list, dtype=np.int64)
        dlcs = list(map(_G_DLC, items))
    except (TypeError, OverflowError) as err:
        raise ValueError(f"bad timestamp, arbitration_id or dlc in a frame: {err}") from err
    except ValueError as err:
        if str(err).startswith("arbitration_id="):
            raise
        raise ValueError(f"bad timestamp, arbitration_id or dlc in a frame: {err}") from err
    out["arbitration_id"] = ids
    datas = list(map(_G_DATA, items))
    lens = list(map(len, datas))
    hi = max(lens)
    if hi > 64:
        bad = next(i for i, v in enumerate(lens) if v > 64)
        raise ValueError(f"frame {bad}: data of {lens[bad]} bytes (more than 64)")
    lengths = np.array(lens, dtype=np.int64)
    if dlcs == lens:
        dlc = lengths
    else:
        try:
            dlc = np.array(dlcs, dtype=np.int64)
        except (TypeError, ValueError, OverflowError) as err:
            raise ValueError(f"bad dlc in a frame: {err}") from err
        if dlc.min() < 0 or dlc.max() > 255:
            bad = int(np.flatnonzero((dlc < 0) | (dlc > 255))[0])
            raise ValueError(f"dlc={int(dlc[bad])}: outside 0..255")
    out["dlc"] = dlc
    out["length"] = lengths
    # flags and direction: one tuple per frame, taken in slices (the GIL can change hands
    # between them); a batch whose frames all share them (the usual case) is filled with scalars
    kinds: list[tuple[Any, ...]] = []
    for i in range(0, n, 256):
        kinds += map(_G_KIND, items[i : i + 256])
    first = kinds[0]
    if kinds.count(first) == n:
        code = _KIND_CODES.get(first)
        if code is None:
            code = _kind_code(first)
            if len(_KIND_CODES) < 256:
                _KIND_CODES[first] = code
        f, d = code
        out["flags"] = f
        out["direction"] = d if direction is None else direction
    else:
        lut: dict[tuple[Any, ...], int] = {}
        for k in set(kinds):
            lut[k] = len(lut)
        codes = np.array(list(map(lut.__getitem__, kinds)), dtype=np.intp)
        table = [_kind_code(k) for k in lut]
        out["flags"] = np.array([t[0] for t in table], dtype=np.uint16)[codes]
        out["direction"] = np.array([t[1] for t in table], dtype=np.uint8)[codes] if direction is None else direction
    chans = list(map(_G_CHAN, items))
    c0 = chans[0]
    if chans.count(c0) == n:
        out["channel"] = channels.index(c0)
    else:
        out["channel"] = [channels.index(c) for c in chans]
    try:
        joined = np.frombuffer(b"".join(datas), dtype=np.uint8)
    except TypeError:
        joined = np.frombuffer(b"".join(bytes(d) for d in datas), dtype=np.uint8)
    lo = min(lens)
    if lo == hi:
        if lo:
            out["data"][:, :lo] = joined.reshape(n, lo)
    else:
        rows_idx = np.repeat(np.arange(n), lengths)
        starts = np.cumsum(lengths) - lengths
        cols_idx = np.arange(joined.size) - np.repeat(starts, lengths)
        out["data"][rows_idx, cols_idx] = joined
    return out


def convert_messages(
    items: Sequence[can.Message], channels: ChannelTable, direction: int | None = None
) -> tuple[FrameArray, int]:
    """:func:`messages_to_frames` that never loses a batch to one bad message.

    Returns the records of the convertible messages (in order) and the number of messages
    left out (each logged as a warning): what the writers count in ``invalid_frames``.
    """
    try:
        return messages_to_frames(items, channels, direction), 0
    except (ValueError, TypeError, AttributeError, RecordingError):
        # convert one by one (on a scratch table, so bad ones assign no index), count the bad ones
        good = []
        bad = 0
        for it in items:
            try:
                messages_to_frames([it], ChannelTable(), direction)
                good.append(it)
            except (ValueError, TypeError, AttributeError, RecordingError) as err:
                bad += 1
                log.warning("frame not recorded: %s", err)
        return messages_to_frames(good, channels, direction), bad


def frames_to_messages(
    frames: FrameArray, channels: ChannelTable | Sequence[Any] | None = None
) -> Iterator[can.Message]:
    """python-can messages of frame records (timestamps ``ns / 10**9``, exact rounding)."""
    table = channels if isinstance(channels, ChannelTable) else ChannelTable(channels or ())
    ts = frames["timestamp_ns"].tolist()
    ids = frames["arbitration_id"].tolist()
    flags = frames["flags"].tolist()
    dlcs = frames["dlc"].tolist()
    lens = frames["length"].tolist()
    chans = frames["channel"].tolist()
    dirs = frames["direction"].tolist()
    data = frames["data"]
    cache: dict[int, Any] = {}
    for i in range(len(ts)):
        f = flags[i]
        c = chans[i]
        if c not in cache:
            cache[c] = table.value(c)
        yield can.Message(
            timestamp=ts[i] / 1_000_000_000,
            arbitration_id=ids[i],
            is_extended_id=bool(f & FLAG_EXTENDED),
            is_remote_frame=bool(f & FLAG_REMOTE),
            is_error_frame=bool(f & FLAG_ERROR),
            channel=cache[c],
            dlc=dlcs[i],
            data=bytearray(data[i, : lens[i]].tobytes()),
            is_fd=bool(f & FLAG_FD),
            is_rx=dirs[i] == DIRECTION_RX,
            bitrate_switch=bool(f & FLAG_BRS),
            error_state_indicator=bool(f & FLAG_ESI),
            check=False,
        )
