"""The simulator's effective valve coefficients under a forced test, and what a fit should find.

A forced test of the simulated rig drives its quadratic valves at the test amplitude:
:func:`simulated_valve_truth` linearises every valve's law with its flow record from a noise-free
re-run of the test's program, :func:`forced_truth` adds the harmonic balance of the linear model
for comparison, :func:`truth_model_response` is the per-valve linear model's transmissibility and
:func:`project_truth` its projection onto the rig file's group coefficients by the valve fit.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from hisrig._typing import FloatArray
from hisrig.model.params import RigParams
from hisrig.sim.truth._common import BODY, FORCED_OUTPUTS, ProgramLike
from hisrig.sim.valves import ACCUMULATOR_VALVES, CYLINDER_VALVES

__all__ = [
    "forced_truth",
    "program_windows",
    "project_truth",
    "rerun_transmissibility",
    "simulated_valve_truth",
    "truth_model",
    "truth_model_response",
]


def program_windows(program: ProgramLike) -> list[tuple[float, float, float | None]]:
    """Steady windows ``(t_a, t_b, f_hz or None)`` of a program, in program time [s].

    The whole excitation after its ramp in (up to the ramp out), or each dwell of a stepped sine
    where its estimate analyses it (:func:`hisrig.identification.frf.sine_dwell_windows`, the
    same rule); ``f_hz`` is the sine's or the dwell's frequency, None for broadband.
    """
    kind = program.kind
    steps = {s.name: s.t_s for s in program.steps}
    ramp = float(program.parameters.get("ramp_s", 0.0) or 0.0)
    if kind == "stepped-sine":
        from hisrig.identification.frf import sine_dwell_windows

        dwells = [(s.t_s, float(s.data["frequency_hz"])) for s in program.steps if s.name == "dwell"]
        return list(sine_dwell_windows(dwells, steps.get("excitation_end", program.duration_s), ramp_s=ramp))
    t_a = steps["excitation_start"] + ramp
    t_b = steps.get("ramp_out", steps.get("excitation_end", program.duration_s))
    return [(t_a, t_b, float(program.parameters["frequency_hz"]) if kind == "sine" else None)]

def simulated_valve_truth(rig: RigParams, program: ProgramLike) -> list[dict[str, Any]]:
    """The simulator's equivalent linear valves under a forced test, from a noise-free re-run.

    The test's program (rebuilt from its recorded parameters) is run through the simulator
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

    windows = program_windows(program)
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

def rerun_transmissibility(rig: RigParams, program: ProgramLike, *, nperseg: int) -> Any:
    """The transmissibility estimate of a noise-free re-run of a broadband forced test (pseudo-true data).

    The test's program is run through the simulator at 1 kHz without bus or sensor noise; over
    its steady window the same H1 estimate as for the recording
    (:func:`hisrig.campaign.identify.analyse_forced`) is formed.  The valve fit of these estimates gives the pseudo-true
    coefficients that the fit of the recording should cover.  A multisine's re-run gets the
    same best linear approximation as its recording (its periods and realisations from the
    program's steps); None for stepped sines.
    """
    from hisrig.identification import body_modal_signals, estimate_frf
    from hisrig.sim.experiments import simulate_setpoints

    kind = program.kind
    if kind == "multisine":
        return _rerun_bla(rig, program)
    if kind not in ("random", "sweep", "sine"):
        return None
    ((t_a, t_b, _f),) = program_windows(program)
    sub = max(1, round(program.dt / 1e-3))
    rec = simulate_setpoints(rig, program.setpoints, program.dt, signals=["road_left", *BODY], window_s=(t_a, t_b),
                             substeps=sub)
    bounce, roll = body_modal_signals(rec[BODY[0]], rec[BODY[1]], rig.vehicle.half_track)
    excitation = {"random": "random", "sweep": "sweep", "sine": "random"}[kind]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate_frf(rec["road_left"], np.vstack([bounce, roll]), sub / program.dt, nperseg=nperseg,
                            excitation=excitation, f_max_hz=25.0, output_names=list(FORCED_OUTPUTS))  # type: ignore[arg-type]

