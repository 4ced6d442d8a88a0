"""Real-time pacing of the simulated bus: simulated time against the wall clock.

A paced bus (``realtime=True`` or a speed factor) runs its simulation up to
:meth:`Pacer.target_ns` whenever it is used; when the host falls behind by more than
``max_lag_ns`` (a JIT compile, a GC pause, a loaded machine) the simulated rig waits for it
instead of flooding the receive queue, and the total slip is kept (``stats["clock_slip_s"]``).
"""

from __future__ import annotations

import math
import time

__all__ = ["Pacer", "speed_factor"]

_NS = 1_000_000_000
_INF = 1 << 62


class Pacer:
    """The wall clock of a paced bus.

    Parameters
    ----------
    speed : float
        Simulated seconds per wall-clock second (> 0).
    max_lag_ns : int or None
        Largest lag of the simulation behind the clock [ns] before the clock slips (None: never).
    """

    __slots__ = ("max_lag_ns", "slip_ns", "speed", "wall0")

    def __init__(self, speed: float, max_lag_ns: int | None) -> None:
        self.speed = speed
        self.max_lag_ns = max_lag_ns
        self.slip_ns = 0
        self.wall0 = time.perf_counter()

    def start(self) -> None:
        """Simulated time 0 is now."""
        self.wall0 = time.perf_counter()

    def wall_of(self, t_ns: int) -> float:
        """The ``time.perf_counter()`` reading at which simulated time ``t_ns`` [ns] is due."""
        if t_ns >= _INF:
            return math.inf
        return self.wall0 + t_ns / (_NS * self.speed)

    def target_ns(self, now_ns: int) -> int:
        """The simulated time [ns] the clock asks for, the simulation being at ``now_ns``; a lag
        beyond ``max_lag_ns`` slips the clock (the simulated rig waits for the host)."""
        target = round((time.perf_counter() - self.wall0) * self.speed * _NS)
        lag = target - now_ns
        if self.max_lag_ns is not None and lag > self.max_lag_ns:
            slip = lag - self.max_lag_ns
            self.wall0 += slip / (self.speed * _NS)
            self.slip_ns += slip
            target -= slip
        return target


def speed_factor(realtime: bool | float) -> float | None:
    """``realtime=`` of the bus as a speed factor: None for virtual time, 1.0 for True.

    Raises
    ------
    ValueError
        Anything but False, True or a finite factor > 0.
    """
    if realtime is False or realtime is None:
        return None
    if realtime is True:
        return 1.0
    if isinstance(realtime, str):
        realtime = float(realtime)
    if not (isinstance(realtime, int | float) and math.isfinite(realtime) and realtime > 0):
        raise ValueError(f"{realtime=}: expected False, True or a speed factor > 0")
    return float(realtime)
