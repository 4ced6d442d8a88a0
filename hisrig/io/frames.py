"""The hisrig CAN(-FD) frame record: a fixed little-endian struct, batched into MCAP messages.

One MCAP message on topic ``/can/frames`` holds a batch of frames as a packed array of
:data:`FRAME_DTYPE` records (88 bytes each, no header): ``len(message.data) // 88`` frames.  The
schema record (name :data:`SCHEMA_NAME`, encoding :data:`SCHEMA_ENCODING`) carries
:func:`schema_json`, a JSON description of the struct (field names, offsets, types, flag bits), so
a reader without hisrig decodes a batch with::

    layout = json.loads(schema.data)
    dtype = np.dtype({"names": [f["name"] for f in layout["fields"]],
                      "formats": [f["numpy"] for f in layout["fields"]],
                      "offsets": [f["offset"] for f in layout["fields"]],
                      "itemsize": layout["record_size"]})
    frames = np.frombuffer(message.data, dtype=dtype)

Fields (all little-endian):

========================  ======  ======  =====================================================
name                      offset  type    meaning
========================  ======  ======  =====================================================
``timestamp_ns``          0       int64   receive time [ns] (same clock as the message log_time)
``arbitration_id``        8       uint32  11- or 29-bit identifier
``flags``                 12      uint16  :data:`FLAG_BITS` (extended, remote, error, fd, brs, esi)
``dlc``                   14      uint8   python-can ``Message.dlc`` (data length in bytes)
``length``                15      uint8   number of valid bytes in ``data`` (0..64)
``channel``               16      uint8   bus channel index (names in the ``/can/channels`` topic
                                          and the ``hisrig.channels`` metadata record)
``direction``             17      uint8   0 = received (rx), 1 = sent by the recorder (tx)
``reserved``              18      6 B     zero
``data``                  24      64 B    payload, zero-padded beyond ``length``
========================  ======  ======  =====================================================

Everything here is numpy only (no python-can, no mcap).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from hisrig.errors import RecordingError

SCHEMA_NAME: Final = "hisrig.can_frame_batch.v1"
SCHEMA_ENCODING: Final = "hisrig.struct+json"
"""Schema encoding: the schema data is the JSON struct layout of :func:`schema_json`."""
MESSAGE_ENCODING: Final = "hisrig.can_frame_batch.v1"
FRAMES_TOPIC: Final = "/can/frames"
MAX_DATA: Final = 64

FLAG_EXTENDED: Final = 1 << 0
FLAG_REMOTE: Final = 1 << 1
FLAG_ERROR: Final = 1 << 2
FLAG_FD: Final = 1 << 3
FLAG_BRS: Final = 1 << 4
FLAG_ESI: Final = 1 << 5
FLAG_BITS: Final = {
    "extended": FLAG_EXTENDED,
    "remote": FLAG_REMOTE,
    "error": FLAG_ERROR,
    "fd": FLAG_FD,
    "brs": FLAG_BRS,
    "esi": FLAG_ESI,
}
"""Bit of each flag in the ``flags`` field."""

DIRECTION_RX: Final = 0
DIRECTION_TX: Final = 1

_FIELDS: Final[tuple[tuple[str, str, int, str], ...]] = (
    ("timestamp_ns", "<i8", 0, "receive time [ns], same clock as the MCAP log_time"),
    ("arbitration_id", "<u4", 8, "11-bit or 29-bit CAN identifier"),
    ("flags", "<u2", 12, "bit field, see flag_bits"),
    ("dlc", "u1", 14, "python-can Message.dlc: data length in bytes (as logged, 0..255)"),
    ("length", "u1", 15, "number of valid bytes in data (0..64)"),
    ("channel", "u1", 16, "bus channel index; names in /can/channels and metadata hisrig.channels"),
    ("direction", "u1", 17, "0 = received (rx), 1 = sent by the recorder (tx)"),
    ("reserved", "V6", 18, "zero"),
    ("data", "(64,)u1", 24, "payload bytes, zero-padded beyond length"),
)
RECORD_SIZE: Final = 88

FRAME_DTYPE: Final = np.dtype(
    {
        "names": [f[0] for f in _FIELDS],
        "formats": [f[1] for f in _FIELDS],
        "offsets": [f[2] for f in _FIELDS],
        "itemsize": RECORD_SIZE,
    }
)
"""The numpy structured dtype of one frame record (88 bytes, little-endian, packed)."""

FrameArray = npt.NDArray[np.void]


def schema_json() -> bytes:
    """The schema data of :data:`SCHEMA_NAME`: a JSON description of the record struct."""
    doc: dict[str, Any] = {
        "name": SCHEMA_NAME,
        "description": (
            "Each message is a packed array of fixed-size little-endian records, one per CAN "
            "frame, without header: n_frames = len(data) / record_size. Decode with numpy: "
            "np.frombuffer(data, np.dtype({names, formats: numpy, offsets, "
            "itemsize: record_size}))."
        ),
        "byte_order": "little",
        "record_size": RECORD_SIZE,
        "fields": [
            {
                "name": name,
                "offset": off,
                "numpy": fmt,
                "type": _ctype(fmt),
                "count": 64 if name == "data" else (6 if name == "reserved" else 1),
                "doc": doc_,
            }
            for name, fmt, off, doc_ in _FIELDS
        ],
        "flag_bits": FLAG_BITS,
        "direction": {"rx": DIRECTION_RX, "tx": DIRECTION_TX},
    }
    return json.dumps(doc, indent=1).encode()


def _ctype(fmt: str) -> str:
    return {
        "<i8": "int64",
        "<u4": "uint32",
        "<u2": "uint16",
        "u1": "uint8",
        "V6": "bytes",
        "(64,)u1": "uint8",
    }[fmt]


def dtype_from_schema(data: bytes) -> np.dtype[Any]:
    """Rebuild the record dtype from a schema's JSON layout (what a foreign reader would do)."""
    try:
        layout = json.loads(data)
        fields = layout["fields"]
        return np.dtype(
            {
                "names": [f["name"] for f in fields],
                "formats": [f["numpy"] for f in fields],
                "offsets": [f["offset"] for f in fields],
                "itemsize": layout["record_size"],
            }
        )
    except (ValueError, KeyError, TypeError) as err:
        from hisrig.errors import RecordingFormatError

        raise RecordingFormatError(f"schema {SCHEMA_NAME}: bad layout description: {err}") from err