def _rerun_bla(rig: RigParams, program: ProgramLike) -> Any:
    """The periodic BLA of a noise-free re-run of a multisine program at 1 kHz (its FrfEstimate)."""
    from hisrig.identification import body_modal_signals
    from hisrig.identification.periodic import estimate_frf_periodic, period_layout
    from hisrig.sim.experiments import simulate_setpoints

    sub = max(1, round(program.dt / 1e-3))
    fs = sub / program.dt
    period = float(program.parameters["period_s"])
    rec = simulate_setpoints(rig, program.setpoints, program.dt, signals=["road_left", *BODY], substeps=sub)
    events = [{"name": st.name, "t": st.t_s, "data": st.data} for st in program.steps]
    n, blocks, lines = period_layout(rec["t"], fs, events, period, time_key="t")
    bounce, roll = body_modal_signals(rec[BODY[0]], rec[BODY[1]], rig.vehicle.half_track)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate_frf_periodic(rec["road_left"], np.vstack([bounce, roll]), n / period, period,
                                     realisations=blocks, excited=lines, f_max_hz=25.0,
                                     output_names=list(FORCED_OUTPUTS)).estimate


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

def project_truth(tests: Sequence[Any], truth_h: Sequence[Any], *, per_test: bool,
                  band_hz: tuple[float, float]) -> Any:
    """Fit the rig-file coefficients to the truth's transmissibilities (noise-free).

    The fitted model has one coefficient per valve group and no seal damping, the truth one R_eq
    per valve and the seal's: the fit of the identical procedure (same lines, weights, band) to
    the truth is what the identification of this test should find, i.e. the equivalent
    linearisation expressed in the rig file's parameters.  ``band_hz`` is the fit band [Hz] of
    the identification being checked.
    """
    import dataclasses

    from hisrig.identification.valves import ValveTest, fit_valve_coefficients

    synth = [ValveTest(t.rig, dataclasses.replace(t.frf, h=np.asarray(h)), t.label) for t, h in
             zip(tests, truth_h, strict=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_valve_coefficients(tests[0].rig, synth, band_hz=band_hz, per_test=per_test)

def forced_truth(rig: RigParams, program: ProgramLike, *, pad_rms_m: float,
                 pad_amplitude_m: float) -> dict[str, Any]:
    """Effective valve coefficients of the simulated rig under a forced test.

    ``windows`` holds the simulator's own linearisation (:func:`simulated_valve_truth`); the
    group coefficients ``hydraulics.valves.*`` are its energy-weighted means (the power the group
    dissipates).  For comparison, ``gaussian`` holds the harmonic balance of the linear model
    (:func:`~hisrig.sim.valves.equivalent_linear_rig`): Gaussian statistical linearisation with the
    measured pad RMS (random, sweep) or the describing function at the measured amplitude (sine,
    stepped sine at the mid-band frequency).  The projection onto the fitted parameters is added by
    :func:`hisrig.campaign.identify.analyse_forced` (``projected``).
    """
    from hisrig.sim.valves import RandomExcitation, SineExcitation, equivalent_linear_rig

    kind, parameters = program.kind, program.parameters
    if kind in ("random", "sweep"):
        exc: Any = RandomExcitation(float(pad_rms_m), float(parameters["f_start_hz"]), float(parameters["f_end_hz"]),
                                    "left")
    elif kind == "sine":
        exc = SineExcitation(float(pad_amplitude_m), float(parameters["frequency_hz"]), "left")
    else:
        f = math.sqrt(float(parameters["f_start_hz"]) * float(parameters["f_end_hz"]))
        exc = SineExcitation(float(pad_amplitude_m), f, "left")
    eq = equivalent_linear_rig(rig, exc)
    windows = simulated_valve_truth(rig, program)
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
