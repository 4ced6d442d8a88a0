"""hisrig's python-can plugin of the ``.mcap`` suffix: ``can.Logger("x.mcap")`` writes with
:class:`~hisrig.io.mcap_writer.McapCanWriter`, ``can.LogReader("x.mcap")`` reads with
:class:`McapCanReader` (the entry points ``can.io.message_writer`` / ``can.io.message_reader``
in ``pyproject.toml`` name this module)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from can.io.generic import MessageReader

from hisrig.errors import HisrigWarning
from hisrig.io.mcap_writer import McapCanWriter
from hisrig.io.messages import frames_to_messages
from hisrig.io.recording import McapRecording

__all__ = ["McapCanReader", "McapCanWriter"]


class McapCanReader(MessageReader):
    """python-can message reader for hisrig MCAP recordings (tolerant of truncation/damage).

    Yields the frames of ``/can/frames`` in file order as :class:`can.Message`.  Damage found
    while reading is reported with a :class:`~hisrig.errors.HisrigWarning` at the end.
    """

    def __init__(self, file: str | os.PathLike[str], **kwargs: Any) -> None:
        if not isinstance(file, str | os.PathLike):
            raise TypeError(f"file={file!r}: McapCanReader needs a path")
        self.file = Path(file)

    def __iter__(self) -> Iterator[can.Message]:
        rec = McapRecording(self.file, warn=False)
        try:
            for batch, table in rec.iter_frame_batches():
                yield from frames_to_messages(batch, table)
            if rec.problems:
                warnings.warn(f"{self.file}: {rec.damage_summary()}", HisrigWarning, stacklevel=2)
        finally:
            rec.close()

    def stop(self) -> None:
        """Nothing to release (the file is closed after iteration)."""

