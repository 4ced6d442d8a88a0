"""The actuator's limits and setpoint shaping: stroke, velocity and acceleration, one cycle at a time.

:class:`ActuatorLimits` holds the safety limits of the wheel-pad actuator (stroke, rate, the
gentle ramp of the safe state, status and startup timeouts).  :class:`RateLimiter` shapes a
setpoint cycle by cycle so that every output sample keeps the stroke, velocity and acceleration
limits, braking in time for the end stop with the discrete braking distance
(:func:`stopping_distance`, :func:`max_stoppable_velocity`); :func:`limit_trajectory` passes a
whole reference through it.

Pure numpy (no python-can): the commander (:class:`hisrig.drivers.actuators.ActuatorCommander`)
limits every frame it sends with these, and offline planning and analysis use them without a bus.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hisrig.errors import SetpointError
from hisrig.model.params import RigParams

__all__ = [
    "ActuatorLimits",
    "RateLimiter",
    "limit_trajectory",
    "max_stoppable_velocity",
    "stopping_distance",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ActuatorLimits:
    """Safety limits of the wheel-pad actuator.

    Attributes
    ----------
    stroke_m : float
        Largest allowed ``|setpoint|`` [m] (about the actuator's mid-stroke zero).
    max_velocity_m_s : float
        Largest setpoint rate [m/s].
    max_acceleration_m_s2 : float
        Largest setpoint acceleration [m/s²].
    safe_velocity_m_s : float
        Velocity of the ramp to the hold position when going safe [m/s].
    safe_acceleration_m_s2 : float
        Acceleration of that ramp [m/s²].
    status_timeout_s : float
        ``ACT_STATUS`` (10 ms cycle) missing for longer than this is a fault [s].
    startup_timeout_s : float
        Wait at most this long for the first status and for the enabled state [s] (wall clock).
    """

    stroke_m: float = 0.05
    max_velocity_m_s: float = 0.5
    max_acceleration_m_s2: float = 100.0
    safe_velocity_m_s: float = 0.05
    safe_acceleration_m_s2: float = 2.0
    status_timeout_s: float = 0.2
    startup_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        """Check that every limit is a finite number > 0."""
        for name in (
            "stroke_m",
            "max_velocity_m_s",
            "max_acceleration_m_s2",
            "safe_velocity_m_s",
            "safe_acceleration_m_s2",
            "status_timeout_s",
            "startup_timeout_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"ActuatorLimits.{name}={value!r} must be a finite number > 0")

    @classmethod
    def from_rig(cls, rig: RigParams, **overrides: float) -> ActuatorLimits:
        """Limits with the stroke of the rig's servo (``[simulator]`` servo settings) and overrides.

        Other fields take their defaults unless given as keyword arguments.  A ``stroke_m``
        override may narrow the servo's stroke, never widen it (``ValueError``).
        """
        from hisrig.drivers.servo import ServoConfig

        rig_stroke = ServoConfig.from_mapping(rig.simulator).stroke_m
        values: dict[str, float] = {"stroke_m": rig_stroke}
        if overrides.get("stroke_m", rig_stroke) > rig_stroke:
            raise ValueError(
                f"stroke_m={overrides['stroke_m']!r} is beyond the servo's stroke {rig_stroke!r} m: "
                "an override may only narrow it"
            )
        values.update(overrides)
        return cls(**values)

    def check_setpoint(self, setpoint: float, *, what: str = "setpoint") -> float:
        """``setpoint`` as float if ``|setpoint| <= stroke_m``.

        Raises
        ------
        SetpointError
            A non-finite setpoint or one beyond the stroke (names value and limit).
        """
        x = float(setpoint)
        if not math.isfinite(x):
            raise SetpointError(f"{what}={x} [m] is not finite")
        if abs(x) > self.stroke_m:
            raise SetpointError(f"{what}={x:.6g} [m] exceeds the stroke limit stroke_m={self.stroke_m:.6g} [m]")
        return x


def stopping_distance(v: float, a_max: float, dt: float) -> float:
    """Distance covered from a cycle at velocity ``v`` until stopped, braking at ``a_max`` [m].

    The discrete sum the limiter relies on (not the continuous ``v² / 2a``): this cycle moves
    ``|v| dt``, every later cycle ``a_max dt`` slower, until the velocity reaches zero::

        D(v) = dt * sum_{i >= 0} max(0, |v| - i a_max dt)

    Parameters
    ----------
    v : float
        Velocity of the current cycle [m/s] (either sign).
    a_max : float
        Deceleration [m/s²], > 0.
    dt : float
        Cycle time [s], > 0.
    """
    s = abs(float(v))
    if s == 0.0:
        return 0.0
    a_dt = a_max * dt
    n = math.ceil(s / a_dt)  # cycles with a positive velocity
    return dt * (n * s - a_dt * n * (n - 1) / 2.0)


def max_stoppable_velocity(room: float, a_max: float, dt: float, *, cap: float = math.inf) -> float:
    """The largest velocity ``v >= 0`` with ``stopping_distance(v) <= room`` [m/s] (at most ``cap``).

    The exact inverse of the piecewise-linear :func:`stopping_distance`: with ``m`` the largest
    integer such that ``a_max dt² m (m + 1) / 2 <= room``,
    ``v = room / ((m + 1) dt) + a_max dt m / 2``.

    Parameters
    ----------
    room : float
        Distance left before the end stop [m]; ``<= 0`` gives 0.
    a_max : float
        Deceleration [m/s²], > 0.
    dt : float
        Cycle time [s], > 0.
    cap : float, optional
        Return at most this [m/s] (also keeps huge rooms from overflowing).
    """
    if not room > 0.0:
        return 0.0
    if cap < math.inf and room >= stopping_distance(cap, a_max, dt):
        return float(cap)
    if room == math.inf:
        return math.inf
    a_dt2 = a_max * dt * dt
    m = max(0, int(math.sqrt(0.25 + 2.0 * room / a_dt2) - 0.5))
    while m > 0 and a_dt2 * m * (m + 1) / 2.0 > room:  # rounding of the square root
        m -= 1
    while a_dt2 * (m + 1) * (m + 2) / 2.0 <= room:
        m += 1
    return min(room / ((m + 1) * dt) + a_max * dt * m / 2.0, cap)


class RateLimiter:
    """Stroke-, velocity- and acceleration-limited tracking of a setpoint, one sample per cycle.

    Discrete-time definitions (the limits hold for every output sample ``y_k``, exactly up to
    floating-point rounding): the limiter starts at rest at ``y0``, ``y_{-1} = y0``;
    ``v_k = (y_k - y_{k-1}) / dt`` and ``a_k = (v_k - v_{k-1}) / dt`` (``v_{-1} = 0``), and

    * ``|y_k| <= stroke`` (when a stroke is given),
    * ``|v_k| <= v_max``,
    * ``|a_k| <= a_max``.

    Each :meth:`step` moves the output towards the reference with the reference's own rate as
    feed-forward, so a trajectory within the limits is followed exactly (a limited output passes
    through a second limiter unchanged), and brakes exactly in time (discrete braking distance,
    :func:`max_stoppable_velocity`) not to overshoot a step.  Near the end stop the braking
    rule is a hard constraint: the output only moves at a speed from which it can still stop
    before ``±stroke`` at the braking acceleration (``a_max``, or ``a_brake`` when larger)
    computed with the discrete sum :func:`stopping_distance`.  Since every state it reaches can
    stop in time, the end stop never needs a clamp, whatever the reference does: a reference
    beyond the stroke is followed as if it were at the end stop.

    Non-finite references (NaN, ±inf) raise :class:`~hisrig.errors.SetpointError` and leave
    the state unchanged: the caller decides what to hold (the commander never passes one).

    Parameters
    ----------
    v_max : float
        Velocity limit [m/s].
    a_max : float
        Acceleration limit [m/s²].
    dt : float
        Cycle time [s].
    y0 : float
        Initial output [m] (at rest); within the stroke.
    stroke : float, optional
        Travel limit ``|y| <= stroke`` [m].

    Attributes
    ----------
    velocity_limited, acceleration_limited, stroke_limited : int
        Cycles in which the velocity limit, the acceleration limit or the end-stop braking rule
        shaped the output.
    """

    def __init__(self, v_max: float, a_max: float, dt: float, y0: float = 0.0, *, stroke: float | None = None) -> None:
        if stroke is not None and not (math.isfinite(stroke) and stroke > 0):
            raise ValueError(f"{stroke=} must be a finite number > 0 [m]")
        self.stroke = None if stroke is None else float(stroke)
        if not (v_max > 0 and a_max > 0 and dt > 0 and math.isfinite(v_max * a_max * dt)):
            raise ValueError(f"{v_max=}, {a_max=} and {dt=} must be finite numbers > 0")
        self.v_max = float(v_max)
        self.a_max = float(a_max)
        self.dt = float(dt)
        self.a_brake: float | None = None
        self.y = self._check_y0(y0)
        self.v = 0.0
        self._r_prev: float | None = None
        self.velocity_limited = 0
        self.acceleration_limited = 0
        self.stroke_limited = 0
        self._warned = False

    def _check_y0(self, y0: float) -> float:
        y = float(y0)
        if not math.isfinite(y) or (self.stroke is not None and abs(y) > self.stroke):
            raise ValueError(f"{y0=} [m] must be finite and within the stroke {self.stroke}")
        return y

    def reset(self, y0: float) -> None:
        """Restart at rest at ``y0`` [m]."""
        self.y = self._check_y0(y0)
        self.v = 0.0
        self._r_prev = None

    def set_limits(self, v_max: float, a_max: float, *, a_brake: float | None = None) -> None:
        """Change the limits (the state is kept; the next step has no reference feed-forward).

        ``a_brake`` [m/s²]: the deceleration allowed while the output moves faster than the new
        ``v_max`` (down to ``v_max``) and where braking for the end stop needs it (going safe
        from a fast motion must not coast at the gentle acceleration).  Pass the previous
        ``a_max`` when narrowing the limits mid-motion, or the braking rule may not be able to
        stop before the end stop within the new ``a_max``; the output is then clamped there.
        """
        if not (v_max > 0 and a_max > 0 and math.isfinite(v_max * a_max)):
            raise ValueError(f"{v_max=} and {a_max=} must be finite numbers > 0")
        if a_brake is not None and not (a_brake > 0 and math.isfinite(a_brake)):
            raise ValueError(f"{a_brake=} must be a finite number > 0 [m/s²]")
        self.v_max = float(v_max)
        self.a_max = float(a_max)
        self.a_brake = float(a_brake) if a_brake is not None else None
        self._r_prev = None  # a switch of reference is no reference velocity

    def step(self, r: float) -> float:
        """Advance one cycle towards reference ``r`` [m]; returns the new output [m].

        Raises
        ------
        SetpointError
            ``r`` is NaN or infinite (the state is unchanged).
        """
        r = float(r)
        if not math.isfinite(r):
            raise SetpointError(f"reference r={r} [m] is not finite")
        dt, y, v, v_max = self.dt, self.y, self.v, self.v_max
        stroke = self.stroke
        if stroke is not None:
            r = min(max(r, -stroke), stroke)  # beyond the end stop: aim at the end stop
        v_ref = 0.0 if self._r_prev is None else (r - self._r_prev) / dt
        if not math.isfinite(v_ref):  # only without a stroke, for references near 1e308
            raise SetpointError(f"reference r={r} [m] jumps by more than a float can hold")
        a_stop = self.a_max if self.a_brake is None else max(self.a_max, self.a_brake)
        a_dt, stop_dt = self.a_max * dt, a_stop * dt
        # beyond this speed every bound below clips, so larger values need not be computed
        cap = abs(v) + abs(v_ref) + v_max + stop_dt
        # desired velocity: feed-forward plus the fastest approach that still stops on r
        e = r - (y + v_ref * dt)
        v_fb = math.copysign(max_stoppable_velocity(abs(e), self.a_max, dt, cap=cap), e)
        v_des = v_ref + v_fb
        # rounding slack: a reference at the limits (a limited output fed back in) carries
        # rounding errors of its own rate; clamping those would keep them and let them grow
        # (a rate from positions of size ~stroke carries a few ulp(stroke) / dt of rounding)
        tol = 1e-12 * max(1.0, v_max)
        scale = stroke if stroke is not None else max(abs(y), abs(r), 1e-3)
        tol_a = 1e-12 * a_dt + 8.0 * math.ulp(scale) / dt
        # 1. velocity limit (soft: braking from above a lowered v_max overrides it)
        if abs(v_des) > v_max:
            if abs(v_des) > v_max + tol:
                self.velocity_limited += 1
            v_des = math.copysign(v_max, v_des)
        # 2. end stop: only velocities from which the output can still stop before it
        lo_s, hi_s = -math.inf, math.inf
        if stroke is not None:
            hi_s = max_stoppable_velocity(stroke - y, a_stop, dt, cap=cap)
            lo_s = -max_stoppable_velocity(stroke + y, a_stop, dt, cap=cap)
        # 3. acceleration: a_max, harder braking (a_stop) down to v_max or where the end stop needs it
        lo_a, hi_a = v - a_dt, v + a_dt
        if v > v_max:
            lo_a = min(lo_a, max(v - stop_dt, v_max))
        elif v < -v_max:
            hi_a = max(hi_a, min(v + stop_dt, -v_max))
        if hi_s < lo_a:
            lo_a = max(v - stop_dt, hi_s)
        if lo_s > hi_a:
            hi_a = min(v + stop_dt, lo_s)
        if v_des > hi_s + tol_a or v_des < lo_s - tol_a:
            self.stroke_limited += 1
            v_des = min(max(v_des, lo_s), hi_s)
        if v_des > hi_a + tol_a or v_des < lo_a - tol_a:
            self.acceleration_limited += 1
            v_des = min(max(v_des, lo_a), hi_a)
            if v_des > hi_s or v_des < lo_s:
                # rounding, or limits narrowed without a_brake: the end stop wins
                if (v_des > hi_s + 1e-9 * stop_dt or v_des < lo_s - 1e-9 * stop_dt) and not self._warned:
                    self._warned = True
                    log.warning("rate limiter: cannot brake for the end stop within the limits; clamping")
                v_des = min(max(v_des, lo_s), hi_s)
        y_new = y + v_des * dt
        if stroke is not None:
            y_new = min(max(y_new, -stroke), stroke)  # floating-point rounding only
        self.v = v_des
        self.y = y_new
        self._r_prev = r
        return y_new

    @property
    def at_rest(self) -> bool:
        """True when the output has (numerically) stopped."""
        return abs(self.v) < 1e-9

    def snapshot(self) -> tuple[float, float, float | None, int, int, int]:
        """The state, for :meth:`restore` (undo a step whose output could not be sent)."""
        return (self.y, self.v, self._r_prev, self.velocity_limited, self.acceleration_limited, self.stroke_limited)

    def restore(self, state: tuple[float, float, float | None, int, int, int]) -> None:
        """Go back to a :meth:`snapshot`."""
        (self.y, self.v, self._r_prev, self.velocity_limited, self.acceleration_limited, self.stroke_limited) = state


def limit_trajectory(
    reference: npt.ArrayLike,
    dt: float,
    *,
    v_max: float,
    a_max: float,
    y0: float | None = None,
    stroke: float | None = None,
) -> tuple[npt.NDArray[np.float64], int, int]:
    """Pass a whole reference through :class:`RateLimiter` (for planning and tests).

    Parameters
    ----------
    reference : array_like, shape (n,)
        Reference setpoints [m], one per cycle (finite).
    dt : float
        Cycle time [s].
    v_max, a_max : float
        Velocity [m/s] and acceleration [m/s²] limits.
    y0 : float, optional
        Initial output [m]; default ``reference[0]``.
    stroke : float, optional
        Travel limit [m] (see :class:`RateLimiter`).

    Returns
    -------
    y : ndarray, shape (n,)
        Limited setpoints [m].
    velocity_limited, acceleration_limited : int
        Number of cycles in which each limit was active.
    """
    r = np.asarray(reference, dtype=np.float64)
    if r.ndim != 1 or r.size == 0:
        raise ValueError(f"reference must be a non-empty 1-D array, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise SetpointError("reference contains non-finite values")
    start = float(r[0]) if y0 is None else y0
    if stroke is not None and y0 is None:
        start = min(max(start, -stroke), stroke)
    lim = RateLimiter(v_max, a_max, dt, start, stroke=stroke)
    y = np.array([lim.step(float(x)) for x in r])
    return y, lim.velocity_limited, lim.acceleration_limited
