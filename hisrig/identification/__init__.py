"""System identification for the HIS half-car rig (numpy/scipy and :mod:`hisrig.model` only).

* :mod:`~hisrig.identification.free_decay`: modal parameters from free decays (ERA-seeded NLS,
  stabilisation, zeta(A) backbones, log-decrement and Hilbert anchors).
* :mod:`~hisrig.identification.frf`: H1/H2/Hv transmissibilities with coherence and Bendat &
  Piersol error bounds; stepped-sine processing; bounce/roll signals.
* :mod:`~hisrig.identification.periodic`: multisine transmissibilities by period averaging; the
  best linear approximation with its noise and nonlinear-distortion variances.
* :mod:`~hisrig.identification.lpm`: the Local Polynomial Method for non-periodic excitation.
* :mod:`~hisrig.identification.valves`: effective valve loss coefficients fitted against the
  impedance model (grey box, frequency domain), and the damping-matching inverse problem.
* :mod:`~hisrig.identification.bounds`: Cramér-Rao lower bounds of free-decay modal parameters.
* :mod:`~hisrig.identification.caveats`: the named warnings.

Method choices and the measured pitfalls behind them: ``docs/identification.md``.
"""

from __future__ import annotations

from hisrig.identification.bounds import ModalCrlb, free_decay_crlb
from hisrig.identification.free_decay import (
    AmplitudeDamping,
    DecayEstimate,
    FreeDecayFit,
    ModeEstimate,
    StabilisationRow,
    fit_free_decay,
    half_cycle_damping,
    hilbert_damping,
    log_decrement,
)
from hisrig.identification.frf import (
    FrfEstimate,
    SineDwellLine,
    body_modal_signals,
    estimate_frf,
    estimate_frf_stepped_sine,
    estimate_rig_transmissibility,
    fit_sine_dwell,
    resolution_check,
)
from hisrig.identification.lpm import estimate_frf_lpm
from hisrig.identification.periodic import NonExcitedLines, PeriodicFrf, detect_period, estimate_frf_periodic
from hisrig.identification.valves import (
    DampingMatch,
    ParameterEstimate,
    ValveFit,
    ValveTest,
    ValveValidation,
    equivalent_strut_damping,
    fit_valve_coefficients,
    fit_valves_to_damping,
    validate_valve_fit,
)

__all__ = [
    "AmplitudeDamping",
    "DampingMatch",
    "DecayEstimate",
    "FreeDecayFit",
    "FrfEstimate",
    "ModalCrlb",
    "ModeEstimate",
    "NonExcitedLines",
    "ParameterEstimate",
    "PeriodicFrf",
    "SineDwellLine",
    "StabilisationRow",
    "ValveFit",
    "ValveTest",
    "ValveValidation",
    "body_modal_signals",
    "detect_period",
    "equivalent_strut_damping",
    "estimate_frf",
    "estimate_frf_lpm",
    "estimate_frf_periodic",
    "estimate_frf_stepped_sine",
    "estimate_rig_transmissibility",
    "fit_free_decay",
    "fit_sine_dwell",
    "fit_valve_coefficients",
    "fit_valves_to_damping",
    "free_decay_crlb",
    "half_cycle_damping",
    "hilbert_damping",
    "log_decrement",
    "resolution_check",
    "validate_valve_fit",
]
