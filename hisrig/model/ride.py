"""Ride evaluation: ISO 8608 road input, ISO 2631-1 weighting and RMS indices (docs/impedance-model.md §5.2-§5.4).

The left and right tracks share the ISO 8608 displacement PSD; their cross-spectrum is
``S_in(f) = S_g(f) [[1, gamma(f)], [gamma(f), 1]]`` with a real coherence ``gamma`` (0 =
uncorrelated tracks, 1 = identical tracks, no roll input).  Output PSDs follow from
``S_out = H S_in H^H`` and the RMS from integrating over the band.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hisrig._typing import ComplexArray, FloatArray
from hisrig.model.params import RigParams
from hisrig.model.response import frequency_response
from hisrig.model.system import HalfCarModel

RoadClass = Literal["A", "B", "C", "D", "E", "F", "G", "H"]
ROAD_CLASS_GD0: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}
"""ISO 8608 geometric-mean displacement PSD ``G_d(n0)`` at ``n0 = 0.1`` cycle/m [m^3]."""

Weighting = Literal["Wk", "Wd", "We", "none"]
_WEIGHTINGS: dict[str, tuple[float, float, float, float | None, float | None, float | None, float | None]] = {
    # f3, f4, Q4, f5, Q5, f6, Q6  (ISO 2631-1:1997 Annex A)
    "Wk": (12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91),
    "Wd": (2.0, 2.0, 0.63, None, None, None, None),
    "We": (1.0, 1.0, 0.63, None, None, None, None),
}

RIDE_INDICES = (
    "bounce_acc_weighted",
    "roll_acc_weighted",
    "susp_defl_left",
    "susp_defl_right",
    "tyre_force_left",
    "tyre_force_right",
)


def road_psd(f_hz: FloatArray, road_class: str = "C", speed: float = 20.0, waviness: float = 2.0) -> FloatArray:
    """Temporal ISO 8608 road displacement PSD ``S_g(f) = G_d(f/v) / v`` [m^2/Hz].

    Parameters
    ----------
    f_hz : array
        Frequency [Hz].
    road_class : str
        ISO 8608 class ``A``..``H`` (geometric mean of the class).
    speed : float
        Vehicle speed [m/s].
    waviness : float
        Exponent ``w`` of ``G_d(n) = G_d(n0) (n/n0)^-w`` [-].
    """
    if road_class not in ROAD_CLASS_GD0:
        raise ValueError(f"{road_class=} is not one of {', '.join(ROAD_CLASS_GD0)}")
    if speed <= 0:
        raise ValueError(f"{speed=} must be > 0 [m/s]")
    n = np.asarray(f_hz, dtype=float) / speed
    return ROAD_CLASS_GD0[road_class] * (n / 0.1) ** (-waviness) / speed


def iso2631_weighting(f_hz: FloatArray, kind: Weighting = "Wk") -> ComplexArray:
    """ISO 2631-1 frequency weighting ``W(j 2 pi f)`` (band limiting x a-v transition x step).

    The upward step carries no extra gain factor (its gain is ``(f5/f6)^2`` below ``f5``).
    ``"none"`` returns 1.
    """
    f = np.asarray(f_hz, dtype=float)
    if kind == "none":
        return np.ones(f.shape, dtype=complex)
    if kind not in _WEIGHTINGS:
        raise ValueError(f"weighting {kind=} is not one of Wk, Wd, We, none")
    f3, f4, q4, f5, q5, f6, q6 = _WEIGHTINGS[kind]
    s = 2j * math.pi * f
    w1, w2 = 2 * math.pi * 0.4, 2 * math.pi * 100.0
    q12 = 1.0 / math.sqrt(2.0)
    hp = s**2 / (s**2 + w1 * s / q12 + w1**2)
    lp = w2**2 / (s**2 + w2 * s / q12 + w2**2)
    w3, w4 = 2 * math.pi * f3, 2 * math.pi * f4
    trans = (1 + s / w3) / (1 + s / (q4 * w4) + (s / w4) ** 2)
    w = hp * lp * trans
    if f5 is not None and f6 is not None and q5 is not None and q6 is not None:
        w5, w6 = 2 * math.pi * f5, 2 * math.pi * f6
        w = w * (s**2 + w5 * s / q5 + w5**2) / (s**2 + w6 * s / q6 + w6**2)
    return w


@dataclass(frozen=True, slots=True)
class RideResult:
    """RMS ride indices and the output PSDs they come from.

    Attributes
    ----------
    indices : dict
        RMS values: ``bounce_acc_weighted`` [m/s^2], ``roll_acc_weighted`` [rad/s^2],
        ``susp_defl_left/right`` [m], ``tyre_force_left/right`` [N], and the unweighted
        ``bounce_acc``/``roll_acc``.
    f_hz : array
        Frequency grid [Hz].
    psd : dict
        Output PSDs on ``f_hz`` (weighted for the weighted indices) [unit^2/Hz].
    settings : dict
        Road class, speed, coherence, band, weightings.
    """

    indices: dict[str, float]
    f_hz: FloatArray
    psd: dict[str, FloatArray]
    settings: dict[str, object]


def ride_indices(
    rig: RigParams | HalfCarModel,
    *,
    road_class: str = "C",
    speed: float = 20.0,
    coherence: float | Callable[[FloatArray], FloatArray] = 0.0,
    f_min_hz: float = 0.5,
    f_max_hz: float = 20.0,
    n: int = 800,
    bounce_weighting: Weighting = "Wk",
    roll_weighting: Weighting = "We",
) -> RideResult:
    """RMS performance indices of the contract (``model ride``) for an ISO 8608 road.

    Parameters
    ----------
    rig : RigParams or HalfCarModel
    road_class, speed : str, float
        ISO 8608 class and speed [m/s].
    coherence : float or callable
        Real coherence ``gamma(f)`` between left and right tracks (0..1).
    f_min_hz, f_max_hz, n : float, float, int
        Integration band [Hz] and number of log-spaced points.
    bounce_weighting, roll_weighting : str
        ISO 2631-1 weightings for the bounce and roll accelerations.
    """
    if not 0 < f_min_hz < f_max_hz:
        raise ValueError(f"need 0 < {f_min_hz=} < {f_max_hz=}")
    f = np.geomspace(f_min_hz, f_max_hz, n)
    gamma = np.asarray(coherence(f) if callable(coherence) else np.full(f.shape, float(coherence)), dtype=float)
    if np.any((gamma < 0) | (gamma > 1)):
        raise ValueError("coherence must lie in [0, 1]")
    outs = ("bounce_acc", "roll_acc", "susp_defl_left", "susp_defl_right", "tyre_force_left", "tyre_force_right")
    fr = frequency_response(rig, f, outputs=outs)
    sg = road_psd(f, road_class, speed)
    psd: dict[str, FloatArray] = {}
    for name in outs:
        h1, h2 = fr.get(name, "road_left"), fr.get(name, "road_right")
        psd[name] = sg * (np.abs(h1) ** 2 + np.abs(h2) ** 2 + 2 * gamma * np.real(h1 * np.conj(h2)))
    psd["bounce_acc_weighted"] = psd["bounce_acc"] * np.abs(iso2631_weighting(f, bounce_weighting)) ** 2
    psd["roll_acc_weighted"] = psd["roll_acc"] * np.abs(iso2631_weighting(f, roll_weighting)) ** 2
    indices = {k: float(math.sqrt(max(0.0, float(np.trapezoid(v, f))))) for k, v in psd.items()}
    ordered = {k: indices[k] for k in RIDE_INDICES} | {k: indices[k] for k in ("bounce_acc", "roll_acc")}
    settings: dict[str, object] = {
        "road_class": road_class,
        "speed_m_s": speed,
        "coherence": coherence if not callable(coherence) else "callable",
        "f_min_hz": f_min_hz,
        "f_max_hz": f_max_hz,
        "bounce_weighting": bounce_weighting,
        "roll_weighting": roll_weighting,
    }
    return RideResult(ordered, f, psd, settings)


def sensitivity_sweep(
    rig: RigParams,
    key: str,
    values: Iterable[float],
    *,
    evaluate: Callable[[RigParams], Mapping[str, float]] | None = None,
) -> list[tuple[float, dict[str, float]]]:
    """Ride indices (or any ``evaluate(rig)``) over values of one dotted rig key (thesis ch. 5, 8).

    Parameters
    ----------
    rig : RigParams
        The base rig.
    key : str
        Dotted rig-file key, e.g. ``"hydraulics.valves.cylinder"``.
    values : iterable of float
        Values of ``key`` [its SI unit].
    evaluate : callable, optional
        ``evaluate(rig) -> {name: value}``; default the RMS indices of :func:`ride_indices`.

    Returns
    -------
    list of (float, dict)
        Each value with what ``evaluate`` gave for it.
    """
    ev = evaluate or (lambda r: ride_indices(r).indices)
    return [(float(v), dict(ev(rig.with_values({key: v})))) for v in values]


def parse_sweep(text: str) -> tuple[str, Sequence[float]]:
    """Parse ``KEY=START:STOP:N`` (log-spaced if ``log:`` prefixes START) or ``KEY=v1,v2,...``."""
    key, sep, spec = text.partition("=")
    if not sep or not key:
        raise ValueError(f"--sweep {text!r}: expected KEY=START:STOP:N or KEY=V1,V2,...")
    try:
        if ":" in spec:
            parts = spec.split(":")
            log = parts[0] == "log"
            if log:
                parts = parts[1:]
            start, stop, num = float(parts[0]), float(parts[1]), int(parts[2])
            values = np.geomspace(start, stop, num) if log else np.linspace(start, stop, num)
            return key.strip(), [float(v) for v in values]
        return key.strip(), [float(v) for v in spec.split(",")]
    except (ValueError, IndexError) as err:
        raise ValueError(f"--sweep {text!r}: {err}") from err
