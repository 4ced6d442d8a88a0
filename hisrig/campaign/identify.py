"""Identification of one test of a campaign: free decay or forced, with its truth when simulated.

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

For a simulated campaign the truth (:mod:`hisrig.sim.truth`) is added: the test's program is
rebuilt from its recorded parameters (:func:`hisrig.drivers.trajectories.rebuild_program`) and
re-run through the simulator.  :func:`analyse_test` is the worker entry point (picklable job and
result, :class:`TestAnalysis`).
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hisrig.campaign.records import TestRecord, load_test_record
from hisrig.drivers.trajectories import free_decay_window, rebuild_program
from hisrig.model.params import RigParams, load_rig
from hisrig.sim.truth import (
    BODY,
    FORCED_OUTPUTS,
    decay_path_truth,
    forced_truth,
    free_decay_truth,
    pseudo_true_free_decay,
    rerun_transmissibility,
)

__all__ = ["BLA_MODE_BAND_HZ", "NPERSEG", "TestAnalysis", "analyse_forced", "analyse_free_decay", "analyse_test",
           "bla_summary", "rig_of"]

log = logging.getLogger(__name__)

NPERSEG = 4096
"""Welch segment of the random tests (4.1 s at 1 kHz, 0.24 Hz lines)."""


@dataclass(frozen=True)
class TestAnalysis:
    """The identification of one test (the picklable result of :func:`analyse_test`).

    Attributes
    ----------
    name : str
        The test's name in the plan.
    wall_s : float
        Wall time of the analysis [s].
    doc : dict or None
        The test's part of the JSON document (``analysis.json``: ``free_decay`` or
        ``transmissibility`` entries); None when the analysis failed.
    plot : dict or None
        Arrays for the free-decay figures (``t``, ``y``, ``fit``, ``channels``).
    frf : FrfEstimate or None
        The transmissibility estimate of a forced test.
    frf_rerun : FrfEstimate or None
        The same estimate on the noise-free re-run of a simulated broadband test.
    error : str or None
        ``"TypeName: message"`` when the analysis failed.
    """

    __test__ = False

    name: str
    wall_s: float
    doc: dict[str, Any] | None = None
    plot: dict[str, Any] | None = None
    frf: Any = None
    frf_rerun: Any = None
    error: str | None = None


def collect_warnings(fn: Callable[[], Any]) -> tuple[Any, list[str]]:
    """``fn()`` and the warnings it raised, as ``"Name: message"`` strings."""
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
    """Free-decay identification of one test: ``{"doc": JSON part, "plot": arrays}``."""
    from hisrig.identification import fit_free_decay

    t_decay, t_end = free_decay_window(rec.events, time_key="t")
    if t_decay is None:
        raise ValueError(f"test {rec.name!r}: no 'decay' event in {rec.file}")
    t_end = t_end or float(rec.t[-1])
    sel = (rec.t >= t_decay) & (rec.t <= t_end)
    y = np.vstack([rec.signals[c][sel] for c in BODY])
    tt = rec.t[sel]
    fit, warns = collect_warnings(lambda: fit_free_decay(tt, y, n_modes=2, channel_names=list(BODY)))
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
        **_test_header(rec, rig),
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
        "model_nominal": model_modes(rig),
    }
    # approximate valve coefficients from the decay (Table 7.6)
    h = rig.hydraulics
    names = [m["name"] for m in modes]
    if h.arrangement != "none" and h.valves.cylinder > 0 and {"bounce", "roll"} <= set(names):
        from hisrig.identification.valves import fit_valves_to_damping

        mb = next(m for m in modes if m["name"] == "bounce")
        mr = next(m for m in modes if m["name"] == "roll")
        try:
            match, w2 = collect_warnings(lambda: fit_valves_to_damping(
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
            program = rebuild_program("free-decay", rec.parameters)
            doc["pseudo_truth"] = pseudo_true_free_decay(rig, program, n_modes=len(fit.modes))
        except Exception as err:  # noqa: BLE001 - reported as failed checks
            doc["pseudo_truth"] = {"error": f"{type(err).__name__}: {err}"}
    # plot arrays (decimated to 200 Hz)
    step = max(1, round(fit.fs_hz / 200.0))
    tp = tt[::step]
    recon = fit.reconstruct(tp)
    plot = {"t": (tp - tt[0]).tolist(), "y": y[:, ::step].tolist(), "fit": recon.tolist(), "channels": list(BODY)}
    return {"doc": doc, "plot": plot}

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

def model_modes(rig: RigParams) -> list[dict[str, Any]]:
    """The impedance model's modes below 30 Hz as JSON rows (``name``, ``f_n_hz``, ``f_d_hz``, ``zeta``)."""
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


