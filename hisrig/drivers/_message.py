"""The python-can messages the simulated bus and the codec build: data, remote and error frames.

``can.Message.__init__`` checks and converts every field; for a data frame whose fields are already
of the right types :func:`message` sets the slots directly, which skips that work.  It does so only when
``can.Message`` has exactly the slots known here (:data:`FAST_MESSAGE`, decided once at import, so the
per-frame call carries no test); otherwise it is the constructor.  ``tests/drivers/test_simbus.py`` checks that the results equal constructor-built ones.
Remote and error frames (rare) come from the constructor.
"""

from __future__ import annotations

from typing import Any

import can

__all__ = ["FAST_MESSAGE", "error_message", "message", "remote_message"]

_MESSAGE_SLOTS = frozenset(
    ("arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
     "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp")
)  # fmt: skip
FAST_MESSAGE = _MESSAGE_SLOTS == set(can.Message.__slots__) - {"__weakref__"}
"""Whether ``can.Message``'s slots are the known ones (python-can 4.x)."""


_new = object.__new__
_Message = can.Message

if FAST_MESSAGE:

    def message(
        ts: float, fid: int, ext: bool, data: bytes, channel: Any, is_rx: bool, fd: bool, brs: bool
    ) -> can.Message:
        """A data frame: timestamp ``ts`` [s], identifier ``fid`` (extended when ``ext``), payload
        ``data`` (``dlc = len(data)``), CAN FD and bit-rate switch flags; its slots set directly
        (no ``Message.__init__``), equal to the constructor's."""
        m = _new(_Message)
        m.timestamp = ts
        m.arbitration_id = fid
        m.is_extended_id = ext
        m.is_remote_frame = False
        m.is_error_frame = False
        m.channel = channel
        m.is_fd = fd
        m.is_rx = is_rx
        m.bitrate_switch = brs
        m.error_state_indicator = False
        m.data = bytearray(data)
        m.dlc = len(data)
        return m

else:  # pragma: no cover - another python-can layout

    def message(
        ts: float, fid: int, ext: bool, data: bytes, channel: Any, is_rx: bool, fd: bool, brs: bool
    ) -> can.Message:
        """A data frame: timestamp ``ts`` [s], identifier ``fid`` (extended when ``ext``), payload
        ``data`` (``dlc = len(data)``), CAN FD and bit-rate switch flags; from the constructor."""
        return can.Message(
            timestamp=ts, arbitration_id=fid, is_extended_id=ext, is_fd=fd, bitrate_switch=brs,
            dlc=len(data), data=data, channel=channel, is_rx=is_rx, check=False,
        )  # fmt: skip


def remote_message(ts: float, fid: int, ext: bool, dlc: int, channel: Any, is_rx: bool) -> can.Message:
    """A remote frame: timestamp ``ts`` [s], identifier ``fid`` (extended when ``ext``), the
    requested length ``dlc`` [bytes] and no data."""
    return can.Message(
        timestamp=ts, arbitration_id=fid, is_extended_id=ext, is_remote_frame=True, dlc=dlc,
        channel=channel, is_rx=is_rx,
    )  # fmt: skip


def error_message(ts: float, channel: Any) -> can.Message:
    """An error frame as python-can reports one: timestamp ``ts`` [s], identifier 0, no data."""
    return can.Message(timestamp=ts, is_error_frame=True, arbitration_id=0, dlc=0, channel=channel, check=False)
