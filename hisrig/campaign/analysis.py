"""Analysis of a campaign: identification of every test, the valve fit and the simulator's truth.

Per test (in parallel worker processes, :func:`analyse_test`):

free decay
    :func:`~hisrig.identification.fit_free_decay` on the left/right body displacements from the
    ``decay`` event to the end of the program: bounce and roll f_n, zeta with 95 % intervals, the
    half-cycle zeta(A) backbones, the reconstruction; for a test with damper valves also the
    approximate valve coefficients that match the bounce and roll damping
    (:func:`~hisrig.identification.valves.fit_valves_to_damping`, thesis Table 7.6).
forced (random, sweep, sine, stepped sine)
    :func:`~hisrig.identification.estimate_frf` (H1, Welch) or the stepped-sine fit, from the left
    pad ``road_left`` to ``bounce`` and ``roll`` (from the body displacements), with coherence and
    Bendat & Piersol error bars, over the steady part of the excitation.

Across tests (:func:`analyse_campaign`): the valve fit (:func:`fit_valve_coefficients`) of the
forced tests per arrangement (and line diameter / mass configuration) jointly over the mean
pressures, and per test (per pressure, thesis Table 7.7); the model's modes for every fitted rig.

Truth, for a simulated campaign (:mod:`hisrig.sim.valves`): the simulator's quadratic valves are
replaced by their harmonic-balance equivalent linear rig (:func:`equivalent_linear_rig`) at the
test amplitude: for a random test the statistical linearisation under the measured pad RMS; for a
free decay the describing function of a free oscillation in the bounce or roll pattern whose
strut deflection matches the decay's amplitude (the fluid network sees only the strut
velocities, so a symmetric bounce or antisymmetric roll sine input has the same valve flows per
unit deflection as the free mode).  A decay spans a range of amplitudes, so its truth is the
range of zeta_true(A) over the fit's amplitude range.

This module does no plotting; it reads recordings only in :func:`load_test_record`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hisrig._typing import FloatArray
from hisrig.model.params import RigParams, load_rig

CYLINDER_VALVES = ("left_top", "left_bottom", "right_top", "right_bottom")
ACCUMULATOR_VALVES = ("accumulator_a", "accumulator_b")

__all__ = [
    "CampaignAnalysis",
    "TestRecord",
    "analyse_campaign",
    "analyse_test",
    "free_decay_truth",
    "load_test_record",
    "uniform_time",
]

log = logging.getLogger(__name__)

BODY = ("body_disp_left", "body_disp_right")
FORCED_OUTPUTS = ("bounce", "roll")
NPERSEG = 4096
"""Welch segment of the random tests (4.1 s at 1 kHz, 0.24 Hz lines)."""
FIT_BAND_HZ = (0.5, 8.0)
"""Band of the valve fit [Hz]: the body modes and wheel hop, where the coherence is high."""


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True, slots=True)
class TestRecord:
    """One recorded test, on a uniform time base.

    Attributes
    ----------
    name : str
    kind : str
    file : str
    spec : Mapping[str, Any]
        The plan's test description (:meth:`TestSpec.to_dict`).
    t : FloatArray
        Uniform sample times [s] from the first sample (shape (n,)).
    t0 : float
        Bus time of ``t = 0`` [s].
    fs_hz : float
    signals : Mapping[str, FloatArray]
        Canonical signals on ``t`` (SI).
    events : tuple of dict
        ``name``, ``t`` (on ``t``), ``data``.
    parameters : Mapping[str, Any]
        The program's parameters (as recorded).
    rig_overrides : Mapping[str, Any]
        Rig overrides of the test (the conditions).
    simulated : bool
    max_jitter_s : float
        Largest distance of a frame time from its uniform slot [s].
    """

    __test__ = False

    name: str
    kind: str
    file: str
    spec: Mapping[str, Any]
    t: FloatArray
    t0: float
    fs_hz: float
    signals: Mapping[str, FloatArray]
    events: tuple[dict[str, Any], ...]
    parameters: Mapping[str, Any]
    rig_overrides: Mapping[str, Any]
    simulated: bool
    max_jitter_s: float

    def event(self, name: str, *, last: bool = False) -> float | None:
        """Time of the first (or last) event called ``name`` on ``t`` [s], or None."""
        hits = [e["t"] for e in self.events if e["name"] == name]
        if not hits:
            return None
        return float(hits[-1] if last else hits[0])


def uniform_time(timestamps: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Snap frame timestamps to their nominal sample slots.

    The sensor frames of the rig are sampled on a fixed cycle and arrive with a small bus delay;
    identification needs uniform samples.  Each row is put in slot ``round((t - t[0]) / T)``
    (T the median interval).

    Returns
    -------
    slots : FloatArray
        Slot index of each row (float, integral values), shape (n,).
    t_uniform : FloatArray
        ``slots * T``, shape (n,) [s] from the first row.
    period : float
        T [s].

    Raises
    ------
    ValueError
        Fewer than 16 rows, or two rows in one slot (the frames are not periodic).
    """
    tb = np.asarray(timestamps, dtype=float)
    if tb.size < 16:
        raise ValueError(f"a test needs at least 16 samples, got {tb.size}")
    rel = tb - tb[0]
    period = float(np.median(np.diff(tb)))
    if not period > 0:
        raise ValueError(f"the sample interval {period=} must be > 0")
    # refine the period on growing windows so that slot rounding never drifts (a median of
    # float differences of epoch times is only good to ~1e-7 s)
    n = min(tb.size, 512)
    while True:
        k = np.round(rel[:n] / period)
        if n >= 16 and k[-1] > 0:
            period = float(np.polyfit(k, rel[:n], 1)[0])
        if n == tb.size:
            break
        n = min(tb.size, n * 8)
    k = np.round(rel / period)
    if np.any(np.diff(k) < 1):
        raise ValueError("two samples fall in one sample slot: the sensor frames are not periodic")
    return k, k * period, period


def load_test_record(path: str | Path, entry: Mapping[str, Any], *, simulated: bool) -> TestRecord:
    """Read one campaign recording onto a uniform time base (missing samples interpolated).

    Parameters
    ----------
    path : path
        The ``.mcap`` file.
    entry : Mapping
        Its campaign-index entry (``name``, ``kind``, ``spec``).
    simulated : bool
        Whether the campaign ran on the simulated rig.
    """
    from hisrig.io import open_recording

    with open_recording(path) as rec:
        df = rec.signals()
        events = rec.events
        meta = rec.metadata
    k, tu, period = uniform_time(df.index.to_numpy())
    n = int(k[-1]) + 1
    t = np.arange(n) * period
    t0 = float(df.index[0])
    jitter = float(np.max(np.abs(df.index.to_numpy() - t0 - tu)))
    signals: dict[str, FloatArray] = {}
    for col in df.columns:
        v = df[col].to_numpy(dtype=float)
        ok = np.isfinite(v)
        if not np.any(ok):
            continue
        signals[str(col)] = np.interp(t, tu[ok], v[ok])
    ev = tuple(
        {"name": e["name"], "t": float(e["timestamp_s"]) - t0, "data": e.get("data", {})} for e in events
    )
    try:
        params = json.loads(meta.get("run", {}).get("parameters", "{}"))
    except json.JSONDecodeError:
        params = {}
    spec = entry.get("spec", {})
    return TestRecord(
        name=str(entry["name"]),
        kind=str(entry["kind"]),
        file=Path(path).name,
        spec=spec,
        t=t,
        t0=t0,
        fs_hz=1.0 / period,
        signals=signals,
        events=ev,
        parameters=params,
        rig_overrides=dict(spec.get("overrides", {})),
        simulated=simulated,
        max_jitter_s=jitter,
    )


# ----------------------------------------------------------------------------- truth


def _mode(modes: Sequence[Any], name: str) -> Any:
    for m in modes:
        if m.name == name:
            return m
    return None