def _test_header(rec: TestRecord, rig: RigParams) -> dict[str, Any]:
    """The first keys of a test's analysis document: the test, its kind, file, conditions, rig."""
    return {
        "test": rec.name,
        "kind": rec.kind,
        "file": rec.file,
        "conditions": dict(rec.spec.get("conditions", {})),
        "config": _config(rig),
    }

def _steady_window(rec: TestRecord) -> tuple[float, float]:
    t_a = rec.event("excitation_start")
    t_b = rec.event("ramp_out") or rec.event("excitation_end")
    if t_a is None or t_b is None:
        raise ValueError(f"test {rec.name!r}: no excitation_start/excitation_end events in {rec.file}")
    ramp = float(rec.parameters.get("ramp_s", 0.0) or 0.0)
    return t_a + ramp, t_b

def analyse_forced(rec: TestRecord, rig: RigParams) -> dict[str, Any]:
    """Transmissibility estimate of one forced test: ``{"doc": JSON part, "frf": FrfEstimate}``.

    A simulated test adds ``frf_rerun``, the estimate on its noise-free re-run (None for a stepped
    sine, a multisine or when the re-run failed); a multisine adds ``plot``, its
    :class:`~hisrig.identification.periodic.PeriodicFrf` (the best linear approximation with its
    noise and nonlinear-distortion levels).
    """
    from hisrig.identification import body_modal_signals, estimate_frf, estimate_frf_stepped_sine
    from hisrig.identification.frf import sine_dwell_windows

    bla = None              # a multisine's PeriodicFrf (noise, distortion, non-excited lines)
    x_all = rec.signals["road_left"]
    bounce, roll = body_modal_signals(rec.signals[BODY[0]], rec.signals[BODY[1]], rig.vehicle.half_track)
    y_all = np.vstack([bounce, roll])
    if rec.kind == "stepped-sine":
        dwells = [(e["t"], float(e["data"]["frequency_hz"])) for e in rec.events if e["name"] == "dwell"]
        t_end = rec.event("excitation_end") or float(rec.t[-1])
        # the truth (hisrig.sim.truth.program_windows) takes the same windows of the program
        steps = sine_dwell_windows(dwells, t_end, ramp_s=float(rec.parameters.get("ramp_s", 0.0) or 0.0))
        frf, warns = collect_warnings(lambda: estimate_frf_stepped_sine(
            rec.t, x_all, y_all, steps, settle_s=0.0, output_names=list(FORCED_OUTPUTS)))
        ta, tb = steps[0][0], steps[-1][1]
    elif rec.kind == "multisine":
        from hisrig.identification.periodic import estimate_frf_periodic, period_layout

        period = float(rec.parameters["period_s"])
        n, blocks, lines = period_layout(rec.t, rec.fs_hz, rec.events, period, time_key="t")
        bla, warns = collect_warnings(lambda: estimate_frf_periodic(
            x_all, y_all, n / period, period, realisations=blocks, excited=lines, f_max_hz=25.0,
            output_names=list(FORCED_OUTPUTS)))
        frf = bla.estimate
        ta, tb = float(rec.t[blocks[0][0]]), float(rec.t[min(rec.t.size - 1, blocks[-1][0] + blocks[-1][1] * n)])
    else:
        ta, tb = _steady_window(rec)
        sel = (rec.t >= ta) & (rec.t < tb)
        n = int(sel.sum())
        nperseg = NPERSEG if n >= 3 * NPERSEG else max(256, 2 ** int(math.log2(max(n // 3, 256))))
        excitation = {"random": "random", "sweep": "sweep", "sine": "random"}.get(rec.kind, "random")
        frf, warns = collect_warnings(lambda: estimate_frf(
            x_all[sel], y_all[:, sel], rec.fs_hz, nperseg=nperseg, excitation=excitation,  # type: ignore[arg-type]
            f_max_hz=25.0, output_names=list(FORCED_OUTPUTS)))
    sel = (rec.t >= ta) & (rec.t < tb)
    pad = x_all[sel] - float(np.mean(x_all[sel]))
    pad_rms = float(np.sqrt(np.mean(pad**2)))
    pad_amp = float(np.max(np.abs(pad)))
    doc: dict[str, Any] = {
        **_test_header(rec, rig),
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
    if bla is not None:
        doc["bla"] = bla_summary(bla)
    if rec.simulated:
        try:
            doc["truth"] = forced_truth(rig, rebuild_program(rec.kind, rec.parameters), pad_rms_m=pad_rms,
                                        pad_amplitude_m=pad_amp)
        except Exception as err:  # noqa: BLE001 - the truth is optional in the report
            doc["truth"] = {"error": f"{type(err).__name__}: {err}"}
        try:
            rerun = rerun_transmissibility(rig, rebuild_program(rec.kind, rec.parameters), nperseg=frf.nperseg)
        except Exception as err:  # noqa: BLE001 - reported as failed checks
            doc["pseudo_truth_error"] = f"{type(err).__name__}: {err}"
            rerun = None
        return {"doc": doc, "frf": frf, "frf_rerun": rerun, "plot": bla}
    return {"doc": doc, "frf": frf, "plot": bla}

BLA_MODE_BAND_HZ = (0.7, 2.5)
"""Band of the body modes (bounce ~1 Hz, roll ~1.6 Hz) where the valves' flows are largest [Hz]."""


def bla_summary(res: Any) -> dict[str, Any]:
    """The JSON part of a multisine's best linear approximation: noise against distortion per line.

    Per output: ``noise_std`` and ``distortion_std`` per excited line (standard deviations of H,
    its unit; distortion null with one realisation), their medians relative to |H| over the body
    modes (:data:`BLA_MODE_BAND_HZ`), the median distortion/noise ratio over the modes and over
    all lines, and the mean power of the odd and even non-excited lines relative to the noise
    (about 1: no distortion there).
    """
    est, ne = res.estimate, res.nonexcited
    f = est.f_hz
    modes = (f >= BLA_MODE_BAND_HZ[0]) & (f <= BLA_MODE_BAND_HZ[1])
    odd, even = ne.ratio_to_noise("odd"), ne.ratio_to_noise("even")
    out: dict[str, Any] = {"f_hz": f.tolist(), "period_s": res.period_s, "realisations": res.n_realisations,
                           "periods": list(res.n_periods), "transient_periods": list(res.transient_periods),
                           "mode_band_hz": list(BLA_MODE_BAND_HZ), "outputs": {}}
    for i, name in enumerate(est.outputs):
        noise = est.noise_std[i]
        dist = est.distortion_std[i] if est.distortion_std is not None else np.full(f.size, np.nan)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = dist / noise
        fin = np.isfinite(ratio)
        mag = np.abs(est.h[i])
        with np.errstate(divide="ignore", invalid="ignore"):
            rel_n, rel_d = noise / mag, dist / mag
        out["outputs"][name] = {
            "noise_std": noise.tolist(), "distortion_std": dist.tolist(),
            "noise_rel_modes": float(np.median(rel_n[modes])) if np.any(modes) else None,
            "distortion_rel_modes": float(np.nanmedian(rel_d[modes])) if np.any(modes & fin) else None,
            "distortion_to_noise_modes": float(np.median(ratio[modes & fin])) if np.any(modes & fin) else None,
            "distortion_to_noise_all": float(np.median(ratio[fin])) if np.any(fin) else None,
            "odd_nonexcited_to_noise": float(odd[i]), "even_nonexcited_to_noise": float(even[i]),
        }
    return out


def rig_of(plan_rig: str, overrides: Mapping[str, Any]) -> RigParams:
    """The plan's rig with one test's overrides."""
    return load_rig(plan_rig, dict(overrides))

def analyse_test(job: Mapping[str, Any]) -> TestAnalysis:
    """Identify one test (worker entry point; picklable arguments and result).

    Parameters
    ----------
    job : Mapping
        ``path``, ``entry`` (campaign-index entry), ``rig`` (plan rig), ``simulated``.

    Returns
    -------
    TestAnalysis
        The test's JSON part and arrays, or its ``error``.
    """
    t0 = time.perf_counter()
    entry = job["entry"]
    try:
        rec = load_test_record(job["path"], entry, simulated=bool(job["simulated"]))
        rig = rig_of(job["rig"], rec.rig_overrides)
        if rec.kind == "free-decay":
            out = analyse_free_decay(rec, rig)
        elif rec.kind in ("random", "sweep", "sine", "stepped-sine", "multisine"):
            out = analyse_forced(rec, rig)
        else:
            out = {"doc": {"test": rec.name, "kind": rec.kind, "file": rec.file, "warnings": [],
                           "note": "idle record: nothing to identify"}}
    except Exception as err:
        log.exception("analysis of %s failed", entry.get("name"))
        return TestAnalysis(name=str(entry.get("name")), wall_s=time.perf_counter() - t0,
                            error=f"{type(err).__name__}: {err}")
    return TestAnalysis(name=str(entry["name"]), wall_s=time.perf_counter() - t0, doc=out["doc"],
                        plot=out.get("plot"), frf=out.get("frf"), frf_rerun=out.get("frf_rerun"))
