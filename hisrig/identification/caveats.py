"""Named numerical warnings of :mod:`hisrig.identification`.

Every warning is a :class:`~hisrig.errors.HisrigWarning` subclass with a short ``name`` (used as the
prefix of the strings that result objects keep in their ``warnings`` tuple and that the CLI prints
in its JSON ``warnings`` list).
"""

from __future__ import annotations

import warnings

from hisrig.errors import HisrigWarning


class IdentificationWarning(HisrigWarning):
    """Base of the named identification warnings."""

    name = "identification"


class FewCyclesWarning(IdentificationWarning):
    """Fewer than 3 cycles of the decay lie above 10 noise standard deviations."""

    name = "few_cycles"


class ModesMergedWarning(IdentificationWarning):
    """Two requested modes converged onto one pole (or the realisation found fewer modes)."""

    name = "modes_merged"


class ShortRecordWarning(IdentificationWarning):
    """The fit window is short for the requested model (few periods or few samples per parameter)."""

    name = "short_record"


class ClippedSignalWarning(IdentificationWarning):
    """A channel has flat tops at its extreme value: the sensor was probably at its range limit."""

    name = "clipped_signal"


class FilterTransientWarning(IdentificationWarning):
    """The first extremum after filtering is inside the fit window (filter start-up transient)."""

    name = "filter_transient"


class LowCoherenceWarning(IdentificationWarning):
    """Many spectral lines fall below the coherence threshold."""

    name = "low_coherence"


class ErrorModelWarning(IdentificationWarning):
    """The Bendat & Piersol random-error formulas do not apply to this excitation (e.g. a sweep)."""

    name = "error_model"


class ModelErrorWarning(IdentificationWarning):
    """The reduced chi-square says the model does not explain the data within its noise."""

    name = "model_error"


class AtBoundWarning(IdentificationWarning):
    """A fitted parameter sits at one of its bounds: its interval is not meaningful."""

    name = "at_bound"


class IllConditionedWarning(IdentificationWarning):
    """The parameters are nearly unidentifiable (|correlation| > 0.95 or a huge condition number)."""

    name = "ill_conditioned"


def emit(collected: list[str], category: type[IdentificationWarning], message: str) -> None:
    """Record ``"name: message"`` in ``collected`` and issue the warning.

    Parameters
    ----------
    collected : list of str
        The list a result object will keep (modified in place).
    category : type
        The warning class.
    message : str
        What happened and what the user can do.
    """
    collected.append(f"{category.name}: {message}")
    warnings.warn(message, category, stacklevel=3)