def free_decay_truth(
    rig: RigParams,
    mode: str,
    amplitudes_m: Sequence[float],
    f_hz: float,
    *,
    tol: float = 0.02,
    max_iter: int = 10,
) -> list[dict[str, float]]:
    """True bounce or roll f_n and zeta of the simulated rig at decay amplitudes.

    Parameters
    ----------
    rig : RigParams
        The test's rig (the simulator's nominal valve coefficients, its ``[simulator]`` table).
    mode : {"bounce", "roll"}
    amplitudes_m : sequence of float
        Body displacement amplitudes at the strut [m] (the decay envelope on the left or right
        body channel), each > 0.
    f_hz : float
        Frequency of the oscillation [Hz] (the identified f_n).
    tol : float
        Relative change of the pad amplitude at which the iteration stops.
    max_iter : int
        Iteration limit per amplitude.

    Returns
    -------
    list of dict
        Per amplitude: ``f_n_hz``, ``zeta`` of the equivalent linear rig's mode, ``cylinder`` and
        ``accumulator`` (its effective coefficients [Pa s/m^3]), ``amplitude_m``, ``converged``.

    Notes
    -----
    A sine at ``f_hz`` on both pads in phase (bounce) or in anti-phase (roll), its amplitude chosen
    so that the strut deflection equals the free mode's deflection at this body amplitude (from
    the mode shape), drives the valves as a single-mode free oscillation does.  Harmonic balance
    (:func:`equivalent_linear_rig`) gives the effective coefficients, the modes of that linear rig
    are the truth; pad amplitude and rig are iterated to a fixed point (warm-started from the
    previous amplitude).  A decay that mixes bounce and roll drives the valves harder than either
    mode alone, so this truth is approximate for mixed decays.
    """
    from hisrig.model import frequency_response
    from hisrig.model.modes import find_modes
    from hisrig.sim.valves import SineExcitation, equivalent_linear_rig

    if mode not in ("bounce", "roll"):
        raise ValueError(f"{mode=} must be 'bounce' or 'roll'")
    if not f_hz > 0 or any(not a > 0 for a in amplitudes_m):
        raise ValueError(f"{amplitudes_m=} and {f_hz=} must be > 0")
    pads = "bounce" if mode == "bounce" else "roll"
    sign = 1.0 if mode == "bounce" else -1.0
    b1 = rig.vehicle.half_track[0]
    current = rig
    cyl, acc = rig.hydraulics.valves.cylinder, rig.hydraulics.valves.accumulator
    out: list[dict[str, float]] = []
    if rig.hydraulics.arrangement == "none":
        # the simulator has no cylinders (and no seal friction) without the hydraulic system: it is
        # linear and the nominal rig is the truth (equivalent_linear_rig would add seal damping)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = _mode(find_modes(rig, f_max_hz=30.0), mode)
        return [{"f_n_hz": float(m.f_n_hz) if m is not None else math.nan,
                 "zeta": float(m.zeta) if m is not None else math.nan, "cylinder": float(cyl),
                 "accumulator": float(acc), "amplitude_m": float(a), "converged": True} for a in amplitudes_m]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = _mode(find_modes(current, f_max_hz=30.0), mode)
    for amplitude_m in amplitudes_m:
        pad_old = math.inf
        converged = False
        if m is not None:
            # strut deflection per body displacement in the mode (changes little with the valves)
            y_s, theta, y_1, _y_2 = m.shape
            body = y_s + b1 * theta
            defl = abs(body - y_1) / max(abs(body), 1e-12)
            for _ in range(max_iter):
                fr = frequency_response(current, [f_hz], outputs=["susp_defl_left"])
                h = abs(fr.get("susp_defl_left", "road_left")[0] + sign * fr.get("susp_defl_left", "road_right")[0])
                pad = amplitude_m * defl / max(h, 1e-12)
                if abs(pad / pad_old - 1.0) < tol:
                    converged = True
                    break
                pad_old = pad
                eq = equivalent_linear_rig(rig, SineExcitation(pad, f_hz, pads), tol=1e-3)  # type: ignore[arg-type]
                current, cyl, acc = eq.rig, eq.cylinder, eq.accumulator
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = _mode(find_modes(current, f_max_hz=30.0), mode) or m
        out.append({
            "f_n_hz": float(m.f_n_hz) if m is not None else math.nan,
            "zeta": float(m.zeta) if m is not None else math.nan,
            "cylinder": float(cyl), "accumulator": float(acc), "amplitude_m": float(amplitude_m),
            "converged": converged,
        })
    return out


def _dual_input_gain(fn: Callable[[FloatArray], FloatArray], a1: float, a2: float,
                     scale: float = 0.0) -> tuple[float, float]:
    """Dual-input describing function of a static law for ``a1 cos t1 + a2 cos t2`` (t1, t2 independent).

    Returns ``(E[f(x) a1 cos t1] / E[(a1 cos t1)^2], E[f(x) a2 cos t2] / E[(a2 cos t2)^2])``: the
    equivalent linear gain each component sees in the presence of the other (two modes of
    incommensurate frequency).  The mean over the torus uses the periodic trapezoidal rule
    (spectrally accurate for smooth laws) with enough points per angle to resolve a transition
    of width ``scale`` (a laminar flow, a friction smoothing velocity) at the larger amplitude.
    """
    n = 48 if not scale > 0 else int(min(1024, max(48, math.ceil(16.0 * max(a1, a2) / scale))))
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c1, c2 = np.cos(th)[:, None], np.cos(th)[None, :]
    fx = fn(a1 * c1 + a2 * c2)
    g1 = float(np.mean(fx * c1) / (0.5 * a1)) if a1 > 0 else math.nan
    g2 = float(np.mean(fx * c2) / (0.5 * a2)) if a2 > 0 else math.nan
    return g1, g2


def free_decay_truth_pair(
    rig: RigParams,
    amplitudes_m: Mapping[str, float],
    f_hz: Mapping[str, float],
    *,
    iterations: int = 40,
    tol: float = 2e-3,
    initial: Mapping[str, Mapping[str, Any]] | None = None,
    sides: Mapping[str, str] | None = None,
) -> dict[str, dict[str, Any]]:
    """True bounce and roll f_n, zeta of the simulated rig while both modes ring at given amplitudes.

    Parameters
    ----------
    rig : RigParams
        The test's rig (the simulator's nominal valves and its ``[simulator]`` table).
    amplitudes_m : Mapping
        ``{"bounce": A_b, "roll": A_r}``: body displacement amplitude of each mode at the strut
        [m], at the same instant of the decay.
    f_hz : Mapping
        Frequency of each mode [Hz] (the identified f_n).
    iterations : int
        Largest number of fixed-point iterations of flows and coefficients.
    tol : float
        Largest relative change of any coefficient (and seal damping) at which they stop.
    initial : Mapping, optional
        A previous result (its ``r_eq`` and ``seal_damping`` per mode) to start from, e.g. the
        neighbouring instant of the same decay.
    sides : Mapping, optional
        Per mode, the strut (``"left"``/``"right"``) whose body displacement ``amplitudes_m``
        measures (default left).

    Returns
    -------
    dict
        Per mode: ``f_n_hz``, ``zeta``, ``cylinder`` and ``accumulator`` (mean of the per-valve
        coefficients this mode sees), ``amplitude_m``.

    Notes
    -----
    A pulse with a lateral arm starts both modes, and every valve and seal then carries the sum
    of two oscillations.  Each mode's effective coefficient of a valve is its dual-input
    describing function (the first-harmonic gain one component sees in the presence of the
    other, :func:`_dual_input_gain`), which differs from the single-mode describing function of
    :func:`free_decay_truth` in both directions: a quadratic valve damps a mode harder when the
    other adds flow, a Coulomb seal softer.  The flows per mode are those of the damped mode
    itself at its complex root (:func:`hisrig.model.modes.mode_valve_flows`; a forced sine at
    the same frequency splits the flow between the cylinder and accumulator valves differently
    when zeta is 0.2-0.3); modes of the per-valve model with each mode's coefficients are the
    truth.
    """
    from hisrig.model.modes import find_modes, mode_valve_flows
    from hisrig.sim.config import simulator_config
    from hisrig.sim.valves import per_valve_model, valve_laws

    cfg = simulator_config(rig)
    law_c, law_a = valve_laws(rig, cfg)
    hyd = rig.hydraulics.arrangement != "none"
    valves = [v for v in CYLINDER_VALVES + ACCUMULATOR_VALVES
              if hyd and (rig.hydraulics.accumulator_active or not v.startswith("accumulator"))]
    nominal = {v: (rig.hydraulics.valves.accumulator if v.startswith("accumulator") else rig.hydraulics.valves.cylinder)
               for v in valves}
    valves = [v for v in valves if nominal[v] > 0]
    names = ("bounce", "roll")
    init = initial or {}
    r = {k: {v: float(init.get(k, {}).get("r_eq", {}).get(v, nominal[v])) for v in valves} for k in names}
    seal = {k: (float(init.get(k, {}).get("seal_damping", (0.0, 0.0))[0]),
                float(init.get(k, {}).get("seal_damping", (0.0, 0.0))[1])) for k in names}
    base = rig.vehicle.spring_damping

    def model_of(k: str) -> Any:
        c = seal[k]
        rr = rig.with_values({"vehicle.spring_damping": [base[0] + c[0], base[1] + c[1]]}) if any(c) else rig
        return per_valve_model(rr, r[k]) if valves else rr

    def mode_of(k: str) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = model_of(k)
            return _mode(find_modes(model, f_max_hz=4.0, verify=False), k) or _mode(find_modes(model, f_max_hz=30.0), k)

    modes = {k: mode_of(k) for k in names}
    if any(m is None for m in modes.values()):
        raise ValueError(f"the model of {rig.name!r} has no bounce and roll modes below 30 Hz")
    done, converged = 0, not ((valves or cfg.seal_friction > 0) and hyd)
    while not converged and done < iterations:
        done += 1
        change = 0.0
        flow: dict[str, dict[str, float]] = {}
        vel: dict[str, tuple[float, float]] = {}
        for k in names:
            # the damped mode's own valve flows and strut velocities at its complex root
            per_m = mode_valve_flows(model_of(k), modes[k], (sides or {}).get(k, "left"))
            flow[k] = {v: abs(per_m[f"flow_valve_{v}"]) * amplitudes_m[k] for v in valves}
            vel[k] = (abs(per_m["strut_vel_left"]) * amplitudes_m[k], abs(per_m["strut_vel_right"]) * amplitudes_m[k])
        for v in valves:
            law = law_a if v.startswith("accumulator") else law_c
            gb, gr = _dual_input_gain(law.pressure_drop, flow["bounce"][v], flow["roll"][v], law.q_t)
            for k, g in (("bounce", gb), ("roll", gr)):
                if math.isfinite(g) and g > 0:
                    change = max(change, abs(math.log(g / r[k][v])))
                    r[k][v] = math.sqrt(r[k][v] * g)
        if cfg.seal_friction > 0:
            def f_seal(x: FloatArray) -> FloatArray:
                return cfg.seal_friction * np.tanh(x / cfg.seal_friction_velocity)

            cb, cr = [0.0, 0.0], [0.0, 0.0]
            for i in range(2):
                gb, gr = _dual_input_gain(f_seal, vel["bounce"][i], vel["roll"][i], cfg.seal_friction_velocity)
                cb[i] = gb if math.isfinite(gb) else 0.0
                cr[i] = gr if math.isfinite(gr) else 0.0
            new = {"bounce": (cb[0], cb[1]), "roll": (cr[0], cr[1])}
            change = max(change, *(abs(a - b) / (abs(a) + abs(b) + 1e-9) for k in names
                                   for a, b in zip(new[k], seal[k], strict=True)))
            seal = new
        modes = {k: mode_of(k) or modes[k] for k in names}
        if change < tol:
            converged = True
            break
    out = {}
    for k in names:
        cyl = [r[k][v] for v in valves if not v.startswith("accumulator")]
        acc = [r[k][v] for v in valves if v.startswith("accumulator")]
        out[k] = {"f_n_hz": float(modes[k].f_n_hz), "zeta": float(modes[k].zeta),
                  "cylinder": float(np.mean(cyl)) if cyl else math.nan,
                  "accumulator": float(np.mean(acc)) if acc else math.nan,
                  "amplitude_m": float(amplitudes_m[k]), "iterations": done, "converged": converged,
                  "r_eq": dict(r[k]),
                  "seal_damping": list(seal[k])}
    return out


