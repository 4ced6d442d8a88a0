"""Equivalent linear coefficients of the turbulent valve law ``dp = K Q|Q|``.

A quadratic law driven by a flow ``Q`` behaves, to first order, as a linear resistance
``R_eq = c K a`` whose factor ``c`` depends on the flow's distribution (``a`` its amplitude or
RMS): the identification converts fitted linear coefficients into ``K`` with these factors, and
the simulator's valve laws use the same ones.
"""

from __future__ import annotations

import math

__all__ = ["GAUSSIAN_TURBULENT_FACTOR", "TURBULENT_FACTOR"]

TURBULENT_FACTOR = 8.0 / (3.0 * math.pi)
"""R_eq / (K Q̂) for a sinusoidal flow of amplitude Q̂ (first-harmonic describing function, ≈ 0.849)."""

GAUSSIAN_TURBULENT_FACTOR = 2.0 * math.sqrt(2.0 / math.pi)
"""R_eq / (K σ_Q) for a Gaussian flow of standard deviation σ_Q (statistical linearisation, ≈ 1.596)."""
