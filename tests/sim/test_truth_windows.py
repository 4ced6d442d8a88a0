"""The simulator's truth of a stepped sine and the estimate analyse the same window of each dwell."""

from __future__ import annotations

import numpy as np

from hisrig.drivers.trajectories import stepped_sine_program
from hisrig.identification.frf import fit_sine_dwell, sine_dwell_windows, whole_periods, window_samples
from hisrig.sim.truth import program_windows


def test_stepped_sine_truth_windows_are_the_estimates_windows() -> None:
    prog = stepped_sine_program(0.002, 0.5, 9.0, n_steps=6, dwell_s=3.0, ramp_s=0.5)
    dt, amp = prog.dt, 0.002
    t = np.arange(prog.setpoints.size) * dt
    x = prog.setpoints
    windows = program_windows(prog)
    dwells = [s for s in prog.steps if s.name == "dwell"]
    assert len(windows) == len(dwells) == 6
    ends = [d.t_s for d in dwells[1:]] + [next(s.t_s for s in prog.steps if s.name == "excitation_end")]
    for (t_a, t_b, f), d, end in zip(windows, dwells, ends, strict=True):
        assert f == d.data["frequency_hz"]
        # after the ramp in and the settle (a third of the dwell, ramp included, or less to keep
        # one period), before the ramp out
        assert t_a >= d.t_s + 0.5 - 1e-9 and (t_a >= d.t_s + 1.0 - 1e-9 or (t_b - t_a) * f == round(1.0))
        assert abs(t_b - (end - 0.5)) < 1e-9
        assert abs((t_b - t_a) * f - round((t_b - t_a) * f)) < 1e-9          # whole periods
        sel = window_samples(t, t_a, t_b)           # as estimate_frf_stepped_sine selects
        assert sel.sum() == round((t_b - t_a) / dt)
        assert np.max(np.abs(x[sel])) > 0.999 * amp                           # the steady amplitude only
        np.testing.assert_allclose(np.abs(x[sel]).max(), amp, rtol=2e-3)
        # the estimate on the same selection analyses that window, whole periods, within a sample
        line = fit_sine_dwell(t[sel], x[sel], x[sel], f)
        assert abs(line.t_start - t_a) <= dt and abs(line.t_end - t_b) <= dt
        assert line.n_periods == whole_periods(t_a, t_b, f)[2]
        np.testing.assert_allclose(line.h, 1.0, rtol=1e-9)


def test_sine_dwell_windows_rule() -> None:
    w = sine_dwell_windows([(0.0, 1.0), (4.0, 1.3)], 8.0, ramp_s=0.5)
    # default settle: a third of the dwell from its start (ramp included), at most 1 s
    np.testing.assert_allclose(w, [(1.5, 3.5, 1.0), (7.5 - 3 / 1.3, 7.5, 1.3)])
    assert sine_dwell_windows([(0.0, 1.0)], 2.0, ramp_s=0.5, settle_s=1.0) == [(1.5, 1.5, 1.0)]   # no period left
    # the default settle is shortened to keep the one period of a short steady dwell
    np.testing.assert_allclose(sine_dwell_windows([(0.0, 0.5)], 3.0, ramp_s=0.5), [(0.5, 2.5, 0.5)])
