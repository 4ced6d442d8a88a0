"""Conversion between MCAP recordings and python-can's log formats (by suffix)."""

from __future__ import annotations

import os
import struct
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hisrig.errors import HisrigWarning, RecordingFormatError
from hisrig.io.recording import CAN_LOG_SUFFIXES, MCAP_SUFFIXES


def _suffix(path: Path) -> str:
    s = [x.lower() for x in path.suffixes]
    if len(s) > 1 and s[-1] == ".gz":
        return s[-2]
    return s[-1] if s else ""


def iter_messages(path: str | os.PathLike[str]) -> Iterator[Any]:
    """python-can messages of any recording in file order (MCAP read damage-tolerantly)."""
    from hisrig.io.mcap_can import iter_log_messages

    p = Path(path)
    suffix = _suffix(p)
    if suffix in MCAP_SUFFIXES:
        from hisrig.io.mcap_can import McapCanReader

        yield from McapCanReader(p)
    elif suffix in CAN_LOG_SUFFIXES:
        try:
            yield from iter_log_messages(p)
        except (OSError, ValueError, EOFError, struct.error, UnicodeDecodeError, IndexError, KeyError) as err:
            raise RecordingFormatError(f"{str(p)!r}: not a readable {suffix} log ({type(err).__name__}: {err})") from err
    else:
        raise RecordingFormatError(f"{str(p)!r}: unknown recording suffix {suffix!r}")


def convert(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    *,
    rig: Any = None,
    dbc: str | os.PathLike[str] | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Convert ``src`` to ``dst`` by suffix; returns ``{"frames", "warnings", ...}``.

    MCAP output carries the frames losslessly (plus ``rig``/``dbc`` attachments when given);
    python-can formats keep what they can hold (e.g. ASC/TRC round timestamps).  ``dst`` is
    written atomically (:func:`hisrig.atomic.atomic_output`): an existing ``dst`` is refused
    unless ``force``, and a failed conversion leaves it as it was.
    """
    from hisrig.atomic import atomic_output
    from hisrig.io.mcap_can import McapCanWriter, open_log_writer

    s, d = Path(src), Path(dst)
    if not s.exists():
        raise FileNotFoundError(f"input {str(s)!r} does not exist")
    if not s.is_file():
        raise RecordingFormatError(f"input {str(s)!r} is not a file")
    if s.resolve() == d.resolve():
        raise ValueError(f"output {str(d)!r} must differ from the input")
    if _suffix(d) not in MCAP_SUFFIXES + CAN_LOG_SUFFIXES:
        raise ValueError(f"output {str(d)!r}: unknown suffix (expected .mcap .blf .asc .trc .csv .log)")
    rig_params = None
    if rig is not None:
        from hisrig.model.params import RigParams, load_rig

        rig_params = rig if isinstance(rig, RigParams) else load_rig(rig)
    n = 0
    with warnings.catch_warnings(record=True) as caught, atomic_output(d, force=force, inputs=[s]) as tmp:
        warnings.simplefilter("always", HisrigWarning)
        if _suffix(d) in MCAP_SUFFIXES:
            w = McapCanWriter(tmp, rig=rig_params, dbc=dbc, metadata={"hisrig.convert": {"source": s.name}})
            try:
                for m in iter_messages(s):
                    w.write(m)
                    n += 1
            finally:
                w.stop()
            bad = int(w.stats["invalid_frames"])
            if bad:
                warnings.warn(
                    f"{s}: {bad} of {n} frames could not be stored (see the log)",
                    HisrigWarning,
                    stacklevel=2,
                )
                n -= bad
        else:
            skipped = 0
            with open_log_writer(tmp) as logger:
                for m in iter_messages(s):
                    if _suffix(d) == ".trc" and m.is_remote_frame:
                        skipped += 1  # python-can's TRCWriter cannot write remote frames
                        continue
                    logger.on_message_received(m)
                    n += 1
            if skipped:
                warnings.warn(
                    f"{d.name}: python-can's TRC writer cannot write remote frames: "
                    f"{skipped} remote frames not converted",
                    HisrigWarning,
                    stacklevel=2,
                )
        if n == 0:
            raise RecordingFormatError(f"input {str(s)!r}: no CAN frames to convert")
    msgs = [str(c.message) for c in caught if issubclass(c.category, HisrigWarning)]
    for c in caught:
        if not issubclass(c.category, HisrigWarning):
            warnings.warn_explicit(c.message, c.category, c.filename, c.lineno)
    return {"input": str(s), "output": str(d), "frames": n, "warnings": msgs}
