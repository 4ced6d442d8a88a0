"""What python-can's log writers keep of a frame, counted rather than assumed.

Each python-can format holds less than a CAN frame can carry (ASC writes an error frame as a bare
``ErrorFrame`` line, BLF keeps a classic DLC in 4 bits, TRC writes neither remote, error nor
CAN FD frames, CSV has no channel...).  :func:`adapt_for_writer` changes a frame so that the
writer stores it faithfully where the format can hold it (a classic frame's DLC above 8 goes to
ASC as its DLC code) and says which frames a writer would silently drop; :class:`FidelityCheck`
reads the written file back and counts, per field, the frames that did not survive, so that a
conversion reports exactly what the target format could not hold.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from typing import Any

TIME_TOLERANCE_S = 1e-6
"""Rounding of relative timestamps that is not reported [s] (ASC and BLF keep microseconds)."""

START_TOLERANCE_S = 1e-3
"""Shift of the first timestamp that is reported as a lost absolute start time [s]."""

_FIELDS = (
    ("arbitration_id", "id"),
    ("is_extended_id", "extended-id flag"),
    ("is_remote_frame", "remote flag"),
    ("is_error_frame", "error flag"),
    ("dlc", "DLC"),
    ("data", "data"),
    ("is_fd", "CAN FD flag"),
    ("bitrate_switch", "bit-rate-switch flag"),
    ("error_state_indicator", "error-state flag"),
    ("is_rx", "direction"),
    ("channel", "channel"),
)


def adapt_for_writer(msg: Any, fmt: str) -> tuple[Any | None, str | None]:
    """The frame to hand python-can's writer of ``fmt`` (``.asc``, ``.trc``...).

    Returns
    -------
    (message or None, reason or None)
        ``None`` and the reason when the writer cannot write the frame at all (it would drop it
        without a word); otherwise the frame, possibly a changed copy.
    """
    if fmt == ".trc":
        for flag, what in (("is_remote_frame", "remote"), ("is_error_frame", "error"), ("is_fd", "CAN FD")):
            if getattr(msg, flag):
                return None, f"{what} frames"
    if fmt == ".asc" and not msg.is_fd and not msg.is_error_frame and msg.dlc > 8:
        # a classic frame's DLC code 9..15 (8 data bytes): python-can reads it as the FD length
        # of the code but writes the length itself; give the writer the code so that it survives
        from can.util import len2dlc

        out = copy.copy(msg)
        out.dlc = len2dlc(msg.dlc)
        return out, None
    return msg, None


def _same(field: str, a: Any, b: Any) -> bool:
    if field == "data":
        return bytes(a or b"") == bytes(b or b"")
    if field == "channel":
        from can.util import channel2int

        if a is None:
            return True
        ia, ib = channel2int(a), channel2int(b)
        return a == b if ia is None or ib is None else ia == ib
    return bool(a == b) if field != "dlc" else int(a) == int(b)


class FidelityCheck:
    """Compare the frames given to a writer with what its reader returns.

    Feed ``(written, read)`` pairs with :meth:`update`, then :meth:`warnings` lists, per field,
    how many frames changed and one example (e.g. ``DLC 102 -> 15``).
    """

    def __init__(self, fmt: str) -> None:
        self.fmt = fmt
        self.compared = 0
        self.changed: dict[str, list[Any]] = {}
        self.t0: tuple[float, float] | None = None
        self.max_time_error = 0.0
        self.extra_written = 0
        self.extra_read = 0

    def update(self, pairs: Iterable[tuple[Any | None, Any | None]]) -> None:
        """Account for ``(given to the writer, read back)`` pairs (None where one side ended)."""
        for a, b in pairs:
            if b is None:
                self.extra_written += 1
                continue
            if a is None:
                self.extra_read += 1
                continue
            self.compared += 1
            if self.t0 is None:
                self.t0 = (float(a.timestamp), float(b.timestamp))
            err = abs((a.timestamp - self.t0[0]) - (b.timestamp - self.t0[1]))
            self.max_time_error = max(self.max_time_error, err)
            for field, name in _FIELDS:
                va, vb = getattr(a, field), getattr(b, field)
                if not _same(field, va, vb):
                    entry = self.changed.setdefault(name, [0, va, vb])
                    entry[0] += 1

    def warnings(self) -> list[str]:
        """One sentence per thing the format did not keep, with counts."""
        fmt = self.fmt.lstrip(".").upper()
        out = []
        if self.extra_written:
            out.append(f"{fmt}: {self.extra_written} written frames were not read back")
        if self.extra_read:
            out.append(f"{fmt}: {self.extra_read} more frames were read back than written")
        for name, (n, va, vb) in self.changed.items():
            ex = f"{va!r} -> {vb!r}" if name != "data" else f"{bytes(va or b'').hex()} -> {bytes(vb or b'').hex()}"
            out.append(f"{fmt} did not keep the {name} of {n} of {self.compared} frames (e.g. {ex})")
        if self.t0 is not None and abs(self.t0[0] - self.t0[1]) > START_TOLERANCE_S:
            out.append(f"{fmt} did not keep the absolute start time: the first frame at {self.t0[0]:.6f} s "
                       f"reads back at {self.t0[1]:.6f} s (times are relative to the first frame)")
        if self.max_time_error > TIME_TOLERANCE_S:
            out.append(f"{fmt} rounded the timestamps by up to {self.max_time_error:.3g} s")
        return out
