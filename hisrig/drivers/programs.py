"""Test programs on the rig: checked against the actuator limits and played through the commander.

The programs themselves (setpoint trajectories and their steps) are pure numpy and live in
:mod:`hisrig.drivers.trajectories`; their names are importable from here too.

:func:`check_program` verifies stroke, velocity and acceleration up front;
:func:`run_program` plays a program through an :class:`~hisrig.drivers.actuators.ActuatorCommander`
and fires the steps at their (bus) times.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hisrig.drivers.actuators import ActuatorCommander
from hisrig.drivers.limits import ActuatorLimits
from hisrig.drivers.trajectories import (
    DEFAULT_DT,
    PROGRAM_KINDS,
    FreeDecayMethod,
    Program,
    ProgramKind,
    ProgramStep,
    cosine_envelope,
    free_decay_program,
    idle_program,
    make_program,
    multisine_lines,
    multisine_program,
    random_program,
    rebuild_program,
    sine_program,
    stepped_sine_program,
    sweep_program,
)
from hisrig.errors import DriverTimeoutError, SetpointError

__all__ = [
    "DEFAULT_DT",
    "PROGRAM_KINDS",
    "FreeDecayMethod",
    "Program",
    "ProgramKind",
    "ProgramStep",
    "check_program",
    "check_program_scaled",
    "cosine_envelope",
    "free_decay_program",
    "idle_program",
    "make_program",
    "multisine_lines",
    "multisine_program",
    "random_program",
    "rebuild_program",
    "run_program",
    "sine_program",
    "stepped_sine_program",
    "sweep_program",
]


# ----------------------------------------------------------------------------- checking and running


def check_program(program: Program, limits: ActuatorLimits, *, tolerance: float = 1e-9) -> None:
    """Check a program's setpoints against the stroke, velocity and acceleration limits.

    Velocity and acceleration are finite differences of the samples (as the rate limiter of the
    commander sees them).

    Raises
    ------
    SetpointError
        Naming the quantity, the worst value, its time and the limit.
    """
    x = program.setpoints
    dt = program.dt
    if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)):
        raise SetpointError(f"program {program.kind!r}: setpoints must be a non-empty finite 1-D array")
    i = int(np.argmax(np.abs(x)))
    if abs(x[i]) > limits.stroke_m * (1 + tolerance):
        raise SetpointError(
            f"program {program.kind!r}: setpoint={x[i]:.6g} [m] at t={i * dt:.3f} s exceeds the "
            f"stroke limit stroke_m={limits.stroke_m:.6g} [m]"
        )
    if x.size > 1:
        v = np.diff(x) / dt
        i = int(np.argmax(np.abs(v)))
        if abs(v[i]) > limits.max_velocity_m_s * (1 + tolerance):
            raise SetpointError(
                f"program {program.kind!r}: velocity={v[i]:.6g} [m/s] at t={i * dt:.3f} s exceeds "
                f"max_velocity_m_s={limits.max_velocity_m_s:.6g} [m/s]"
            )
        # the first sample starts from rest at the hold position
        v0 = np.concatenate([[0.0], v])
        a = np.diff(v0) / dt
        i = int(np.argmax(np.abs(a)))
        if abs(a[i]) > limits.max_acceleration_m_s2 * (1 + tolerance):
            raise SetpointError(
                f"program {program.kind!r}: acceleration={a[i]:.6g} [m/s^2] at t={i * dt:.3f} s "
                "exceeds "
                f"max_acceleration_m_s2={limits.max_acceleration_m_s2:.6g} [m/s^2]"
            )



def check_program_scaled(program: Program, limits: ActuatorLimits, amplitude: float, name: str = "RMS") -> None:
    """:func:`check_program`, naming in a violation the largest ``amplitude`` within the limits.

    For a program linear in its amplitude (a multisine scaled to an RMS, a random program to a
    peak): the setpoints, velocities and accelerations scale with it, so the largest admissible
    amplitude is ``amplitude`` times the smallest ratio of limit to worst value.

    Raises
    ------
    SetpointError
        As :func:`check_program`, with the largest admissible ``name`` [m] appended.
    """
    try:
        check_program(program, limits)
    except SetpointError as err:
        x = program.setpoints - float(program.parameters.get("offset_m", 0.0))
        v = np.diff(x) / program.dt
        a = np.diff(np.concatenate([[0.0], v])) / program.dt
        room = min(limits.stroke_m / max(float(np.max(np.abs(x))), 1e-300),
                   limits.max_velocity_m_s / max(float(np.max(np.abs(v))), 1e-300),
                   limits.max_acceleration_m_s2 / max(float(np.max(np.abs(a))), 1e-300))
        raise SetpointError(f"{err}; the largest {name} within the limits for this band is "
                            f"{amplitude * room:.4g} m") from None


def run_program(
    program: Program,
    commander: ActuatorCommander,
    *,
    bus: Any = None,
    on_step: Callable[[ProgramStep, float], None] | None = None,
    progress: Callable[[float, float], None] | None = None,
    timeout: float | None = None,
) -> None:
    """Play ``program`` through a running commander and wait for its end.

    Parameters
    ----------
    program : Program
    commander : ActuatorCommander
        Started (enabled) commander; its cycle should equal ``program.dt``.
    bus : object, optional
        The bus whose methods the steps' actions call (``apply_body_force``, ``release_from``);
        default ``commander.bus``.
    on_step : callable, optional
        ``on_step(step, bus_time)`` at each step (e.g. to write ``/events``), called from the
        heartbeat after the step's action.
    progress : callable, optional
        ``progress(elapsed_s, duration_s)`` about ten times a second while waiting.
    timeout : float, optional
        Wall-clock limit [s] for the wait.

    Raises
    ------
    SetpointError
        The program violates the commander's limits (nothing is played).
    ValueError
        A step needs a bus method the bus lacks (e.g. a pulse on real hardware).
    ActuatorFault
        The actuator faulted while playing.
    DriverTimeoutError
        The program did not end within ``timeout``.
    """
    check_program(program, commander.limits)
    target = commander.bus if bus is None else bus
    for step in program.steps:
        if step.action is not None and not callable(getattr(target, step.action, None)):
            raise ValueError(
                f"program {program.kind!r} step {step.name!r} needs bus.{step.action}(), which "
                f"{type(target).__name__} does not have (use the simulated rig, or method='step')"
            )

    def _cue(step: ProgramStep) -> Callable[[float], None]:
        def fire(t_bus: float) -> None:
            if step.action is not None:
                getattr(target, step.action)(**dict(step.action_kwargs))
            if on_step is not None:
                on_step(step, t_bus)

        return fire

    cues = [(s.t_s, _cue(s)) for s in program.steps]
    commander.play(program.setpoints, dt=program.dt, cues=cues)
    deadline = None if timeout is None else time.perf_counter() + timeout
    while not commander.wait(timeout=0.1):
        if progress is not None:
            progress(commander.play_elapsed_s, program.duration_s)
        if deadline is not None and time.perf_counter() > deadline:
            raise DriverTimeoutError(f"program {program.kind!r} did not finish within {timeout=} s")
    if progress is not None:
        progress(program.duration_s, program.duration_s)
