"""Unit conversions used across hisrig: the single ns <-> s conversion, Hz <-> rad/s, bar, gauge."""

from __future__ import annotations

import math

import numpy as np

from hisrig._typing import FloatArray

ATMOSPHERIC_PRESSURE = 101325.0
"""Standard atmosphere [Pa], added to gauge pressures before any gas law."""

BAR = 1.0e5
"""One bar [Pa]."""


def ns_to_s(t_ns: int | np.ndarray) -> float | FloatArray:
    """Integer nanoseconds (MCAP ``log_time``) to float seconds."""
    if isinstance(t_ns, np.ndarray):
        return t_ns.astype(np.float64) * 1e-9
    return int(t_ns) * 1e-9


def s_to_ns(t_s: float) -> int:
    """Float seconds to integer nanoseconds, rounded to the nearest ns."""
    return round(float(t_s) * 1e9)


def hz_to_rad_s(f_hz: float | FloatArray) -> float | FloatArray:
    """Frequency [Hz] to angular frequency [rad/s]."""
    return 2.0 * math.pi * f_hz


def rad_s_to_hz(omega: float | FloatArray) -> float | FloatArray:
    """Angular frequency [rad/s] to frequency [Hz]."""
    return omega / (2.0 * math.pi)


def gauge_to_absolute(p_gauge: float) -> float:
    """Gauge pressure [Pa] to absolute [Pa]."""
    return p_gauge + ATMOSPHERIC_PRESSURE
