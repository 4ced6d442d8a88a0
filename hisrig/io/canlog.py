"""python-can's log files (.blf .asc .trc .csv .log, gzipped too), read and written with
python-can's own readers and writers (``can.LogReader`` / ``can.Logger``, chosen by suffix)."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import can
import numpy as np
from can.io.generic import MessageWriter

from hisrig.errors import RecordingFormatError
from hisrig.io.frames import FRAME_DTYPE, ChannelTable, FrameArray
from hisrig.io.messages import messages_to_frames

__all__ = ["iter_log_messages", "open_log_writer", "read_can_log", "write_can_log"]


def read_can_log(path: str | os.PathLike[str]) -> tuple[FrameArray, ChannelTable]:
    """All frames of a python-can log (.blf .asc .trc .csv .log, .gz) with python-can's reader."""
    table = ChannelTable()
    parts: list[FrameArray] = []
    buf: list[can.Message] = []
    try:
        for m in iter_log_messages(path):
            buf.append(m)
            if len(buf) >= 65536:
                parts.append(messages_to_frames(buf, table))
                buf = []
    except ValueError as err:  # python-can: unknown suffix or unparsable file
        raise RecordingFormatError(f"{str(path)!r}: {err}") from err
    if buf:
        parts.append(messages_to_frames(buf, table))
    frames = np.concatenate(parts) if parts else np.zeros(0, dtype=FRAME_DTYPE)
    return frames, table


def iter_log_messages(path: str | os.PathLike[str]) -> Iterator[can.Message]:
    """Messages of a python-can log (.blf .asc .trc .csv .log, .gz) from python-can's reader.

    TRC buses are numbered from 1 and python-can's TRC writer writes channel ``c`` as bus
    ``c + 1``: a TRC bus ``b`` is read as channel ``b - 1``, so that round trips keep the channel.
    """
    trc = Path(path).suffix.lower() == ".trc"
    with can.LogReader(str(path)) as reader:
        for m in reader:
            if trc and isinstance(m.channel, int) and m.channel >= 1:
                m.channel -= 1
            yield m


def open_log_writer(path: str | os.PathLike[str]) -> MessageWriter:
    """python-can's writer for the suffix of ``path`` (``can.Logger``)."""
    return can.Logger(str(path))


def write_can_log(path: str | os.PathLike[str], messages: Iterable[can.Message]) -> int:
    """Write messages with python-can's writer for the suffix of ``path``; returns the count."""
    n = 0
    with can.Logger(str(path)) as w:
        for m in messages:
            w.on_message_received(m)
            n += 1
    return n
