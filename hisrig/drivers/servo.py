"""The simulated servo controller node of the rig (receives ``ACT_CMD``, publishes ``ACT_STATUS``).

State machine (``ACT_STATUS.actuator_state``)::

    DISABLED --enable=1, |setpoint| <= stroke--> ENABLED
    ENABLED  --enable=0-->                                      HOLDING --hold_time--> DISABLED
    ENABLED  --no valid command for > watchdog_s-->            FAULT (watchdog)
    ENABLED / DISABLED --enable=1, |setpoint| > stroke-->       FAULT (setpoint_out_of_range)
    FAULT    --enable=0 (a fresh disable acknowledges)-->        DISABLED
    HOLDING  --enable=1 (fresh enable)-->                        ENABLED

* ENABLED: every valid command moves the pad's position-loop target (``sim.set_pad_target``).
* HOLDING (after a disable): servo valve closed, pad held hydraulically, then DISABLED.
* FAULT: the pad holds the position measured when the fault occurred; commands with
  ``enable=1`` are ignored until a command with ``enable=0`` clears the fault.
* With ``following_error_m > 0``: ENABLED and ``|position - setpoint|`` above it for
  ``following_time_s`` (checked at each status frame) -> FAULT (following_error).
* The 8-bit ``alive_counter`` must change from frame to frame: a repeated counter marks a stale
  (frozen) sender, and the frame is rejected (it does not feed the watchdog); a jump of more than
  one is accepted and counted as a gap.

Configuration (:class:`ServoConfig`) comes from the rig's ``[simulator]`` table when the keys are
there, read tolerantly (``[simulator.servo]`` table or flat keys), else from the defaults:
``watchdog_s`` (0.05 s), ``stroke_m`` (0.05 m, symmetric), ``hold_time_s`` (0.5 s).

This module is pure: it needs only an object with ``set_pad_target`` and ``set_actuator_enabled``
(:class:`hisrig.sim.RigSimulator`); the bus calls it at simulated times in nanoseconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Protocol

__all__ = ["ServoConfig", "ServoController", "ServoFault", "ServoState"]


class ServoState(IntEnum):
    """``ACT_STATUS.actuator_state`` (DBC value table)."""

    DISABLED = 0
    ENABLED = 1
    HOLDING = 2
    FAULT = 3


class ServoFault(IntEnum):
    """``ACT_STATUS.actuator_fault`` (DBC value table)."""

    NONE = 0
    WATCHDOG = 1
    SETPOINT_OUT_OF_RANGE = 2
    FOLLOWING_ERROR = 3
    ESTOP = 4
    BUS_OFF = 5


class _Actuated(Protocol):
    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None: ...

    def set_actuator_enabled(self, enabled: bool) -> None: ...


_ALIASES: dict[str, tuple[str, ...]] = {
    "watchdog_s": ("watchdog_s", "servo_watchdog_s", "watchdog", "actuator_watchdog_s"),
    "stroke_m": ("stroke_m", "servo_stroke_m", "stroke", "actuator_stroke", "actuator_stroke_m"),
    "hold_time_s": ("hold_time_s", "servo_hold_time_s", "hold_time"),
    "following_error_m": ("following_error_m", "servo_following_error_m"),
    "following_time_s": ("following_time_s", "servo_following_time_s"),
}


@dataclass(frozen=True, slots=True)
class ServoConfig:
    """Servo controller settings.

    Attributes
    ----------
    watchdog_s : float
        Longest gap between valid command frames while enabled [s].
    stroke_m : float
        Largest accepted ``|setpoint|`` [m].
    hold_time_s : float
        Time in HOLDING after a disable before DISABLED [s].
    following_error_m : float
        Largest ``|position - setpoint|`` while enabled [m]; 0 (default) disables the check.
    following_time_s : float
        How long the following error may exceed the limit before the fault [s].
    """

    watchdog_s: float = 0.05
    stroke_m: float = 0.05
    hold_time_s: float = 0.5
    following_error_m: float = 0.0
    following_time_s: float = 0.05

    def __post_init__(self) -> None:
        """Check that every time and distance is a finite positive number."""
        for name in ("watchdog_s", "stroke_m", "hold_time_s", "following_time_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"servo {name}={value!r}: must be a finite number > 0")
        fe = self.following_error_m
        if not (isinstance(fe, int | float) and math.isfinite(fe) and fe >= 0):
            raise ValueError(f"servo following_error_m={fe!r}: must be a finite number >= 0")

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any] | None, **overrides: Any) -> ServoConfig:
        """Settings from a ``[simulator]`` table (``servo`` sub-table or flat keys), overridden."""
        values: dict[str, float] = {}
        sources: list[Mapping[str, Any]] = []
        if table:
            sub = table.get("servo")
            if isinstance(sub, Mapping):
                sources.append(sub)
            sources.append(table)
        for name, aliases in _ALIASES.items():
            for src in sources:
                hit = next((src[a] for a in aliases if a in src and not isinstance(src[a], Mapping)), None)
                if hit is not None:
                    values[name] = float(hit)
                    break
        unknown = set(overrides) - set(_ALIASES)
        if unknown:
            raise ValueError(f"servo: unknown setting(s) {sorted(unknown)} (known: {sorted(_ALIASES)})")
        values.update({k: float(v) for k, v in overrides.items()})
        return cls(**values)


class ServoController:
    """The servo controller node's logic, driven by the simulated bus.

    Parameters
    ----------
    sim : object
        Has ``set_pad_target(left=...)`` and ``set_actuator_enabled(bool)``.
    config : ServoConfig
    read_position : callable
        Returns the actuator feedback position [m] at the current simulated time.
    """

    def __init__(self, sim: _Actuated, config: ServoConfig, read_position: Callable[[], float]) -> None:
        self._sim = sim
        self.config = config
        self._read_position = read_position
        self._watchdog_ns = round(config.watchdog_s * 1e9)
        self._hold_ns = round(config.hold_time_s * 1e9)
        self._following_ns = round(config.following_time_s * 1e9)
        self._following_since: int | None = None
        self.state = ServoState.DISABLED
        self.fault = ServoFault.NONE
        self.setpoint = 0.0
        self.last_command_ns: int | None = None
        self._hold_until_ns: int | None = None
        self._last_alive: int | None = None
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.alive_repeats = 0
        self.alive_gaps = 0
        self.transitions: list[tuple[int, ServoState, ServoFault]] = []
        sim.set_actuator_enabled(False)

    # -- events ------------------------------------------------------------------------
    def on_command(self, t_ns: int, setpoint: float, enable: bool, alive: int) -> None:
        """An ``ACT_CMD`` frame completed on the wire at ``t_ns``."""
        prev = self._last_alive
        self._last_alive = alive
        if prev is not None:
            if alive == prev:
                self.alive_repeats += 1
                self.commands_rejected += 1
                return
            if alive != (prev + 1) & 0xFF:
                self.alive_gaps += 1
        state = self.state
        if not enable:
            self.last_command_ns = t_ns
            self.commands_accepted += 1
            if state is ServoState.ENABLED:
                self._sim.set_actuator_enabled(False)
                self._hold_until_ns = t_ns + self._hold_ns
                self._enter(t_ns, ServoState.HOLDING, ServoFault.NONE)
            elif state is ServoState.FAULT:
                self._sim.set_actuator_enabled(False)
                self._enter(t_ns, ServoState.DISABLED, ServoFault.NONE)
            return
        if state is ServoState.FAULT:
            self.commands_rejected += 1  # a fresh disable must acknowledge the fault first
            return
        if not (math.isfinite(setpoint) and abs(setpoint) <= self.config.stroke_m):
            self.commands_rejected += 1
            self._fault(t_ns, ServoFault.SETPOINT_OUT_OF_RANGE, was_enabled=state is ServoState.ENABLED)
            return
        self.commands_accepted += 1
        self.last_command_ns = t_ns  # a rejected command is no command: the age (and the watchdog) ignore it
        self.setpoint = setpoint
        if state is not ServoState.ENABLED:
            self._sim.set_actuator_enabled(True)
            self._enter(t_ns, ServoState.ENABLED, ServoFault.NONE)
        self._sim.set_pad_target(left=setpoint)

    def on_time(self, t_ns: int) -> None:
        """Check the watchdog and the hold timer at ``t_ns``."""
        if self.state is ServoState.ENABLED:
            last = self.last_command_ns
            if last is None or t_ns - last > self._watchdog_ns:
                self._fault(t_ns, ServoFault.WATCHDOG, was_enabled=True)
        elif self.state is ServoState.HOLDING and t_ns >= (self._hold_until_ns or 0):
            self._enter(t_ns, ServoState.DISABLED, ServoFault.NONE)

    def check_following(self, t_ns: int, position: float) -> None:
        """Following-error check at ``t_ns`` with the measured ``position`` [m] (status ticks)."""
        limit = self.config.following_error_m
        if not limit or self.state is not ServoState.ENABLED:
            self._following_since = None
            return
        if abs(position - self.setpoint) <= limit:
            self._following_since = None
            return
        if self._following_since is None:
            self._following_since = t_ns
        elif t_ns - self._following_since >= self._following_ns:
            self._following_since = None
            self._fault(t_ns, ServoFault.FOLLOWING_ERROR, was_enabled=True)

    def next_deadline_ns(self) -> int | None:
        """Next time [ns] at which :meth:`on_time` may change the state, or None."""
        if self.state is ServoState.ENABLED and self.last_command_ns is not None:
            return self.last_command_ns + self._watchdog_ns + 1
        if self.state is ServoState.HOLDING:
            return self._hold_until_ns
        return None

    def command_age_s(self, t_ns: int) -> float:
        """Time since the last valid command [s] (inf before the first one)."""
        if self.last_command_ns is None:
            return math.inf
        return (t_ns - self.last_command_ns) * 1e-9

    # -- internals -----------------------------------------------------------------------
    def _fault(self, t_ns: int, code: ServoFault, *, was_enabled: bool) -> None:
        if was_enabled:
            hold = self._read_position()
            self.setpoint = hold
            self._sim.set_pad_target(left=hold)  # hold where the pad is now
        else:
            self._sim.set_actuator_enabled(False)
        self._enter(t_ns, ServoState.FAULT, code)

    def _enter(self, t_ns: int, state: ServoState, fault: ServoFault) -> None:
        self.state = state
        self.fault = fault
        self.transitions.append((t_ns, state, fault))
