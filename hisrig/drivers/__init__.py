"""Live and simulated CAN buses of the rig (needs the ``[rig]`` extra: python-can, cantools).

The objects a script uses (listed in ``__all__``, imported on first use so that
``import hisrig.drivers`` stays light):

* :class:`SensorStream` -- decoded sensor frames of any python-can bus, with drop and gap
  statistics;
* :class:`ActuatorCommander` with :class:`ActuatorLimits` -- the servo-valve setpoint heartbeat,
  limits and safe state;
* :class:`RecordingSession` -- a bus recorded to MCAP, optionally driving the actuator through a
  test program (:func:`sine_program`, :func:`random_program`, ... or :func:`make_program`);
* :class:`FrameCodec` -- CAN frames <-> decoded records through the rig's DBC;
* :class:`SimulatedRigBus` -- the simulated rig as a ``can.BusABC`` (python-can interface
  ``hisrig_sim``); :class:`RecordedBus` -- a recording replayed as a bus (``hisrig_replay``);
* :class:`TriggerConfig` -- triggered recording (pre/post-trigger windows) for a session;
* :class:`SocketcandServer` -- the simulated rig as a socketcand server on loopback.

Further modules: :mod:`hisrig.drivers.limits` (the actuator's limits and rate limiter, no
python-can), :mod:`hisrig.drivers.trajectories` (the test programs as setpoints, no python-can),
:mod:`hisrig.drivers.servo` (the simulated servo controller node) and
:mod:`hisrig.drivers.bus_timing` (ISO 11898 frame bit lengths and wire times).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hisrig.drivers.actuators import ActuatorCommander
    from hisrig.drivers.codec import FrameCodec
    from hisrig.drivers.limits import ActuatorLimits
    from hisrig.drivers.programs import (
        Program,
        free_decay_program,
        idle_program,
        make_program,
        random_program,
        sine_program,
        stepped_sine_program,
        sweep_program,
    )
    from hisrig.drivers.recorded import RecordedBus, replay_to_bus
    from hisrig.drivers.sensors import SensorStream
    from hisrig.drivers.session import RecordingSession, SessionSummary, terminate_on_sigterm
    from hisrig.drivers.simbus import SimulatedRigBus
    from hisrig.drivers.socketcand import SocketcandServer
    from hisrig.drivers.trigger import TriggerConfig

_LAZY = {
    "ActuatorCommander": "hisrig.drivers.actuators",
    "ActuatorLimits": "hisrig.drivers.limits",
    "FrameCodec": "hisrig.drivers.codec",
    "Program": "hisrig.drivers.programs",
    "free_decay_program": "hisrig.drivers.programs",
    "idle_program": "hisrig.drivers.programs",
    "make_program": "hisrig.drivers.programs",
    "random_program": "hisrig.drivers.programs",
    "sine_program": "hisrig.drivers.programs",
    "stepped_sine_program": "hisrig.drivers.programs",
    "sweep_program": "hisrig.drivers.programs",
    "RecordedBus": "hisrig.drivers.recorded",
    "replay_to_bus": "hisrig.drivers.recorded",
    "SensorStream": "hisrig.drivers.sensors",
    "RecordingSession": "hisrig.drivers.session",
    "SessionSummary": "hisrig.drivers.session",
    "terminate_on_sigterm": "hisrig.drivers.session",
    "SimulatedRigBus": "hisrig.drivers.simbus",
    "SocketcandServer": "hisrig.drivers.socketcand",
    "TriggerConfig": "hisrig.drivers.trigger",
}

__all__ = [
    "ActuatorCommander",
    "ActuatorLimits",
    "FrameCodec",
    "Program",
    "RecordedBus",
    "RecordingSession",
    "SensorStream",
    "SessionSummary",
    "SimulatedRigBus",
    "SocketcandServer",
    "TriggerConfig",
    "free_decay_program",
    "idle_program",
    "make_program",
    "random_program",
    "replay_to_bus",
    "sine_program",
    "stepped_sine_program",
    "sweep_program",
    "terminate_on_sigterm",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hisrig.drivers' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
