"""Live and simulated CAN buses of the rig (needs the ``[rig]`` extra: python-can, cantools).

Submodules are imported on demand so that ``import hisrig.drivers`` stays light:

* :mod:`hisrig.drivers.simbus` -- :class:`~hisrig.drivers.simbus.SimulatedRigBus`, the simulated
  rig as a ``can.BusABC`` (python-can interface ``hisrig_sim``);
* :mod:`hisrig.drivers.servo` -- the simulated servo controller node;
* :mod:`hisrig.drivers.bus_timing` -- ISO 11898 frame bit lengths and wire times;
* :mod:`hisrig.drivers.socketcand` -- a socketcand server for the simulated rig on loopback;
* :mod:`hisrig.drivers.codec`, ``sensors``, ``actuators``, ``session`` -- DBC codec and drivers.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SimulatedRigBus"]


def __getattr__(name: str) -> Any:
    if name == "SimulatedRigBus":
        from hisrig.drivers.simbus import SimulatedRigBus

        return SimulatedRigBus
    raise AttributeError(f"module 'hisrig.drivers' has no attribute {name!r}")
