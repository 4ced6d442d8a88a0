"""Physics check of the BLA on the simulated rig: quadratic valves distort; linear valves without the
Coulomb seal friction do not (the seals' 2 N friction alone distorts an order of magnitude less than
quadratic valves, but well above the noise)."""

from __future__ import annotations

import numpy as np
import pytest

from hisrig.drivers.programs import multisine_program
from hisrig.identification.periodic import PeriodicFrf, estimate_frf_periodic
from hisrig.model import load_rig
from hisrig.sim.experiments import simulate_setpoints

DT = 0.002
SIG = ["road_left", "body_disp_left", "body_disp_right"]
NOISE_M = 2e-6          # displacement sensor noise of the simulated rig [m RMS]


def bla_on_sim(law: str, seal_friction: float | None = None) -> PeriodicFrf:
    values: dict[str, object] = {"simulator.valve_law": law}
    if seal_friction is not None:
        values["simulator.seal_friction"] = seal_friction
    rig = load_rig("uts-half-car").with_values(values)
    prog = multisine_program(0.0013, 0.3, 5.0, period_s=5.0, periods=2, realisations=4, transient_periods=1,
                             seed=1, ramp_s=0.5)
    rec = simulate_setpoints(rig, prog.setpoints, DT, signals=SIG)
    rng = np.random.default_rng(0)
    x = rec["road_left"] + NOISE_M * rng.normal(size=rec["t"].size)
    y = np.vstack([rec[s] + NOISE_M * rng.normal(size=rec["t"].size) for s in SIG[1:]])
    blocks = []
    for m in range(4):
        per = [s for s in prog.steps if s.name == "period" and s.data["realisation"] == m]
        blocks.append((int(np.searchsorted(rec["t"], per[0].t_s - 0.25 * DT)), len(per)))
    lines = next(s for s in prog.steps if s.name == "excitation_start").data["excited_lines"]
    return estimate_frf_periodic(x, y, 1 / DT, 5.0, realisations=blocks, transient=1, excited=lines,
                                 output_names=SIG[1:])


@pytest.mark.slow
@pytest.mark.timeout(1800)      # three simulated multisines of 65 s: a hang guard on a loaded machine
def test_quadratic_valves_distort_around_bounce_and_roll_linear_valves_do_not() -> None:
    quad, lin, lin_free = bla_on_sim("quadratic"), bla_on_sim("linear"), bla_on_sim("linear", seal_friction=0.0)
    for res in (quad, lin, lin_free):
        assert res.transient_periods == (1,) * 4 and res.n_periods == (2,) * 4
    f = quad.estimate.f_hz
    modes = (f >= 0.7) & (f <= 2.5)                     # bounce ~1 Hz, roll ~1.6 Hz

    def ratio(r: PeriodicFrf) -> np.ndarray:
        return np.median((r.estimate.distortion_std / r.estimate.noise_std)[:, modes], axis=1)

    def rel(r: PeriodicFrf) -> np.ndarray:
        return np.median((r.estimate.distortion_std / np.abs(r.estimate.h))[:, modes], axis=1)

    print(f"\nmedian distortion/noise std around the modes: quadratic {ratio(quad)}, linear {ratio(lin)}, "
          f"linear without seal friction {ratio(lin_free)}; distortion/|G|: {rel(quad)}, {rel(lin)}, {rel(lin_free)}")
    assert np.all(ratio(quad) > 3)
    assert np.all(ratio(lin_free) < 1.5)                # a linear rig: distortion within the noise
    assert np.all(rel(lin) < rel(quad) / 5)             # Coulomb seals alone: far below quadratic valves
