"""One fluid circuit: its element chain, transfer matrix and 2x2 impedance matrix (docs/impedance-model.md §3.4).

Each circuit joins a chamber of the left cylinder (port "a") to a chamber of the right cylinder
(port "b") through, in order along the line::

    [chamber a] (V_a/beta) -(R_c at x_v)- line -+- line -(R_c at l - x_v)- (V_b/beta) [chamber b]
                                                 |
                                               (R_a)   accumulator tee at x_a
                                                 |
                                          [gas, C_a = V_g / (n p)]

Positions are measured along the line from port a.  Elements may sit anywhere along the line; the
line is split at each of them.  Port flows are **out of each chamber into the circuit**.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hisrig._typing import ComplexArray
from hisrig.model.elements import (
    TwoPort,
    branch,
    compliance_admittance,
    line,
    line_operators,
    propagation_factor,
    resistance,
)
from hisrig.model.params import HydraulicsParams
from hisrig.units import gauge_to_absolute

ElementKind = Literal["chamber", "valve", "accumulator"]


def accumulator_capacitance(hyd: HydraulicsParams) -> float:
    """Linearised gas capacitance ``C_a = V_g / (n p)`` at the mean pressure [m^3/Pa].

    ``V_g = V_0 (p_0 / p)^(1/n)`` with absolute pressures.  Zero when the accumulator is bottomed
    out (mean pressure at or below the pre-charge).
    """
    acc = hyd.accumulator
    if not hyd.accumulator_active:
        return 0.0
    p_abs = gauge_to_absolute(hyd.mean_pressure)
    p0_abs = gauge_to_absolute(acc.precharge)
    v_gas = acc.gas_volume * (p0_abs / p_abs) ** (1.0 / acc.polytropic_index)
    return v_gas / (acc.polytropic_index * p_abs)


@dataclass(frozen=True, slots=True)
class Element:
    """A lumped element at a position along the circuit line."""

    kind: ElementKind
    position: float  # [m] from port a
    value: float  # chamber: volume [m^3]; valve: R [Pa s/m^3]; accumulator: R_a [Pa s/m^3]
    tag: str  # "a"/"b" for chambers and cylinder valves, "acc" for the accumulator


@dataclass(frozen=True, slots=True)
class CircuitLayout:
    """The elements of one circuit, sorted along the line, and the line itself.

    Attributes
    ----------
    name : str
        ``"A"`` or ``"B"``.
    ports : tuple of int
        Port indices (0..3 in ``[1t, 1b, 2t, 2b]``) of ends a and b.
    elements : tuple of Element
        Sorted by position (ties: chamber a, valve a, accumulator, valve b, chamber b).
    length, radius : float
        Line length and inner radius [m].
    accumulator_c : float
        Linearised gas capacitance [m^3/Pa] (0 when bottomed out: no branch).
    """

    name: str
    ports: tuple[int, int]
    elements: tuple[Element, ...]
    length: float
    radius: float
    accumulator_c: float


_ORDER = {("chamber", "a"): 0, ("valve", "a"): 1, ("accumulator", "acc"): 2, ("valve", "b"): 3, ("chamber", "b"): 4}


def circuit_layout(hyd: HydraulicsParams, name: str, ports: tuple[int, int]) -> CircuitLayout:
    """Build the element list of one circuit from the rig's hydraulics."""
    length = hyd.line.length
    cyl = hyd.cylinder
    vol = [cyl.chamber_volume_top, cyl.chamber_volume_bottom]
    v_a = vol[ports[0] % 2]
    v_b = vol[ports[1] % 2]
    x_v = hyd.valves.cylinder_position
    elements = [
        Element("chamber", 0.0, v_a, "a"),
        Element("valve", x_v, hyd.valves.cylinder, "a"),
        Element("valve", length - x_v, hyd.valves.cylinder, "b"),
        Element("chamber", length, v_b, "b"),
    ]
    c_a = accumulator_capacitance(hyd)
    if c_a > 0:
        elements.append(Element("accumulator", hyd.accumulator.position, hyd.valves.accumulator, "acc"))
    elements.sort(key=lambda e: (e.position, _ORDER[(e.kind, e.tag)]))
    return CircuitLayout(name, ports, tuple(elements), length, hyd.line.diameter / 2.0, c_a)


