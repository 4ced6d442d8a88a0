"""The simulator's truth: what the identification of a simulated test should find.

* :mod:`~hisrig.sim.truth.decay`: free decays (describing functions of the valves and seals,
  the kernel average along the decay, the noise-free re-run's pseudo-true values);
* :mod:`~hisrig.sim.truth.forced`: forced tests (the valves linearised with their flow records,
  the per-valve linear model and its projection onto the rig file's coefficients).

The test programs come in as objects (:class:`~hisrig.sim.truth._common.ProgramLike`, e.g.
:class:`hisrig.drivers.trajectories.Program`), so the simulator needs no driver module.
"""

from hisrig.sim.truth._common import BODY, FORCED_OUTPUTS, ProgramLike, ProgramStepLike
from hisrig.sim.truth.decay import (
    DECAY_TRUTH_SAMPLES,
    decay_path_truth,
    describing_function_bias,
    free_decay_truth,
    free_decay_truth_pair,
    pseudo_true_free_decay,
)
from hisrig.sim.truth.forced import (
    forced_truth,
    program_windows,
    project_truth,
    rerun_transmissibility,
    simulated_valve_truth,
    truth_model,
    truth_model_response,
)

__all__ = [
    "BODY",
    "DECAY_TRUTH_SAMPLES",
    "FORCED_OUTPUTS",
    "ProgramLike",
    "ProgramStepLike",
    "decay_path_truth",
    "describing_function_bias",
    "forced_truth",
    "free_decay_truth",
    "free_decay_truth_pair",
    "program_windows",
    "project_truth",
    "pseudo_true_free_decay",
    "rerun_transmissibility",
    "simulated_valve_truth",
    "truth_model",
    "truth_model_response",
]
