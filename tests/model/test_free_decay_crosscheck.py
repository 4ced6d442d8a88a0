"""Cross-check of the root search in the time domain (docs/impedance-model.md §4.2, ACAM 2007).

A free decay of the lumped R-I-C state-space model (released from a static body offset) is
identified with hisrig.identification; its bounce and roll modes must match the transfer-matrix
roots of the same rig.
"""

import warnings

import numpy as np

from hisrig.model.lumped import lumped_model
from hisrig.model.modes import find_modes
from hisrig.model.params import default_rig


def test_identified_free_decay_matches_the_roots():
    from hisrig.identification import fit_free_decay

    rig = default_rig().with_values({"hydraulics.fluid.line_model": "linear-friction"})
    lm = lumped_model(rig, segments_per_metre=10)
    n = lm.A.shape[0]
    force = np.zeros(n)
    force[4], force[5] = 1.0, 0.4  # a bounce force [N] and a roll moment [N m] on the body (p rows)
    # static offset under 2 kN + 0.8 kN m, then release.  A is singular: the oil volume of each
    # circuit is conserved (one zero eigenvalue per circuit), so the offset keeps the same charge
    u, _, _ = np.linalg.svd(lm.A)
    invariants = u[:, -2:].T  # left null vectors
    aug = np.vstack([lm.A, invariants])
    z0 = np.linalg.lstsq(aug, np.concatenate([-force * 2000.0, [0.0, 0.0]]), rcond=None)[0]
    lam, vec = np.linalg.eig(lm.A)
    coef = np.linalg.solve(vec, z0)
    fs = 200.0
    t = np.arange(0, 10, 1 / fs)
    rows = [lm.output_names.index("body_disp_left"), lm.output_names.index("body_disp_right")]
    y = np.real((lm.C[rows] @ vec) @ (coef[:, None] * np.exp(lam[:, None] * t[None, :])))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # noise-free record: "few cycles above noise" caveats
        fit = fit_free_decay(t, y, n_modes=2, channel_names=["body_disp_left", "body_disp_right"], t_start=0.0)
    roots = {m.name: m for m in find_modes(rig, f_max_hz=50)}
    for name in ("bounce", "roll"):
        est = fit.mode(name)
        assert abs(est.f_n_hz / roots[name].f_n_hz - 1) < 0.002, (name, est.f_n_hz, roots[name].f_n_hz)
        assert abs(est.zeta / roots[name].zeta - 1) < 0.005, (name, est.zeta, roots[name].zeta)
