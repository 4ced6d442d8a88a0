"""Impedance-model speed: vectorised FRFs vs a plain per-frequency loop, and the root search.

Targets: the full FRF set of the default rig at 2000 frequencies in well under 50 ms;
all modes below 1 kHz in under 0.5 s on the 2-core machine.
"""

from __future__ import annotations

import os
import statistics
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from hisrig.model import HalfCarModel, frequency_response
from hisrig.model.modes import find_modes
from hisrig.model.params import default_rig


def best_of(fn, repeat: int = 5) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def main() -> None:
    rig = default_rig()
    model = HalfCarModel(rig)
    f = np.geomspace(0.1, 1000, 2000)
    frequency_response(model, f)  # warm up
    vec_best, vec_med = best_of(lambda: frequency_response(model, f))
    loop_f = f[:: 10]  # the loop anchor on 200 points, scaled to 2000

    def loop() -> None:
        for fk in loop_f:
            frequency_response(model, [fk])

    loop_best, loop_med = best_of(loop, repeat=3)
    loop_best *= len(f) / len(loop_f)
    loop_med *= len(f) / len(loop_f)
    modes_best, modes_med = best_of(lambda: find_modes(rig, f_max_hz=1000.0), repeat=3)
    fast_best, _ = best_of(lambda: find_modes(rig, f_max_hz=1000.0, verify=False), repeat=3)
    n_modes = len(find_modes(rig))
    print("impedance model, default rig uts-half-car")
    print(f"  FRF set (16 outputs x 2 inputs), 2000 frequencies, vectorised : {vec_best * 1e3:8.1f} ms (median {vec_med * 1e3:.1f})  target < 50 ms")
    print(f"  same, plain loop one frequency at a time (anchor)           : {loop_best * 1e3:8.1f} ms (median {loop_med * 1e3:.1f})")
    print(f"  ratio loop / vectorised                                     : {loop_best / vec_best:8.1f} x")
    print(f"  all {n_modes} modes below 1 kHz (with argument-principle check)   : {modes_best * 1e3:8.1f} ms (median {modes_med * 1e3:.1f})  target < 500 ms")
    print(f"  same without the check                                      : {fast_best * 1e3:8.1f} ms")
    print(f"  ratio target / measured: FRF {0.05 / vec_best:.1f}x, modes {0.5 / modes_best:.1f}x")


if __name__ == "__main__":
    main()
