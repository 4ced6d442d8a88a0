"""What the truth of a simulated test is computed from: the signal names and the program protocol."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from hisrig._typing import FloatArray

BODY = ("body_disp_left", "body_disp_right")
"""The body displacement channels a free decay is fitted on and a forced test's outputs come from."""
FORCED_OUTPUTS = ("bounce", "roll")
"""The modal outputs of a forced test's transmissibility (from :data:`BODY`)."""


class ProgramStepLike(Protocol):
    """A marked step of a test program (:class:`hisrig.drivers.trajectories.ProgramStep`)."""

    @property
    def t_s(self) -> float: ...
    @property
    def name(self) -> str: ...
    @property
    def data(self) -> Mapping[str, Any]: ...
    @property
    def action(self) -> str | None: ...
    @property
    def action_kwargs(self) -> Mapping[str, float]: ...


class ProgramLike(Protocol):
    """A test program (:class:`hisrig.drivers.trajectories.Program`): what a re-run needs of it."""

    @property
    def kind(self) -> str: ...
    @property
    def parameters(self) -> Mapping[str, Any]: ...
    @property
    def dt(self) -> float: ...
    @property
    def setpoints(self) -> FloatArray: ...
    @property
    def steps(self) -> Sequence[ProgramStepLike]: ...
    @property
    def duration_s(self) -> float: ...


def mode_named(modes: Sequence[Any], name: str) -> Any:
    """The first mode called ``name``, or None."""
    for m in modes:
        if m.name == name:
            return m
    return None
