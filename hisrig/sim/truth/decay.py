"""The true bounce and roll f_n and zeta of the simulated rig during a free decay.

The simulator's quadratic valves and Coulomb seals make the damping depend on amplitude; a linear
fit of a decay estimates an average of it.  :func:`free_decay_truth` gives the single-mode
describing-function truth at given amplitudes, :func:`free_decay_truth_pair` the dual-input one
while both modes ring, :func:`decay_path_truth` the kernel average of that along the decay (what
a linear fit should find), corrected by :func:`describing_function_bias`;
:func:`pseudo_true_free_decay` is the same fit on a noise-free re-run of the test's program.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from hisrig._typing import FloatArray
from hisrig.model.params import RigParams
from hisrig.sim.truth._common import BODY, ProgramLike, mode_named
from hisrig.sim.valves import ACCUMULATOR_VALVES, CYLINDER_VALVES

__all__ = [
    "DECAY_TRUTH_SAMPLES",
    "decay_path_truth",
    "describing_function_bias",
    "free_decay_truth",
    "free_decay_truth_pair",
    "pseudo_true_free_decay",
]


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
            m = mode_named(find_modes(rig, f_max_hz=30.0), mode)
        return [{"f_n_hz": float(m.f_n_hz) if m is not None else math.nan,
                 "zeta": float(m.zeta) if m is not None else math.nan, "cylinder": float(cyl),
                 "accumulator": float(acc), "amplitude_m": float(a), "converged": True} for a in amplitudes_m]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = mode_named(find_modes(current, f_max_hz=30.0), mode)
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
                m = mode_named(find_modes(current, f_max_hz=30.0), mode) or m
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
            return mode_named(find_modes(model, f_max_hz=4.0, verify=False), k) or mode_named(find_modes(model, f_max_hz=30.0), k)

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
    then fitted noise-free down to 2 % of ``a0`` by the plain damped-sine least squares
    :func:`hisrig.identification.damped.fit_damped_sinusoids` (on noise-free data the
    least-squares optimum is a property of the record, not of the free-decay procedure under test:
    no ERA seeds, windows or noise model); the bias is that fit minus the same kernel-averaged
    describing function of the surrogate.

    Returns
    -------
    dict
        ``zeta`` and ``f_n_hz`` biases (fit minus describing-function truth) and the law
        coefficients ``a``, ``b`` [1/m], ``c`` [m].
    """
    from scipy.integrate import solve_ivp
    from scipy.optimize import nnls

    from hisrig.identification.damped import fit_damped_sinusoids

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
    # the surrogate's noise-free record down to 2 % of its start, fitted by the plain damped-sine
    # least squares from the known pole (not fit_free_decay's procedure)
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

def pseudo_true_free_decay(rig: RigParams, program: ProgramLike, *, n_modes: int = 2) -> dict[str, Any]:
    """What the identification finds on the simulator's noise-free decay: the pseudo-true values.

    The test's free-decay program (rebuilt from its recorded parameters) is re-run through the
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
    from hisrig.identification import fit_free_decay
    from hisrig.sim.experiments import simulate_setpoints

    prog = program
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
