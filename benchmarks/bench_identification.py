"""Speed of hisrig.identification: valve fit of two coefficients to three tests, free decay, FRF.

Run ``python benchmarks/bench_identification.py``.  Times are measured in the same run as their
anchors and printed as ratios:

* anchor: one ``frequency_response`` evaluation of one test (its fitted lines, two outputs);
* the valve fit (two coefficients, three tests at 15/20/25 bar, ~300 lines each), against the
  naive approach: one model call per frequency line (a Python loop) inside the residual, with a
  forward-difference Jacobian; its cost is measured per residual evaluation and scaled by the
  number of residual evaluations the real fit needed (running it to convergence takes minutes);
* free decay (two modes, one channel, 10 s at 200 Hz) and a Welch H1 estimate (120 s, 2 outputs).

Accuracy of the free-decay fit on S2 (docs/identification.md §2.4; ``--draws N``, default 200): bias,
RMS and interval coverage of (f1, zeta1, f2, zeta2) beside the Cramér-Rao lower bound
(:mod:`hisrig.identification.bounds`) and the efficiency RMS/CRLB, plus the log-decrement and
Hilbert anchors, and what it would take to reach 0.5 % RMS in f2: the bound of f2 on S2 is
0.84 %, so no unbiased estimator reaches it as specified (docs/identification.md §2.5).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from hisrig.identification.bounds import free_decay_crlb, noise_std_for_snr, released_decay
from hisrig.identification.free_decay import fit_free_decay, hilbert_damping, log_decrement
from hisrig.identification.frf import FrfEstimate, estimate_frf
from hisrig.identification.valves import ValveTest, fit_valve_coefficients
from hisrig.model import frequency_response, load_rig

RIG = load_rig("uts-half-car")
TRUE = {"hydraulics.valves.cylinder": 4.2e8, "hydraulics.valves.accumulator": 2.5e8}
OUTS = ("body_disp_left", "body_disp_right")
S2_TRUTH = ((1.2, 0.25, 1.0), (1.6, 0.35, 0.6))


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

    # free decay timing
    t = np.arange(0, 10, 1 / 200)
    clean = released_decay(t, 1.2, 0.25, 1.0) + released_decay(t, 1.6, 0.35, 0.6)
    y = clean + rng.normal(0, noise_std_for_snr(clean, 30.0), t.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_fd = _best(lambda: fit_free_decay(t, y, n_modes=2), 5)
        u = rng.normal(size=24000)
        yy = np.vstack([np.convolve(u, np.ones(5) / 5, "same"), u * 0.5]) + 0.1 * rng.normal(size=(2, 24000))
        t_frf = _best(lambda: estimate_frf(u, yy, 200.0, nperseg=2048), 5)
    print(f"free decay (2 modes, 2000 samples)        {t_fd * 1e3:8.1f} ms")
    print(f"Welch H1 (24000 samples, 2 outputs)       {t_frf * 1e3:8.1f} ms")


def _s2(duration_s: float = 10.0, fs: float = 200.0, signs: tuple[float, float] = (1.0, 1.0)
        ) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0, duration_s, 1 / fs)
    # the truth is written out here, not taken from the code under test
    out = np.zeros(t.size)
    for (f, z, a0), sgn in zip(S2_TRUTH, signs, strict=True):
        a = sgn * a0
        wn = 2 * np.pi * f
        sd = z * wn
        wd = wn * np.sqrt(1 - z * z)
        out += a * np.exp(-sd * t) * (np.cos(wd * t) + sd / wd * np.sin(wd * t))
    return t, out


def free_decay_accuracy(n_draws: int) -> None:
    """S2 of docs/identification.md §2.4 against the Cramér-Rao bound, with the anchors beside it."""
    t, clean = _s2()
    sig = noise_std_for_snr(clean, 30.0)
    truth = np.array([v for f, z, _ in S2_TRUTH for v in (f, z)])
    rng = np.random.default_rng(20261212)
    est = np.empty((n_draws, 4))
    cover = np.empty((n_draws, 4), dtype=bool)
    anchors: dict[str, list[tuple[float, float]]] = {"log_decrement_first_two": [],
                                                     "log_decrement_regression": [], "hilbert": []}
    for i in range(n_draws):
        y = clean + rng.normal(0.0, sig, t.size)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = fit_free_decay(t, y, n_modes=2)
            for a in (log_decrement(t, y), log_decrement(t, y, method="regression"), hilbert_damping(t, y)):
                anchors[a.method].append((a.f_n_hz / 1.2 - 1, a.zeta / 0.25 - 1))
        for k, m in enumerate(fit.modes):
            est[i, 2 * k], est[i, 2 * k + 1] = m.f_n_hz, m.zeta
            cover[i, 2 * k] = m.f_n_ci95[0] <= truth[2 * k] <= m.f_n_ci95[1]
            cover[i, 2 * k + 1] = m.zeta_ci95[0] <= truth[2 * k + 1] <= m.zeta_ci95[1]
    rel = est / truth - 1
    rms = np.sqrt(np.mean(rel**2, axis=0))
    crlb = free_decay_crlb(t, [1.2, 1.6], [0.25, 0.35], [1.0, 0.6], noise_std=sig)
    bound = np.ravel(np.column_stack([crlb.f_n_rel, crlb.zeta_rel]))
    names = ("f1", "zeta1", "f2", "zeta2")
    target = (0.5, 4.0, 0.5, 4.0)
    print(f"\nfree decay S2 (1.2 Hz/0.25 + 1.6 Hz/0.35 in one channel, 200 Hz, 10 s, 30 dB as docs/identification.md §1: "
          f"sigma = rms/31.6 = {sig:.4g}), {n_draws} draws")
    print(f"  the RMS of {n_draws} draws is itself uncertain by ±{100 / np.sqrt(2 * n_draws):.1f} % (relative)")
    print("  param   bias %   RMS %   CRLB %   RMS/CRLB   95% cover         target %   target/CRLB")
    for j, nm in enumerate(names):
        print(f"  {nm:6s} {100 * rel[:, j].mean():+7.3f} {100 * rms[j]:7.3f} {100 * bound[j]:8.3f} "
              f"{rms[j] / bound[j]:9.3f} {cover[:, j].mean():10.2f} {target[j]:12.1f} "
              f"{target[j] / (100 * bound[j]):13.2f}")
    print("  anchors (vs mode 1; one blended mode):   f1 RMS %   zeta1 RMS %   zeta1 RMS/CRLB(zeta1)")
    for k, v in anchors.items():
        arr = np.asarray(v)
        r = np.sqrt(np.mean(arr**2, axis=0)) * 100
        print(f"    {k:28s} {r[0]:10.2f} {r[1]:12.2f} {r[1] / (100 * bound[1]):14.1f}")

    # is the 0.5 % f2 target feasible?  (CRLB of f2 in %, other settings as S2)
    def f2(t_: np.ndarray, amp: object, noise: object, **kw: object) -> float:
        c = free_decay_crlb(t_, [1.2, 1.6], [0.25, 0.35], amp, noise_std=noise, **kw)  # type: ignore[arg-type]
        return 100 * float(c.f_n_rel[1])

    known = f2(t, [1.0, 0.6], sig, nuisance="amplitude", offset=False)
    floor = f2(t, [1.0, 0.6], sig, nuisance="none", offset=False)
    t20, c20 = _s2(20.0)
    t28, c28 = _s2(28.3)
    t1k, _ = _s2(10.0, 1000.0)
    left, right = clean, _s2(signs=(1.0, -1.0))[1]
    two_same = f2(t, [[1.0, 0.6], [1.0, -0.6]], [sig, sig])
    two_def = f2(t, [[1.0, 0.6], [1.0, -0.6]], [noise_std_for_snr(left, 30), noise_std_for_snr(right, 30)])
    need_db = 30 + 20 * np.log10(100 * bound[2] / 0.5)
    print("\n  f2 target 0.5 % RMS: CRLB of f2 [%] (any unbiased estimator; our NLS is efficient, RMS/CRLB ~ 1)")
    print(f"    S2 as specified (amplitudes, phases, offset unknown)        {100 * bound[2]:6.3f}   infeasible")
    print(f"    + released-from-rest phases known, no offset                 {known:6.3f}   infeasible")
    print(f"    + amplitudes known too (only f, zeta unknown; not realisable) {floor:6.3f}")
    print(f"    record 20 s, same noise sigma (signal gone after ~3 s)       {f2(t20, [1.0, 0.6], sig):6.3f}   no gain")
    print(f"    record 20 s, sigma by the §1 rule (rms over 20 s)/31.6       "
          f"{f2(t20, [1.0, 0.6], noise_std_for_snr(c20, 30)):6.3f}   (an artefact of the rule)")
    print(f"    record 28.3 s, sigma by the §1 rule                          "
          f"{f2(t28, [1.0, 0.6], noise_std_for_snr(c28, 30)):6.3f}")
    print(f"    SNR {need_db:.1f} dB (or a {10 ** ((need_db - 30) / 20):.2f}x larger release at the same sensor noise) "
          f"{f2(t, [1.0, 0.6], sig / 10 ** ((need_db - 30) / 20)):6.3f}")
    print(f"    sampled at 1 kHz, same per-sample sigma (white to 500 Hz)    {f2(t1k, [1.0, 0.6], sig):6.3f}")
    print(f"    second channel (L = m1 + m2, R = m1 - m2), same sigma each   {two_same:6.3f}")
    print(f"    second channel, each sigma by the §1 rule on its channel     {two_def:6.3f}")

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=200, help="noise draws of the free-decay accuracy run")
    args = ap.parse_args()
    main()
    free_decay_accuracy(args.draws)
