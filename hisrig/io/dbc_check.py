"""Checks of the CAN database used to decode a recording.

* :func:`dbc_differences`: what differs between the recording's own DBC and another one (hash,
  messages only in one of them, signal scale/offset/position changes), as sentences;
* :func:`warn_foreign_dbc`: one :class:`~hisrig.errors.HisrigWarning` naming those differences
  when a DBC other than the recording's own is used;
* :func:`dbc_coverage`: how many data frames the DBC knows, and which ids it does not, as a
  warning (some frames unknown) or an error (nothing decodes).
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from hisrig.errors import FrameDecodeError, HisrigWarning
from hisrig.io.dbc import DbcLayout
from hisrig.io.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_REMOTE, FrameArray

_MAX_LISTED = 6


def _sha256(layout: DbcLayout) -> str:
    return hashlib.sha256(layout.text.encode()).hexdigest()


def _label(key: tuple[int, bool]) -> str:
    return f"0x{key[0]:X}" if key[1] else f"0x{key[0]:03X}"  # as in info's losses


def _listed(items: list[str]) -> str:
    more = len(items) - _MAX_LISTED
    return ", ".join(items[:_MAX_LISTED]) + (f" and {more} more" if more > 0 else "")


def dbc_differences(own: DbcLayout, other: DbcLayout) -> list[str]:
    """What ``other`` decodes differently from ``own`` (empty when they are the same text).

    Returns
    -------
    list of str
        The hashes when the texts differ, then messages only in one of them, then each signal
        whose scale, offset, bit position, length, byte order or signedness differ (a scale or
        offset change gives the factor or shift it applies to the decoded value).
    """
    h_own, h_other = _sha256(own), _sha256(other)
    if h_own == h_other:
        return []
    out = [f"sha256 {h_other[:12]} instead of the recording's {h_own[:12]}"]
    only_own = sorted(set(own.messages) - set(other.messages))
    only_other = sorted(set(other.messages) - set(own.messages))
    if only_own:
        out.append("messages missing: " + _listed([f"{_label(k)} {own.messages[k].name}" for k in only_own]))
    if only_other:
        out.append("messages added: " + _listed([f"{_label(k)} {other.messages[k].name}" for k in only_other]))
    changes: list[str] = []
    for key in sorted(set(own.messages) & set(other.messages)):
        a, b = own.messages[key], other.messages[key]
        if a.length != b.length:
            changes.append(f"{a.name} length {a.length} -> {b.length} bytes")
        sig_b = {s.name: s for s in b.signals}
        for sa in a.signals:
            sb = sig_b.get(sa.name)
            if sb is None:
                changes.append(f"{a.name}.{sa.name} missing")
                continue
            if sa.scale != sb.scale:
                ratio = f" (x{sb.scale / sa.scale:.6g})" if sa.scale else ""
                changes.append(f"{a.name}.{sa.name} scale {sa.scale:g} -> {sb.scale:g}{ratio}")
            if sa.offset != sb.offset:
                changes.append(f"{a.name}.{sa.name} offset {sa.offset:g} -> {sb.offset:g}")
            layout_a = (sa.start, sa.length, sa.little_endian, sa.signed, sa.is_float)
            layout_b = (sb.start, sb.length, sb.little_endian, sb.signed, sb.is_float)
            if layout_a != layout_b:
                changes.append(f"{a.name}.{sa.name} bit layout (start, length, order, sign) {layout_a[:4]} -> {layout_b[:4]}")
    if changes:
        out.append(f"{len(changes)} signal change(s): " + _listed(changes))
    elif not only_own and not only_other:
        out.append("the same messages and signals (comments or attributes differ)")
    return out


def warn_foreign_dbc(path: object, own: DbcLayout | None, used: DbcLayout, source: object) -> None:
    """Warn when ``used`` (from ``source``) is not the recording's own DBC ``own``.

    Nothing is said when the recording carries no DBC or the two texts are identical.
    """
    if own is None:
        return
    diff = dbc_differences(own, used)
    if diff:
        warnings.warn(
            f"{path}: decoding with {source}, not the recording's own DBC: " + "; ".join(diff),
            HisrigWarning,
            stacklevel=3,
        )


def frame_coverage(frames: FrameArray, dbc: DbcLayout) -> tuple[int, dict[str, int]]:
    """Data frames (not error or remote frames) whose id ``dbc`` knows, and the others per id label."""
    flags = frames["flags"]
    data = (flags & (FLAG_ERROR | FLAG_REMOTE)) == 0
    ext = (flags[data] & FLAG_EXTENDED) != 0
    keys = frames["arbitration_id"][data].astype(np.int64) | (ext.astype(np.int64) << 32)
    uniq, counts = np.unique(keys, return_counts=True)
    known = 0
    unknown: dict[str, int] = {}
    for k, c in zip(uniq.tolist(), counts.tolist(), strict=True):
        key = (k & 0xFFFFFFFF, bool(k >> 32))
        if key in dbc.messages:
            known += c
        else:
            unknown[_label(key)] = c
    return known, unknown


def dbc_coverage(
    path: object,
    known_frames: int,
    unknown: Mapping[str, int],
    *,
    strict: bool,
    dbc: DbcLayout | None = None,
) -> dict[str, Any]:
    """Judge how much of a recording a DBC decodes.

    Parameters
    ----------
    path : object
        The recording (for messages).
    known_frames : int
        Data frames whose id is in the DBC.
    unknown : mapping of str to int
        Data frames per id label (``0x123``) the DBC does not know.
    strict : bool
        Raise when nothing decodes (else warn).
    dbc : DbcLayout, optional
        Named in the message (its ids).

    Returns
    -------
    dict
        ``known_frames``, ``unknown_frames``, ``unknown_ids`` (the counts).

    Raises
    ------
    FrameDecodeError
        ``strict`` and no data frame is known to the DBC.
    """
    n_unknown = int(sum(unknown.values()))
    doc = {"known_frames": int(known_frames), "unknown_frames": n_unknown, "unknown_ids": dict(unknown)}
    if n_unknown == 0:
        return doc
    ids = _listed([f"{k} ({v})" for k, v in sorted(unknown.items(), key=lambda kv: -kv[1])])
    total = known_frames + n_unknown
    if known_frames == 0:
        msg = (f"{path}: the DBC decodes none of the {total} data frames (ids not in the DBC: {ids})"
               + (f"; the DBC has {dbc.describe_ids()}" if dbc is not None else ""))
        if strict:
            raise FrameDecodeError(msg)
        warnings.warn(msg, HisrigWarning, stacklevel=2)
        return doc
    warnings.warn(
        f"{path}: {n_unknown} of {total} data frames have ids the DBC does not know: {ids}",
        HisrigWarning,
        stacklevel=2,
    )
    return doc
