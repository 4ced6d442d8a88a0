"""The lumped-segment fluid network of the simulated rig (built once per simulator).

Each circuit's line is cut at the damper-valve positions and the accumulator tee (docs/contract.md §1.3) and
each piece is divided into segments of at most ``1/line_segments_per_metre`` metres.  A segment is
a *link* (fluid inertance ρℓ/A, steady laminar resistance 8μℓ/(πr⁴), and for the ``dissipative``
line model a frequency-dependent friction correction); its compliance Aℓ/β is split between its
two end *nodes*.  Each damper valve joins two nodes at the same position; the accumulator valve
joins the tee node to a *gas node*.  Each cylinder chamber is the node at its port with the
extra compliance V(x)/β of the (moving-boundary) chamber volume.

Frequency-dependent friction (dissipative line) [derived]: the exact laminar series impedance per
unit length is ``Z = (ρν/(A r²)) ŝ N²(ŝ)``, ``ŝ = s r²/ν``, ``N² = −J0(κ)/J2(κ)``, ``κ = j sqrt(ŝ)``
(docs/impedance-model.md §3.3).  It is approximated by ``ŝ + 8 + 4 ŝ Σ m_i/(ŝ + n_i)`` (plug inertance,
Poiseuille resistance and a sum of relaxing terms, as in Zielke/Trikha weighting-function models)
with fixed, log-spaced ``n_i`` and non-negative ``m_i`` fitted by NNLS; each term adds one
first-order state per link.  The low-frequency limit (4/3 of the plug inertance) is kept.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.optimize
import scipy.special

from hisrig._typing import FloatArray, IntArray
from hisrig.errors import HisrigWarning
from hisrig.model.params import RigParams
from hisrig.sim.config import SimulatorConfig
from hisrig.sim.valves import valve_laws
from hisrig.units import ATMOSPHERIC_PRESSURE

PORTS = ("left_top", "left_bottom", "right_top", "right_bottom")
"""Port order [1t, 1b, 2t, 2b] of docs/impedance-model.md §3.2."""

CHAMBER_VOLUME_FLOOR = 1.0e-5
"""Smallest chamber oil volume the simulator uses [m³] (a zero volume would be infinitely stiff)."""


@lru_cache(maxsize=16)
def friction_terms(n_terms: int, omega_hat_max: float = 2.0e4) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Fitted ``(n_i, m_i)`` of the frequency-dependent friction, dimensionless (see module doc).

    Parameters
    ----------
    n_terms : int
        Number of exponential terms (>= 1).
    omega_hat_max : float
        Highest dimensionless frequency ω r²/ν to fit [-].
    """
    n = np.geomspace(12.0, 3.0 * omega_hat_max, n_terms)
    om = np.geomspace(1e-2, omega_hat_max, 300)
    sh = 1j * om
    kappa = 1j * np.sqrt(sh)
    n2 = -scipy.special.jve(0, kappa) / scipy.special.jve(2, kappa)
    z = sh * n2
    excess = z - sh - 8.0
    basis = 4.0 * sh[:, None] / (sh[:, None] + n[None, :])
    w = 1.0 / np.abs(z)
    a = np.vstack([(basis.real * w[:, None]), (basis.imag * w[:, None])])
    b = np.concatenate([excess.real * w, excess.imag * w])
    # low-frequency inertance constraint 4 Σ m/n = 1/3, heavily weighted
    a = np.vstack([a, 1e3 * (4.0 / n)[None, :]])
    b = np.concatenate([b, [1e3 / 3.0]])
    m, _ = scipy.optimize.nnls(a, b)
    return tuple(float(x) for x in n), tuple(float(x) for x in m)


@dataclass(frozen=True)
class FluidNetwork:
    """Arrays of the lumped fluid network (all circuits together); empty for ``arrangement="none"``.

    Node pressures are *dynamic* (perturbations about the mean pressure) [Pa].
    """

    node_c0: FloatArray  # fixed (line) compliance per node [m^3/Pa]
    node_port: IntArray  # port index 0..3 whose chamber is this node, else -1
    node_gas: IntArray  # gas index, else -1
    node_circuit: IntArray  # circuit 0 (A) / 1 (B)
    port_node: IntArray  # node of each port [1t, 1b, 2t, 2b], -1 if unused
    port_g: FloatArray  # signed area G of each port [m^2]
    port_v0: FloatArray  # mean chamber volume [m^3]
    link_a: IntArray
    link_b: IntArray
    link_i: FloatArray  # inertance [kg/m^4]
    link_r: FloatArray  # steady resistance [Pa s/m^3]
    link_ri: FloatArray  # (n_links, n_terms) friction-term resistances [Pa s/m^3]
    fr_b: FloatArray  # (n_terms,) relaxation rates [1/s]
    valve_a: IntArray
    valve_b: IntArray
    valve_k: FloatArray
    valve_qt: FloatArray
    valve_lin: FloatArray  # 1.0 = linear law
    valve_names: tuple[str, ...]
    gas_vbar: FloatArray  # mean gas volume [m^3]
    gas_pbar_abs: float  # mean absolute pressure [Pa]
    polytropic_index: float
    bulk_modulus: float
    circuits: tuple[tuple[int, int], ...]  # the two ports of each circuit (left, right)
    valve_group_start: IntArray  # valves sharing nodes form a group, solved together


