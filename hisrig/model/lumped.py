"""The lumped approximation: lines as chains of R-I-C segments, as a linear state-space model.

This is the "pipes as R, I, C" model of docs/impedance-model.md §4.3.  It seeds the exact root search
(:mod:`hisrig.model.modes`), is the oracle that search is tested against, and converts to a
``control.StateSpace`` so users can apply python-control's tools to the rig.

The line segments use the steady-laminar resistance ``8 mu l / (pi r^4)`` and the inertance
``rho l / A`` (times 4/3 for the ``dissipative`` line model, its low-frequency limit; times 1 for
``linear-friction``; no resistance for ``lossless``), with the compliance ``A l / beta`` split
between the segment's end nodes.  As the number of segments grows it converges to the
``linear-friction`` (or ``lossless``) distributed model.

State vector ``z = [x (4), p (4), P_nodes, Q_links, Delta_s (2, bushing only)]`` with
``p = M x' - E C_t u``; inputs ``u = [road_left, road_right]`` [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hisrig._typing import FloatArray
from hisrig.errors import ModelError
from hisrig.model.circuit import circuits_for
from hisrig.model.params import RigParams
from hisrig.model.system import PORT_NAMES, mechanics

_TINY_COMPLIANCE = 1e-18  # m^3/Pa, stands in for a zero chamber volume (a mode far above 1 kHz)


@dataclass
class _Network:
    caps: list[float] = field(default_factory=list)
    resistive: list[tuple[int, int, float]] = field(default_factory=list)
    inertive: list[tuple[int, int, float, float]] = field(default_factory=list)
    ports: dict[int, int] = field(default_factory=dict)  # port index -> node

    def node(self, cap: float = 0.0) -> int:
        self.caps.append(cap)
        return len(self.caps) - 1


@dataclass(frozen=True, slots=True)
class LumpedModel:
    """A linear state-space model ``z' = A z + B u``, ``y = C z + D u``.

    Attributes
    ----------
    A, B, C, D : float arrays
    state_names, output_names, input_names : tuple of str
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]

    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A`` [rad/s] (complex).

        With hydraulics, ``A`` has one zero eigenvalue per circuit: the oil volume of a closed
        circuit is conserved (``sum C_i P_i - (G Delta)_ports`` is constant), so the static
        equilibrium depends on the charge.
        """
        return np.linalg.eigvals(self.A)

    def frequency_response(self, f_hz: FloatArray) -> np.ndarray:
        """``C (sI - A)^-1 B + D`` at ``s = j 2 pi f``, shape ``(n_out, n_in, n_f)``.

        Uses the modal decomposition of ``A`` (one eigen-decomposition, then O(n) per frequency)
        when the eigenvectors are well conditioned, else one linear solve per frequency.
        """
        s = 2j * np.pi * np.asarray(f_hz, dtype=float)
        lam, vec = np.linalg.eig(self.A)
        if np.linalg.cond(vec) < 1e8:
            cv = self.C @ vec  # (n_out, n)
            vb = np.linalg.solve(vec, self.B)  # (n, n_in)
            h = np.einsum("ok,nk,ki->noi", cv, 1.0 / (s[:, None] - lam[None, :]), vb) + self.D[None]
        else:  # pragma: no cover - defective or nearly defective A
            n = self.A.shape[0]
            x = np.linalg.solve(s[:, None, None] * np.eye(n)[None] - self.A[None], np.broadcast_to(self.B, (s.size, *self.B.shape)))
            h = np.einsum("ok,nki->noi", self.C, x) + self.D[None]
        return np.moveaxis(h, 0, -1)

    def to_control(self) -> Any:
        """As a ``control.StateSpace`` with named inputs, outputs and states."""
        try:
            import control
        except ImportError as err:  # pragma: no cover
            raise ModelError("python-control is not installed: pip install 'hisrig[control]'") from err
        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            inputs=list(self.input_names),
            outputs=list(self.output_names),
            states=list(self.state_names),
        )


def lumped_model(rig: RigParams, *, segments_per_metre: float = 10.0) -> LumpedModel:
    """Build the lumped R-I-C state-space approximation of a rig.

    Parameters
    ----------
    rig : RigParams
    segments_per_metre : float
        Line segments per metre of line [1/m] (at least one per sub-line).  10/m resolves the
        fluid modes below 1 kHz of a 2 m line to about 1 %.

    Returns
    -------
    LumpedModel
        Outputs: ``bounce, roll, wheel_disp_left, wheel_disp_right, body_disp_left,
        body_disp_right, susp_defl_left, susp_defl_right`` [m, rad] and the four chamber
        pressures [Pa] (dynamic).
    """
    if segments_per_metre <= 0:
        raise ValueError(f"{segments_per_metre=} must be > 0")
    hyd = rig.hydraulics
    fluid = hyd.fluid
    beta = fluid.bulk_modulus
    net = _Network()
    radius = hyd.line.diameter / 2.0
    area = math.pi * radius**2
    inertance_factor = 4.0 / 3.0 if fluid.line_model == "dissipative" else 1.0
    resist_per_m = 0.0 if fluid.line_model == "lossless" else 8.0 * fluid.viscosity / (math.pi * radius**4)
    for layout in circuits_for(hyd):
        cur = net.node()
        pos = 0.0
        for el in layout.elements:
            gap = el.position - pos
            if gap > 0:
                n_seg = max(1, math.ceil(gap * segments_per_metre - 1e-9))
                ell = gap / n_seg
                for _ in range(n_seg):
                    nxt = net.node()
                    net.caps[cur] += area * ell / beta / 2.0
                    net.caps[nxt] += area * ell / beta / 2.0
                    net.inertive.append((cur, nxt, inertance_factor * fluid.density * ell / area, resist_per_m * ell))
                    cur = nxt
                pos = el.position
            if el.kind == "chamber":
                net.caps[cur] += el.value / beta
                net.ports[layout.ports[0 if el.tag == "a" else 1]] = cur
            elif el.kind == "valve":
                if el.value > 0:
                    nxt = net.node()
                    net.resistive.append((cur, nxt, el.value))
                    cur = nxt
            else:  # accumulator
                if el.value > 0:
                    gas = net.node(layout.accumulator_c)
                    net.resistive.append((cur, gas, el.value))
                else:
                    net.caps[cur] += layout.accumulator_c
    caps = np.array([c if c > 0 else _TINY_COMPLIANCE for c in net.caps])
    return _assemble(rig, net, caps)


def _assemble(rig: RigParams, net: _Network, caps: FloatArray) -> LumpedModel:
    m = mechanics(rig)
    n_nodes, n_links = len(caps), len(net.inertive)
    has_hyd = bool(net.ports)
    bushing = has_hyd and bool(np.any(m.kb))
    nb = 2 if bushing else 0
    n = 8 + n_nodes + n_links + nb
    ix, ip, inode, ilink, ibush = 0, 4, 8, 8 + n_nodes, 8 + n_nodes + n_links
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    minv = np.linalg.inv(m.M)
    b1 = m.E * m.ct[None, :]  # (4, 2)
    # x' = M^-1 (p + B1 u)
    A[ix : ix + 4, ip : ip + 4] = minv
    B[ix : ix + 4] = minv @ b1
    # xdot in terms of (z, u): rows of the map [z | u]
    xdot_z = np.zeros((4, n))
    xdot_z[:, ip : ip + 4] = minv
    xdot_u = minv @ b1
    # p' = -C x' - K x + L^T F_h + E K_t u,   F_h = -G^T P_ch
    A[ip : ip + 4] += -m.C @ xdot_z
    A[ip : ip + 4, ix : ix + 4] += -m.K
    B[ip : ip + 4] += -m.C @ xdot_u + m.E * m.kt[None, :]
    if has_hyd:
        sel = np.zeros((4, n))  # chamber pressures in port order
        for port, node in net.ports.items():
            sel[port, inode + node] = 1.0
        A[ip : ip + 4] += -m.L.T @ m.G.T @ sel
        # strut extension rate
        if bushing:
            cb = np.where(m.cb > 0, m.cb, 1e-5 * m.kb)  # a stiff-only bushing gets a 10 us relaxation
            dd_z = m.L @ xdot_z
            dd_u = m.L @ xdot_u
            ds_z = dd_z.copy()
            # series bushing carries the strut force: k_b (D - D_s) + c_b (D' - D_s') = G^T P
            ds_z -= np.diag(1.0 / cb) @ (m.G.T @ sel)
            ds_z[:, ix : ix + 4] += np.diag(m.kb / cb) @ m.L
            ds_z[:, ibush : ibush + 2] += -np.diag(m.kb / cb)
            A[ibush : ibush + 2] = ds_z
            B[ibush : ibush + 2] = dd_u
            strut_z, strut_u = ds_z, dd_u
        else:
            strut_z, strut_u = m.L @ xdot_z, m.L @ xdot_u
        q_port_z = m.G @ strut_z  # (4, n) piston flow out of each chamber
        q_port_u = m.G @ strut_u
        for port, node in net.ports.items():
            A[inode + node] += q_port_z[port] / caps[node]
            B[inode + node] += q_port_u[port] / caps[node]
        for i, j, r in net.resistive:
            g = 1.0 / r
            A[inode + i, inode + i] -= g / caps[i]
            A[inode + i, inode + j] += g / caps[i]
            A[inode + j, inode + j] -= g / caps[j]
            A[inode + j, inode + i] += g / caps[j]
        for k, (i, j, inert, r) in enumerate(net.inertive):
            A[ilink + k, inode + i] += 1.0 / inert
            A[ilink + k, inode + j] -= 1.0 / inert
            A[ilink + k, ilink + k] -= r / inert
            A[inode + i, ilink + k] -= 1.0 / caps[i]
            A[inode + j, ilink + k] += 1.0 / caps[j]
    b_1, b_2 = rig.vehicle.half_track
    out_rows = {
        "bounce": {0: 1.0},
        "roll": {1: 1.0},
        "wheel_disp_left": {2: 1.0},
        "wheel_disp_right": {3: 1.0},
        "body_disp_left": {0: 1.0, 1: b_1},
        "body_disp_right": {0: 1.0, 1: -b_2},
        "susp_defl_left": {0: 1.0, 1: b_1, 2: -1.0},
        "susp_defl_right": {0: 1.0, 1: -b_2, 3: -1.0},
    }
    names = list(out_rows)
    C = np.zeros((len(names) + 4, n))
    for r_i, name in enumerate(names):
        for col_i, val in out_rows[name].items():
            C[r_i, col_i] = val
    for k, port_name in enumerate(PORT_NAMES):
        names.append(f"pressure_{port_name}")
        if k in net.ports:
            C[len(out_rows) + k, inode + net.ports[k]] = 1.0
    states = (
        ["y_s", "theta", "y_1", "y_2", "p_y_s", "p_theta", "p_y_1", "p_y_2"]
        + [f"P_node{i}" for i in range(n_nodes)]
        + [f"Q_link{k}" for k in range(n_links)]
        + (["strut_left", "strut_right"] if bushing else [])
    )
    return LumpedModel(A, B, C, np.zeros((C.shape[0], 2)), tuple(states), tuple(names), ("road_left", "road_right"))
