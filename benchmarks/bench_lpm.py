"""Local Polynomial Method against Welch H1 on a known lightly damped system, same data.

Run ``python benchmarks/bench_lpm.py [--draws N]``.  The system is a single mode (2 Hz,
zeta 0.02: half-power bandwidth 0.08 Hz) sampled at 50 Hz, discretised exactly (zero-order
hold), so its FRF is known at every line; the input is white noise (not periodic), the record
starts from rest and ends mid-response (transient and leakage are both present), the output
carries white noise (SNR 20 dB).  For each estimator, over N draws of the same records:

* bias: |mean(H) - H| / |H|, worst and median over lines within +-0.5 Hz of the mode, and the
  share of lines in 0.2-10 Hz whose bias is significant (|mean(H) - H| > 3 standard errors of the
  mean; about 1 % for an unbiased estimator);
* std: empirical std of H (per part) over draws / the estimator's reported std (1 = calibrated);
* coverage of the 95 % confidence circle;
* time per estimate, as a ratio to the Welch anchor measured in the same run.

Target: the LPM's bias near the mode below Welch's at either segment length, its 95 % coverage
near the mode within 93-97 %.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from scipy import signal

from hisrig.identification.frf import estimate_frf
from hisrig.identification.lpm import estimate_frf_lpm

FS, F0, ZETA, T_S = 50.0, 2.0, 0.02, 200.0


def system() -> tuple[np.ndarray, np.ndarray]:
    w = 2 * np.pi * F0
    b, a, _ = signal.cont2discrete(([w**2], [1, 2 * ZETA * w, w**2]), 1 / FS, method="zoh")
    return np.ravel(b), np.ravel(a)


def truth(f: np.ndarray, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    return signal.freqz(b, a, worN=f, fs=FS)[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=40)
    args = ap.parse_args()
    b, a = system()
    n = int(FS * T_S)
    rng = np.random.default_rng(0)
    runs: dict[str, list] = {"Welch H1, nperseg 1024 (0.049 Hz)": [], "Welch H1, nperseg 4096 (0.012 Hz)": [],
                             "LPM, R=2, n=5 (0.005 Hz)": []}
    times: dict[str, float] = dict.fromkeys(runs, 0.0)
    for _ in range(args.draws):
        u = rng.normal(size=n)
        y0 = signal.lfilter(b, a, u)
        y = y0 + 0.1 * y0.std() * rng.normal(size=n)
        for name, got in runs.items():
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if name.startswith("LPM"):
                    est = estimate_frf_lpm(u, y, FS, f_max_hz=10.0)
                else:
                    nps = 1024 if "1024" in name else 4096
                    est = estimate_frf(u, y, FS, nperseg=nps, f_max_hz=10.0)
            times[name] += time.perf_counter() - t0
            got.append(est)
    welch_t = times["Welch H1, nperseg 1024 (0.049 Hz)"]
    print(f"single mode {F0} Hz, zeta {ZETA}, fs {FS} Hz, {T_S:.0f} s records, output SNR 20 dB, "
          f"{args.draws} draws\n")
    head = ("estimator", "lines in 0.2-10 Hz", "bias near mode: max / median", "biased lines 0.2-10 Hz",
            "empirical/reported std near mode", "95 % coverage near mode", "coverage 0.2-10 Hz", "time / Welch 1024")
    rows = []
    for name, ests in runs.items():
        f = ests[0].f_hz
        sel = (f >= 0.2) & (f <= 10)
        near = sel & (np.abs(f - F0) <= 0.5)
        h0 = truth(f, b, a)
        hs = np.array([e.h[0] for e in ests])
        sd = np.array([e.mag_err[0] for e in ests])
        rad = np.array([e.circle_radius95[0] for e in ests])
        bias = np.abs(hs.mean(axis=0) - h0) / np.abs(h0)
        emp = np.sqrt(np.mean(np.abs(hs - hs.mean(axis=0)) ** 2, axis=0) / 2 * len(ests) / (len(ests) - 1))
        ratio = emp / np.sqrt(np.mean(sd**2, axis=0))
        significant = np.abs(hs.mean(axis=0) - h0) > 3 * emp / np.sqrt(len(ests))
        cover = np.mean(np.abs(hs - h0[None]) <= rad, axis=0)
        rows.append((name, str(int(sel.sum())), f"{100 * bias[near].max():.2f} % / {100 * np.median(bias[near]):.2f} %",
                     f"{100 * np.mean(significant[sel]):.1f} %", f"{np.median(ratio[near]):.2f}",
                     f"{100 * np.mean(cover[near]):.1f} %", f"{100 * np.mean(cover[sel]):.1f} %",
                     f"{times[name] / welch_t:.2f}"))
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print(" | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    print("-|-".join("-" * w for w in widths))
    for r in rows:
        print(" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
