"""Simulated rig: a nonlinear time-domain model of the half-car HIS rig (numpy/scipy/numba only).

- :class:`RigSimulator` — the simulated rig (interfaces.md), used by the simulated CAN bus;
- :mod:`hisrig.sim.valves` — the nonlinear valve law, its describing function and the
  harmonic-balance :func:`equivalent_linear_rig`;
- :mod:`hisrig.sim.config` — the ``[simulator]`` table of a rig file;
- :mod:`hisrig.sim.compare` — step-response comparison with the impedance model (thesis ch. 6).
"""

from __future__ import annotations

from hisrig.sim.config import SENSOR_SIGNALS, SimulatorConfig, simulator_config
from hisrig.sim.simulator import FaultEvent, RigSimulator
from hisrig.sim.valves import (
    EquivalentLinearRig,
    RandomExcitation,
    SineExcitation,
    ValveLaw,
    equivalent_linear_rig,
    valve_laws,
)

__all__ = [
    "SENSOR_SIGNALS",
    "EquivalentLinearRig",
    "FaultEvent",
    "RandomExcitation",
    "RigSimulator",
    "SimulatorConfig",
    "SineExcitation",
    "ValveLaw",
    "equivalent_linear_rig",
    "simulator_config",
    "valve_laws",
]
