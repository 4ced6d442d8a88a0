"""Simulated rig: a nonlinear time-domain model of the half-car HIS rig (numpy/scipy/numba only).

- :class:`RigSimulator` — the simulated rig, used by the simulated CAN bus;
- :mod:`hisrig.sim.valves` — the nonlinear valve law, its describing function and the
  harmonic-balance :func:`equivalent_linear_rig`;
- :mod:`hisrig.sim.config` — the ``[simulator]`` table of a rig file;
- :mod:`hisrig.sim.compare` — step-response comparison with the impedance model (thesis ch. 6,
  ``hisrig sim compare``); :mod:`hisrig.sim.experiments` — simulated sine dwells and pad steps
  (``hisrig sim frf``); :mod:`hisrig.sim.truth` — what the identification of a simulated test
  should find.

Fidelity (tests/sim): with linear valves the simulation reproduces the impedance model within
0.3 % / 0.1° over 0.5-20 Hz; with the quadratic valves the per-valve harmonic balance of
:func:`equivalent_linear_rig` describes 2 mm and 20 mm sine dwells within about 3 % / 2°.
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
