"""The simulated rig as the bus sees it: what it samples and drives, and the shortcuts it may take.

:class:`SignalSource` is what the bus needs from the simulated rig (:class:`hisrig.sim.RigSimulator`
has it; tests give toy sources).  With a genuine ``RigSimulator`` the bus samples it as a vector
(:func:`_sample_vector_api`), advances and samples it in one compiled call
(:func:`_advance_read_api`); the engine's servo node advances it only when a command changes it
(:class:`hisrig.drivers.simbus.engine._SimAtBusTime`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, cast

import numpy as np

__all__ = ["SignalSource"]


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
