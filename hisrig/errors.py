"""hisrig exceptions and warnings.

The tree::

    HisrigError
     +-- RigFileError              (also ValueError)   bad rig file, key or --set override
     +-- ModelError                                    the impedance model cannot be evaluated
     +-- DriverError                                   live bus, simulator, actuator
     |    +-- DriverInitializationError
     |    +-- DriverTimeoutError     (also TimeoutError)
     |    +-- FrameDecodeError       (also ValueError)  unknown id, wrong DLC, DBC mismatch
     |    +-- ActuatorFault                             the actuator reported a fault or a limit tripped
     |    +-- SetpointError          (also ValueError)  a setpoint beyond the stroke / rate limits
     +-- RecordingError
     |    +-- RecordingFormatError   (also ValueError)  corrupt, truncated or foreign file
     +-- IdentificationError
          +-- InsufficientDataError  (also ValueError)  a record too short or too noisy to identify
          +-- FitDidNotConvergeError (also RuntimeError)

    HisrigWarning (UserWarning)   numerical caveats the user can act on

Invalid arguments to functions raise plain ``ValueError`` / ``TypeError`` with a message
that names the argument.  Errors from python-can, mcap and cantools are re-raised as
subclasses of :class:`HisrigError` with ``raise ... from err``.
"""

from __future__ import annotations


class HisrigError(Exception):
    """Root of every error hisrig raises on purpose."""


class RigFileError(HisrigError, ValueError):
    """A rig description is invalid: the message names the dotted key and the reason."""


class ModelError(HisrigError):
    """The impedance model cannot be evaluated for this rig or frequency."""


class DriverError(HisrigError):
    """A problem with a CAN bus, the simulated rig or the actuator driver."""


class DriverInitializationError(DriverError):
    """A bus or driver could not be opened."""


class DriverTimeoutError(DriverError, TimeoutError):
    """A bus operation or an expected frame timed out."""


class FrameDecodeError(DriverError, ValueError):
    """A frame does not match the CAN database (unknown id, wrong DLC, bad payload)."""


class ActuatorFault(DriverError):
    """The actuator reported a fault, or a safety limit of the commander tripped."""


class SetpointError(DriverError, ValueError):
    """A commanded setpoint lies outside the actuator's stroke or rate limits."""


class RecordingError(HisrigError):
    """A recording cannot be written or read."""


class RecordingFormatError(RecordingError, ValueError):
    """A recording is corrupt, truncated beyond repair, or not a hisrig/python-can log."""


class IdentificationError(HisrigError):
    """An identification method cannot produce a result."""


class InsufficientDataError(IdentificationError, ValueError):
    """The record is too short, too noisy or too clipped to identify what was asked."""


class FitDidNotConvergeError(IdentificationError, RuntimeError):
    """A nonlinear fit did not converge."""


class HisrigWarning(UserWarning):
    """A numerical caveat the user can act on (short record, low coherence, bottomed accumulator...)."""