def _program_of(kind: str, parameters: Mapping[str, Any]) -> Any:
    """The test's program rebuilt from its recorded parameters (the same seed: the same setpoints)."""
    import inspect

    from hisrig.drivers import programs

    makers: dict[str, Callable[..., Any]] = {
        "random": programs.random_program, "sine": programs.sine_program, "sweep": programs.sweep_program,
        "stepped-sine": programs.stepped_sine_program}
    maker = makers[kind]
    sig = inspect.signature(maker).parameters
    needed = {k for k, p in sig.items() if p.default is inspect.Parameter.empty} | ({"seed"} if kind == "random" else set())
    missing = needed - set(parameters)
    if missing:
        raise ValueError(f"the recorded {kind} parameters lack {sorted(missing)}: the program cannot be rebuilt")
    return maker(**{k: v for k, v in parameters.items() if k in sig})


def _program_windows(program: Any, kind: str) -> list[tuple[float, float, float | None]]:
    """Steady windows ``(t_a, t_b, f_hz or None)`` of a program, in program time [s]."""
    steps = {s.name: s.t_s for s in program.steps}
    ramp = float(program.parameters.get("ramp_s", 0.0) or 0.0)
    if kind == "stepped-sine":
        dwells = [s for s in program.steps if s.name == "dwell"]
        end = steps.get("excitation_end", program.duration_s)
        dwell = float(program.parameters.get("dwell_s", 2.0))
        settle = max(min(1.0, dwell / 3), ramp)
        out: list[tuple[float, float, float | None]] = []
        for i, d in enumerate(dwells):
            t1 = dwells[i + 1].t_s if i + 1 < len(dwells) else end
            out.append((d.t_s + settle, t1 - ramp, float(d.data["frequency_hz"])))
        return out
    t_a = steps["excitation_start"] + ramp
    t_b = steps.get("ramp_out", steps.get("excitation_end", program.duration_s))
    return [(t_a, t_b, float(program.parameters["frequency_hz"]) if kind == "sine" else None)]


