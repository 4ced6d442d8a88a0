"""Test programs as pure setpoint trajectories of the wheel-pad actuator, with their steps marked.

The trajectories are pure functions (numpy) of the options, one sample per command cycle, so
they can be checked and tested without a bus.  Each starts and ends at the hold position (0 m
by default): ``settle_s`` of rest, the excitation with cosine ramps in and out of ``ramp_s``,
then ``settle_s`` of rest again.  The steps (settle, excitation start, ramp out, each dwell of a
stepped sine, ...) are :class:`ProgramStep` records that become ``/events`` of the recording.

Programs
    ``idle``          hold position for ``duration_s``.
    ``sine``          one sine dwell at ``frequency_hz``.
    ``stepped-sine``  dwells at ``n_steps`` log-spaced frequencies, ``f_start_hz``..``f_end_hz``.
    ``sweep``         a linear or logarithmic chirp from ``f_start_hz`` to ``f_end_hz``.
    ``random``        band-limited (``f_start_hz``..``f_end_hz``), seeded, peak ``amplitude_m``.
    ``multisine``     odd (or full) random-phase multisine of RMS ``rms_m`` in a band: ``periods``
                      steady periods of ``period_s`` after ``transient_periods`` in each of
                      ``realisations`` with new random phases; optional detection lines left out.
    ``free-decay``    ``method="pulse"``: a force pulse on the body (``bus.apply_body_force`` on the
                      simulated rig); ``"release"``: hold the body at an offset and release it
                      (``bus.release_from``); ``"step"`` (real hardware): the pad moves to
                      ``amplitude_m`` and steps back to the hold position as fast as allowed.

:func:`rebuild_program` makes a recorded program again from its recorded parameters (the same
seed: the same setpoints), for the analysis of a recording.  This module needs numpy only (no
python-can): offline analysis imports it.  Checking a program against the actuator limits and
playing it are :mod:`hisrig.drivers.programs`.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from hisrig._typing import FloatArray
from hisrig.drivers.limits import ActuatorLimits, limit_trajectory

__all__ = [
    "DEFAULT_DT",
    "MAX_PROGRAM_S",
    "MIN_SAMPLES_PER_CYCLE",
    "PROGRAM_KINDS",
    "FreeDecayMethod",
    "Program",
    "ProgramKind",
    "ProgramStep",
    "cosine_envelope",
    "free_decay_program",
    "free_decay_window",
    "idle_program",
    "make_program",
    "multisine_lines",
    "multisine_program",
    "random_program",
    "rebuild_program",
    "sine_program",
    "stepped_sine_program",
    "sweep_program",
]

ProgramKind = Literal["free-decay", "sine", "stepped-sine", "sweep", "random", "multisine", "idle"]
PROGRAM_KINDS: tuple[ProgramKind, ...] = (
    "free-decay",
    "sine",
    "stepped-sine",
    "sweep",
    "random",
    "multisine",
    "idle",
)
DEFAULT_DT = 0.002
"""Command cycle of ``ACT_CMD`` in the rig's DBC [s]."""


@dataclass(frozen=True, slots=True)
class ProgramStep:
    """One marked step of a program.

    Attributes
    ----------
    t_s : float
        Time from the program start [s].
    name : str
        Event name, e.g. ``"settle"``, ``"excitation_start"``, ``"dwell"``, ``"pulse"``, ``"end"``.
    data : Mapping[str, Any]
        Step parameters (frequency of a dwell, pulse force, ...), JSON-friendly.
    action : str or None
        Name of a bus method to call at the step (``"apply_body_force"``, ``"release_from"``).
    action_kwargs : Mapping[str, float]
        Keyword arguments of that call.
    """

    t_s: float
    name: str
    data: Mapping[str, Any] = field(default_factory=dict)
    action: str | None = None
    action_kwargs: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Program:
    """A test program: setpoints at a fixed interval plus marked steps.

    Attributes
    ----------
    kind : str
        One of :data:`PROGRAM_KINDS`.
    parameters : Mapping[str, Any]
        The options it was made with (JSON-friendly; recorded as metadata).
    dt : float
        Sample interval [s].
    setpoints : ndarray, shape (n,)
        Wheel-pad setpoints [m] at ``k * dt``.
    steps : tuple of ProgramStep
        In time order.
    """

    kind: str
    parameters: Mapping[str, Any]
    dt: float
    setpoints: FloatArray
    steps: tuple[ProgramStep, ...]

    @property
    def duration_s(self) -> float:
        """Length of the program [s]."""
        return (self.setpoints.size - 1) * self.dt

    @property
    def t(self) -> FloatArray:
        """Sample times [s], shape (n,)."""
        return np.arange(self.setpoints.size, dtype=np.float64) * self.dt


