"""The ``[simulator]`` table of a rig file: options of the nonlinear time-domain simulated rig.

The impedance model ignores this table; :class:`~hisrig.sim.RigSimulator` reads it through
:func:`simulator_config`.  Every key is optional, and the defaults leave the *linear* physics of
the rig file unchanged: the quadratic damper valves are calibrated so that their first-harmonic
equivalent linear coefficient at ``valve_reference_flow`` equals the rig file's linear coefficient
(:mod:`hisrig.sim.valves`), and every extra element (seal friction, tyre lift-off, sensor noise)
is either small or only acts beyond the linear range.

Keys (all values [assumed] project defaults; SI units):

=============================  ===========  =======================================================
key                            default      meaning
=============================  ===========  =======================================================
``time_step``                  1e-4         fixed integration step [s] (should divide 1 ms)
``line_segments_per_metre``    4.0          lumped segments per metre of hydraulic line [1/m]
``friction_terms``             8            exponential terms of the frequency-dependent friction of
                                            the ``dissipative`` line model (0 = steady laminar only)
``valve_law``                  "quadratic"  ``"quadratic"`` Δp = K·Q·sqrt(Q²+Q_t²) or ``"linear"``
``valve_reference_flow``       1e-4         flow amplitude Q_ref [m³/s] at which the quadratic law's
                                            describing function equals the rig's coefficient R
                                            (6 L/min: the cylinder-valve flow of a 2 mm left-pad
                                            sine near 8 Hz, or of 20 mm near 1 Hz)
``valve_laminar_flow``         2e-5         transition flow Q_t [m³/s] of the laminar region
``seal_friction``              2.0          Coulomb seal friction per cylinder [N]
``seal_friction_velocity``     1e-3         tanh smoothing velocity of the seal friction [m/s]
``tyre_lift_off``              true         unilateral tyre contact (no tension)
``strut_mass``                 0.5          moving strut mass between top-mount bushing and piston
                                            [kg]; used only when the rig has a bushing
``right_pad_driven``           false        a second servo actuator under the right pad
``actuator_bandwidth``         60.0         position-loop bandwidth [Hz] (proportional gain 2π·f)
``servo_valve_frequency``      150.0        servo-valve natural frequency [Hz]
``servo_valve_damping``        0.7          servo-valve damping ratio [-]
``actuator_max_velocity``      0.25         pad velocity at full servo-valve opening [m/s]
                                            (flow saturation)
``actuator_stroke``            0.05         ± pad stroke [m]; targets are clipped to it
``pad_mass``                   15.0         moving mass between load cell and tyre [kg]
``sensor_rate``                1000.0       nominal sampling rate [Hz] (anti-alias design, noise)
``anti_alias_cutoff``          0.0          2nd-order Butterworth cutoff [Hz] per channel; 0 = off
``noise_displacement``         2e-6         RMS noise of displacement channels [m]
``noise_acceleration``         0.01         RMS noise of accelerometers [m/s²]
``noise_pressure``             500.0        RMS noise of pressure transducers [Pa]
``noise_force``                2.0          RMS noise of the load cell [N]
``noise_temperature``          0.02         RMS noise of the oil thermometer [°C]
``oil_temperature``            25.0         initial oil (and ambient) temperature [°C]
``oil_heat_capacity``          4000.0       heat capacity of the oil and circuit [J/K]
``oil_heat_loss``              4.0          heat loss to ambient [W/K]
``sensor_offsets``             {}           sub-table: constant offset per canonical signal (SI)
=============================  ===========  =======================================================

Errors raise :class:`~hisrig.errors.RigFileError` naming ``simulator.<key>``.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from hisrig.errors import RigFileError
from hisrig.model.params import RigParams

ValveLawName = Literal["quadratic", "linear"]

SENSOR_SIGNALS: tuple[str, ...] = (
    "road_left",
    "road_right",
    "actuator_force",
    "body_disp_left",
    "body_disp_right",
    "body_acc_left",
    "body_acc_right",
    "wheel_disp_left",
    "wheel_disp_right",
    "pressure_left_top",
    "pressure_left_bottom",
    "pressure_right_top",
    "pressure_right_bottom",
    "oil_temperature",
    "actuator_setpoint",
    "actuator_position",
)
"""Names :meth:`RigSimulator.read_sensors` returns (docs/contract.md §2 plus ``actuator_position``)."""


@dataclass(frozen=True, slots=True)
class SimulatorConfig:
    """Validated ``[simulator]`` options (see the module docstring for each key)."""

    time_step: float = 1.0e-4
    line_segments_per_metre: float = 4.0
    friction_terms: int = 8
    valve_law: ValveLawName = "quadratic"
    valve_reference_flow: float = 1.0e-4
    valve_laminar_flow: float = 2.0e-5
    seal_friction: float = 2.0
    seal_friction_velocity: float = 1.0e-3
    tyre_lift_off: bool = True
    strut_mass: float = 0.5
    right_pad_driven: bool = False
    actuator_bandwidth: float = 60.0
    servo_valve_frequency: float = 150.0
    servo_valve_damping: float = 0.7
    actuator_max_velocity: float = 0.25
    actuator_stroke: float = 0.05
    pad_mass: float = 15.0
    sensor_rate: float = 1000.0
    anti_alias_cutoff: float = 0.0
    noise_displacement: float = 2.0e-6
    noise_acceleration: float = 0.01
    noise_pressure: float = 500.0
    noise_force: float = 2.0
    noise_temperature: float = 0.02
    oil_temperature: float = 25.0
    oil_heat_capacity: float = 4000.0
    oil_heat_loss: float = 4.0
    sensor_offsets: Mapping[str, float] = field(default_factory=lambda: types.MappingProxyType({}))

    def with_values(self, **values: Any) -> SimulatorConfig:
        """A validated copy with some options replaced."""
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        data.update(values)
        return simulator_config_from_mapping(data)


_POSITIVE = {
    "time_step",
    "line_segments_per_metre",
    "valve_reference_flow",
    "valve_laminar_flow",
    "seal_friction_velocity",
    "strut_mass",
    "actuator_bandwidth",
    "servo_valve_frequency",
    "servo_valve_damping",
    "actuator_max_velocity",
    "actuator_stroke",
    "pad_mass",
    "sensor_rate",
    "oil_heat_capacity",
}
_NON_NEGATIVE = {
    "seal_friction",
    "anti_alias_cutoff",
    "noise_displacement",
    "noise_acceleration",
    "noise_pressure",
    "noise_force",
    "noise_temperature",
    "oil_heat_loss",
}


def simulator_config_from_mapping(data: Mapping[str, Any]) -> SimulatorConfig:
    """Validate a ``[simulator]`` mapping.

    Parameters
    ----------
    data : Mapping
        The table's keys and values (unknown keys are errors).

    Returns
    -------
    SimulatorConfig

    Raises
    ------
    RigFileError
        Naming ``simulator.<key>`` and the reason.
    """
    fields = {f.name: f for f in dataclasses.fields(SimulatorConfig)}
    defaults = SimulatorConfig()
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        name = f"simulator.{key}"
        if key not in fields:
            raise RigFileError(f"{name}: unknown key (known: {', '.join(fields)})")
        default = getattr(defaults, key)
        if key == "sensor_offsets":
            if not isinstance(value, Mapping):
                raise RigFileError(f"{name}: expected a table of signal = offset, got {value!r}")
            offsets: dict[str, float] = {}
            for sig, off in value.items():
                if sig not in SENSOR_SIGNALS:
                    raise RigFileError(f"{name}.{sig}: not a sensor signal (known: {', '.join(SENSOR_SIGNALS)})")
                if isinstance(off, bool) or not isinstance(off, int | float) or not math.isfinite(off):
                    raise RigFileError(f"{name}.{sig}: expected a finite number, got {off!r}")
                offsets[sig] = float(off)
            kwargs[key] = types.MappingProxyType(offsets)
            continue
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise RigFileError(f"{name}: expected true or false, got {value!r}")
            kwargs[key] = value
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
                raise RigFileError(f"{name}: expected an integer, got {value!r}")
            if not 0 <= int(value) <= 12:
                raise RigFileError(f"{name}: must lie in [0, 12], got {value!r}")
            kwargs[key] = int(value)
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise RigFileError(f"{name}: expected a number, got {value!r}")
            v = float(value)
            if not math.isfinite(v):
                raise RigFileError(f"{name}: must be finite, got {value!r}")
            if key in _POSITIVE and not v > 0:
                raise RigFileError(f"{name}: must be > 0, got {value!r}")
            if key in _NON_NEGATIVE and not v >= 0:
                raise RigFileError(f"{name}: must be >= 0, got {value!r}")
            kwargs[key] = v
        else:  # the valve law
            choices = ("quadratic", "linear")
            if value not in choices:
                raise RigFileError(f"{name}: {value!r} is not one of 'quadratic', 'linear'")
            kwargs[key] = value
    cfg = SimulatorConfig(**kwargs)
    if cfg.time_step > 1.0e-3:
        raise RigFileError(f"simulator.time_step: must be <= 1e-3 s, got {cfg.time_step!r}")
    if cfg.valve_laminar_flow >= cfg.valve_reference_flow:
        raise RigFileError(
            f"simulator.valve_laminar_flow: must be below valve_reference_flow "
            f"({cfg.valve_reference_flow!r}), got {cfg.valve_laminar_flow!r}"
        )
    if cfg.anti_alias_cutoff > 0 and cfg.anti_alias_cutoff * 4.0 * cfg.time_step > 1.0:
        raise RigFileError(
            f"simulator.anti_alias_cutoff: {cfg.anti_alias_cutoff!r} Hz is too high for time_step {cfg.time_step!r} s"
        )
    return cfg


def simulator_config(rig: RigParams) -> SimulatorConfig:
    """The validated ``[simulator]`` table of ``rig`` (defaults for missing keys)."""
    return simulator_config_from_mapping(rig.simulator)