def empty_frames(n: int = 0) -> FrameArray:
    """A zeroed frame array of ``n`` records."""
    return np.zeros(n, dtype=FRAME_DTYPE)


def encode_batch(frames: FrameArray) -> bytes:
    """The message payload of a batch of frames (the raw record bytes)."""
    if frames.dtype != FRAME_DTYPE:
        raise ValueError(f"frames.dtype={frames.dtype!r}: expected FRAME_DTYPE")
    return np.ascontiguousarray(frames).tobytes()


def decode_batch(data: bytes | memoryview, dtype: np.dtype[Any] = FRAME_DTYPE) -> FrameArray:
    """The frames of one batch message (a read-only view on ``data``)."""
    if len(data) % dtype.itemsize:
        from hisrig.errors import RecordingFormatError

        raise RecordingFormatError(
            f"frame batch of {len(data)} bytes is not a multiple of the record size {dtype.itemsize}"
        )
    return np.frombuffer(data, dtype=dtype)


def timestamps_to_ns(t_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Float seconds to int64 ns without the rounding error of ``t * 1e9`` at epoch magnitudes.

    The integer part is split off first (exact for floats), so epoch timestamps (~1.7e9 s)
    map to the nearest ns and back (``ns / 10**9``) to the identical float.
    """
    t = np.asarray(t_s, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        bad = int(np.flatnonzero(~np.isfinite(t))[0])
        raise ValueError(f"timestamp[{bad}]={t[bad]!r}: not finite")
    whole = np.floor(t)
    return whole.astype(np.int64) * 1_000_000_000 + np.rint((t - whole) * 1e9).astype(np.int64)


def flags_of(frames: FrameArray, name: str) -> npt.NDArray[np.bool_]:
    """Boolean array of one flag (``"extended"``, ``"remote"``, ``"error"``, ``"fd"``, ...)."""
    return (frames["flags"] & FLAG_BITS[name]) != 0


def frame_bits(frames: FrameArray, *, data_bitrate_ratio: float = 1.0) -> npt.NDArray[np.float64]:
    """Bus time of each frame in nominal bit times, without stuffing (docs/acquisition.md §2).

    Classic standard frame ``47 + 8n`` bits, extended ``67 + 8n``; CAN FD: arbitration 17 (36
    extended) + 13 trailer bits at the nominal rate and ``ESI 1 + DLC 4 + 8n + CRC field
    (27 for n <= 16, else 32)`` at the data rate, divided by ``data_bitrate_ratio`` when the
    bit-rate switch is set.  Error frames count 14 bits (6 flag + 8 delimiter).
    """
    n = frames["length"].astype(np.float64)
    ext = flags_of(frames, "extended")
    fd = flags_of(frames, "fd")
    brs = flags_of(frames, "brs")
    err = flags_of(frames, "error")
    remote = flags_of(frames, "remote")
    n = np.where(remote, 0.0, n)
    classic = np.where(ext, 67.0, 47.0) + 8.0 * n
    data_phase = 1.0 + 4.0 + 8.0 * n + np.where(n <= 16, 27.0, 32.0)
    data_phase = np.where(brs, data_phase / data_bitrate_ratio, data_phase)
    fd_bits = np.where(ext, 36.0, 17.0) + 13.0 + data_phase
    bits = np.where(fd, fd_bits, classic)
    return np.where(err, 14.0, bits)


class ChannelTable:
    """Bus channel values (``Message.channel``: str, int or None) <-> uint8 channel indexes."""

    def __init__(self, values: Iterable[Any] = ()) -> None:
        self.values: list[Any] = []
        self._index: dict[Any, int] = {}
        for v in values:
            self.index(v)

    def index(self, value: Any) -> int:
        """Index of ``value``, assigning the next free one on first sight."""
        key = (
            type(value).__name__,
            value if isinstance(value, int | str | type(None)) else str(value),
        )
        i = self._index.get(key)
        if i is None:
            if len(self.values) >= 255:
                raise RecordingError(f"more than 255 bus channels (channel={value!r})")
            i = self._index[key] = len(self.values)
            self.values.append(value if isinstance(value, int | str | type(None)) else str(value))
        return i

    def extend_values(self, values: Iterable[Any]) -> None:
        """Mirror another table: append the values beyond ``len(self.values)`` at the same indexes.

        Values are taken as given (no merging of equal keys), so the indexes stay those of the
        table ``values`` came from (e.g. a recorder's table in another process).
        """
        for v in list(values)[len(self.values) :]:
            if len(self.values) >= 255:
                raise RecordingError(f"more than 255 bus channels (channel={v!r})")
            key = (type(v).__name__, v if isinstance(v, int | str | type(None)) else str(v))
            self._index.setdefault(key, len(self.values))
            self.values.append(v if isinstance(v, int | str | type(None)) else str(v))

    def value(self, index: int) -> Any:
        """The channel value of ``index`` (the index itself if unknown)."""
        return self.values[index] if 0 <= index < len(self.values) else index

    def to_json(self, index: int) -> dict[str, Any]:
        """The ``/can/channels`` message for ``index``."""
        v = self.values[index]
        return {
            "index": index,
            "name": "" if v is None else str(v),
            "value": v,
            "type": type(v).__name__,
        }

    @staticmethod
    def value_from_json(doc: Mapping[str, Any]) -> Any:
        """Inverse of :meth:`to_json`."""
        t, v = doc.get("type"), doc.get("value")
        if t == "int":
            return int(v)  # type: ignore[arg-type]
        if t == "NoneType":
            return None
        return v if t == "str" else doc.get("name")
