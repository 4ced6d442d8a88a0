"""The simulated rig as the bus sees it: what it samples and drives, and the shortcuts it may take.

:class:`SignalSource` is what the bus needs from the simulated rig (:class:`hisrig.sim.RigSimulator`
has it; tests give toy sources).  With a genuine ``RigSimulator`` the bus samples it as a vector
(:func:`_sample_vector_api`), advances and samples it in one compiled call
(:func:`_advance_read_api`); the engine's servo node advances it only when a command changes it
(:class:`hisrig.drivers.simbus.engine._SimAtBusTime`).  :class:`StuckSensors` flat-lines
readings of a source (the ``stuck`` faults of :class:`~hisrig.drivers.simbus.faults.FaultSpec`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, cast

import numpy as np

__all__ = ["SignalSource", "StuckSensors"]


class SignalSource(Protocol):
    """What the bus needs from the simulated rig (:class:`hisrig.sim.RigSimulator` has it)."""

    @property
    def t(self) -> float: ...

    def advance(self, t_end: float) -> None: ...

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None: ...

    def set_actuator_enabled(self, enabled: bool) -> None: ...

    def read_sensors(self) -> dict[str, float]: ...

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None: ...

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None: ...


class StuckSensors:
    """A :class:`SignalSource` whose named readings flat-line during their windows.

    Parameters
    ----------
    source : SignalSource
        The simulated rig.
    stuck : sequence of (signal, start_s, end_s or None)
        From the first reading at or after ``start_s`` [s simulated] until ``end_s`` (None: for
        good), ``signal`` reads the value it had at that first reading (a signal the source
        does not read is left out).
    """

    def __init__(self, source: SignalSource, stuck: Sequence[tuple[str, float, float | None]]) -> None:
        self.source = source
        self.stuck = tuple(stuck)
        self._held: dict[int, float] = {}

    @property
    def t(self) -> float:
        return self.source.t

    def advance(self, t_end: float) -> None:
        self.source.advance(t_end)

    def set_pad_target(self, left: float | None = None, right: float | None = None) -> None:
        self.source.set_pad_target(left=left, right=right)

    def set_actuator_enabled(self, enabled: bool) -> None:
        self.source.set_actuator_enabled(enabled)

    def read_sensors(self) -> dict[str, float]:
        out = self.source.read_sensors()
        t = self.source.t
        for i, (name, start, end) in enumerate(self.stuck):
            if name in out and t >= start and (end is None or t < end):
                out[name] = self._held.setdefault(i, out[name])
            else:
                self._held.pop(i, None)
        return out

    def apply_body_force(self, force_n: float, duration_s: float, *, roll_arm_m: float = 0.0) -> None:
        self.source.apply_body_force(force_n, duration_s, roll_arm_m=roll_arm_m)

    def release_from(self, offset_bounce_m: float = 0.0, offset_roll_rad: float = 0.0) -> None:
        self.source.release_from(offset_bounce_m, offset_roll_rad)


def _sample_vector_api(sim: Any) -> tuple[Callable[[np.ndarray], None] | None, tuple[str, ...]]:
    """``(sim.read_sensor_array, SENSOR_SIGNALS)`` when ``sim`` is a :class:`hisrig.sim.RigSimulator`
    whose ``read_sensors()`` is ``dict(zip(SENSOR_SIGNALS, read_sensor_values()))`` and whose
    ``read_sensor_array(out)`` writes those values into ``out`` (the vector form skips building a
    dict and a list per DAQ tick; ``tests/drivers/test_simbus_fast.py`` checks the identities),
    else ``(None, ())``."""
    try:
        from hisrig.sim import SENSOR_SIGNALS, RigSimulator
    except ImportError:  # pragma: no cover - the simulator is optional for a toy source
        return None, ()
    kind = type(sim)
    if not (
        isinstance(sim, RigSimulator)
        and kind.read_sensors is RigSimulator.read_sensors
        and kind.read_sensor_values is RigSimulator.read_sensor_values
        and kind.read_sensor_array is RigSimulator.read_sensor_array
    ):
        return None, ()
    return cast(Callable[[np.ndarray], None], sim.read_sensor_array), tuple(SENSOR_SIGNALS)


def _advance_read_api(sim: Any) -> Callable[[float, np.ndarray], None] | None:
    """``sim.advance_and_read`` when ``sim`` is a :class:`hisrig.sim.RigSimulator` whose
    ``advance_and_read(t, out)`` is its own (``advance(t)`` then ``read_sensor_array(out)`` in one
    compiled call, bit for bit; ``tests/sim/test_advance_and_read.py``), else None.  The bus calls
    it only when the simulator is behind or at the sample time, where it equals the guarded pair
    ``if sim.t < t: sim.advance(t)`` + ``read_sensor_array`` of :meth:`SimulatedRigBus._sample`."""
    try:
        from hisrig.sim import RigSimulator
    except ImportError:  # pragma: no cover - the simulator is optional for a toy source
        return None
    kind = type(sim)
    method = getattr(kind, "advance_and_read", None)
    if (
        method is None
        or method is not getattr(RigSimulator, "advance_and_read", None)
        or kind.advance is not RigSimulator.advance
    ):
        return None
    return cast(Callable[[float, np.ndarray], None], sim.advance_and_read)
