"""Recordings: MCAP CAN logs written and read by hisrig, and python-can's log formats.

* :func:`open_recording` (MCAP or any python-can log) -> :class:`~hisrig.io.recording.Recording`
  with ``.frames`` (NumPy structured array), ``.signals()`` (pandas, SI), ``.events``,
  ``.metadata``, ``.rig`` and ``.losses``.
* :class:`hisrig.io.mcap_writer.McapCanWriter` (a writer thread) and
  :class:`hisrig.io.mcap_can.McapCanReader`: the python-can writer/reader of the ``.mcap`` suffix
  (also through ``can.Logger("x.mcap")`` / ``can.LogReader``, registered by
  :mod:`hisrig.io.mcap_can`); :mod:`hisrig.io.writer_front`: the queueing front end both
  writers share.
* :class:`hisrig.io.mcap_process.McapProcessWriter`: the same writer in a child process (the
  receive thread never waits for a writer thread's GIL); what recording sessions use.
* :mod:`hisrig.io.frames`: the frame record and its MCAP schema;
  :mod:`hisrig.io.mcapfile`: the MCAP container, damage-tolerant scanning and :func:`recover_mcap`.
* :mod:`hisrig.io.messages`: python-can messages as frame records and back;
  :mod:`hisrig.io.canlog`: python-can's log files; :mod:`hisrig.io.rt_tuning`: real-time
  scheduling and the switch interval of the recording threads.

Only the writers (:mod:`~hisrig.io.mcap_writer`, :mod:`~hisrig.io.mcap_process`,
:mod:`~hisrig.io.writer_front`), the plugin :mod:`~hisrig.io.mcap_can`, :mod:`~hisrig.io.messages`
and :mod:`~hisrig.io.canlog` import python-can (none is imported from here).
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
