"""Fault scripts of the simulated bus: what goes wrong, when (``faults=`` of :class:`SimulatedRigBus`).

:class:`FaultSpec` holds the injected faults; :func:`parse_faults` reads its string and mapping
forms.  The timed faults (``silent`` and ``bus_off`` windows) form a script of numbered
switches: :meth:`FaultSpec.script` lists them in simulated time, :meth:`FaultSpec.switch` says
what one of them turns on or off.  The random faults (``drop``, ``error``) are drawn by the
engine per frame.  A ``stuck`` sensor is held in the readings the DAQ node samples
(:class:`~hisrig.drivers.simbus.rig.StuckSensors`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FaultSpec", "parse_faults"]

_NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """Injected faults of the simulated bus.

    Attributes
    ----------
    drop : float
        Probability that a frame is lost by every receiver (it still takes its wire time).
    drop_ids : Mapping[int, float]
        Per-identifier loss probability (overrides ``drop`` for that id).
    error : float
        Probability that a transmission is destroyed by a bus error: the wire carries the frame and
        an error frame, hisrig receives an error frame (``is_error_frame``), and the sender
        retransmits.
    silent : tuple of (id or "daq" or "servo", start_s, end_s or None)
        The sensor frame ``id`` (or the whole DAQ / servo node) stops transmitting from
        ``start_s`` [s simulated] until ``end_s`` (None: for good).
    bus_off : tuple of (start_s, end_s or None)
        hisrig's controller is bus-off: it receives nothing and ``send`` raises
        :class:`can.CanOperationError`; the state is ``can.BusState.ERROR``.
    stuck : tuple of (signal, start_s, end_s or None)
        The sensor of the canonical signal ``signal`` flat-lines: from ``start_s`` until
        ``end_s`` (None: for good) the DAQ sends the value it read at ``start_s``
        (:class:`~hisrig.drivers.simbus.rig.StuckSensors`).

    String form (comma separated items)::

        drop=0.01            every frame lost with probability 0.01
        drop:0x101=0.5       frames of id 0x101 lost with probability 0.5
        error=0.001          bus error (error frame + retransmission) per transmission
        silent=0x102@2.0     id 0x102 silent from 2.0 s;  silent=0x102@2.0-3.5 for a window
                             (also written silent:0x102@2.0- )
        silent=daq@1.0       the whole DAQ node silent from 1.0 s (also: servo@...)
        busoff=3.0           hisrig's controller bus-off from 3.0 s;  busoff=3.0-3.5 for a window
        stuck=body_disp_left@0.5
                             that sensor flat-lined from 0.5 s;  stuck=body_disp_left@0.5-1.5

    The mapping form has the attribute names as keys, e.g.
    ``{"drop": 0.01, "drop_ids": {0x101: 0.5}, "silent": [(0x102, 2.0, None)]}``.
    """

    drop: float = 0.0
    drop_ids: Mapping[int, float] = field(default_factory=dict)
    error: float = 0.0
    silent: tuple[tuple[int | str, float, float | None], ...] = ()
    bus_off: tuple[tuple[float, float | None], ...] = ()
    stuck: tuple[tuple[str, float, float | None], ...] = ()

    def __post_init__(self) -> None:
        for name, p in [
            ("drop", self.drop),
            ("error", self.error),
            *((f"drop:{k:#x}", v) for k, v in self.drop_ids.items()),
        ]:
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ValueError(f"faults {name}={p!r}: a probability must lie in [0, 1]")
        for who, start, end in self.silent:
            if not (isinstance(who, int) or who in ("daq", "servo")):
                raise ValueError(f"faults silent={who!r}: expected a frame id, 'daq' or 'servo'")
            _check_window("silent", start, end)
        for start, end in self.bus_off:
            _check_window("busoff", start, end)
        for name, start, end in self.stuck:
            if not (isinstance(name, str) and name.isidentifier()):
                raise ValueError(f"faults stuck={name!r}: expected a signal name, e.g. body_disp_left")
            _check_window("stuck", start, end)

    @property
    def any(self) -> bool:
        """True when any fault is configured."""
        return bool(self.drop or self.drop_ids or self.error or self.silent or self.bus_off or self.stuck)

    def script(self) -> list[tuple[int, int]]:
        """The timed switches as ``(time [ns], index)``: silent windows first, then bus-off
        windows, each as its start (even index) and, when it ends, its end (odd index)."""
        out = []
        for i, (_who, start, end) in enumerate(self.silent):
            out.append((round(start * _NS), 2 * i))
            if end is not None:
                out.append((round(end * _NS), 2 * i + 1))
        base = 2 * len(self.silent)
        for i, (start, end) in enumerate(self.bus_off):
            out.append((round(start * _NS), base + 2 * i))
            if end is not None:
                out.append((round(end * _NS), base + 2 * i + 1))
        return out

    def switch(self, index: int) -> tuple[int | str, bool]:
        """What switch ``index`` of :meth:`script` changes: ``(who, on)`` with ``who`` a frame id,
        ``"daq"`` or ``"servo"`` (silent) or ``"bus_off"``; ``on`` True at a window's start."""
        n_silent = 2 * len(self.silent)
        if index < n_silent:
            return self.silent[index // 2][0], index % 2 == 0
        return "bus_off", (index - n_silent) % 2 == 0


def _check_window(name: str, start: float, end: float | None) -> None:
    if not (math.isfinite(start) and start >= 0):
        raise ValueError(f"faults {name}: start time {start!r} must be >= 0 s")
    if end is not None and not end > start:
        raise ValueError(f"faults {name}: end time {end!r} must be after the start {start!r}")


def _parse_id(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise ValueError(f"faults: {text!r} is not a frame id (e.g. 0x102 or 258)") from None


def _parse_window(text: str, item: str) -> tuple[float, float | None]:
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*(?:-\s*([0-9.eE+]*))?\s*", text)
    if not m:
        raise ValueError(f"faults {item!r}: expected START or START-END in seconds")
    return float(m.group(1)), (float(m.group(2)) if m.group(2) else None)


def parse_faults(spec: str | Mapping[str, Any] | FaultSpec | None) -> FaultSpec:
    """Parse a fault specification (see :class:`FaultSpec` for the string and mapping forms)."""
    if spec is None or spec == "":
        return FaultSpec()
    if isinstance(spec, FaultSpec):
        return spec
    if isinstance(spec, Mapping):
        known = {"drop", "drop_ids", "error", "silent", "bus_off", "stuck"}
        unknown = set(spec) - known
        if unknown:
            raise ValueError(f"faults: unknown key(s) {sorted(unknown)} (known: {sorted(known)})")
        return FaultSpec(
            drop=float(spec.get("drop", 0.0)),
            drop_ids={int(k): float(v) for k, v in dict(spec.get("drop_ids", {})).items()},
            error=float(spec.get("error", 0.0)),
            silent=tuple((w, float(s), None if e is None else float(e)) for w, s, e in spec.get("silent", ())),
            bus_off=tuple((float(s), None if e is None else float(e)) for s, e in spec.get("bus_off", ())),
            stuck=tuple((str(n), float(s), None if e is None else float(e)) for n, s, e in spec.get("stuck", ())),
        )
    if not isinstance(spec, str):
        raise TypeError(f"faults={spec!r}: expected a string, a mapping or a FaultSpec")
    drop = error = 0.0
    drop_ids: dict[int, float] = {}
    silent: list[tuple[int | str, float, float | None]] = []
    bus_off: list[tuple[float, float | None]] = []
    stuck: list[tuple[str, float, float | None]] = []
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        if item.lower().startswith("silent:"):  # silent:ID@START[-[END]]
            key, value = "silent", item[7:]
        else:
            key, sep, value = item.partition("=")
            key = key.strip().lower()
            if not sep:
                raise ValueError(f"faults {item!r}: expected KEY=VALUE")
        try:
            if key == "drop":
                drop = float(value)
            elif key.startswith("drop:"):
                drop_ids[_parse_id(key[5:])] = float(value)
            elif key == "error":
                error = float(value)
            elif key == "silent":
                who_text, at, when = value.partition("@")
                if not at:
                    raise ValueError(f"faults {item!r}: expected silent=ID@START[-END]")
                who_text = who_text.strip().lower()
                who: int | str = who_text if who_text in ("daq", "servo") else _parse_id(who_text)
                silent.append((who, *_parse_window(when, item)))
            elif key in ("busoff", "bus_off"):
                bus_off.append(_parse_window(value, item))
            elif key == "stuck":
                name, at, when = value.partition("@")
                if not at:
                    raise ValueError(f"faults {item!r}: expected stuck=SIGNAL@START[-END]")
                stuck.append((name.strip(), *_parse_window(when, item)))
            else:
                raise ValueError(
                    f"faults {item!r}: unknown fault {key!r} (drop, drop:ID, error, silent, busoff, stuck)"
                )
        except ValueError as err:
            if str(err).startswith("faults"):
                raise
            raise ValueError(f"faults {item!r}: {err}") from None
    return FaultSpec(
        drop=drop, drop_ids=drop_ids, error=error, silent=tuple(silent), bus_off=tuple(bus_off), stuck=tuple(stuck)
    )
