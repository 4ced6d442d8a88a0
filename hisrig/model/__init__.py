"""The linear frequency-domain impedance model of the HIS half-car (numpy/scipy only).

See ``docs/impedance-model.md``: fluid elements as two-port transfer matrices (:mod:`.elements`),
circuits and their impedance matrices (:mod:`.circuit`), the coupled 4-DOF system (:mod:`.system`),
forced vibration (:mod:`.response`), free vibration (:mod:`.modes`), the lumped R-I-C approximation
(:mod:`.lumped`) and ride evaluation (:mod:`.ride`).

Names are imported on first use so that ``import hisrig`` (and every CLI call) does not pay for
scipy.special until the model is actually evaluated.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from hisrig.model.params import RigParams, default_rig, load_rig

if TYPE_CHECKING:
    from hisrig.model.lumped import LumpedModel, lumped_model
    from hisrig.model.modes import Mode, ModeSearch, find_modes, search_modes
    from hisrig.model.response import OUTPUT_UNITS, FrequencyResponse, frequency_response
    from hisrig.model.ride import RideResult, ride_indices, sensitivity_sweep
    from hisrig.model.system import HalfCarModel

_LAZY = {
    "LumpedModel": "hisrig.model.lumped",
    "lumped_model": "hisrig.model.lumped",
    "Mode": "hisrig.model.modes",
    "find_modes": "hisrig.model.modes",
    "ModeSearch": "hisrig.model.modes",
    "search_modes": "hisrig.model.modes",
    "OUTPUT_UNITS": "hisrig.model.response",
    "FrequencyResponse": "hisrig.model.response",
    "frequency_response": "hisrig.model.response",
    "RideResult": "hisrig.model.ride",
    "ride_indices": "hisrig.model.ride",
    "sensitivity_sweep": "hisrig.model.ride",
    "HalfCarModel": "hisrig.model.system",
}

__all__ = [
    "OUTPUT_UNITS",
    "FrequencyResponse",
    "HalfCarModel",
    "LumpedModel",
    "Mode",
    "ModeSearch",
    "RideResult",
    "RigParams",
    "default_rig",
    "find_modes",
    "frequency_response",
    "load_rig",
    "lumped_model",
    "ride_indices",
    "search_modes",
    "sensitivity_sweep",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hisrig.model' has no attribute {name!r}")
