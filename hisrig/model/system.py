"""The integrated half-car: mechanics + cylinder coupling + fluid impedance (docs/impedance-model.md §2, §3.2, §3.5, §4.1).

::

    M x'' + C x' + K x = L^T F_h + E (K_t y_g + C_t y_g')
    Q = G Delta_s',  P = Z_sys Q,  F_h = -G^T P  =>  F_h = -s H(s) Delta_s,  H = G^T Z_sys G
    D(s) = s^2 M + s C + K + L^T K_eff(s) L,   K_eff = s H (K_b + s H)^-1 K_b   (rigid: K_eff = s H)

``x = [y_s, theta, y_1, y_2]`` (body bounce at the mass centre [m], roll [rad] + left side up,
left and right unsprung-mass displacement [m]); ports ``[1t, 1b, 2t, 2b]`` (left top, left bottom,
right top, right bottom).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hisrig._typing import ComplexArray, FloatArray
from hisrig.model.circuit import CircuitLayout, CircuitModel, circuits_for
from hisrig.model.elements import propagation_factor
from hisrig.model.params import RigParams

PORT_NAMES = ("left_top", "left_bottom", "right_top", "right_bottom")
"""Chamber/port order of the fluid matrices."""


@dataclass(frozen=True, slots=True)
class Mechanics:
    """Constant matrices of the 4-DOF mechanical system (SI)."""

    M: FloatArray  # (4, 4) mass [kg, kg m^2]
    C: FloatArray  # (4, 4) viscous damping
    K: FloatArray  # (4, 4) stiffness
    L: FloatArray  # (2, 4) strut extension Delta = L x
    E: FloatArray  # (4, 2) ground-input distribution
    kt: FloatArray  # (2,) tyre stiffness [N/m]
    ct: FloatArray  # (2,) tyre damping [N s/m]
    G: FloatArray  # (4, 2) cylinder port flows Q = G Delta_s'  [m^2]
    kb: FloatArray  # (2,) bushing stiffness [N/m] (0 = rigid)
    cb: FloatArray  # (2,) bushing damping [N s/m]


def mechanics(rig: RigParams) -> Mechanics:
    """Build the constant matrices of docs/impedance-model.md §2.2 and the cylinder matrix G (§3.2)."""
    v = rig.vehicle
    L = np.array(rig.strut_matrix, dtype=float)
    M = np.diag([v.sprung_mass, v.roll_inertia, *v.unsprung_mass])
    kt = np.array(v.tyre_stiffness, dtype=float)
    ct = np.array(v.tyre_damping, dtype=float)
    K = L.T @ np.diag(v.spring_stiffness) @ L + np.diag([0.0, 0.0, *kt])
    C = L.T @ np.diag(v.spring_damping) @ L + np.diag([0.0, 0.0, *ct])
    E = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    cyl = rig.hydraulics.cylinder
    a_t, a_b = cyl.area_top, cyl.area_bottom
    sign = 1.0 if cyl.orientation == "rod-up" else -1.0
    G = np.zeros((4, 2))
    G[0, 0], G[1, 0] = sign * a_t, -sign * a_b
    G[2, 1], G[3, 1] = sign * a_t, -sign * a_b
    kb = np.full(2, rig.bushing.stiffness)
    cb = np.full(2, rig.bushing.damping if rig.bushing.stiffness > 0 else 0.0)
    return Mechanics(M, C, K, L, E, kt, ct, G, kb, cb)


VALVE_NAMES = (*PORT_NAMES, "accumulator_a", "accumulator_b")
"""Names of the individual valves for :class:`HalfCarModel`'s ``valve_coefficients``."""


def _with_valve_coefficients(
    circuits: Sequence[CircuitLayout], values: Mapping[str, float]
) -> tuple[CircuitLayout, ...]:
    unknown = sorted(set(values) - set(VALVE_NAMES))
    if unknown:
        raise ValueError(f"unknown valve names {unknown}; valid: {', '.join(VALVE_NAMES)}")
    for key, v in values.items():
        if not (v >= 0 and np.isfinite(v)):
            raise ValueError(f"valve_coefficients[{key!r}] must be finite and >= 0, got {v!r}")
    out = []
    for lay in circuits:
        elements = []
        for el in lay.elements:
            name: str | None = None
            if el.kind == "valve":
                name = PORT_NAMES[lay.ports[0] if el.tag == "a" else lay.ports[1]]
            elif el.kind == "accumulator":
                name = f"accumulator_{lay.name.lower()}"
            if name is not None and name in values:
                el = dataclasses.replace(el, value=float(values[name]))
            elements.append(el)
        out.append(dataclasses.replace(lay, elements=tuple(elements)))
    return tuple(out)


