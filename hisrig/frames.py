"""Decoded CAN frames of the rig: frozen, slotted records with no I/O.

:class:`SensorFrame` is one decoded sensor frame (the ``RIG_*`` messages of the rig's DBC),
:class:`ActuatorCommand` the servo-valve command hisrig sends (``ACT_CMD``) and
:class:`ActuatorStatus` the servo controller's status (``ACT_STATUS``).  Values are SI with the
canonical signal names of docs/contract.md §2.  The conversion from and to CAN frames lives in
:class:`hisrig.drivers.codec.FrameCodec`; these records know nothing about buses or files.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = [
    "ACTUATOR_FAULT_NAMES",
    "ActuatorCommand",
    "ActuatorState",
    "ActuatorStatus",
    "Frame",
    "SensorFrame",
]


class ActuatorState(enum.IntEnum):
    """``ACT_STATUS.actuator_state`` of the servo controller."""

    DISABLED = 0
    ENABLED = 1
    HOLDING = 2
    FAULT = 3


ACTUATOR_FAULT_NAMES: Mapping[int, str] = {
    0: "none",
    1: "watchdog",
    2: "setpoint_out_of_range",
    3: "following_error",
    4: "estop",
    5: "bus_off",
}
"""``ACT_STATUS.actuator_fault`` codes (the DBC's value table)."""


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """One decoded sensor frame.

    Attributes
    ----------
    timestamp : float
        Frame timestamp [s] in the bus's clock (epoch for real adapters, simulated time for
        the simulated rig).
    arbitration_id : int
        CAN identifier.
    name : str
        DBC message name, e.g. ``"RIG_ROAD"``.
    signals : Mapping[str, float]
        Canonical signal name -> SI value (the alive counter excluded).
    alive_counter : int or None
        The frame's 8-bit alive counter, None when the message has none.
    """

    timestamp: float
    arbitration_id: int
    name: str
    signals: Mapping[str, float]
    alive_counter: int | None = None


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """One ``ACT_CMD`` frame: the wheel-pad position setpoint sent by hisrig.

    Attributes
    ----------
    timestamp : float
        Send time [s] in the bus's clock.
    setpoint : float
        Commanded wheel-pad displacement ``actuator_setpoint`` [m].
    enable : bool
        True: follow the setpoint; False: hydraulic hold, then off.
    alive_counter : int
        8-bit alive counter (0..255), incremented per frame.
    """

    timestamp: float
    setpoint: float
    enable: bool
    alive_counter: int = 0


@dataclass(frozen=True, slots=True)
class ActuatorStatus:
    """One ``ACT_STATUS`` frame of the servo controller.

    Attributes
    ----------
    timestamp : float
        Frame timestamp [s] in the bus's clock.
    state : ActuatorState
        Disabled, enabled, holding or fault.
    fault : int
        Fault code (0 = none), see :data:`ACTUATOR_FAULT_NAMES`.
    position : float
        Servo position feedback ``actuator_position`` [m].
    command_age : float
        Time since the last valid command frame ``actuator_command_age`` [s].
    alive_counter : int
        8-bit alive counter.
    """

    timestamp: float
    state: ActuatorState
    fault: int
    position: float
    command_age: float
    alive_counter: int = 0

    @property
    def fault_name(self) -> str:
        """Name of the fault code (``"code N"`` for a code outside the DBC's table)."""
        return ACTUATOR_FAULT_NAMES.get(self.fault, f"code {self.fault}")

    @property
    def faulted(self) -> bool:
        """True when the controller reports the fault state or a non-zero fault code."""
        return self.state == ActuatorState.FAULT or self.fault != 0


Frame = SensorFrame | ActuatorCommand | ActuatorStatus
"""Any decoded frame."""