def _signed_areas(rig: RigParams) -> FloatArray:
    c = rig.hydraulics.cylinder
    if c.orientation == "rod-up":
        g = [c.area_top, -c.area_bottom]
    else:
        g = [-c.area_top, c.area_bottom]
    return np.array([g[0], g[1], g[0], g[1]], dtype=float)


def empty_network(rig: RigParams) -> FluidNetwork:
    """The network of a rig without hydraulics."""
    fi = np.zeros(0, dtype=np.int64)
    ff = np.zeros(0)
    return FluidNetwork(
        ff,
        fi,
        fi,
        fi,
        np.full(4, -1, dtype=np.int64),
        np.zeros(4),
        np.zeros(4),
        fi,
        fi,
        ff,
        ff,
        np.zeros((0, 1)),
        np.zeros(1),
        fi,
        fi,
        ff,
        ff,
        ff,
        (),
        ff,
        0.0,
        1.4,
        rig.hydraulics.fluid.bulk_modulus,
        (),
        np.zeros(1, dtype=np.int64),
    )


def build_network(rig: RigParams, cfg: SimulatorConfig) -> FluidNetwork:
    """Build the lumped network of ``rig`` (see the module docstring)."""
    h = rig.hydraulics
    if h.arrangement == "none":
        return empty_network(rig)
    fl = h.fluid
    beta, rho, mu = fl.bulk_modulus, fl.density, fl.viscosity
    area, r_line = h.line.area, h.line.diameter / 2.0
    nu = mu / rho
    length = h.line.length
    xv, xa = h.valves.cylinder_position, h.accumulator.position
    law_c, law_a = valve_laws(rig, cfg)
    n_terms = cfg.friction_terms if fl.line_model == "dissipative" else 0
    if n_terms:
        n_hat, m_hat = friction_terms(n_terms)
        fr_b = np.array(n_hat) * nu / r_line**2
        ri_per_i = 4.0 * np.array(m_hat) * nu / r_line**2  # R_i / I of a segment
    else:
        fr_b = np.zeros(1)
        ri_per_i = np.zeros(1)
    nt = len(fr_b)
    r_per_m = 0.0 if fl.line_model == "lossless" else 8.0 * mu / (math.pi * r_line**4)
    circuits = ((0, 3), (1, 2)) if h.arrangement == "anti-oppositional" else ((0, 2), (1, 3))
    active = h.accumulator_active
    if not active:
        warnings.warn(
            f"hydraulics.mean_pressure {h.mean_pressure!r} Pa <= accumulator.precharge "
            f"{h.accumulator.precharge!r} Pa: the accumulators are bottomed out and omitted",
            HisrigWarning,
            stacklevel=3,
        )
    pbar_abs = h.mean_pressure + ATMOSPHERIC_PRESSURE
    p0_abs = h.accumulator.precharge + ATMOSPHERIC_PRESSURE
    n_poly = h.accumulator.polytropic_index
    vbar = h.accumulator.gas_volume * (p0_abs / pbar_abs) ** (1.0 / n_poly)

    node_c0: list[float] = []
    node_port: list[int] = []
    node_gas: list[int] = []
    node_circ: list[int] = []
    links: list[tuple[int, int, float]] = []
    valves: list[tuple[int, int, float, float, float, str]] = []
    gas_vbar: list[float] = []
    port_node = np.full(4, -1, dtype=np.int64)

    def new_node(circ: int, port: int = -1, gas: int = -1) -> int:
        node_c0.append(0.0)
        node_port.append(port)
        node_gas.append(gas)
        node_circ.append(circ)
        return len(node_c0) - 1

    for ci, (pl, pr) in enumerate(circuits):
        cname = "ab"[ci]
        brk = sorted({0.0, xv, length - xv, xa, length})
        # valve positions: (position, order, name); valve 1 (left) sorts before valve 2 (right)
        vpos = [(xv, 0, PORTS[pl]), (length - xv, 1, PORTS[pr])]
        prev_last: int | None = None
        prev_x = 0.0
        for x in brk:
            here = sorted([v for v in vpos if abs(v[0] - x) < 1e-12], key=lambda v: v[1])
            chain = [new_node(ci) for _ in range(len(here) + 1)]
            for (_, _, name), a, b in zip(here, chain[:-1], chain[1:], strict=True):
                valves.append((a, b, law_c.k, law_c.q_t, 1.0 if law_c.linear else 0.0, name))
            if prev_last is not None:
                d = x - prev_x
                nseg = max(1, math.ceil(d * cfg.line_segments_per_metre - 1e-9))
                ds = d / nseg
                left = prev_last
                for s in range(nseg):
                    right = chain[0] if s == nseg - 1 else new_node(ci)
                    links.append((left, right, ds))
                    node_c0[left] += area * ds / (2.0 * beta)
                    node_c0[right] += area * ds / (2.0 * beta)
                    left = right
            if x == 0.0:
                port_node[pl] = chain[0]
                node_port[chain[0]] = pl
            if abs(x - length) < 1e-12:
                port_node[pr] = chain[-1]
                node_port[chain[-1]] = pr
            if active and abs(x - xa) < 1e-12:
                tee = chain[sum(1 for v in here if v[1] == 0)]
                g = len(gas_vbar)
                gas_vbar.append(vbar)
                gnode = new_node(ci, gas=g)
                valves.append(
                    (
                        tee,
                        gnode,
                        law_a.k,
                        law_a.q_t,
                        1.0 if law_a.linear else 0.0,
                        f"accumulator_{cname}",
                    )
                )
            prev_last = chain[-1]
            prev_x = x

    valves, group_start = _group_valves(valves)
    n_l = len(links)
    link_i = np.array([rho * d / area for _, _, d in links])
    link_ri = link_i[:, None] * ri_per_i[None, :] if n_terms else np.zeros((n_l, 1))
    c = h.cylinder
    v0 = np.array([c.chamber_volume_top, c.chamber_volume_bottom] * 2)
    return FluidNetwork(
        node_c0=np.array(node_c0),
        node_port=np.array(node_port, dtype=np.int64),
        node_gas=np.array(node_gas, dtype=np.int64),
        node_circuit=np.array(node_circ, dtype=np.int64),
        port_node=port_node,
        port_g=_signed_areas(rig),
        port_v0=np.maximum(v0, CHAMBER_VOLUME_FLOOR),
        link_a=np.array([a for a, _, _ in links], dtype=np.int64),
        link_b=np.array([b for _, b, _ in links], dtype=np.int64),
        link_i=link_i,
        link_r=np.array([r_per_m * d for _, _, d in links]),
        link_ri=np.ascontiguousarray(link_ri),
        fr_b=fr_b if n_terms else np.zeros(nt),
        valve_a=np.array([v[0] for v in valves], dtype=np.int64),
        valve_b=np.array([v[1] for v in valves], dtype=np.int64),
        valve_k=np.array([v[2] for v in valves]),
        valve_qt=np.array([v[3] for v in valves]),
        valve_lin=np.array([v[4] for v in valves]),
        valve_names=tuple(v[5] for v in valves),
        gas_vbar=np.array(gas_vbar),
        gas_pbar_abs=pbar_abs,
        polytropic_index=n_poly,
        bulk_modulus=beta,
        circuits=circuits,
        valve_group_start=group_start,
    )


def _group_valves(
    valves: list[tuple[int, int, float, float, float, str]],
) -> tuple[list[tuple[int, int, float, float, float, str]], IntArray]:
    """Order valves so that valves sharing a node are adjacent; return the group boundaries."""
    parent = list(range(len(valves)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, vi in enumerate(valves):
        for j in range(i):
            if {vi[0], vi[1]} & {valves[j][0], valves[j][1]}:
                parent[find(i)] = find(j)
    roots: dict[int, list[int]] = {}
    for i in range(len(valves)):
        roots.setdefault(find(i), []).append(i)
    order = [i for members in roots.values() for i in members]
    starts = [0]
    for members in roots.values():
        starts.append(starts[-1] + len(members))
    return [valves[i] for i in order], np.array(starts, dtype=np.int64)
