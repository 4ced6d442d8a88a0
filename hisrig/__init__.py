"""hisrig: test campaigns and identification for a half-car rig with a hydraulically interconnected suspension.

The pure layers (:mod:`hisrig.model`, :mod:`hisrig.identification`) need only numpy and scipy;
recordings (:mod:`hisrig.io`) need the ``[io]`` extra, the live/simulated bus (:mod:`hisrig.drivers`)
the ``[rig]`` extra.
"""

from __future__ import annotations

from typing import Any

from hisrig._version import __version__
from hisrig.errors import HisrigError, HisrigWarning
from hisrig.model.params import RigParams, load_rig

__all__ = ["HisrigError", "HisrigWarning", "RigParams", "__version__", "load_rig", "open_recording"]


def open_recording(path: Any, **kwargs: Any) -> Any:
    """Open a recording (MCAP or any python-can log); see :func:`hisrig.io.open_recording`.

    Imported lazily so that ``import hisrig`` never needs the ``[io]`` extra.
    """
    from hisrig.io import open_recording as _open

    return _open(path, **kwargs)
