"""Speed of hisrig.identification: valve fit of two coefficients to three tests, free decay, FRF.

Run ``python benchmarks/bench_identification.py``.  Times are measured in the same run as their
anchors and printed as ratios:

* anchor: one ``frequency_response`` evaluation of one test (its fitted lines, two outputs);
* the valve fit (two coefficients, three tests at 15/20/25 bar, ~300 lines each), against the
  naive approach: one model call per frequency line (a Python loop) inside the residual, with a
  forward-difference Jacobian; its cost is measured per residual evaluation and scaled by the
  number of residual evaluations the real fit needed (running it to convergence takes minutes);
* free decay (two modes, one channel, 10 s at 200 Hz) and a Welch H1 estimate (120 s, 2 outputs).
"""

from __future__ import annotations

import time

import numpy as np

from hisrig.identification.free_decay import fit_free_decay
from hisrig.identification.frf import FrfEstimate, estimate_frf
from hisrig.identification.valves import ValveTest, fit_valve_coefficients
from hisrig.model import frequency_response, load_rig

RIG = load_rig("uts-half-car")
TRUE = {"hydraulics.valves.cylinder": 4.2e8, "hydraulics.valves.accumulator": 2.5e8}
OUTS = ("body_disp_left", "body_disp_right")


def _estimate(p: float, rng: np.random.Generator) -> FrfEstimate:
    f = np.arange(0.3, 8.0, 200 / 8192)
    h = frequency_response(RIG.with_values({"hydraulics.mean_pressure": p, **TRUE}), f, outputs=OUTS).h[:, 0, :]
    g2 = np.full(h.shape, 0.95)
    eps = np.sqrt(1 - g2) / np.sqrt(g2 * 2 * 20.0)
    hm = h + np.abs(h) * eps * (rng.normal(size=h.shape) + 1j * rng.normal(size=h.shape))
    return FrfEstimate(f_hz=f, h=hm, coherence=g2, mag_err=np.abs(hm) * eps, rel_err=eps,
                       circle_radius95=2.45 * np.abs(hm) * eps, valid=g2 > 0.5, outputs=OUTS,
                       input="road_left", estimator="H1", excitation="random", window="hann",
                       nperseg=8192, overlap=0.5, n_seg=21, n_eff=20.0, fs_hz=200.0,
                       coherence_threshold=0.5, input_psd=np.full(f.size, 1e-6))


def _best(fn, repeat: int = 5) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    tests = [ValveTest(RIG.with_values({"hydraulics.mean_pressure": p}), _estimate(p, rng), f"{p / 1e5:.0f}bar")
             for p in (15e5, 20e5, 25e5)]
    f = tests[0].frf.f_hz
    rig20 = tests[1].rig
    t_model = _best(lambda: frequency_response(rig20.with_values(TRUE), f, outputs=OUTS), 10)
    t0 = time.perf_counter()
    fit = fit_valve_coefficients(RIG, tests)
    t_fit = time.perf_counter() - t0

    def naive_residual() -> None:
        r = []
        for t in tests:
            rig = t.rig.with_values(TRUE)
            for k, fk in enumerate(t.frf.f_hz):
                h = frequency_response(rig, [fk], outputs=OUTS).h[:, 0, 0]
                r.append((h - t.frf.h[:, k]) / t.frf.mag_err[:, k])
    t_naive_eval = _best(naive_residual, 1)
    n_res = fit.n_evaluations / len(tests)   # residual evaluations of the fit (each = 3 tests)
    t_naive = t_naive_eval * n_res
    print(f"valve fit, 2 coefficients x 3 tests x {f.size} lines x 2 outputs:")
    print(f"  one frequency_response (one test)       {t_model * 1e3:8.2f} ms   (anchor)")
    print(f"  fit_valve_coefficients                  {t_fit:8.3f} s    = {t_fit / t_model:7.0f} x anchor "
          f"({fit.n_evaluations} model calls, {t_fit / fit.n_evaluations * 1e3:.2f} ms per call)")
    print(f"  naive residual (per-frequency loop)     {t_naive_eval:8.3f} s    per evaluation")
    print(f"  naive fit (same {n_res:.0f} evaluations, est.)  {t_naive:8.1f} s    = {t_naive / t_fit:7.1f} x the fit")
    print(f"  result: {', '.join(f'{p.key.split(chr(46))[-1]} {p.value:.4g} ± {p.std:.2g}' for p in fit.parameters)}")

    # free decay
    t = np.arange(0, 10, 1 / 200)

    def mode(fq: float, z: float, a: float) -> np.ndarray:
        wn = 2 * np.pi * fq
        s = z * wn
        wd = wn * np.sqrt(1 - z * z)
        return a * np.exp(-s * t) * (np.cos(wd * t) + s / wd * np.sin(wd * t))

    clean = mode(1.2, 0.25, 1.0) + mode(1.6, 0.35, 0.6)
    y = clean + rng.normal(0, np.sqrt(np.mean(clean**2)) / 31.6, t.size)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_fd = _best(lambda: fit_free_decay(t, y, n_modes=2), 5)
        u = rng.normal(size=24000)
        yy = np.vstack([np.convolve(u, np.ones(5) / 5, "same"), u * 0.5]) + 0.1 * rng.normal(size=(2, 24000))
        t_frf = _best(lambda: estimate_frf(u, yy, 200.0, nperseg=2048), 5)
    print(f"free decay (2 modes, 2000 samples)        {t_fd * 1e3:8.1f} ms")
    print(f"Welch H1 (24000 samples, 2 outputs)       {t_frf * 1e3:8.1f} ms")


if __name__ == "__main__":
    main()