def simulated_valve_truth(rig: RigParams, *, kind: str, parameters: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The simulator's equivalent linear valves under a forced test, from a noise-free re-run.

    The test's program is rebuilt from its recorded parameters and run through the simulator
    (:func:`hisrig.sim.experiments.simulate_setpoints`, no bus, no noise); over each steady window
    (the whole excitation, or each dwell of a stepped sine) every valve's coefficient is the
    linearisation of its quadratic law with its actual flow record, ``E[Q dp(Q)] / E[Q^2]``
    (:func:`hisrig.sim.valves.linearise_record`, exact for any flow distribution), and the seal
    friction's likewise.

    Returns
    -------
    list of dict
        Per window: ``window_s``, ``f_hz`` (None for broadband), ``r_eq`` and ``flow_rms`` per
        valve, ``seal_damping`` [N s/m] per strut, and the energy-weighted group coefficients.
    """
    from hisrig.sim.experiments import simulate_setpoints
    from hisrig.sim.valves import linearise_record

    program = _program_of(kind, parameters)
    windows = _program_windows(program, kind)
    valves = list(CYLINDER_VALVES + ACCUMULATOR_VALVES)
    if not rig.hydraulics.accumulator_active:
        valves = list(CYLINDER_VALVES)
    names = [f"valve_flow_{v}" for v in valves] + ["strut_vel_left", "strut_vel_right"]
    rec = simulate_setpoints(rig, program.setpoints, program.dt, signals=names,
                             window_s=(windows[0][0], windows[-1][1]))
    out = []
    for t_a, t_b, f in windows:
        sel = (rec["t"] >= t_a) & (rec["t"] < t_b)
        eq = linearise_record(rig, {v: rec[f"valve_flow_{v}"][sel] for v in valves},
                              (rec["strut_vel_left"][sel], rec["strut_vel_right"][sel]))
        out.append({"window_s": [t_a, t_b], "f_hz": f, "r_eq": dict(eq.r_eq), "flow_rms": dict(eq.q_amplitude),
                    "seal_damping": list(eq.seal_damping), "cylinder": eq.cylinder, "accumulator": eq.accumulator})
    return out


def rerun_transmissibility(rig: RigParams, *, kind: str, parameters: Mapping[str, Any], nperseg: int) -> Any:
    """The transmissibility estimate of a noise-free re-run of a broadband forced test (pseudo-true data).

    The program is rebuilt from its recorded parameters and run through the simulator at 1 kHz
    without bus or sensor noise; over its steady window the same H1 estimate as for the recording
    (:func:`analyse_forced`) is formed.  The valve fit of these estimates gives the pseudo-true
    coefficients that the fit of the recording should cover.  None for stepped sines.
    """
    from hisrig.identification import body_modal_signals, estimate_frf
    from hisrig.sim.experiments import simulate_setpoints

    if kind not in ("random", "sweep", "sine"):
        return None
    program = _program_of(kind, parameters)
    ((t_a, t_b, _f),) = _program_windows(program, kind)
    sub = max(1, round(program.dt / 1e-3))
    rec = simulate_setpoints(rig, program.setpoints, program.dt, signals=["road_left", *BODY], window_s=(t_a, t_b),
                             substeps=sub)
    bounce, roll = body_modal_signals(rec[BODY[0]], rec[BODY[1]], rig.vehicle.half_track)
    excitation = {"random": "random", "sweep": "sweep", "sine": "random"}[kind]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate_frf(rec["road_left"], np.vstack([bounce, roll]), sub / program.dt, nperseg=nperseg,
                            excitation=excitation, f_max_hz=25.0, output_names=list(FORCED_OUTPUTS))  # type: ignore[arg-type]


def truth_model(rig: RigParams, window: Mapping[str, Any]) -> Any:
    """The per-valve impedance model of one truth window (seal damping added to the struts)."""
    from hisrig.sim.valves import per_valve_model

    base = rig.vehicle.spring_damping
    c = window["seal_damping"]
    r = rig.with_values({"vehicle.spring_damping": [base[0] + c[0], base[1] + c[1]]}) if any(c) else rig
    return per_valve_model(r, window["r_eq"])


def truth_model_response(rig: RigParams, windows: Sequence[Mapping[str, Any]], f_hz: FloatArray,
                         outputs: Sequence[str]) -> Any:
    """The truth's transmissibilities on the estimate's lines (n_out, n_f), input ``road_left``.

    One per-valve linear model for a broadband window; for stepped-sine windows, each line takes
    the model of the dwell nearest in frequency.
    """
    from hisrig.model import frequency_response

    def model(w: Mapping[str, Any]) -> Any:
        return truth_model(rig, w)

    f = np.asarray(f_hz, dtype=float)
    h = np.zeros((len(outputs), f.size), dtype=complex)
    if len(windows) == 1 or any(w["f_hz"] is None for w in windows):
        fr = frequency_response(model(windows[0]), f, outputs=list(outputs))
        return np.vstack([fr.get(o, "road_left") for o in outputs])
    wf = np.array([w["f_hz"] for w in windows])
    nearest = np.argmin(np.abs(np.log(f[:, None] / wf[None, :])), axis=1)
    for j in np.unique(nearest):
        sel = nearest == j
        fr = frequency_response(model(windows[int(j)]), f[sel], outputs=list(outputs))
        h[:, sel] = np.vstack([fr.get(o, "road_left") for o in outputs])
    return h


def project_truth(tests: Sequence[Any], truth_h: Sequence[Any], *, per_test: bool) -> Any:
    """Fit the rig-file coefficients to the truth's transmissibilities (noise-free).

    The fitted model has one coefficient per valve group and no seal damping, the truth one R_eq
    per valve and the seal's: the fit of the identical procedure (same lines, weights, band) to
    the truth is what the identification of this test should find, i.e. the equivalent
    linearisation expressed in the rig file's parameters.
    """
    import dataclasses

    from hisrig.identification.valves import ValveTest, fit_valve_coefficients

    synth = [ValveTest(t.rig, dataclasses.replace(t.frf, h=np.asarray(h)), t.label) for t, h in
             zip(tests, truth_h, strict=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_valve_coefficients(tests[0].rig, synth, band_hz=FIT_BAND_HZ, per_test=per_test)


def forced_truth(rig: RigParams, *, kind: str, parameters: Mapping[str, Any], pad_rms_m: float,
                 pad_amplitude_m: float) -> dict[str, Any]:
    """Effective valve coefficients of the simulated rig under a forced test.

    ``windows`` holds the simulator's own linearisation (:func:`simulated_valve_truth`); the
    group coefficients ``hydraulics.valves.*`` are its energy-weighted means (the power the group
    dissipates).  For comparison, ``gaussian`` holds the harmonic balance of the linear model
    (:func:`~hisrig.sim.valves.equivalent_linear_rig`): Gaussian statistical linearisation with the
    measured pad RMS (random, sweep) or the describing function at the measured amplitude (sine,
    stepped sine at the mid-band frequency).  The projection onto the fitted parameters is added by
    :func:`analyse_forced` (``projected``).
    """
    from hisrig.sim.valves import RandomExcitation, SineExcitation, equivalent_linear_rig

    if kind in ("random", "sweep"):
        exc: Any = RandomExcitation(float(pad_rms_m), float(parameters["f_start_hz"]), float(parameters["f_end_hz"]),
                                    "left")
    elif kind == "sine":
        exc = SineExcitation(float(pad_amplitude_m), float(parameters["frequency_hz"]), "left")
    else:
        f = math.sqrt(float(parameters["f_start_hz"]) * float(parameters["f_end_hz"]))
        exc = SineExcitation(float(pad_amplitude_m), f, "left")
    eq = equivalent_linear_rig(rig, exc)
    windows = simulated_valve_truth(rig, kind=kind, parameters=parameters)
    w = windows[len(windows) // 2]
    return {
        "hydraulics.valves.cylinder": float(w["cylinder"]),
        "hydraulics.valves.accumulator": float(w["accumulator"]),
        "windows": windows,
        "gaussian": {
            "hydraulics.valves.cylinder": float(eq.cylinder),
            "hydraulics.valves.accumulator": float(eq.accumulator),
            "r_eq": dict(eq.r_eq), "flow": dict(eq.q_amplitude), "seal_damping": [float(x) for x in eq.seal_damping],
            "converged": bool(eq.converged),
        },
        "excitation": {"kind": kind, "pad_rms_m": float(pad_rms_m), "pad_amplitude_m": float(pad_amplitude_m)},
        "method": "noise-free re-run of the simulator with the test's program; per valve E[Q dp(Q)]/E[Q^2] "
                  "over the steady window; group value = energy-weighted mean",
        "rig_values": {
            "hydraulics.valves.cylinder": float(w["cylinder"]),
            "hydraulics.valves.accumulator": float(w["accumulator"]),
            "vehicle.spring_damping": [a + b for a, b in zip(rig.vehicle.spring_damping, w["seal_damping"],
                                                            strict=True)],
        },
    }


# ----------------------------------------------------------------------------- per test


def _collect(fn: Callable[[], Any]) -> tuple[Any, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn()
    msgs = []
    for w in caught:
        name = getattr(w.category, "name", w.category.__name__)
        msgs.append(f"{name}: {w.message}")
    return out, msgs


def _ci(x: Sequence[float]) -> list[float]:
    return [float(x[0]), float(x[1])]


def analyse_free_decay(rec: TestRecord, rig: RigParams) -> dict[str, Any]:
    """Free-decay identification of one test (JSON part and plot arrays)."""
    from hisrig.identification import fit_free_decay

    t_decay = rec.event("decay")
    if t_decay is None:
        t_decay = rec.event("step")
    if t_decay is None:
        raise ValueError(f"test {rec.name!r}: no 'decay' event in {rec.file}")
    t_end = rec.event("end", last=True) or float(rec.t[-1])
    sel = (rec.t >= t_decay) & (rec.t <= t_end)
    y = np.vstack([rec.signals[c][sel] for c in BODY])
    tt = rec.t[sel]
    fit, warns = _collect(lambda: fit_free_decay(tt, y, n_modes=2, channel_names=list(BODY)))
    modes = []
    for m in fit.modes:
        modes.append({
            "name": m.name, "f_n_hz": m.f_n_hz, "f_d_hz": m.f_d_hz, "zeta": m.zeta,
            "f_n_std": m.f_n_std, "zeta_std": m.zeta_std,
            "f_n_ci95": _ci(m.f_n_ci95), "zeta_ci95": _ci(m.zeta_ci95),
            "amplitude_range_m": [float(m.amplitude_range[0]), float(m.amplitude_range[1])],
            "amplitude_ref_m": float(getattr(m, "amplitude_ref", math.nan)),
            "amplitude_channel": m.amplitude_channel,
            "zeta_at_bound": bool(getattr(m, "at_bound", False)),
            "zeta_interval": str(getattr(m, "zeta_interval", "student_t")),
        })
    backbones = {}
    for name, bb in fit.zeta_vs_amplitude.items():
        backbones[name] = {
            "channel": bb.channel,
            "amplitude": np.asarray(bb.amplitude, dtype=float).tolist(),
            "zeta": np.asarray(bb.zeta, dtype=float).tolist(),
            "valid": np.asarray(bb.valid, dtype=bool).tolist(),
            "valid_range": [float(bb.valid_range[0]), float(bb.valid_range[1])],
            "zeta_std": np.asarray(bb.zeta_std, dtype=float).tolist(),
            "zeta_ci95": np.asarray(bb.zeta_ci95, dtype=float).tolist(),
        }
    doc: dict[str, Any] = {
        "test": rec.name,
        "kind": rec.kind,
        "file": rec.file,
        "conditions": dict(rec.spec.get("conditions", {})),
        "config": _config(rig),
        "excitation": {"method": rec.parameters.get("method"), "force_n": rec.parameters.get("force_n"),
                       "pulse_s": rec.parameters.get("pulse_s"), "roll_arm_m": rec.parameters.get("roll_arm_m")},
        "fit_window_s": [float(fit.t_start - rec.t[0]), float(fit.t_end - rec.t[0])],
        "fs_hz": fit.fs_hz,
        "method": fit.method,
        "residual_to_noise": fit.residual_to_noise,
        "cycles_above_10_sigma": fit.cycles_above_10_sigma,
        "noise_std_m": np.asarray(fit.noise_std).tolist(),
        "modes": modes,
        "zeta_vs_amplitude": backbones,
        "stabilisation": [
            {"order": r.order, "f_n_hz": list(r.f_n_hz), "zeta": list(r.zeta), "stable": list(r.stable)}
            for r in fit.stabilisation
        ],
        "warnings": sorted(set(list(fit.warnings) + warns)),
        "model_nominal": _model_modes(rig),
    }
    # approximate valve coefficients from the decay (Table 7.6)
    h = rig.hydraulics
    names = [m["name"] for m in modes]
    if h.arrangement != "none" and h.valves.cylinder > 0 and {"bounce", "roll"} <= set(names):
        from hisrig.identification.valves import fit_valves_to_damping

        mb = next(m for m in modes if m["name"] == "bounce")
        mr = next(m for m in modes if m["name"] == "roll")
        try:
            match, w2 = _collect(lambda: fit_valves_to_damping(
                rig, mb["zeta"], mr["zeta"], zeta_bounce_std=mb["zeta_std"], zeta_roll_std=mr["zeta_std"]))
            doc["valve_match"] = {
                "values": dict(match.values),
                "std": dict(match.std) if match.std is not None else None,
                "ci95": {k: list(v) for k, v in match.ci95.items()} if match.ci95 is not None else None,
                "zeta_model": dict(match.zeta_model),
                "f_n_model_hz": dict(match.f_n_model_hz),
                "at_bound": dict(match.at_bound),
                "equivalent_damping": dict(match.equivalent_damping),
                "warnings": list(match.warnings),
            }
            doc["warnings"] = sorted(set(doc["warnings"]) | set(w2))
        except Exception as err:  # noqa: BLE001 - reported, not fatal
            doc["valve_match"] = {"error": f"{type(err).__name__}: {err}"}
            doc["warnings"].append(f"valve_match: {err}")
    if rec.simulated:
        doc["truth"] = _free_decay_truth_doc(rig, modes, float(fit.t_end - fit.t_start))
        try:
            doc["pseudo_truth"] = pseudo_true_free_decay(rig, rec.parameters, n_modes=len(fit.modes))
        except Exception as err:  # noqa: BLE001 - reported as failed checks
            doc["pseudo_truth"] = {"error": f"{type(err).__name__}: {err}"}
    # plot arrays (decimated to 200 Hz)
    step = max(1, round(fit.fs_hz / 200.0))
    tp = tt[::step]
    recon = fit.reconstruct(tp)
    plot = {"t": (tp - tt[0]).tolist(), "y": y[:, ::step].tolist(), "fit": recon.tolist(), "channels": list(BODY)}
    return {"doc": doc, "plot": plot}


DECAY_TRUTH_SAMPLES = 8
"""Instants of a decay at which the two-mode truth is evaluated (each ~0.5 s of CPU)."""


def decay_path_truth(rig: RigParams, modes: Sequence[Mapping[str, Any]], window_s: float,
                     n: int = DECAY_TRUTH_SAMPLES) -> dict[str, dict[str, Any]] | None:
    """The f_n and zeta a linear fit of a two-mode decay of the simulated rig should find.

    Both modes ring at once, each with the fitted exponential envelope from its start amplitude;
    at ``n`` instants along the fit window the dual-input describing functions
    (:func:`free_decay_truth_pair`) give each mode's true f_n(t) and zeta(t).  A linear fit
    averages a varying decay rate (and frequency) with the kernel K(t) = int_t^T A(s)^2 (s - s_bar)
    ds of its own envelope (the weighted regression of ln A and of the phase on t; see
    :func:`hisrig.identification.free_decay.fit_free_decay`, ``amplitude_ref``); the truth is that
    kernel average of zeta(t) and f_n(t), valid for any damping law (the quadratic valves' zeta
    grows with amplitude, the Coulomb seals' falls), where the truth at one reference amplitude
    holds only for a damping linear in amplitude.

    Returns
    -------
    dict or None
        Per mode: ``zeta``, ``f_n_hz`` (kernel averages), ``path`` (the samples: ``t_s``,
        ``amplitude_m`` of both modes, ``zeta``, ``f_n_hz``), ``method``; None without both a
        bounce and a roll mode.
    """
    from hisrig.sim.config import simulator_config

    by = {m["name"]: m for m in modes if m["name"] in ("bounce", "roll")}
    if set(by) != {"bounce", "roll"} or not window_s > 0:
        return None
    a0 = {k: float(m["amplitude_range_m"][1]) for k, m in by.items()}
    if not all(math.isfinite(float(m["zeta"])) and math.isfinite(float(m["f_n_hz"])) for m in by.values()):
        raise ValueError("the identified zeta or f_n is not finite: no truth along the decay")
    sig = {k: max(float(m["zeta"]), 0.0) * 2.0 * math.pi * float(m["f_n_hz"]) for k, m in by.items()}
    if not all(math.isfinite(a) and a > 0 for a in a0.values()):
        raise ValueError(f"start amplitudes {a0} must be finite and > 0")
    # sample where the kernels carry their weight: up to the time both envelopes are down to 2 %
    t_hi = min(window_s, max((math.log(50.0) / v if v > 0 else window_s) for v in sig.values()))
    ts = t_hi * np.linspace(0.0, 1.0, n) ** 1.5
    f_id = {k: float(m["f_n_hz"]) for k, m in by.items()}
    sides = {k: ("right" if str(m.get("amplitude_channel", "")).endswith("right") else "left") for k, m in by.items()}
    samples: list[tuple[float, dict[str, float], dict[str, dict[str, Any]]]] = []
    for t in ts:
        amps = {k: a0[k] * math.exp(-sig[k] * t) for k in by}
        prev = samples[-1][2] if samples else None
        samples.append((float(t), amps, free_decay_truth_pair(rig, amps, f_id, initial=prev, sides=sides)))
    fine = np.linspace(0.0, window_s, 2000)
    out: dict[str, dict[str, Any]] = {}
    for k in by:
        w = np.exp(-2.0 * sig[k] * fine)
        s_bar = float(np.sum(w * fine) / np.sum(w))
        kern = np.maximum(np.cumsum((w * (fine - s_bar))[::-1])[::-1], 0.0)
        z = np.interp(fine, ts, [smp[2][k]["zeta"] for smp in samples])
        f = np.interp(fine, ts, [smp[2][k]["f_n_hz"] for smp in samples])
        z_avg, f_avg = float(np.sum(kern * z) / np.sum(kern)), float(np.sum(kern * f) / np.sum(kern))
        bias = describing_function_bias([smp[1][k] for smp in samples], [smp[2][k]["zeta"] for smp in samples],
                                        f_avg, a0[k], window_s, v_eps=simulator_config(rig).seal_friction_velocity)
        out[k] = {
            "zeta": z_avg + bias["zeta"], "f_n_hz": f_avg + bias["f_n_hz"],
            "zeta_describing_function": z_avg, "f_n_describing_function_hz": f_avg, "surrogate_bias": bias,
            "path": [{"t_s": t, "amplitude_m": amps, "zeta": res[k]["zeta"], "f_n_hz": res[k]["f_n_hz"],
                      "converged": res[k]["converged"]} for t, amps, res in samples],
            "converged": all(res[k]["converged"] for _t, _a, res in samples),
            "method": "kernel average along the decay of dual-input describing-function truths (both modes "
                      "ringing), corrected by a one-DOF surrogate for the describing functions' slow-decay bias",
        }
    return out


def _kernel_average(values_at: Callable[[FloatArray], FloatArray], a0: float, sig: float, window_s: float) -> float:
    """Average of ``values_at(t)`` with a linear fit's kernel for the envelope ``a0 exp(-sig t)``."""
    fine = np.linspace(0.0, window_s, 2000)
    w = np.exp(-2.0 * sig * fine)
    s_bar = float(np.sum(w * fine) / np.sum(w))
    kern = np.maximum(np.cumsum((w * (fine - s_bar))[::-1])[::-1], 0.0)
    return float(np.sum(kern * values_at(fine)) / np.sum(kern))


def describing_function_bias(amplitude_m: Sequence[float], zeta: Sequence[float], f_hz: float, a0: float,
                             window_s: float, *, v_eps: float = 1e-3) -> dict[str, float]:
    """Bias of the describing-function truth on a fast decay, from a one-DOF surrogate.

    Describing functions assume an amplitude that changes little per cycle; at zeta 0.2-0.3 it
    halves every half cycle, and the kernel average of zeta(A) then differs from what a linear fit
    of the decay finds by a few per cent.  The surrogate: ``zeta(A)`` along the path fitted as
    ``a + b A + c / max(A, v_eps / w)`` (non-negative: viscous, quadratic, Coulomb with a smoothed
    sign), realised as those physical forces on a one-DOF oscillator at ``f_hz`` released from
    ``a0``, integrated with :func:`scipy.integrate.solve_ivp` (independent of the rig simulator),
    then fitted noise-free down to 2 % of ``a0`` by :func:`hisrig.sim.fitting.fit_damped_sinusoids`
    (a least-squares damped sine independent of the identification code under test); the bias is
    that fit minus the same kernel-averaged describing function of the surrogate.

    Returns
    -------
    dict
        ``zeta`` and ``f_n_hz`` biases (fit minus describing-function truth) and the law
        coefficients ``a``, ``b`` [1/m], ``c`` [m].
    """
    from scipy.integrate import solve_ivp
    from scipy.optimize import nnls

    from hisrig.sim.fitting import fit_damped_sinusoids

    w = 2.0 * math.pi * f_hz
    amp = np.asarray(amplitude_m, dtype=float)
    floor = v_eps / w
    design = np.column_stack([np.ones_like(amp), amp, 1.0 / np.maximum(amp, floor)])
    (a, b, c), _ = nnls(design, np.asarray(zeta, dtype=float))
    cq = 2.0 * b * 3.0 * math.pi / 8.0          # zeta = cq (8 / 3 pi) A / 2
    fc = c * math.pi * w * w / 2.0               # zeta = 4 F / (pi w A) / (2 w)

    def rhs(_t: float, y: FloatArray) -> list[float]:
        x, v = y
        return [v, -2.0 * a * w * v - cq * abs(v) * v - fc * math.tanh(v / v_eps) - w * w * x]

    fs = 1000.0
    t = np.arange(0.0, window_s, 1.0 / fs)
    sol = solve_ivp(rhs, (0.0, float(t[-1])), [a0, 0.0], t_eval=t, method="LSODA", rtol=1e-8,
                    atol=1e-12 * a0)
    # the surrogate's noise-free record down to 2 % of its start, fitted by the simulator package's own
    # damped-sinusoid least squares (hisrig.sim.fitting, not the identification code under test)
    x = sol.y[0]
    keep = np.abs(x) <= a0 * 1.0001
    last = int(np.nonzero(np.abs(x) > 0.02 * a0)[0][-1]) + 1 if np.any(np.abs(x) > 0.02 * a0) else t.size
    z0 = float(np.clip(a + b * a0 + c / max(a0, floor), 1e-3, 0.9))
    fit = fit_damped_sinusoids(t[:last][keep[:last]], x[:last][keep[:last]], [(f_hz, z0)])
    m = fit.modes[0]
    sig = max(m.zeta, 0.0) * 2.0 * math.pi * m.f_n_hz
    env0 = float(m.amplitude)

    def zeta_df(tt: FloatArray) -> FloatArray:
        env = env0 * np.exp(-sig * tt)
        return np.asarray(a + b * env + c / np.maximum(env, floor))

    z_kernel = _kernel_average(zeta_df, env0, sig, t[last - 1])
    return {"zeta": float(m.zeta - z_kernel), "f_n_hz": float(m.f_n_hz - f_hz), "a": float(a), "b": float(b),
            "c": float(c)}


def pseudo_true_free_decay(rig: RigParams, parameters: Mapping[str, Any], *, n_modes: int = 2) -> dict[str, Any]:
    """What the identification finds on the simulator's noise-free decay: the pseudo-true values.

    The test's free-decay program is rebuilt from its recorded parameters and re-run through the
    simulator (:func:`hisrig.sim.experiments.simulate_setpoints` with the pulse or release
    action, no bus, no sensor noise, 1 kHz), and the same :func:`fit_free_decay` is applied from
    the ``decay`` step on.  A linear fit of an amplitude-dependent decay estimates a functional of
    the record, not a parameter of the simulator; its value on the noise-free record is the
    pseudo-true value that the fit's interval must cover (White 1982).  The physics of that
    value is checked separately against the equivalent linear rig (:func:`decay_path_truth`).

    Returns
    -------
    dict
        Per mode name: ``f_n_hz``, ``zeta``; plus ``method``.
    """
    import inspect

    from hisrig.drivers import programs
    from hisrig.identification import fit_free_decay
    from hisrig.sim.experiments import simulate_setpoints

    accepted = set(inspect.signature(programs.free_decay_program).parameters)
    missing = {"duration_s", "method"} - set(parameters)
    if missing:
        raise ValueError(f"the recorded free-decay parameters lack {sorted(missing)}")
    prog = programs.free_decay_program(**{k: v for k, v in parameters.items() if k in accepted})
    actions = [(st.t_s, str(st.action), dict(st.action_kwargs)) for st in prog.steps if st.action]
    t_decay = next((st.t_s for st in prog.steps if st.name in ("decay", "step")), 0.0)
    rec = simulate_setpoints(rig, prog.setpoints, prog.dt, signals=list(BODY), window_s=(t_decay, math.inf),
                             actions=actions, substeps=max(1, round(prog.dt / 1e-3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_free_decay(rec["t"], np.vstack([rec[c] for c in BODY]), n_modes=n_modes, channel_names=list(BODY))
    out: dict[str, Any] = {m.name: {"f_n_hz": float(m.f_n_hz), "zeta": float(m.zeta)} for m in fit.modes}
    out["method"] = ("the same fit on a noise-free re-run of the test's program through the simulator "
                     "(pseudo-true value)")
    return out


def _free_decay_truth_doc(rig: RigParams, modes: Sequence[Mapping[str, Any]],
                          window_s: float = math.nan) -> dict[str, Any]:
    out: dict[str, Any] = {}
    path = None
    if rig.hydraulics.arrangement != "none" and math.isfinite(window_s):
        try:
            path = decay_path_truth(rig, modes, window_s)
        except Exception as err:  # noqa: BLE001 - reported as failed checks, never silently dropped
            out["error"] = f"{type(err).__name__}: {err}"
    for m in modes:
        if m["name"] not in ("bounce", "roll"):
            continue
        lo, hi = m["amplitude_range_m"]
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > 0):
            continue
        # the upper half (in log amplitude) of the decay carries the weight of the NLS fit; the tail
        # is dominated by noise and, on the simulated rig, by the smoothed seal friction
        lo = max(lo, hi / 20.0)
        amps = [hi, math.sqrt(hi * math.sqrt(lo * hi)), math.sqrt(lo * hi)]
        a_ref = float(m.get("amplitude_ref_m", math.nan))
        has_ref = math.isfinite(a_ref) and a_ref > 0
        rows = free_decay_truth(rig, m["name"], [*amps, a_ref] if has_ref else amps, m["f_n_hz"])
        ref: dict[str, Any] | None = dict(rows.pop()) if has_ref else None
        if path is not None and ref is not None:
            ref = {**ref, **path[m["name"]]}
        z = [r["zeta"] for r in rows if math.isfinite(r["zeta"])]
        f = [r["f_n_hz"] for r in rows if math.isfinite(r["f_n_hz"])]
        out[m["name"]] = {
            "points": rows,
            "zeta_range": [min(z), max(z)] if z else [math.nan, math.nan],
            "f_n_range_hz": [min(f), max(f)] if f else [math.nan, math.nan],
            "at_reference": ref,
        }
    return out


def _model_modes(rig: RigParams) -> list[dict[str, Any]]:
    from hisrig.model.modes import find_modes

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes = find_modes(rig, f_max_hz=30.0)
    return [{"name": m.name, "f_n_hz": m.f_n_hz, "f_d_hz": m.f_d_hz, "zeta": m.zeta} for m in modes]


def _config(rig: RigParams) -> dict[str, Any]:
    h = rig.hydraulics
    return {
        "arrangement": h.arrangement,
        "mean_pressure_pa": h.mean_pressure,
        "line_diameter_m": h.line.diameter,
        "valves_cylinder": h.valves.cylinder,
        "valves_accumulator": h.valves.accumulator,
        "sprung_mass": rig.vehicle.sprung_mass,
        "roll_inertia": rig.vehicle.roll_inertia,
    }


def _steady_window(rec: TestRecord) -> tuple[float, float]:
    t_a = rec.event("excitation_start")
    t_b = rec.event("ramp_out") or rec.event("excitation_end")
    if t_a is None or t_b is None:
        raise ValueError(f"test {rec.name!r}: no excitation_start/excitation_end events in {rec.file}")
    ramp = float(rec.parameters.get("ramp_s", 0.0) or 0.0)
    return t_a + ramp, t_b


def analyse_forced(rec: TestRecord, rig: RigParams) -> dict[str, Any]:
    """Transmissibility estimate of one forced test (JSON part, the FrfEstimate, plot arrays)."""
    from hisrig.identification import body_modal_signals, estimate_frf, estimate_frf_stepped_sine

    x_all = rec.signals["road_left"]
    bounce, roll = body_modal_signals(rec.signals[BODY[0]], rec.signals[BODY[1]], rig.vehicle.half_track)
    y_all = np.vstack([bounce, roll])
    if rec.kind == "stepped-sine":
        dwells = [e for e in rec.events if e["name"] == "dwell"]
        t_end = rec.event("excitation_end") or float(rec.t[-1])
        steps = []
        for i, e in enumerate(dwells):
            t1 = dwells[i + 1]["t"] if i + 1 < len(dwells) else t_end
            steps.append((e["t"], t1, float(e["data"]["frequency_hz"])))
        dwell = float(rec.parameters.get("dwell_s", 2.0))
        frf, warns = _collect(lambda: estimate_frf_stepped_sine(
            rec.t, x_all, y_all, steps, settle_s=min(1.0, dwell / 3), output_names=list(FORCED_OUTPUTS)))
        ta, tb = steps[0][0], steps[-1][1]
    else:
        ta, tb = _steady_window(rec)
        sel = (rec.t >= ta) & (rec.t < tb)
        n = int(sel.sum())
        nperseg = NPERSEG if n >= 3 * NPERSEG else max(256, 2 ** int(math.log2(max(n // 3, 256))))
        excitation = {"random": "random", "sweep": "sweep", "sine": "random"}.get(rec.kind, "random")
        frf, warns = _collect(lambda: estimate_frf(
            x_all[sel], y_all[:, sel], rec.fs_hz, nperseg=nperseg, excitation=excitation,  # type: ignore[arg-type]
            f_max_hz=25.0, output_names=list(FORCED_OUTPUTS)))
    sel = (rec.t >= ta) & (rec.t < tb)
    pad = x_all[sel] - float(np.mean(x_all[sel]))
    pad_rms = float(np.sqrt(np.mean(pad**2)))
    pad_amp = float(np.max(np.abs(pad)))
    doc: dict[str, Any] = {
        "test": rec.name,
        "kind": rec.kind,
        "file": rec.file,
        "conditions": dict(rec.spec.get("conditions", {})),
        "config": _config(rig),
        "excitation": {"kind": rec.kind, "pad_rms_m": pad_rms, "pad_peak_m": pad_amp,
                       "parameters": dict(rec.parameters), "window_s": [ta, tb]},
        "estimator": {"estimator": frf.estimator, "window": frf.window, "nperseg": frf.nperseg,
                      "overlap": frf.overlap, "n_seg": frf.n_seg, "n_eff": frf.n_eff, "fs_hz": frf.fs_hz,
                      "df_hz": (frf.fs_hz / frf.nperseg) if frf.nperseg else None,
                      "coherence_threshold": frf.coherence_threshold},
        "outputs": {},
        "warnings": sorted(set(list(frf.warnings) + warns)),
        "sensor_jitter_s": rec.max_jitter_s,
    }
    for i, name in enumerate(frf.outputs):
        h = frf.h[i]
        band = (frf.f_hz >= 0.5) & (frf.f_hz <= 20.0)
        j = int(np.argmax(np.where(band, np.abs(h), -1)))
        doc["outputs"][name] = {
            "f_hz": frf.f_hz[band].tolist(), "re": h[band].real.tolist(), "im": h[band].imag.tolist(),
            "coherence": frf.coherence[i][band].tolist(), "mag_err": frf.mag_err[i][band].tolist(),
            "peak_f_hz": float(frf.f_hz[j]), "peak_mag": float(abs(h[j])),
            "mean_coherence_0.5_8hz": float(np.mean(frf.coherence[i][(frf.f_hz >= 0.5) & (frf.f_hz <= 8.0)]))
            if np.any((frf.f_hz >= 0.5) & (frf.f_hz <= 8.0)) else math.nan,
        }
    if rec.simulated:
        try:
            doc["truth"] = forced_truth(rig, kind=rec.kind, parameters=rec.parameters, pad_rms_m=pad_rms,
                                        pad_amplitude_m=pad_amp)
        except Exception as err:  # noqa: BLE001 - the truth is optional in the report
            doc["truth"] = {"error": f"{type(err).__name__}: {err}"}
        try:
            rerun = rerun_transmissibility(rig, kind=rec.kind, parameters=rec.parameters, nperseg=frf.nperseg)
        except Exception as err:  # noqa: BLE001 - reported as failed checks
            doc["pseudo_truth_error"] = f"{type(err).__name__}: {err}"
            rerun = None
        return {"doc": doc, "frf": frf, "frf_rerun": rerun}
    return {"doc": doc, "frf": frf}


def _rig_of(plan_rig: str, overrides: Mapping[str, Any]) -> RigParams:
    return load_rig(plan_rig, dict(overrides))


def analyse_test(job: Mapping[str, Any]) -> dict[str, Any]:
    """Identify one test (worker entry point; picklable arguments and result).

    Parameters
    ----------
    job : Mapping
        ``path``, ``entry`` (campaign-index entry), ``rig`` (plan rig), ``simulated``.

    Returns
    -------
    dict
        ``doc`` (JSON part), ``plot`` (arrays for figures), ``frf`` (forced tests), ``wall_s``,
        or ``error``.
    """
    t0 = time.perf_counter()
    entry = job["entry"]
    try:
        rec = load_test_record(job["path"], entry, simulated=bool(job["simulated"]))
        rig = _rig_of(job["rig"], rec.rig_overrides)
        if rec.kind == "free-decay":
            out = analyse_free_decay(rec, rig)
        elif rec.kind in ("random", "sweep", "sine", "stepped-sine"):
            out = analyse_forced(rec, rig)
        else:
            out = {"doc": {"test": rec.name, "kind": rec.kind, "file": rec.file, "warnings": [],
                           "note": "idle record: nothing to identify"}}
    except Exception as err:
        log.exception("analysis of %s failed", entry.get("name"))
        return {"error": f"{type(err).__name__}: {err}", "name": entry.get("name"), "wall_s": time.perf_counter() - t0}
    out["wall_s"] = time.perf_counter() - t0
    out["name"] = entry["name"]
    return out


# ----------------------------------------------------------------------------- across tests


@dataclass(frozen=True, slots=True)
class CampaignAnalysis:
    """Everything the report shows.

    Attributes
    ----------
    doc : dict
        The JSON document (``campaign``, ``free_decay``, ``transmissibility``, ``valve_fit``,
        ``modes``, ``checks``, ``warnings``, ``timing``).
    plots : Mapping[str, Any]
        Arrays for the figures: ``free_decay`` per test, ``frf`` per test (FrfEstimate),
        ``valve_fits`` (ValveFit per group), ``rigs`` (per test).
    """

    doc: dict[str, Any]
    plots: Mapping[str, Any]


def _param_doc(p: Any, truth: float | None = None, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    d = {"value": p.value, "std": p.std, "ci95": [float(p.ci95[0]), float(p.ci95[1])], "at_bound": bool(p.at_bound),
         "bounds": list(p.bounds), "equivalent_damping": p.equivalent_damping, "std_unscaled": p.std_unscaled,
         "std_scaled": p.std_scaled}
    if truth is not None:
        d["truth"] = truth
        d["truth_in_ci95"] = bool(p.ci95[0] <= truth <= p.ci95[1])
        d["error_percent"] = 100.0 * (p.value / truth - 1.0) if truth else math.nan
        d["error_sigma"] = (p.value - truth) / p.std if p.std > 0 else math.nan
    if extra:
        d.update(extra)
    return d


def _fit_doc(fit: Any) -> dict[str, Any]:
    return {
        "sse": fit.sse, "chi2": fit.chi2, "dof": fit.dof, "reduced_chi2": fit.reduced_chi2,
        "reduced_chi2_range": list(fit.reduced_chi2_range), "fit_percent": dict(fit.fit_percent),
        "fit_percent_by_test": {k: dict(v) for k, v in fit.fit_percent_by_test.items()},
        "correlation": np.asarray(fit.correlation).tolist(), "condition_number": fit.condition_number,
        "covariance_basis": fit.covariance_basis,
        "runs_total": {"runs": fit.runs_total.runs, "expected": fit.runs_total.expected, "z": fit.runs_total.z},
        "worst_lines": [list(w) for w in fit.worst_lines],
        "flow_levels": [dict(x) for x in fit.flow_levels],
        "settings": json.loads(json.dumps(fit.settings, default=str)),
        "n_evaluations": fit.n_evaluations,
        "warnings": list(fit.warnings),
    }


def _group_key(doc: Mapping[str, Any]) -> str:
    c = doc["config"]
    key = f"{c['arrangement']} d{c['line_diameter_m'] * 1e3:g}mm"
    mass = doc.get("conditions", {}).get("mass")
    return f"{key} {mass}" if mass else key


def _fit_group(ref: RigParams, tests: Sequence[Any], per_test: bool) -> tuple[Any, list[str]]:
    from hisrig.identification.valves import fit_valve_coefficients

    return _collect(lambda: fit_valve_coefficients(ref, tests, band_hz=FIT_BAND_HZ, per_test=per_test))


SENSITIVITY_BANDS_HZ = ((0.5, 3.0), FIT_BAND_HZ, (0.5, 15.0))
"""Fit bands of the band-sensitivity diagnostic [Hz]: body modes only, the default, up to 15 Hz."""


def _band_sensitivity(tests: Sequence[Any], members: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per-test fits over several bands: effective coefficients of a nonlinear rig depend on the band."""
    out: dict[str, Any] = {}
    for test, d in zip(tests, members, strict=True):
        rows: list[dict[str, Any]] = []
        for band in SENSITIVITY_BANDS_HZ:
            try:
                fit = _fit_band(test, band)
            except Exception as err:  # noqa: BLE001 - a diagnostic; reported
                rows.append({"band_hz": list(band), "error": f"{type(err).__name__}: {err}"})
                continue
            rows.append({"band_hz": list(band), "reduced_chi2": fit.reduced_chi2,
                         "parameters": {p.key: {"value": p.value, "std": p.std, "ci95": list(p.ci95)}
                                        for p in fit.parameters}})
        out[d["test"]] = rows
    return out


def _fit_band(test: Any, band: tuple[float, float]) -> Any:
    from hisrig.identification.valves import fit_valve_coefficients

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the warnings of the main fit are reported; these are diagnostics
        return fit_valve_coefficients(test.rig, [test], band_hz=band)


TRUTH_KIND_VALVES = (
    "the simulator's equivalent linearisation at the test amplitude: per valve E[Q dp(Q)]/E[Q^2] over the "
    "test's steady window (noise-free re-run of its program), seal friction likewise; projected onto the rig "
    "file's group coefficients by the same fit to that per-valve model's noise-free transmissibilities")


def _projections(members: Sequence[Mapping[str, Any]], tests: Sequence[Any],
                 rigs: Mapping[str, RigParams]) -> dict[str, Any]:
    """The truth of the valve fits of one group: ``{"joint": ValveFit, "per_test": ValveFit}``."""
    if not all("windows" in d.get("truth", {}) for d in members):
        return {}
    try:
        truth_h = [truth_model_response(rigs[d["test"]], d["truth"]["windows"], t.frf.f_hz, t.frf.outputs)
                   for d, t in zip(members, tests, strict=True)]
        return {"joint": project_truth(tests, truth_h, per_test=False),
                "per_test": project_truth(tests, truth_h, per_test=True)}
    except Exception as err:  # noqa: BLE001 - the truth is optional in the report
        return {"error": f"{type(err).__name__}: {err}"}


def fit_valve_groups(forced: Sequence[Mapping[str, Any]], rigs: Mapping[str, RigParams],
                     frfs: Mapping[str, Any],
                     reruns: Mapping[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The valve fit per group (arrangement, line, mass) jointly over pressures, and per test.

    Returns
    -------
    docs : dict
        ``groups``: {group: {"tests", "joint": {...}, "per_test": {test: {...}}}}.
    fits : dict
        The ValveFit objects: ``{group: {"joint": fit, "per_test": fit}}``.
    """
    from hisrig.identification.valves import ValveTest

    groups: dict[str, list[Mapping[str, Any]]] = {}
    for d in forced:
        if d["config"]["arrangement"] == "none" or d["config"]["valves_cylinder"] <= 0:
            continue
        groups.setdefault(_group_key(d), []).append(d)
    docs: dict[str, Any] = {}
    fits: dict[str, Any] = {}
    for g, members in groups.items():
        members = sorted(members, key=lambda d: d["config"]["mean_pressure_pa"])
        tests = [ValveTest(rigs[d["test"]], frfs[d["test"]], d["test"]) for d in members]
        ref = rigs[members[0]["test"]]
        gdoc: dict[str, Any] = {"tests": [d["test"] for d in members],
                                "mean_pressure_pa": [d["config"]["mean_pressure_pa"] for d in members]}
        gfit: dict[str, Any] = {}
        projections = _projections(members, tests, rigs)
        if "error" in projections:
            gdoc["truth_error"] = projections.pop("error")
        pseudo: dict[str, Any] = {}
        if reruns and all(d["test"] in reruns for d in members):
            rt = [ValveTest(rigs[d["test"]], reruns[d["test"]], d["test"]) for d in members]
            for mode_, per_test_ in (("joint", False), ("per_test", True)):
                try:
                    pseudo[mode_] = _fit_group(ref, rt, per_test_)[0]
                except Exception as err:  # noqa: BLE001 - reported as failed checks
                    gdoc["pseudo_truth_error"] = f"{type(err).__name__}: {err}"
        for mode, per_test in (("joint", False), ("per_test", True)):
            try:
                fit, warns = _fit_group(ref, tests, per_test)
            except Exception as err:  # noqa: BLE001 - reported in the document, the other group goes on
                gdoc[mode] = {"error": f"{type(err).__name__}: {err}"}
                continue
            gfit[mode] = fit
            fdoc = _fit_doc(fit)
            fdoc["warnings"] = sorted(set(fdoc["warnings"]) | set(warns))
            params: dict[str, Any] = {}
            proj = projections.get(mode)
            for p in fit.parameters:
                truth = None
                extra: dict[str, Any] = {}
                if proj is not None:
                    truth = proj.value(p.key, p.test)
                    extra["truth_kind"] = TRUTH_KIND_VALVES
                    tests_of = [p.test] if p.test is not None else [d["test"] for d in members]
                    ts = [next(d for d in members if d["test"] == t).get("truth", {}) for t in tests_of]
                    ew = [t.get(p.key) for t in ts if t.get(p.key) is not None]
                    gs = [t.get("gaussian", {}).get(p.key) for t in ts if t.get("gaussian", {}).get(p.key) is not None]
                    if ew:
                        extra["truth_energy_weighted"] = ew[0] if len(ew) == 1 else [min(ew), max(ew)]
                    if gs:
                        extra["truth_gaussian_balance"] = gs[0] if len(gs) == 1 else [min(gs), max(gs)]
                if mode in pseudo:
                    pv = pseudo[mode].value(p.key, p.test)
                    extra["pseudo_truth"] = pv
                    extra["pseudo_truth_in_ci95"] = bool(p.ci95[0] <= pv <= p.ci95[1])
                params[p.name] = _param_doc(p, truth, extra)
            fdoc["parameters"] = params
            gdoc[mode] = fdoc
        gdoc["band_sensitivity"] = _band_sensitivity(tests, members)
        docs[g] = gdoc
        fits[g] = gfit
    return {"groups": docs}, fits


def _fitted_modes(fits: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for g, gf in fits.items():
        fit = gf.get("per_test")
        if fit is None:
            continue
        for label, rig in zip(fit.tests, fit.fitted_rigs, strict=True):
            out[label] = {"group": g, "modes": _model_modes(rig)}
    return out


def _checks(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Identified against true values (simulated campaigns)."""
    checks: list[dict[str, Any]] = []
    for fd in doc["free_decay"]:
        if "truth" not in fd:       # not a simulated campaign
            continue
        truth = fd.get("truth") or {}
        for m in fd.get("modes", []):
            t = truth.get(m["name"])
            if m["name"] not in ("bounce", "roll"):
                continue
            if t is None or not t.get("at_reference") or ("path" not in t["at_reference"]
                                                          and "error" in truth):
                why = truth.get("error", "no truth for this mode")
                for q in ("zeta", "f_n [Hz]"):
                    checks.append({"what": f"{fd['test']}: {m['name']} {q}", "identified": m.get(
                        "zeta" if q == "zeta" else "f_n_hz"), "ci95": m.get("zeta_ci95" if q == "zeta" else "f_n_ci95"),
                        "truth": None, "truth_kind": f"truth unavailable: {why}", "pass": False})
                continue
            ref = t["at_reference"]
            pt = (fd.get("pseudo_truth") or {}).get(m["name"])
            for q, val, ci, key in (("zeta", m["zeta"], m["zeta_ci95"], "zeta"),
                                    ("f_n [Hz]", m["f_n_hz"], m["f_n_ci95"], "f_n_hz")):
                tv = pt.get(key) if pt else None
                checks.append({
                    "what": f"{fd['test']}: {m['name']} {q} (pseudo-true)", "identified": val, "ci95": ci,
                    "truth": tv, "check": "pseudo-true",
                    "truth_kind": (f"{q.split()[0]} found by the same fit on a noise-free re-run of the test"
                                   if tv is not None else "truth unavailable: "
                                   + str((fd.get("pseudo_truth") or {}).get("error", "no such mode in the re-run"))),
                    "pass": bool(tv is not None and math.isfinite(tv) and ci[0] <= tv <= ci[1]),
                })
            how = ("averaged along the decay with the fit's kernel, both modes ringing (dual-input describing "
                   "functions of the valves and seals)" if "path" in ref else
                   f"at the fit's reference amplitude {ref['amplitude_m'] * 1e3:.3g} mm on {m['amplitude_channel']}")
            kind = (f"of the equivalent linear rig {how}; the decay spans "
                    f"{m['amplitude_range_m'][0] * 1e3:.3g}-{m['amplitude_range_m'][1] * 1e3:.3g} mm")
            for q, val, ci, tr in (("zeta", m["zeta"], m["zeta_ci95"], ref["zeta"]),
                                   ("f_n [Hz]", m["f_n_hz"], m["f_n_ci95"], ref["f_n_hz"])):
                checks.append({
                    "what": f"{fd['test']}: {m['name']} {q}", "identified": val, "ci95": ci, "truth": tr,
                    "truth_range": t["zeta_range"] if q == "zeta" else t["f_n_range_hz"],
                    "truth_kind": f"{q.split()[0]} {kind}",
                    "pass": bool(math.isfinite(tr) and ci[0] <= tr <= ci[1]),
                })
    for g, gd in doc["valve_fit"]["groups"].items():
        simulated = any("truth" in d for d in doc.get("transmissibility", []) if d.get("test") in gd.get("tests", []))
        for mode in ("per_test", "joint"):
            for name, p in gd.get(mode, {}).get("parameters", {}).items():
                if p.get("truth") is None:
                    if simulated:
                        checks.append({"what": f"{g}: {name}" + ("" if mode == "per_test" else " (joint)"),
                                       "identified": p["value"], "ci95": p["ci95"], "truth": None,
                                       "truth_kind": f"truth unavailable: {gd.get('truth_error', 'no truth')}",
                                       "pass": False})
                    continue
                label = name if mode == "per_test" else f"{name} (joint)"
                if simulated:
                    pv = p.get("pseudo_truth")
                    checks.append({
                        "what": f"{g}: {label} (pseudo-true)", "identified": p["value"], "ci95": p["ci95"],
                        "truth": pv, "check": "pseudo-true",
                        "truth_kind": ("the same fit on noise-free re-runs of the tests" if pv is not None else
                                       "truth unavailable: " + str(gd.get("pseudo_truth_error", "no re-run"))),
                        "pass": bool(pv is not None and p["ci95"][0] <= pv <= p["ci95"][1]),
                    })
                checks.append({
                    "what": f"{g}: {label}", "identified": p["value"], "ci95": p["ci95"], "truth": p["truth"],
                    "truth_energy_weighted": p.get("truth_energy_weighted"),
                    "truth_kind": p.get("truth_kind", TRUTH_KIND_VALVES), "pass": bool(p["truth_in_ci95"]),
                })
    return checks


def analyse_campaign(
    out_dir: str | Path,
    *,
    jobs: int = 1,
    progress: Callable[[str, int, int], None] | None = None,
) -> CampaignAnalysis:
    """Analyse every complete test of a campaign folder.

    Parameters
    ----------
    out_dir : path
        Campaign folder (with ``campaign.json``).
    jobs : int
        Worker processes for the per-test identification.
    progress : callable, optional
        ``progress(stage, done, total)``.

    Raises
    ------
    ValueError
        No campaign index, or no complete test.
    """
    from hisrig.campaign.runner import CampaignIndex

    t_start = time.perf_counter()
    folder = Path(out_dir)
    index = CampaignIndex.load(folder)
    if index is None:
        raise ValueError(f"{folder}: no campaign index ({folder / 'campaign.json'}); run the campaign first")
    simulated = bool(index.doc["simulated"])
    entries = [e for e in index.tests if e["status"] == "complete" and e.get("file")]
    missing = [e["name"] for e in index.tests if e not in entries]
    if not entries:
        raise ValueError(f"{folder}: no complete test to analyse (run or resume the campaign)")
    jobs_list = [{"path": str(folder / e["file"]), "entry": e, "rig": index.doc["rig"], "simulated": simulated}
                 for e in entries]
    results: list[dict[str, Any]] = []
    if jobs > 1 and len(jobs_list) > 1:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            for i, r in enumerate(pool.map(analyse_test, jobs_list)):
                results.append(r)
                if progress is not None:
                    progress("identify", i + 1, len(jobs_list))
    else:
        for i, j in enumerate(jobs_list):
            results.append(analyse_test(j))
            if progress is not None:
                progress("identify", i + 1, len(jobs_list))
    t_ident = time.perf_counter() - t_start
    free_decay, forced, errors = [], [], []
    plots: dict[str, Any] = {"free_decay": {}, "frf": {}, "rigs": {}, "valve_fits": {}}
    reruns: dict[str, Any] = {}
    for r in results:
        if "error" in r:
            errors.append({"test": r["name"], "error": r["error"]})
            continue
        d = r["doc"]
        if d["kind"] == "free-decay":
            free_decay.append(d)
            plots["free_decay"][d["test"]] = r["plot"]
        elif "frf" in r:
            forced.append(d)
            plots["frf"][d["test"]] = r["frf"]
            if r.get("frf_rerun") is not None:
                reruns[d["test"]] = r["frf_rerun"]
    overrides = {e["name"]: e["spec"]["overrides"] for e in entries}
    rigs = {d["test"]: _rig_of(index.doc["rig"], overrides[d["test"]]) for d in forced}
    plots["rigs"] = rigs
    if progress is not None:
        progress("valve fit", 0, 1)
    t_fit0 = time.perf_counter()
    valve_doc, fits = fit_valve_groups(forced, rigs, plots["frf"], reruns) if forced else ({"groups": {}}, {})
    plots["valve_fits"] = fits
    t_fit = time.perf_counter() - t_fit0
    if progress is not None:
        progress("valve fit", 1, 1)
    # the truth model responses (simulated): equivalent linear rig per forced test
    if simulated:
        for d in forced:
            t = d.get("truth", {})
            if t.get("windows"):
                with contextlib.suppress(Exception):
                    plots["rigs"][d["test"] + "#truth"] = truth_model(rigs[d["test"]], t["windows"][len(t["windows"]) // 2])
    warnings_all = []
    for d in free_decay + forced:
        warnings_all += [{"test": d["test"], "warning": w} for w in d.get("warnings", [])]
    for g, gd in valve_doc["groups"].items():
        for mode in ("joint", "per_test"):
            for w in gd.get(mode, {}).get("warnings", []):
                warnings_all.append({"test": f"valve fit {g} ({mode})", "warning": w})
    doc: dict[str, Any] = {
        "campaign": {
            "dir": str(folder), "plan": index.doc["plan"]["name"], "plan_source": index.doc["plan"]["source"],
            "description": index.doc["plan"].get("description", ""),
            "simulated": simulated, "seed": index.doc["seed"], "rig": index.doc["rig"],
            "tests": [{"name": e["name"], "kind": e["kind"], "file": e.get("file"), "status": e["status"],
                       "conditions": e["spec"].get("conditions", {})} for e in index.tests],
            "not_analysed": missing,
        },
        "free_decay": free_decay,
        "transmissibility": forced,
        "valve_fit": valve_doc,
        "modes": {"nominal": _model_modes(load_rig(index.doc["rig"], {})), "fitted": _fitted_modes(fits)},
        "errors": errors,
        "warnings": warnings_all,
        "timing": {"identify_s": t_ident, "valve_fit_s": t_fit,
                   "per_test_s": {r["name"]: r.get("wall_s") for r in results}},
    }
    doc["checks"] = _checks(doc) if simulated else []
    doc["timing"]["total_s"] = time.perf_counter() - t_start
    return CampaignAnalysis(doc, plots)
