"""The linear frequency-domain impedance model of the HIS half-car (numpy/scipy only).

See ``impedance-model.md``: fluid elements as two-port transfer matrices (:mod:`.elements`),
circuits and their impedance matrices (:mod:`.circuit`), the coupled 4-DOF system (:mod:`.system`),
forced vibration (:mod:`.response`), free vibration (:mod:`.modes`), the lumped R-I-C approximation
(:mod:`.lumped`) and ride evaluation (:mod:`.ride`).
"""

from __future__ import annotations

from hisrig.model.modes import Mode, find_modes
from hisrig.model.params import RigParams, default_rig, load_rig
from hisrig.model.response import OUTPUT_UNITS, FrequencyResponse, frequency_response
from hisrig.model.system import HalfCarModel

__all__ = [
    "OUTPUT_UNITS",
    "FrequencyResponse",
    "HalfCarModel",
    "Mode",
    "RigParams",
    "default_rig",
    "find_modes",
    "frequency_response",
    "load_rig",
]
