"""Fluid elements as two-port transfer matrices (docs/impedance-model.md §3.3), vectorised over ``s``.

A transfer matrix maps the state ``[P; Q]`` (dynamic pressure [Pa], volumetric flow [m^3/s] in the
direction from port "a" towards port "b") upstream of an element to the state downstream::

    [P; Q]_down = T(s) [P; Q]_up

Every matrix here has determinant 1 (passive, reciprocal).  Matrices are returned as a
:class:`TwoPort` of four complex arrays (the entries ``a, b, c, d`` of ``[[a, b], [c, d]]``), each
of the shape of ``s``, which is faster than stacking ``(n, 2, 2)`` arrays for chains of a few
elements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from hisrig._typing import ComplexArray
from hisrig.model.params import FluidParams

__all__ = [
    "TwoPort",
    "branch",
    "compliance_admittance",
    "inertance",
    "line",
    "line_operators",
    "propagation_factor",
    "resistance",
]


@dataclass(frozen=True, slots=True)
class TwoPort:
    """``[[a, b], [c, d]]`` with entries of shape ``s.shape`` (complex)."""

    a: ComplexArray
    b: ComplexArray
    c: ComplexArray
    d: ComplexArray

    def __matmul__(self, other: TwoPort) -> TwoPort:
        """``self @ other``: apply ``other`` first, then ``self`` (chain order)."""
        return TwoPort(
            self.a * other.a + self.b * other.c,
            self.a * other.b + self.b * other.d,
            self.c * other.a + self.d * other.c,
            self.c * other.b + self.d * other.d,
        )

    def apply(self, p: ComplexArray, q: ComplexArray) -> tuple[ComplexArray, ComplexArray]:
        """State downstream of the element for the upstream state ``(p, q)``."""
        return self.a * p + self.b * q, self.c * p + self.d * q

    def det(self) -> ComplexArray:
        """Determinant ``ad - bc`` (1 for every passive element)."""
        return self.a * self.d - self.b * self.c

    @staticmethod
    def identity(shape: tuple[int, ...]) -> TwoPort:
        """The identity two-port for an ``s`` of this shape."""
        one = np.ones(shape, dtype=complex)
        zero = np.zeros(shape, dtype=complex)
        return TwoPort(one, zero, zero.copy(), one.copy())


def propagation_factor(s: ComplexArray, radius: float, fluid: FluidParams) -> ComplexArray:
    """The line-model factor ``N(s)`` of docs/impedance-model.md §3.3.

    Parameters
    ----------
    s : complex array
        Laplace variable [rad/s].
    radius : float
        Inner radius of the line [m].
    fluid : FluidParams
        Oil properties and the ``line_model`` (``lossless``, ``linear-friction``, ``dissipative``).

    Returns
    -------
    complex array
        ``N(s)`` with ``Re N > 0`` on ``s = j omega``; ``Gamma = s l N / c0``, ``Z_c = rho c0 N / A``.

    Notes
    -----
    ``dissipative`` is the exact viscous laminar model ``N = sqrt(-J0(k)/J2(k))``, ``k = j r sqrt(s/nu)``
    (exponentially scaled Bessel functions avoid overflow; the ratio is unchanged).  Its low-frequency
    limit is ``N^2 -> 4/3 + 8 nu/(r^2 s)``.  ``linear-friction`` is ``N = sqrt(1 + 8 nu/(r^2 s))``.
    """
    s = np.asarray(s, dtype=complex)
    nu = fluid.kinematic_viscosity
    if fluid.line_model == "lossless":
        return np.ones_like(s)
    if fluid.line_model == "linear-friction":
        return np.sqrt(1.0 + 8.0 * nu / (radius**2 * s))
    kappa = 1j * radius * np.sqrt(s / nu)
    small = np.abs(kappa) < 1e-3
    with np.errstate(all="ignore"):
        ratio = -special.jve(0, kappa) / special.jve(2, kappa)
    if np.any(small):  # series limit, where J2 ~ k^2/8 loses relative precision
        k2 = kappa[small] ** 2
        ratio[small] = -8.0 / k2 + 4.0 / 3.0 + k2 / 36.0
    n = np.sqrt(ratio)
    return np.where(n.real < 0, -n, n)


def line_operators(
    s: ComplexArray, radius: float, fluid: FluidParams, n_factor: ComplexArray | None = None
) -> tuple[ComplexArray, ComplexArray]:
    """Per-metre propagation operator ``Gamma/l`` [1/m] and characteristic impedance ``Z_c`` [Pa s/m^3]."""
    if n_factor is None:
        n_factor = propagation_factor(s, radius, fluid)
    c0 = fluid.wave_speed
    area = math.pi * radius**2
    return s * n_factor / c0, fluid.density * c0 * n_factor / area


def line(gamma_per_m: ComplexArray, z_c: ComplexArray, length: float) -> TwoPort:
    """Uniform line of ``length`` [m]: ``[[cosh G, -Zc sinh G], [-sinh G / Zc, cosh G]]``."""
    g = gamma_per_m * length
    ch = np.cosh(g)
    sh = np.sinh(g)
    return TwoPort(ch, -z_c * sh, -sh / z_c, ch.copy())


def resistance(r: float, shape: tuple[int, ...]) -> TwoPort:
    """Series (linearised) damper valve of loss coefficient ``r`` [Pa s/m^3]: ``[[1, -R], [0, 1]]``."""
    one = np.ones(shape, dtype=complex)
    return TwoPort(one, np.full(shape, -r, dtype=complex), np.zeros(shape, dtype=complex), one.copy())


def inertance(s: ComplexArray, density: float, length: float, area: float) -> TwoPort:
    """Series inertance of a short passage (length [m], area [m^2]): ``[[1, -s rho l / a], [0, 1]]``."""
    s = np.asarray(s, dtype=complex)
    one = np.ones_like(s)
    return TwoPort(one, -s * density * length / area, np.zeros_like(s), one.copy())


def branch(admittance: ComplexArray) -> TwoPort:
    """Side branch of admittance ``Y = 1/Z_br`` [m^3/(Pa s)]: ``[[1, 0], [-Y, 1]]``."""
    y = np.asarray(admittance, dtype=complex)
    one = np.ones_like(y)
    return TwoPort(one, np.zeros_like(y), -y, one.copy())


def compliance_admittance(s: ComplexArray, volume: float, bulk_modulus: float) -> ComplexArray:
    """Admittance ``s V / beta`` of a lumped oil volume (chamber, fitting) [m^3/(Pa s)]."""
    return np.asarray(s, dtype=complex) * (volume / bulk_modulus)
