"""Simulated experiments on :class:`~hisrig.sim.RigSimulator`: sine dwells and pad steps.

These run the simulator directly (no CAN bus) on noise-free truth signals; they are the
time-domain side of the impedance-model cross-checks (thesis ch. 6 spirit).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hisrig._typing import ComplexArray, FloatArray
from hisrig.model.params import RigParams
from hisrig.sim.simulator import RigSimulator

PadPattern = Literal["left", "bounce", "roll"]


@dataclass(frozen=True, slots=True)
class SineDwellResult:
    """First-harmonic transmissibilities from simulated sine dwells.

    Attributes
    ----------
    f_hz : ndarray, shape (n_f,)
        Dwell frequencies [Hz].
    outputs : tuple of str
        Truth signal names.
    h : ndarray, shape (n_out, n_f), complex
        Output first harmonic per unit first harmonic of ``road_left`` (e^{+jωt} convention).
    road_amplitude : ndarray, shape (n_f,)
        Measured first-harmonic amplitude of ``road_left`` [m].
    harmonic_distortion : ndarray, shape (n_out, n_f)
        RMS of the residual after the first-harmonic fit over the first-harmonic amplitude [-].
    """

    f_hz: FloatArray
    outputs: tuple[str, ...]
    h: ComplexArray
    road_amplitude: FloatArray
    harmonic_distortion: FloatArray

    def get(self, output: str) -> ComplexArray:
        """Transmissibility of one output (n_f,)."""
        return self.h[self.outputs.index(output)]


def _first_harmonic(t: FloatArray, y: FloatArray, f: float) -> tuple[complex, float]:
    w = 2.0 * math.pi * f
    a = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    c = complex(coef[0], -coef[1])  # y ≈ Re(c e^{jωt})
    resid = y - a @ coef
    return c, float(np.sqrt(np.mean(resid**2)))


def sine_dwell(
    rig: RigParams,
    f_hz: Sequence[float] | FloatArray,
    amplitude: float,
    *,
    outputs: Sequence[str] = ("body_disp_left", "body_disp_right", "bounce", "roll"),
    pads: PadPattern = "left",
    settle_cycles: float = 4.0,
    settle_min_s: float = 1.5,
    measure_cycles: int = 4,
    sample_rate: float = 1000.0,
    seed: int = 0,
    callback: Callable[[int, int], None] | None = None,
) -> SineDwellResult:
    """Simulate one sine dwell per frequency and extract first-harmonic transmissibilities.

    Parameters
    ----------
    rig : RigParams
        The rig (``pads="bounce"``/``"roll"`` need ``simulator.right_pad_driven``; it is set).
    f_hz : sequence of float
        Frequencies [Hz].
    amplitude : float
        Pad target amplitude [m].
    outputs : sequence of str
        Truth signals to analyse (see :meth:`RigSimulator.truth`).
    pads : {"left", "bounce", "roll"}
        Which pads move (right pad in phase or in anti-phase).
    settle_cycles, settle_min_s : float
        Transient allowed before measuring: the longer of the two.
    measure_cycles : int
        Whole cycles analysed.
    sample_rate : float
        Sampling of the truth signals [Hz].
    seed : int
        Simulator seed.
    callback : callable, optional
        ``callback(i, n)`` after each frequency.

    Returns
    -------
    SineDwellResult
    """
    f_arr = np.asarray(f_hz, dtype=float)
    if f_arr.ndim != 1 or f_arr.size == 0 or np.any(f_arr <= 0):
        raise ValueError(f"{f_hz=} must be a non-empty sequence of positive frequencies")
    if not amplitude > 0:
        raise ValueError(f"{amplitude=} must be > 0")
    right = {"left": 0.0, "bounce": 1.0, "roll": -1.0}[pads]
    if right != 0.0:
        rig = rig.with_values({"simulator.right_pad_driven": True})
    h = np.zeros((len(outputs), f_arr.size), dtype=complex)
    thd = np.zeros((len(outputs), f_arr.size))
    road = np.zeros(f_arr.size)
    dt_s = 1.0 / sample_rate
    for i, f in enumerate(f_arr):
        sim = RigSimulator(rig, seed=seed)
        t_settle = max(settle_cycles / f, settle_min_s)
        n_total = math.ceil((t_settle + measure_cycles / f) * sample_rate)
        n_meas = round(measure_cycles / f * sample_rate)
        rows = np.zeros((n_meas, len(outputs) + 1))
        tt = np.zeros(n_meas)
        w = 2.0 * math.pi * f
        j0 = n_total - n_meas
        for k in range(n_total):
            t = k * dt_s
            # smooth start: a half-second raised-cosine envelope avoids a velocity jump
            env = 0.5 * (1.0 - math.cos(math.pi * min(t / 0.5, 1.0)))
            target = amplitude * env * math.sin(w * t)
            sim.set_pad_target(left=target, right=right * target if right else None)
            sim.advance((k + 1) * dt_s)
            if k >= j0:
                tr = sim.truth()
                tt[k - j0] = sim.t
                rows[k - j0, 0] = tr["road_left"]
                for m, name in enumerate(outputs):
                    rows[k - j0, m + 1] = tr[name]
        c_in, _ = _first_harmonic(tt, rows[:, 0], float(f))
        road[i] = abs(c_in)
        for m in range(len(outputs)):
            c, r = _first_harmonic(tt, rows[:, m + 1], float(f))
            h[m, i] = c / c_in
            thd[m, i] = r / max(abs(c) / math.sqrt(2.0), 1e-300)
        if callback is not None:
            callback(i + 1, f_arr.size)
    return SineDwellResult(f_arr, tuple(outputs), h, road, thd)


def simulate_setpoints(
    rig: RigParams,
    setpoints: FloatArray,
    dt: float,
    *,
    signals: Sequence[str],
    window_s: tuple[float, float] | None = None,
    seed: int = 0,
    right_setpoints: FloatArray | None = None,
    actions: Sequence[tuple[float, str, dict[str, float]]] = (),
    substeps: int = 1,
) -> dict[str, FloatArray]:
    """Run the simulator through a pad-setpoint sequence and return noise-free truth records.

    Parameters
    ----------
    rig : RigParams
        The rig as tested (conditions applied).
    setpoints : ndarray, shape (n,)
        Left-pad targets [m] at ``k * dt`` (e.g. :attr:`hisrig.drivers.programs.Program.setpoints`).
    dt : float
        Setpoint interval and sampling interval of the returned records [s].
    signals : sequence of str
        Names from :meth:`RigSimulator.truth`, plus ``strut_vel_left`` / ``strut_vel_right``
        (body velocity at the strut minus the wheel velocity [m/s]).
    window_s : (float, float), optional
        Keep only samples with ``t_a <= t < t_b`` [s] (program time); default all.
    seed : int
        Simulator seed (truth records are noise-free; the seed only matters for sensors).
    right_setpoints : ndarray, optional
        Right-pad targets (needs ``simulator.right_pad_driven``).
    actions : sequence of (t_s, name, kwargs)
        Simulator calls at program times (``apply_body_force``, ``release_from``), as in a test
        program's steps (:attr:`hisrig.drivers.programs.ProgramStep.action`).
    substeps : int
        Samples per setpoint interval (the records are sampled every ``dt / substeps``).

    Returns
    -------
    dict
        ``t`` [s] and one array per requested signal, sampled after each step.
    """
    x = np.asarray(setpoints, dtype=float)
    if x.ndim != 1 or x.size < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"setpoints of shape {x.shape} must be 1-D, finite, with at least 2 samples")
    if not dt > 0:
        raise ValueError(f"{dt=} must be > 0")
    if substeps < 1:
        raise ValueError(f"{substeps=} must be >= 1")
    allowed = {"apply_body_force", "release_from"}
    for _t, name, _kw in actions:
        if name not in allowed:
            raise ValueError(f"action {name!r} is not a simulator call ({', '.join(sorted(allowed))})")
    sim = RigSimulator(rig, seed=seed)
    sim.set_actuator_enabled(True)
    b1, b2 = rig.vehicle.half_track
    derived = {"strut_vel_left", "strut_vel_right"}
    names = list(signals)
    t_a, t_b = window_s if window_s is not None else (-math.inf, math.inf)
    h = dt / substeps
    n_total = x.size * substeps
    keep = [i for i in range(n_total) if t_a <= (i + 1) * h < t_b]
    out = np.zeros((len(keep), len(names)))
    tt = np.zeros(len(keep))
    pending = sorted(actions, key=lambda a: a[0])
    j = 0
    first = keep[0] if keep else n_total
    last = keep[-1] if keep else -1
    for i in range(min(n_total, last + 1)):
        k = i // substeps
        if i % substeps == 0:
            if right_setpoints is not None:
                sim.set_pad_target(left=float(x[k]), right=float(right_setpoints[k]))
            else:
                sim.set_pad_target(left=float(x[k]))
        while pending and pending[0][0] <= i * h + 1e-12:
            _t, name, kw = pending.pop(0)
            getattr(sim, name)(**kw)
        sim.advance((i + 1) * h)
        if i < first:
            continue
        tr = sim.truth()
        tt[j] = sim.t
        for m, name in enumerate(names):
            if name in derived:
                bi, w = (b1, "left") if name.endswith("left") else (-b2, "right")
                out[j, m] = tr["bounce_vel"] + bi * tr["roll_vel"] - tr[f"wheel_vel_{w}"]
            else:
                out[j, m] = tr[name]
        j += 1
    res: dict[str, FloatArray] = {"t": tt}
    res.update({name: out[:, m] for m, name in enumerate(names)})
    return res
