"""Recording file names: ``YYYYMMDD-HHMM_<test>_<rig-config>.mcap`` (docs/acquisition.md §3.3, recordings/README.md)."""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path

_UNSAFE = re.compile(r"[^A-Za-z0-9.+-]+")


def _part(text: str, what: str) -> str:
    cleaned = _UNSAFE.sub("-", text.strip()).strip("-.")
    if not cleaned:
        raise ValueError(f"{what}={text!r}: nothing usable for a file name")
    return cleaned


def recording_filename(test: str, rig_config: str, when: datetime | None = None, suffix: str = ".mcap") -> str:
    """The file name of a test, e.g. ``20261212-1530_free-decay_uts-half-car.mcap``.

    From the test kind, the rig configuration and the start time (UTC now by default; naive
    datetimes are taken as UTC).
    """
    t = when or datetime.now(UTC)
    if t.tzinfo is not None:
        t = t.astimezone(UTC)
    return f"{t:%Y%m%d-%H%M}_{_part(test, 'test')}_{_part(rig_config, 'rig_config')}{suffix}"


def unique_path(directory: str | Path, name: str) -> Path:
    """``directory / name``, with ``-2``, ``-3``, ... before the suffix if it already exists."""
    d = Path(directory)
    p = d / name
    k = 2
    while p.exists():
        p = d / f"{Path(name).stem}-{k}{Path(name).suffix}"
        k += 1
    return p
