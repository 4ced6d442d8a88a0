"""Recordings: MCAP CAN logs written and read by hisrig, and python-can's log formats.

* :func:`open_recording` (MCAP or any python-can log) -> :class:`~hisrig.io.recording.Recording`
  with ``.frames`` (NumPy structured array), ``.signals()`` (pandas, SI), ``.events``,
  ``.metadata``, ``.rig`` and ``.losses``.
* :class:`hisrig.io.mcap_can.McapCanWriter` / ``McapCanReader``: the python-can writer/reader of
  the ``.mcap`` suffix (also through ``can.Logger("x.mcap")`` / ``can.LogReader``).
* :class:`hisrig.io.mcap_process.McapProcessWriter`: the same writer in a child process (the
  receive thread never waits for a writer thread's GIL); what recording sessions use.
* :mod:`hisrig.io.frames`: the frame record and its MCAP schema;
  :mod:`hisrig.io.mcapfile`: the MCAP container, damage-tolerant scanning and :func:`recover_mcap`.

Only :mod:`hisrig.io.mcap_can` and its process variant :mod:`hisrig.io.mcap_process` import
python-can (neither is imported from here).
"""

from __future__ import annotations

from hisrig.io.mcapfile import RecoverReport, recover_mcap
from hisrig.io.recording import (
    CAN_LOG_SUFFIXES,
    MCAP_SUFFIXES,
    LogRecording,
    McapRecording,
    Recording,
    open_recording,
)

READERS = {".mcap": McapRecording, **dict.fromkeys(CAN_LOG_SUFFIXES, LogRecording)}
"""Recording class by file suffix."""

__all__ = [
    "CAN_LOG_SUFFIXES",
    "MCAP_SUFFIXES",
    "READERS",
    "LogRecording",
    "McapRecording",
    "Recording",
    "RecoverReport",
    "open_recording",
    "recover_mcap",
]