# ----------------------------------------------------------------------------- helpers


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}={value!r} must be a finite number > 0")
    return v


def _non_negative(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name}={value!r} must be a finite number >= 0")
    return v


MAX_PROGRAM_S = 86400.0
"""Longest test program [s]: its setpoints are computed ahead (one float per command cycle)."""

MIN_SAMPLES_PER_CYCLE = 8
"""Fewest command cycles per period of a commanded frequency: the command's zero-order hold then
keeps the sine's amplitude within 2.6 % (sinc(1/8)) and its phase lag at or below 22.5 degrees."""


def _n_samples(duration_s: float, dt: float) -> int:
    if duration_s > MAX_PROGRAM_S:
        raise ValueError(
            f"duration {duration_s:g} s: a test program lasts at most {MAX_PROGRAM_S:g} s "
            f"({round(MAX_PROGRAM_S / dt)} command cycles, computed ahead); split the run"
        )
    return round(duration_s / dt)


def _check_band(names: str, f_hz: float, dt: float) -> None:
    """Refuse a commanded frequency with fewer than MIN_SAMPLES_PER_CYCLE command cycles per period."""
    f_max = 1.0 / (dt * MIN_SAMPLES_PER_CYCLE)
    if f_hz > f_max:
        raise ValueError(
            f"{names}: {f_hz:g} Hz is commanded with {1.0 / (dt * f_hz):.3g} samples per cycle at the "
            f"{1.0 / dt:g} Hz command rate; at most {f_max:g} Hz ({MIN_SAMPLES_PER_CYCLE} samples per "
            "cycle) is commanded faithfully"
        )


