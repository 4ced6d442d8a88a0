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
    from hisrig.io.canlog import iter_log_messages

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
    python-can formats keep what they can hold: the written file is read back and every field a
    format did not keep is a warning with its count (:mod:`hisrig.io.log_fidelity`).  ``dst`` is
    written atomically (:func:`hisrig.atomic.atomic_output`): an existing ``dst`` is refused
    unless ``force``, and a failed conversion leaves it as it was.
    """
    from hisrig.atomic import atomic_output
    from hisrig.io.mcap_writer import McapCanWriter

    s, d = Path(src), Path(dst)
    if not s.exists():
        raise FileNotFoundError(f"input {str(s)!r} does not exist")
    if not s.is_file():
        raise RecordingFormatError(f"input {str(s)!r} is not a file")
    if s.resolve() == d.resolve():
        raise ValueError(f"output {str(d)!r} must differ from the input")
    if _suffix(d) not in MCAP_SUFFIXES + CAN_LOG_SUFFIXES:
        raise ValueError(f"output {str(d)!r}: unknown suffix (expected .mcap .blf .asc .trc .csv .log)")
    if dbc is not None:
        from hisrig.io.dbc import dbc_layout

        dbc_layout(dbc)  # a missing or unparsable DBC is named before anything is written
    rig_params = None
    if rig is not None:
        from hisrig.model.params import RigParams, load_rig

        rig_params = rig if isinstance(rig, RigParams) else load_rig(rig)
    n = 0
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as recorded, atomic_output(d, force=force, inputs=[s]) as tmp:
            warnings.simplefilter("always", HisrigWarning)
            caught = recorded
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
                if n and (rig_params is not None or dbc is not None):
                    _check_attached_dbc(s, tmp, dbc if dbc is not None else _rig_dbc(rig_params))
            else:
                n = _write_can_log(s, tmp, _suffix(d))
            if n == 0:
                raise RecordingFormatError(f"input {str(s)!r}: no CAN frames to convert")
    except BaseException:
        for c in caught:  # the warnings that explain the failure are not lost with it
            warnings.warn_explicit(c.message, c.category, c.filename, c.lineno)
        raise
    msgs = [str(c.message) for c in caught if issubclass(c.category, HisrigWarning)]
    for c in caught:
        if not issubclass(c.category, HisrigWarning):
            warnings.warn_explicit(c.message, c.category, c.filename, c.lineno)
    return {"input": str(s), "output": str(d), "frames": n, "warnings": msgs}


def _write_can_log(src: Path, tmp: Path, fmt: str) -> int:
    """Write the frames of ``src`` with python-can's writer of ``fmt`` to ``tmp``, read them back
    and warn (with counts) for every frame or field the format did not keep; returns the count written."""
    from itertools import zip_longest

    from hisrig.io.canlog import iter_log_messages, open_log_writer
    from hisrig.io.log_fidelity import FidelityCheck, adapt_for_writer

    skipped: dict[str, int] = {}
    n = 0
    with open_log_writer(tmp) as logger:
        for m in iter_messages(src):
            out, why = adapt_for_writer(m, fmt)
            if out is None:
                skipped[str(why)] = skipped.get(str(why), 0) + 1
                continue
            logger.on_message_received(out)
            n += 1
    name = fmt.lstrip(".").upper()
    if n == 0 and skipped:
        raise RecordingFormatError(
            f"{name} cannot hold any frame of {str(src)!r}: "
            + ", ".join(f"{k} {why}" for why, k in skipped.items())
        )
    for why, k in skipped.items():
        warnings.warn(f"{name} cannot hold {why}: {k} frames not converted", HisrigWarning, stacklevel=3)
    kept = (m for m in iter_messages(src) if adapt_for_writer(m, fmt)[0] is not None)
    check = FidelityCheck(fmt)
    check.update(zip_longest(kept, iter_log_messages(tmp)))
    for w in check.warnings():
        warnings.warn(w, HisrigWarning, stacklevel=3)
    return n


def _rig_dbc(rig: Any) -> Path | None:
    from hisrig.model.params import resolve_dbc_path

    return None if rig is None else resolve_dbc_path(rig)


def _check_attached_dbc(src: Path, written: Path, source: str | os.PathLike[str] | None) -> None:
    """Check the DBC attached to ``written`` (from ``source``) against the frames of ``src``.

    A DBC other than the one ``src`` carries is a warning naming the differences; frames it does
    not know are a warning with counts; a DBC that knows none of them is an error
    (:func:`hisrig.io.dbc_check.dbc_coverage`): it was asked for, and would decode nothing.
    """
    from hisrig.io.dbc_check import dbc_coverage, frame_coverage
    from hisrig.io.recording import open_recording

    if source is not None and _suffix(src) in MCAP_SUFFIXES:
        with open_recording(src, dbc=source) as rec:
            rec.dbc  # noqa: B018 -- warns when it is not the recording's own DBC
    with open_recording(written) as rec:
        if rec.dbc is not None:
            known, unknown = frame_coverage(rec.frames, rec.dbc)
            dbc_coverage(src, known, unknown, strict=True, dbc=rec.dbc)