class HalfCarModel:
    """The impedance model of one rig, ready to evaluate at any vector of ``s``.

    Parameters
    ----------
    rig : RigParams
        The rig description.
    valve_coefficients : mapping of str to float, optional
        Loss coefficient of individual valves [Pa s/m^3], overriding the rig's group values:
        ``left_top``, ``left_bottom``, ``right_top``, ``right_bottom`` (the cylinder-port valve of
        that chamber) and ``accumulator_a``, ``accumulator_b`` (circuit A/B).  Used for
        amplitude-dependent effective coefficients, where each valve sees its own flow.

    Examples
    --------
    >>> from hisrig.model.params import default_rig
    >>> model = HalfCarModel(default_rig())
    >>> model.dynamic_matrix(np.array([2j * np.pi])).shape
    (1, 4, 4)
    """

    def __init__(self, rig: RigParams, valve_coefficients: Mapping[str, float] | None = None) -> None:
        self.rig = rig
        self.mech = mechanics(rig)
        self.circuits: Sequence[CircuitLayout] = circuits_for(rig.hydraulics)
        if valve_coefficients:
            self.circuits = _with_valve_coefficients(self.circuits, valve_coefficients)

    # ------------------------------------------------------------------ fluid
    def circuit_models(self, s: ComplexArray) -> list[CircuitModel]:
        """One :class:`CircuitModel` per circuit at ``s`` (the line factor ``N(s)`` computed once)."""
        if not self.circuits:
            return []
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        hyd = self.rig.hydraulics
        n_factor = propagation_factor(s, hyd.line.diameter / 2.0, hyd.fluid)
        return [CircuitModel(c, hyd, s, n_factor) for c in self.circuits]

    def fluid_impedance(self, s: ComplexArray, circuits: list[CircuitModel] | None = None) -> ComplexArray:
        """``Z_sys(s)``, shape ``(n, 4, 4)`` [Pa s/m^3], port order ``[1t, 1b, 2t, 2b]``."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        z = np.zeros((s.size, 4, 4), dtype=complex)
        for cm in circuits if circuits is not None else self.circuit_models(s):
            a, b = cm.layout.ports
            zaa, zab, zbb = cm.impedance()
            z[:, a, a] += zaa
            z[:, a, b] += zab
            z[:, b, a] += zab
            z[:, b, b] += zbb
        return z

    def hydraulic_matrix(self, s: ComplexArray, z_sys: ComplexArray | None = None) -> ComplexArray:
        """``H(s) = G^T Z_sys G``, shape ``(n, 2, 2)`` [N s/m] on the strut extensions."""
        if z_sys is None:
            z_sys = self.fluid_impedance(s)
        g = self.mech.G
        return g.T @ z_sys @ g

    def strut_stiffness(self, s: ComplexArray, h: ComplexArray | None = None) -> ComplexArray:
        """``K_eff(s)`` of the HIS with the series bushing, shape ``(n, 2, 2)`` [N/m]."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        if h is None:
            h = self.hydraulic_matrix(s)
        sh = s[:, None, None] * h
        if not np.any(self.mech.kb):
            return sh
        kb = np.diag(self.mech.kb)[None] + s[:, None, None] * np.diag(self.mech.cb)[None]
        return sh @ np.linalg.solve(kb + sh, kb)

    def bushing_transfer(self, s: ComplexArray, h: ComplexArray) -> ComplexArray:
        """``Delta_s = B(s) Delta`` with ``B = (K_b + sH)^-1 K_b`` (identity when rigid), ``(n, 2, 2)``."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        if not np.any(self.mech.kb):
            return np.broadcast_to(np.eye(2, dtype=complex), (s.size, 2, 2))
        kb = np.diag(self.mech.kb)[None] + s[:, None, None] * np.diag(self.mech.cb)[None]
        return np.linalg.solve(kb + s[:, None, None] * h, np.broadcast_to(kb, (s.size, 2, 2)))

    # ------------------------------------------------------------------ system
    def dynamic_matrix(self, s: ComplexArray, k_eff: ComplexArray | None = None) -> ComplexArray:
        """``D(s) = s^2 M + s C + K + L^T K_eff(s) L``, shape ``(n, 4, 4)``."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        m = self.mech
        d: ComplexArray = (s**2)[:, None, None] * m.M + s[:, None, None] * m.C + m.K
        if self.circuits:
            if k_eff is None:
                k_eff = self.strut_stiffness(s)
            d = d + m.L.T @ k_eff @ m.L
        return d

    def input_matrix(self, s: ComplexArray) -> ComplexArray:
        """Right-hand side ``E (K_t + s C_t)``, shape ``(n, 4, 2)`` [N/m]."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        kts = self.mech.kt[None, :] + s[:, None] * self.mech.ct[None, :]  # (n, 2)
        return self.mech.E[None, :, :] * kts[:, None, :]

    def scaled_dynamic_matrix(self, s: ComplexArray) -> ComplexArray:
        """``D(s)`` with rows scaled by ``1 / (|s|^2 m_ii + k_ii)`` (well-conditioned determinants)."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        d = self.dynamic_matrix(s)
        scale = np.abs(s)[:, None] ** 2 * np.diag(self.mech.M)[None, :] + np.diag(self.mech.K)[None, :]
        return d / scale[:, :, None]