def cosine_envelope(n: int, n_ramp: int) -> FloatArray:
    """A window of ``n`` samples rising over ``n_ramp`` samples (raised cosine), falling likewise.

    Its first and last samples are 0 and the plateau is 1; the ramps have zero slope at both ends.
    """
    if n < 1:
        raise ValueError(f"{n=} must be >= 1")
    n_ramp = max(0, min(int(n_ramp), n // 2))
    w = np.ones(n, dtype=np.float64)
    if n_ramp > 0:
        ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(n_ramp + 1) / n_ramp)
        w[: n_ramp + 1] = ramp
        w[n - n_ramp - 1 :] = ramp[::-1]
    else:
        w[0] = w[-1] = 0.0
    return w


def _frame(
    kind: str,
    params: Mapping[str, Any],
    excitation: FloatArray,
    dt: float,
    settle_s: float,
    offset: float,
    steps: list[ProgramStep],
) -> Program:
    n_settle = _n_samples(settle_s, dt)
    x = np.concatenate([np.zeros(n_settle), excitation, np.zeros(n_settle)]) + offset
    t_exc = n_settle * dt
    t_end = (x.size - 1) * dt
    all_steps = [ProgramStep(0.0, "settle", {"duration_s": settle_s})]
    all_steps += [ProgramStep(s.t_s + t_exc, s.name, s.data, s.action, s.action_kwargs) for s in steps]
    all_steps.append(ProgramStep(t_end, "end", {}))
    all_steps.sort(key=lambda s: s.t_s)
    return Program(kind, dict(params), dt, x, tuple(all_steps))


def _ramp_samples(ramp_s: float, dt: float, n: int) -> int:
    return min(_n_samples(ramp_s, dt), n // 2)


def _ramped_samples(duration_s: float, ramp_s: float, dt: float) -> tuple[int, int]:
    """Samples of an excitation of ``duration_s`` [s] (ramps included) and of each of its ramps."""
    n = _n_samples(duration_s, dt) + 1
    return n, _ramp_samples(_non_negative("ramp_s", ramp_s), dt, n)


def _ramp_out_steps(n: int, nr: int, dt: float) -> list[ProgramStep]:
    """The ``ramp_out`` and ``excitation_end`` steps of one ramped excitation of ``n`` samples."""
    return [
        ProgramStep((n - 1 - nr) * dt, "ramp_out", {}),
        ProgramStep((n - 1) * dt, "excitation_end", {}),
    ]


def _ramped_frame(
    kind: str,
    params: Mapping[str, Any],
    excitation: FloatArray,
    nr: int,
    dt: float,
    settle_s: float,
    offset_m: float,
    steps: list[ProgramStep],
) -> Program:
    """:func:`_frame` for a ramped excitation: records ``ramp_s``, ``settle_s``, ``offset_m`` last."""
    settle_s = _non_negative("settle_s", settle_s)
    params = {**params, "ramp_s": nr * dt, "settle_s": settle_s, "offset_m": offset_m}
    return _frame(kind, params, excitation, dt, settle_s, offset_m, steps)


# ----------------------------------------------------------------------------- programs


def idle_program(duration_s: float, *, dt: float = DEFAULT_DT, offset_m: float = 0.0) -> Program:
    """Hold position for ``duration_s`` [s].

    Parameters
    ----------
    duration_s : float
        Length [s].
    dt : float
        Sample interval [s] (the command cycle).
    offset_m : float
        Hold position [m].
    """
    duration_s = _positive("duration_s", duration_s)
    x = np.zeros(_n_samples(duration_s, dt) + 1) + offset_m
    steps = (
        ProgramStep(0.0, "idle", {"duration_s": duration_s}),
        ProgramStep((x.size - 1) * dt, "end", {}),
    )
    return Program("idle", {"duration_s": duration_s, "offset_m": offset_m}, dt, x, steps)


def sine_program(
    amplitude_m: float,
    frequency_hz: float,
    duration_s: float,
    *,
    dt: float = DEFAULT_DT,
    ramp_s: float = 0.5,
    settle_s: float = 0.5,
    offset_m: float = 0.0,
) -> Program:
    """One sine dwell.

    Parameters
    ----------
    amplitude_m : float
        Setpoint amplitude [m].
    frequency_hz : float
        Frequency [Hz]; at most ``1 / (MIN_SAMPLES_PER_CYCLE dt)``.
    duration_s : float
        Excitation length including the ramps [s].
    dt : float
        Sample interval [s] (the command cycle).
    ramp_s : float
        Raised-cosine ramp in and out [s] (shortened to half the excitation if needed).
    settle_s : float
        Rest before and after [s].
    offset_m : float
        Hold position [m].
    """
    amplitude_m = _positive("amplitude_m", amplitude_m)
    frequency_hz = _positive("frequency_hz", frequency_hz)
    duration_s = _positive("duration_s", duration_s)
    ramp_s = _non_negative("ramp_s", ramp_s)
    settle_s = _non_negative("settle_s", settle_s)
    _check_band("frequency_hz", frequency_hz, dt)
    n, nr = _ramped_samples(duration_s, ramp_s, dt)
    t = np.arange(n) * dt
    x = amplitude_m * np.sin(2 * np.pi * frequency_hz * t) * cosine_envelope(n, nr)
    params = {"amplitude_m": amplitude_m, "frequency_hz": frequency_hz, "duration_s": duration_s}
    steps = [
        ProgramStep(0.0, "excitation_start", {"frequency_hz": frequency_hz, "amplitude_m": amplitude_m}),
        ProgramStep(nr * dt, "steady", {"frequency_hz": frequency_hz}),
        *_ramp_out_steps(n, nr, dt),
    ]
    return _ramped_frame("sine", params, x, nr, dt, settle_s, offset_m, steps)


def stepped_sine_program(
    amplitude_m: float,
    f_start_hz: float,
    f_end_hz: float,
    *,
    n_steps: int = 8,
    dwell_s: float = 4.0,
    dt: float = DEFAULT_DT,
    ramp_s: float = 0.5,
    settle_s: float = 0.5,
    offset_m: float = 0.0,
) -> Program:
    """Sine dwells at ``n_steps`` log-spaced frequencies, each ramped in and out.

    Each dwell is marked by a ``"dwell"`` step with its ``frequency_hz`` and by ``"steady"``
    once its ramp in is complete.

    Parameters
    ----------
    amplitude_m : float
        Setpoint amplitude of every dwell [m].
    f_start_hz, f_end_hz : float
        First and last dwell frequency [Hz]; at most ``1 / (MIN_SAMPLES_PER_CYCLE dt)``.
    n_steps : int
        Number of dwells (1 = one dwell at ``f_start_hz``).
    dwell_s : float
        Length of each dwell including its ramps [s].
    dt : float
        Sample interval [s] (the command cycle).
    ramp_s : float
        Raised-cosine ramp in and out [s] (shortened to half the excitation if needed).
    settle_s : float
        Rest before and after [s].
    offset_m : float
        Hold position [m].
    """
    amplitude_m = _positive("amplitude_m", amplitude_m)
    f_start_hz = _positive("f_start_hz", f_start_hz)
    f_end_hz = _positive("f_end_hz", f_end_hz)
    dwell_s = _positive("dwell_s", dwell_s)
    if n_steps < 1:
        raise ValueError(f"{n_steps=} must be >= 1")
    _check_band("f_start_hz/f_end_hz", max(f_start_hz, f_end_hz), dt)
    freqs = np.geomspace(f_start_hz, f_end_hz, n_steps) if n_steps > 1 else np.array([f_start_hz])
    n, nr = _ramped_samples(dwell_s, ramp_s, dt)
    t = np.arange(n) * dt
    env = cosine_envelope(n, nr)
    parts, steps = [], []
    for i, f in enumerate(freqs):
        t0 = i * n * dt
        parts.append(amplitude_m * np.sin(2 * np.pi * f * t) * env)
        steps.append(ProgramStep(t0, "dwell", {"index": i, "frequency_hz": float(f), "amplitude_m": amplitude_m}))
        steps.append(ProgramStep(t0 + nr * dt, "steady", {"index": i, "frequency_hz": float(f)}))
    x = np.concatenate(parts)
    steps.insert(0, ProgramStep(0.0, "excitation_start", {"frequencies_hz": [float(f) for f in freqs]}))
    steps.append(ProgramStep((x.size - 1) * dt, "excitation_end", {}))
    params = {
        "amplitude_m": amplitude_m,
        "f_start_hz": f_start_hz,
        "f_end_hz": f_end_hz,
        "n_steps": int(n_steps),
        "dwell_s": dwell_s,
    }
    return _ramped_frame("stepped-sine", params, x, nr, dt, settle_s, offset_m, steps)


def sweep_program(
    amplitude_m: float,
    f_start_hz: float,
    f_end_hz: float,
    duration_s: float,
    *,
    method: Literal["linear", "log"] = "log",
    dt: float = DEFAULT_DT,
    ramp_s: float = 0.5,
    settle_s: float = 0.5,
    offset_m: float = 0.0,
) -> Program:
    """A chirp from ``f_start_hz`` to ``f_end_hz`` [Hz] over ``duration_s`` [s] (ramps included).

    Parameters
    ----------
    amplitude_m : float
        Setpoint amplitude [m].
    f_start_hz, f_end_hz : float
        Start and end frequency [Hz]; at most ``1 / (MIN_SAMPLES_PER_CYCLE dt)``.
    duration_s : float
        Excitation length including the ramps [s].
    method : {"linear", "log"}
        Instantaneous frequency ``f0 + (f1 - f0) t / T`` or ``f0 (f1/f0)^(t/T)``; the phase is
        the exact integral of it.
    dt : float
        Sample interval [s] (the command cycle).
    ramp_s : float
        Raised-cosine ramp in and out [s] (shortened to half the excitation if needed).
    settle_s : float
        Rest before and after [s].
    offset_m : float
        Hold position [m].
    """
    methods = ("linear", "log")
    if method not in methods:
        raise ValueError(f"{method=} must be one of {methods}")
    amplitude_m = _positive("amplitude_m", amplitude_m)
    f0 = _positive("f_start_hz", f_start_hz)
    f1 = _positive("f_end_hz", f_end_hz)
    duration_s = _positive("duration_s", duration_s)
    _check_band("f_start_hz/f_end_hz", max(f0, f1), dt)
    n, nr = _ramped_samples(duration_s, ramp_s, dt)
    t = np.arange(n) * dt
    big_t = (n - 1) * dt
    if method == "linear" or math.isclose(f0, f1):
        phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / big_t)
    else:
        k = math.log(f1 / f0) / big_t
        phase = 2 * np.pi * f0 * (np.exp(k * t) - 1.0) / k
    x = amplitude_m * np.sin(phase) * cosine_envelope(n, nr)
    params = {
        "amplitude_m": amplitude_m,
        "f_start_hz": f0,
        "f_end_hz": f1,
        "duration_s": duration_s,
        "method": method,
    }
    steps = [
        ProgramStep(0.0, "excitation_start", {"f_start_hz": f0, "f_end_hz": f1, "method": method}),
        *_ramp_out_steps(n, nr, dt),
    ]
    return _ramped_frame("sweep", params, x, nr, dt, settle_s, offset_m, steps)


def random_program(
    amplitude_m: float,
    f_start_hz: float,
    f_end_hz: float,
    duration_s: float,
    *,
    seed: int = 0,
    dt: float = DEFAULT_DT,
    ramp_s: float = 0.5,
    settle_s: float = 0.5,
    offset_m: float = 0.0,
) -> Program:
    """Band-limited random excitation, flat between ``f_start_hz`` and ``f_end_hz`` [Hz].

    Random phases (``np.random.default_rng(seed)``) on a flat amplitude spectrum in the band,
    inverse FFT, scaled so that the peak ``|x|`` is ``amplitude_m`` [m], then ramped in and out.
    The same seed gives the same trajectory.

    Parameters
    ----------
    amplitude_m : float
        Peak setpoint [m].
    f_start_hz, f_end_hz : float
        Band [Hz]; at most ``1 / (MIN_SAMPLES_PER_CYCLE dt)``.
    duration_s : float
        Excitation length including the ramps [s].
    seed : int
        Seed of the random phases.
    dt : float
        Sample interval [s] (the command cycle).
    ramp_s : float
        Raised-cosine ramp in and out [s] (shortened to half the excitation if needed).
    settle_s : float
        Rest before and after [s].
    offset_m : float
        Hold position [m].
    """
    amplitude_m = _positive("amplitude_m", amplitude_m)
    f_lo = _positive("f_start_hz", f_start_hz)
    f_hi = _positive("f_end_hz", f_end_hz)
    duration_s = _positive("duration_s", duration_s)
    if not f_lo < f_hi:
        raise ValueError(f"{f_start_hz=} must be below {f_end_hz=}")
    _check_band("f_end_hz", f_hi, dt)
    n, nr = _ramped_samples(duration_s, ramp_s, dt)
    f = np.fft.rfftfreq(n, dt)
    band = (f >= f_lo) & (f <= f_hi)
    if not np.any(band):
        raise ValueError(f"the band {f_lo}..{f_hi} Hz holds no frequency line of a {duration_s} s record")
    rng = np.random.default_rng(seed)
    spec = np.zeros(f.size, dtype=np.complex128)
    spec[band] = np.exp(2j * np.pi * rng.random(int(band.sum())))
    x = np.fft.irfft(spec, n)
    x = x * cosine_envelope(n, nr)
    x *= amplitude_m / np.max(np.abs(x))
    params = {
        "amplitude_m": amplitude_m,
        "f_start_hz": f_lo,
        "f_end_hz": f_hi,
        "duration_s": duration_s,
        "seed": int(seed),
    }
    steps = [
        ProgramStep(0.0, "excitation_start", {"f_start_hz": f_lo, "f_end_hz": f_hi, "seed": int(seed)}),
        *_ramp_out_steps(n, nr, dt),
    ]
    return _ramped_frame("random", params, x, nr, dt, settle_s, offset_m, steps)


def multisine_lines(
    f_start_hz: float,
    f_end_hz: float,
    period_s: float,
    *,
    odd: bool = True,
    detection_group: int = 0,
    seed: int = 0,
) -> np.ndarray:
    """Excited DFT lines k (f = k / period_s) of a multisine.

    Parameters
    ----------
    f_start_hz, f_end_hz : float
        Band [Hz]; the lines with f_start <= k / period_s <= f_end.
    period_s : float
        Period [s].
    odd : bool
        Odd lines only (an odd multisine: even nonlinear distortion then falls on the even lines).
    detection_group : int
        0: every candidate line; G >= 2: one line chosen at random in each group of G consecutive
        candidates is left out (a detection line for odd distortion; Pintelon & Schoukens'
        random-odd multisine has G = 3).
    seed : int
        Seed of the choice of detection lines.

    Returns
    -------
    numpy.ndarray of int
    """
    k0 = max(1, math.ceil(f_start_hz * period_s - 1e-9))
    k1 = math.floor(f_end_hz * period_s + 1e-9)
    k = np.arange(k0, k1 + 1)
    if odd:
        k = k[k % 2 == 1]
    if detection_group == 1 or detection_group < 0:
        raise ValueError(f"{detection_group=} must be 0 (none) or >= 2")
    if detection_group >= 2 and k.size:
        rng = np.random.default_rng([int(seed), 1])
        n_groups = k.size // detection_group
        drop = np.arange(n_groups) * detection_group + rng.integers(0, detection_group, n_groups)
        k = np.delete(k, drop)
    return k


def multisine_program(
    rms_m: float,
    f_start_hz: float,
    f_end_hz: float,
    *,
    period_s: float = 20.0,
    periods: int = 5,
    realisations: int = 1,
    transient_periods: int = 1,
    odd: bool = True,
    detection_group: int = 0,
    seed: int = 0,
    dt: float = DEFAULT_DT,
    ramp_s: float = 0.5,
    settle_s: float = 0.5,
    offset_m: float = 0.0,
) -> Program:
    """Random-phase multisine for periodic FRF and best-linear-approximation tests.

    Each realisation is a flat-amplitude multisine on :func:`multisine_lines` with phases drawn
    uniformly (``np.random.default_rng([seed, m])``), scaled to ``rms_m``; it is ramped in over
    ``ramp_s`` (the periodic waveform's own last ``ramp_s`` under a raised cosine), played for
    ``transient_periods + periods`` whole periods and ramped out likewise.  Steps: a
    ``realisation`` step at each ramp in, a ``period`` step at the start of every period
    (``index``, ``realisation``, ``transient``, ``period_s``), ``ramp_out`` per realisation;
    ``excitation_start`` carries the ``excited_lines``.

    Parameters
    ----------
    rms_m : float
        RMS of each realisation's steady part [m].
    f_start_hz, f_end_hz : float
        Band [Hz].
    period_s : float
        Period [s]; an integer number of ``dt`` (and of the sensor interval, for leakage-free
        analysis).
    periods : int
        Steady periods per realisation (>= 2 for a noise estimate from one realisation).
    realisations : int
        Realisations with new random phases (>= 2 separates noise from nonlinear distortion).
    transient_periods : int
        Periods played first in each realisation for the rig to reach steady state (marked
        ``transient``).
    odd, detection_group : see :func:`multisine_lines`.
    seed : int
        Seed of the phases and detection lines.
    dt, ramp_s, settle_s, offset_m
        As for the other programs.

    Raises
    ------
    ValueError
        Bad options, a period that is not an integer number of ``dt``, a band with no line.
    """
    rms_m = _positive("rms_m", rms_m)
    f_lo = _positive("f_start_hz", f_start_hz)
    f_hi = _positive("f_end_hz", f_end_hz)
    period_s = _positive("period_s", period_s)
    ramp_s = _non_negative("ramp_s", ramp_s)
    settle_s = _non_negative("settle_s", settle_s)
    if not f_lo < f_hi:
        raise ValueError(f"{f_start_hz=} must be below {f_end_hz=}")
    if f_hi >= 0.5 / dt:
        raise ValueError(f"{f_end_hz=} must be below the Nyquist frequency {0.5 / dt} Hz of {dt=}")
    for name, v, lo in (("periods", periods, 1), ("realisations", realisations, 1),
                        ("transient_periods", transient_periods, 0)):
        if int(v) != v or v < lo:
            raise ValueError(f"{name}={v!r} must be an integer >= {lo}")
    if periods < 2 and realisations < 2:
        raise ValueError(f"{periods=} and {realisations=}: need two periods or two realisations for a variance")
    n = period_s / dt
    if abs(n - round(n)) > 1e-9 * n:
        raise ValueError(f"{period_s=} is not an integer number of command cycles {dt=}")
    n = round(n)
    lines = multisine_lines(f_lo, f_hi, period_s, odd=odd, detection_group=detection_group, seed=seed)
    if lines.size == 0:
        raise ValueError(f"the band {f_lo}..{f_hi} Hz holds no {'odd ' if odd else ''}line of a {period_s} s period")
    nr = min(_n_samples(ramp_s, dt), n)
    up = cosine_envelope(2 * nr + 1, nr)[:nr] if nr else np.zeros(0)
    parts: list[FloatArray] = []
    steps: list[ProgramStep] = []
    n_play = int(transient_periods) + int(periods)
    t0 = 0
    for m in range(int(realisations)):
        rng = np.random.default_rng([int(seed), 2, m])
        spec = np.zeros(n // 2 + 1, dtype=np.complex128)
        spec[lines] = np.exp(2j * np.pi * rng.random(lines.size))
        wave = np.fft.irfft(spec, n)
        wave *= rms_m / float(np.sqrt(np.mean(wave**2)))
        steps.append(ProgramStep(t0 * dt, "realisation", {"index": m, "period_s": period_s}))
        ramp_in = wave[n - nr:] * up
        body = np.tile(wave, n_play)
        ramp_out = wave[:nr] * up[::-1]
        t_first = t0 + nr
        for p in range(n_play):
            steps.append(ProgramStep((t_first + p * n) * dt, "period", {
                "index": p, "realisation": m, "transient": p < transient_periods, "period_s": period_s}))
        steps.append(ProgramStep((t_first + n_play * n) * dt, "ramp_out", {"realisation": m}))
        parts += [ramp_in, body, ramp_out]
        t0 += nr + n_play * n + nr
    x = np.concatenate([*parts, [0.0]])
    steps.insert(0, ProgramStep(0.0, "excitation_start", {
        "f_start_hz": f_lo, "f_end_hz": f_hi, "period_s": period_s, "rms_m": rms_m,
        "excited_lines": [int(k) for k in lines], "seed": int(seed)}))
    steps.append(ProgramStep((x.size - 1) * dt, "excitation_end", {}))
    params = {
        "rms_m": rms_m, "f_start_hz": f_lo, "f_end_hz": f_hi, "period_s": period_s,
        "periods": int(periods), "realisations": int(realisations),
        "transient_periods": int(transient_periods), "odd": bool(odd),
        "detection_group": int(detection_group), "seed": int(seed),
    }
    return _ramped_frame("multisine", params, x, nr, dt, settle_s, offset_m, steps)


FreeDecayMethod = Literal["pulse", "release", "step"]


def free_decay_program(
    duration_s: float,
    *,
    method: FreeDecayMethod = "pulse",
    amplitude_m: float = 0.005,
    force_n: float = 1000.0,
    pulse_s: float = 0.05,
    roll_arm_m: float = 0.25,
    roll_rad: float = 0.0,
    limits: ActuatorLimits | None = None,
    dt: float = DEFAULT_DT,
    settle_s: float = 0.5,
    offset_m: float = 0.0,
) -> Program:
    """A free decay: excite once at ``settle_s`` and record ``duration_s`` [s] of decay.

    Parameters
    ----------
    duration_s : float
        Decay record after the excitation [s].
    method : {"pulse", "release", "step"}
        ``"pulse"``: ``bus.apply_body_force(force_n, pulse_s, roll_arm_m=...)`` (simulated rig);
        ``"release"``: ``bus.release_from(amplitude_m, roll_rad)`` (simulated rig);
        ``"step"``: the pad rises to ``amplitude_m`` during the settle time and steps back to the
        hold position as fast as ``limits`` allow (real hardware).
    amplitude_m : float
        Release offset of the body (``"release"``) or pad step height (``"step"``) [m].
    force_n, pulse_s, roll_arm_m : float
        Pulse force [N], its length [s] and its lateral arm [m] (a non-zero arm also excites roll).
    roll_rad : float
        Roll offset of a release [rad].
    limits : ActuatorLimits, optional
        For ``"step"``: the fastest allowed step (default :class:`ActuatorLimits`).
    """
    methods = ("pulse", "release", "step")
    if method not in methods:
        raise ValueError(f"{method=} must be one of {methods}")
    duration_s = _positive("duration_s", duration_s)
    settle_s = _non_negative("settle_s", settle_s)
    params: dict[str, Any] = {
        "duration_s": duration_s,
        "method": method,
        "settle_s": settle_s,
        "offset_m": offset_m,
    }
    n_decay = _n_samples(duration_s, dt) + 1
    if method == "pulse":
        params.update(
            force_n=float(force_n),
            pulse_s=_positive("pulse_s", pulse_s),
            roll_arm_m=float(roll_arm_m),
        )
        steps = [
            ProgramStep(
                0.0,
                "pulse",
                {"force_n": float(force_n), "duration_s": pulse_s, "roll_arm_m": float(roll_arm_m)},
                action="apply_body_force",
                action_kwargs={
                    "force_n": float(force_n),
                    "duration_s": pulse_s,
                    "roll_arm_m": float(roll_arm_m),
                },
            ),
            ProgramStep(pulse_s, "decay", {}),
        ]
        return _frame("free-decay", params, np.zeros(n_decay), dt, settle_s, offset_m, steps)
    if method == "release":
        params.update(amplitude_m=float(amplitude_m), roll_rad=float(roll_rad))
        steps = [
            ProgramStep(
                0.0,
                "release",
                {"offset_bounce_m": float(amplitude_m), "offset_roll_rad": float(roll_rad)},
                action="release_from",
                action_kwargs={
                    "offset_bounce_m": float(amplitude_m),
                    "offset_roll_rad": float(roll_rad),
                },
            ),
            ProgramStep(0.0, "decay", {}),
        ]
        return _frame("free-decay", params, np.zeros(n_decay), dt, settle_s, offset_m, steps)
    # step: rise gently during the settle time, then step back as fast as allowed
    amplitude_m = _positive("amplitude_m", amplitude_m)
    lim = limits or ActuatorLimits()
    params.update(amplitude_m=amplitude_m)
    n_settle = _n_samples(settle_s, dt)
    if n_settle < 4:
        raise ValueError(f"{settle_s=} is too short to raise the pad before the step")
    rise = amplitude_m * cosine_envelope(2 * n_settle, n_settle)[:n_settle]
    hold = np.full(n_settle, amplitude_m)
    step_ref = np.zeros(n_decay)
    fall, _, _ = limit_trajectory(
        np.concatenate([[amplitude_m], step_ref]),
        dt,
        v_max=0.9 * lim.max_velocity_m_s,
        a_max=0.9 * lim.max_acceleration_m_s2,
    )
    x = np.concatenate([rise, hold, fall[1:]]) + offset_m
    t_step = 2 * n_settle * dt
    steps_all = (
        ProgramStep(0.0, "settle", {"duration_s": settle_s}),
        ProgramStep(0.0, "pad_rise", {"amplitude_m": amplitude_m}),
        ProgramStep(t_step, "step", {"amplitude_m": amplitude_m}),
        ProgramStep(t_step, "decay", {}),
        ProgramStep((x.size - 1) * dt, "end", {}),
    )
    return Program("free-decay", params, dt, x, steps_all)


_MAKERS: Mapping[str, Callable[..., Program]] = {
    "free-decay": free_decay_program,
    "sine": sine_program,
    "stepped-sine": stepped_sine_program,
    "sweep": sweep_program,
    "random": random_program,
    "multisine": multisine_program,
    "idle": idle_program,
}


def make_program(kind: str, **options: Any) -> Program:
    """Build a program by kind with its keyword options.

    Parameters
    ----------
    kind : str
        One of :data:`PROGRAM_KINDS` (``"idle"``, ``"sine"``, ``"stepped-sine"``, ``"sweep"``,
        ``"random"``, ``"free-decay"``).
    **options
        The keyword arguments of that kind's function (:func:`sine_program`, ...).

    Returns
    -------
    Program
    """
    if kind not in _MAKERS:
        raise ValueError(f"{kind=} must be one of {PROGRAM_KINDS}")
    return _MAKERS[kind](**options)


def rebuild_program(kind: str, parameters: Mapping[str, Any]) -> Program:
    """The program of a recorded test, made again from its recorded parameters.

    Parameters
    ----------
    kind : str
        One of :data:`PROGRAM_KINDS`.
    parameters : Mapping
        :attr:`Program.parameters` as recorded; keys the maker does not take are ignored.

    Returns
    -------
    Program
        The same setpoints and steps as the recorded program (a random program or a multisine
        needs its ``seed``, a free decay its ``method``).

    Raises
    ------
    ValueError
        An unknown kind, or a parameter the program needs is not recorded.
    """
    if kind not in _MAKERS:
        raise ValueError(f"{kind=} must be one of {PROGRAM_KINDS}")
    maker = _MAKERS[kind]
    sig = inspect.signature(maker).parameters
    needed = {k for k, p in sig.items() if p.default is inspect.Parameter.empty}
    needed |= {"random": {"seed"}, "multisine": {"seed"}, "free-decay": {"method"}}.get(kind, set())
    missing = needed - set(parameters)
    if missing:
        raise ValueError(f"the recorded {kind} parameters lack {sorted(missing)}: the program cannot be rebuilt")
    return maker(**{k: v for k, v in parameters.items() if k in sig})


def free_decay_window(events: Sequence[Mapping[str, Any]], *, time_key: str = "timestamp_s") -> tuple[
        float | None, float | None]:
    """Where the free response of a recorded free-decay program is: from its start to its end.

    Parameters
    ----------
    events : sequence of Mapping
        The recording's events (``name`` and the time under ``time_key``).
    time_key : str
        The events' time field (``timestamp_s`` as recorded).

    Returns
    -------
    start, end : float or None
        The first ``decay`` event (else the first ``step``) and the last ``end`` event [s]; None
        where the recording has no such event.
    """
    def times(name: str) -> list[float]:
        return [float(e[time_key]) for e in events if e.get("name") == name]

    starts = times("decay") or times("step")
    start = starts[0] if starts else None
    ends = times("end")
    return start, (ends[-1] if ends else None)
