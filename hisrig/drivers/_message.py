"""python-can messages built without ``Message.__init__`` (the simulated bus's and the codec's hot paths).

``can.Message.__init__`` checks and converts every field; for a message whose fields are already
of the right types this module sets the slots directly, which skips that work.  It applies only when
``can.Message`` has exactly the slots known here (:data:`FAST_MESSAGE`); otherwise the constructor is
used.  ``tests/drivers/test_simbus_lane.py`` checks that the results equal constructor-built ones.
"""

from __future__ import annotations

from typing import Any

import can

__all__ = ["FAST_MESSAGE", "message"]

_MESSAGE_SLOTS = frozenset(
    ("arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
     "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp")
)  # fmt: skip
FAST_MESSAGE = _MESSAGE_SLOTS == set(can.Message.__slots__) - {"__weakref__"}
"""Whether ``can.Message``'s slots are the known ones (python-can 4.x)."""


def message(
    ts: float, fid: int, ext: bool, data: bytes, channel: Any, is_rx: bool,
    fd: bool, brs: bool, remote: bool,
) -> can.Message:  # fmt: skip
    """A :class:`can.Message` (``dlc = len(data)``, no error flags), equal to the constructor's.

    Built without ``Message.__init__`` when the message's slots are the known ones.
    """
    if not FAST_MESSAGE:  # pragma: no cover - another python-can layout
        return can.Message(
            timestamp=ts, arbitration_id=fid, is_extended_id=ext, is_remote_frame=remote,
            is_fd=fd, bitrate_switch=brs, dlc=len(data), data=data, channel=channel,
            is_rx=is_rx, check=False,
        )  # fmt: skip
    m = object.__new__(can.Message)
    m.timestamp = ts
    m.arbitration_id = fid
    m.is_extended_id = ext
    m.is_remote_frame = remote
    m.is_error_frame = False
    m.channel = channel
    m.is_fd = fd
    m.is_rx = is_rx
    m.bitrate_switch = brs
    m.error_state_indicator = False
    m.data = bytearray(data)
    m.dlc = len(data)
    return m