class CircuitModel:
    """Frequency-domain model of one circuit, evaluated at a vector of ``s``.

    Parameters
    ----------
    layout : CircuitLayout
    hyd : HydraulicsParams
    s : complex array, shape (n,)
        Laplace variable [rad/s].
    n_factor : complex array, optional
        The line factor ``N(s)`` when already computed for this ``s``.
    """

    def __init__(
        self, layout: CircuitLayout, hyd: HydraulicsParams, s: ComplexArray, n_factor: ComplexArray | None = None
    ) -> None:
        self.layout = layout
        self.s = np.asarray(s, dtype=complex)
        fluid = hyd.fluid
        self._beta = fluid.bulk_modulus
        self._rho = fluid.density
        if n_factor is None:
            n_factor = propagation_factor(self.s, layout.radius, fluid)
        self._gamma, self._zc = line_operators(self.s, layout.radius, fluid, n_factor)
        self._steps: list[tuple[str, Element | None, float, TwoPort]] = []
        pos = 0.0
        shape = self.s.shape
        for el in layout.elements:
            if el.position > pos:
                self._steps.append(("line", None, el.position - pos, line(self._gamma, self._zc, el.position - pos)))
                pos = el.position
            self._steps.append((el.kind, el, 0.0, self._element_matrix(el, shape)))
        if layout.length > pos:  # pragma: no cover - the last chamber sits at the line end
            self._steps.append(("line", None, layout.length - pos, line(self._gamma, self._zc, layout.length - pos)))
        total = TwoPort.identity(shape)
        for _, _, _, t in self._steps:
            total = t @ total
        self.transfer = total

    def _element_matrix(self, el: Element, shape: tuple[int, ...]) -> TwoPort:
        if el.kind == "valve":
            return resistance(el.value, shape)
        if el.kind == "chamber":
            return branch(compliance_admittance(self.s, el.value, self._beta))
        return branch(self.accumulator_admittance())

    def accumulator_admittance(self) -> ComplexArray:
        """``1 / (R_a + 1/(s C_a))`` of the accumulator branch [m^3/(Pa s)]."""
        c_a = self.layout.accumulator_c
        r_a = next(e.value for e in self.layout.elements if e.kind == "accumulator")
        return self.s * c_a / (1.0 + self.s * r_a * c_a)

    def impedance(self) -> tuple[ComplexArray, ComplexArray, ComplexArray]:
        """``(Z_aa, Z_ab, Z_bb)`` of ``[P_a; P_b] = Z [Q_a; Q_b]`` [Pa s/m^3] (Z is symmetric).

        ``Z = -(1/C) [[D, 1], [1, A]]`` with ``T = [[A, B], [C, D]]`` (uses ``det T = 1``).
        """
        t = self.transfer
        inv_c = -1.0 / t.c
        return inv_c * t.d, inv_c, inv_c * t.a

    def states(
        self, p_a: ComplexArray, q_a: ComplexArray
    ) -> list[tuple[str, Element | None, float, ComplexArray, ComplexArray]]:
        """The state ``(P, Q)`` after each step of the chain, starting from port a.

        Returns a list of ``(kind, element, line_length, P, Q)`` where ``P, Q`` are the state
        downstream of the step (for lines: at the line's far end).
        """
        out = []
        p, q = np.asarray(p_a, dtype=complex), np.asarray(q_a, dtype=complex)
        for kind, el, length, t in self._steps:
            p, q = t.apply(p, q)
            out.append((kind, el, length, p, q))
        return out

    def element_flows(self, p_a: ComplexArray, q_a: ComplexArray) -> dict[str, ComplexArray]:
        """Flows through the valves for the port-a state ``(p_a, q_a)``.

        Keys ``valve_a`` and ``valve_b`` (out of the chamber into the line through the cylinder
        valve, + leaving the chamber) and ``accumulator`` (into the accumulator).
        """
        flows: dict[str, ComplexArray] = {}
        p, q = np.asarray(p_a, dtype=complex), np.asarray(q_a, dtype=complex)
        for kind, el, _, t in self._steps:
            if kind == "accumulator":
                flows["accumulator"] = p * self.accumulator_admittance()
            p, q = t.apply(p, q)
            if kind == "valve" and el is not None:
                flows[f"valve_{el.tag}"] = q if el.tag == "a" else -q
        return flows

    def energies(self, p_a: ComplexArray, q_a: ComplexArray, n_points: int = 24) -> tuple[float, float]:
        """Peak kinetic and potential energy in the fluid [J] for one mode (scalar ``s``).

        Kinetic energy of the oil in the lines ``rho/(2A) int |Q|^2 dx`` and potential energy of the
        compressed oil and gas ``A/(2 beta) int |P|^2 dx + sum V/(2 beta)|P|^2 + C_a/2 |P_gas|^2``.
        Used to classify modes as fluid- or mass-dominated.
        """
        if self.s.size != 1:
            raise ValueError(f"energies() needs a scalar s, got {self.s.shape=}")
        area = math.pi * self.layout.radius**2
        kin = 0.0
        pot = 0.0
        p = complex(np.ravel(p_a)[0])
        q = complex(np.ravel(q_a)[0])
        gamma = complex(self._gamma.ravel()[0])
        zc = complex(self._zc.ravel()[0])
        density = self._rho
        for kind, el, length, t in self._steps:
            if kind == "line":
                xs = np.linspace(0.0, length, n_points)
                g = gamma * xs
                ps = np.cosh(g) * p - zc * np.sinh(g) * q
                qs = -np.sinh(g) / zc * p + np.cosh(g) * q
                kin += 0.5 * density / area * float(np.trapezoid(np.abs(qs) ** 2, xs))
                pot += 0.5 * area / self._beta * float(np.trapezoid(np.abs(ps) ** 2, xs))
            elif kind == "chamber" and el is not None:
                pot += 0.5 * el.value / self._beta * abs(p) ** 2
            elif kind == "accumulator":
                y = complex(self.accumulator_admittance().ravel()[0])
                s0 = complex(self.s.ravel()[0])
                p_gas = p * y / (s0 * self.layout.accumulator_c)
                pot += 0.5 * self.layout.accumulator_c * abs(p_gas) ** 2
            pn, qn = t.apply(np.asarray(p), np.asarray(q))
            p, q = complex(pn.ravel()[0]), complex(qn.ravel()[0])
        return kin, pot


def circuits_for(hyd: HydraulicsParams) -> Sequence[CircuitLayout]:
    """The two circuit layouts of the arrangement (empty for ``arrangement = "none"``)."""
    if hyd.arrangement == "none":
        return ()
    if hyd.arrangement == "anti-oppositional":
        pairs = {"A": (0, 3), "B": (1, 2)}
    else:  # anti-synchronous
        pairs = {"A": (0, 2), "B": (1, 3)}
    return tuple(circuit_layout(hyd, name, ports) for name, ports in pairs.items())
