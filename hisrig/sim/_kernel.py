"""Fixed-step integrator of the simulated rig (numba, ``cache=True``; plain Python without numba).

Scheme (one step of length dt), an IMEX / symplectic-Euler scheme chosen for the stiffness
pattern of the rig: the stiff parts are the damper valves between small compliances (time
constants of microseconds), the rest are lightly damped oscillators (mechanics, servo, line
segments):

1. servo actuators: spool velocity with implicit damping, then spool position (clipped: flow
   saturation), pad velocity and position;
2. mechanics: forces from the pressures at the start of the step, velocities then positions
   (symplectic Euler);
3. line segments: flow with implicit steady and frequency-dependent friction (closed form per link);
4. nodes: explicit pressure predictor from the new link and piston flows, then **backward Euler for
   all damper valves at once** (Newton on the valve flows, SPD Jacobian ``diag(dh/dQ) + dt·B``, with
   backtracking), then the node pressures and the exact gas law ``p V^n = const`` per accumulator;
5. oil temperature, sensor anti-alias filters, truth outputs.

The valve step is L-stable, so valve/compliance time constants far below dt relax correctly; the
explicit parts need ω·dt < 2 for the highest segment mode (≈ 2c/Δℓ).

Entry points: :func:`run` (integrate) and :func:`run_read` (integrate, then one noisy sensor
sample), both on one packed float64 state array (:func:`packed_sizes`), so that numba's per-call
dispatch (argument checks and unboxing, per array) stays small next to the integration steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

try:
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False

    def njit(*_args: Any, **_kwargs: Any) -> Callable[[Any], Any]:  # type: ignore[no-redef]
        """No-op stand-in for :func:`numba.njit`."""

        def wrap(f: Any) -> Any:
            return f

        return wrap


# ---- parameter vector indices
P_MS, P_IS, P_M1, P_M2, P_B1, P_B2 = 0, 1, 2, 3, 4, 5
P_KS1, P_KS2, P_CS1, P_CS2, P_KT1, P_KT2, P_CT1, P_CT2 = 6, 7, 8, 9, 10, 11, 12, 13
P_T1, P_T2, P_FC, P_VEPS, P_LIFT = 14, 15, 16, 17, 18
P_RIGID, P_KB, P_CB, P_MB = 19, 20, 21, 22
P_KP, P_WSV, P_ZSV, P_VMAX, P_STROKE, P_MPAD, P_RDRIVEN = 23, 24, 25, 26, 27, 28, 29
P_BETA, P_PBAR_ABS, P_NPOLY = 30, 31, 32
P_FEXT, P_ARM, P_TON, P_TOFF = 33, 34, 35, 36
P_TGT_L, P_TGT_R, P_ENABLED = 37, 38, 39
P_CTH, P_HLOSS, P_TAMB = 40, 41, 42
P_AA_ON, P_AA_P00, P_AA_P01, P_AA_P10, P_AA_P11, P_AA_G0, P_AA_G1 = 43, 44, 45, 46, 47, 48, 49
P_PBAR, P_G, P_PVAP, P_VFLOOR, P_DT = 50, 51, 52, 53, 54
N_PAR = 55

# ---- mechanical / misc state indices
S_Q, S_QD, S_QDD = 0, 4, 8  # 4 each: y_s, theta, y_1, y_2
S_Z, S_ZD = 12, 14  # strut tops (bushing), 2 each
S_PAD, S_PADV, S_SP, S_SPD, S_PADA = 16, 18, 20, 22, 24
S_TEMP, S_PDISS = 26, 27
S_FSAT, S_FLIFT, S_FCAV, S_FEND = 28, 29, 30, 31
S_FT, S_FH, S_DS = 32, 34, 36  # tyre force, strut (HIS) force, strut extension: 2 each
S_WORK = 38  # cumulative dissipated energy [J]
N_STATE = 39

N_CH = 16
RES_TOL2 = 1e-14
"""Squared valve-equation residual [Pa²] below which Newton stops (1e-7 Pa, far below noise)."""
CH_FILTERED = np.array([1.0] * 13 + [0.0, 0.0, 1.0])
"""Which sensor channels pass the anti-alias filter (not temperature, not the setpoint)."""


@njit(cache=True, error_model="numpy")
def _valve_h(q: float, k: float, qt: float, lin: float) -> tuple[float, float]:
    if lin > 0.5:
        return k * q, k
    s = math.sqrt(q * q + qt * qt)
    return k * q * s, k * (2.0 * q * q + qt * qt) / s


@njit(cache=True, error_model="numpy")
def _solve(a: np.ndarray, b: np.ndarray, n: int) -> None:
    """Solve a x = b in place (b <- x), Gaussian elimination with partial pivoting."""
    for c in range(n):
        piv = c
        big = abs(a[c, c])
        for r in range(c + 1, n):
            if abs(a[r, c]) > big:
                big = abs(a[r, c])
                piv = r
        if piv != c:
            for j in range(n):
                tmp = a[c, j]
                a[c, j] = a[piv, j]
                a[piv, j] = tmp
            tmp = b[c]
            b[c] = b[piv]
            b[piv] = tmp
        d = a[c, c]
        for r in range(c + 1, n):
            f = a[r, c] / d
            if f != 0.0:
                for j in range(c, n):
                    a[r, j] -= f * a[c, j]
                b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        s = b[c]
        for j in range(c + 1, n):
            s -= a[c, j] * b[j]
        b[c] = s / a[c, c]


# ---- packed state: everything the integrator reads and writes lives in one float64 array ``st``, so
# a call passes a single array (numba checks and unboxes every array argument on each call, and a
# call of a compiled function with many array arguments costs far more than the steps of a 1 ms tick).
# The entry points are compiled without numba's reference counting (``_nrt=False``): they allocate
# nothing and every array in them is a view of an argument the caller holds, so counting the ~35
# views of each call would only add work comparable to the integration steps of an idle rig.  The steps
# are functions inlined into the entry points (numba IR inlining: the same operations in the same
# order, no call and no reference counting per step).
_ENTRY_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "_nrt": False}
_STEP_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "_nrt": False, "inline": "always"}

H_NN, H_NG, H_NL, H_NT, H_NV, H_NGR = 0, 1, 2, 3, 4, 5
"""Header slots of ``st``: node, gas-volume, line-segment, friction-term, valve and valve-group counts."""
H_NOISE_POS, H_SETPOINT = 6, 7
"""Header slots of ``st``: next unused row of the noise block; the ``actuator_setpoint`` reading [m]."""
N_HDR = 8
NOISE_ROWS = 4096
"""Rows of the noise block at the end of ``st`` (one row per sensor sample)."""

REGIONS = (
    "hdr", "par", "sm", "p", "vg", "ql", "w", "qv", "filt", "out",
    # scratch of a step
    "cmp", "pstar", "inflow", "jac", "bmat", "res", "dq", "qtry", "hfin", "ch",
    # float network constants
    "node_c0", "port_g", "port_v0", "link_i", "link_den", "link_ri", "link_r", "fr_alpha", "fr_beta",
    "valve_k", "valve_qt", "valve_lin", "gas_vbar", "ch_filtered",
    # int64 network constants, stored bit for bit
    "node_port", "node_gas", "port_node", "link_a", "link_b", "valve_a", "valve_b", "group_start",
    "noise",
)  # fmt: skip
"""The regions of the packed state ``st``, in order; their lengths: :func:`region_lengths`."""


@njit(**_STEP_OPTIONS)
def region_lengths(nn: int, ng: int, nl: int, nt: int, nv: int, ngr: int) -> tuple[int, ...]:
    """Lengths of the :data:`REGIONS` of ``st`` (the same order), for the network's counts.

    ``hdr`` (counts, noise position, setpoint reading), ``par``, ``sm`` (mechanical state), ``p``
    (node pressures), ``vg`` (gas volumes), ``ql`` (line flows), ``w`` (friction states,
    ``nl x nt``), ``qv`` (valve flows), ``filt`` (anti-alias filter states, ``N_CH x 2``), ``out``
    (truth outputs), the scratch of a step, the network constants (float, then int64 stored bit for
    bit) and ``noise`` (``NOISE_ROWS x N_CH`` scaled noise plus offsets).  The kernels compute the
    offsets by summing these lengths in this order (:func:`run`, :func:`run_read`).
    """
    return (
        N_HDR, N_PAR, N_STATE, nn, ng, nl, nl * nt, nv, 2 * N_CH, N_CH,
        nn, nn, nn, nv * nv, nv * nv, nv, nv, nv, nv, N_CH,
        nn, 4, 4, nl, nl, nl * nt, nl, nt, nt, nv, nv, nv, ng, N_CH,
        nn, nn, 4, nl, nl, nv, nv, ngr + 1,
        NOISE_ROWS * N_CH,
    )  # fmt: skip


_R = {name: r for r, name in enumerate(REGIONS)}
R_PAR, R_SM, R_P, R_VG, R_QL, R_W, R_QV = _R["par"], _R["sm"], _R["p"], _R["vg"], _R["ql"], _R["w"], _R["qv"]
R_FILT, R_OUT, R_CMP, R_PSTAR, R_INFLOW = _R["filt"], _R["out"], _R["cmp"], _R["pstar"], _R["inflow"]
R_JAC, R_BMAT, R_RES, R_DQ, R_QTRY, R_HFIN, R_CH = (_R[n] for n in ("jac", "bmat", "res", "dq", "qtry", "hfin", "ch"))
R_NODE_C0, R_PORT_G, R_PORT_V0, R_LINK_I, R_LINK_DEN, R_LINK_RI, R_LINK_R = (
    _R[n] for n in ("node_c0", "port_g", "port_v0", "link_i", "link_den", "link_ri", "link_r")
)
R_FR_ALPHA, R_FR_BETA, R_VALVE_K, R_VALVE_QT, R_VALVE_LIN, R_GAS_VBAR, R_CH_FILTERED = (
    _R[n] for n in ("fr_alpha", "fr_beta", "valve_k", "valve_qt", "valve_lin", "gas_vbar", "ch_filtered")
)
R_NODE_PORT, R_NODE_GAS, R_PORT_NODE, R_LINK_A, R_LINK_B, R_VALVE_A, R_VALVE_B, R_GROUP_START = (
    _R[n] for n in ("node_port", "node_gas", "port_node", "link_a", "link_b", "valve_a", "valve_b", "group_start")
)
R_NOISE = _R["noise"]
INT_REGIONS = frozenset(REGIONS[R_NODE_PORT:R_NOISE])
"""Regions that hold int64 values (read through ``.view(np.int64)``)."""


def packed_sizes(nn: int, ng: int, nl: int, nt: int, nv: int, ngr: int) -> list[tuple[str, int]]:
    """The regions of the packed state ``st`` in order, as ``(name, length)`` (:func:`region_lengths`)."""
    lengths = getattr(region_lengths, "py_func", region_lengths)(nn, ng, nl, nt, nv, ngr)  # plain Python
    if len(lengths) != len(REGIONS):  # pragma: no cover - a layout edit that forgot one side
        raise AssertionError("region_lengths and REGIONS disagree")
    return list(zip(REGIONS, lengths, strict=True))


@njit(**_STEP_OPTIONS)
def _mechanics(
    cst: tuple[float, ...],
    t: float,
    dt: float,
    par: np.ndarray,
    sm: np.ndarray,
    p: np.ndarray,
    port_node: np.ndarray,
    port_g: np.ndarray,
) -> None:
    """Mechanics: strut, spring, tyre and bushing forces from the pressures at the start of the step,
    then velocities and positions (symplectic Euler); the seal friction's power into ``sm[S_PDISS]``."""
    b1 = cst[0]
    b2 = cst[1]
    rigid = cst[2] > 0.5
    ys = sm[S_Q]
    th = sm[S_Q + 1]
    vs = sm[S_QD]
    vth = sm[S_QD + 1]
    fbody0 = 0.0
    fbody1 = 0.0
    sm[S_PDISS] = 0.0
    for i in range(2):
        bi = b1 if i == 0 else -b2
        yb = ys + bi * th
        ybd = vs + bi * vth
        yw = sm[S_Q + 2 + i]
        ywd = sm[S_QD + 2 + i]
        d = yb - yw
        dd = ybd - ywd
        dsd = dd if rigid else sm[S_ZD + i] - ywd
        fh = 0.0
        for k in range(2 * i, 2 * i + 2):
            nk = port_node[k]
            if nk >= 0:
                fh -= port_g[k] * p[nk]
        ff = -par[P_FC] * math.tanh(dsd / par[P_VEPS])
        fstrut = fh + ff
        fspring = -par[P_KS1 + i] * d - par[P_CS1 + i] * dd
        ft = par[P_KT1 + i] * (sm[S_PAD + i] - yw) + par[P_CT1 + i] * (sm[S_PADV + i] - ywd)
        if par[P_LIFT] > 0.5 and ft < -par[P_T1 + i]:
            ft = -par[P_T1 + i]
            sm[S_FLIFT] += 1.0
        sm[S_FT + i] = ft
        sm[S_FH + i] = fh
        if rigid:
            fb = fspring + fstrut
        else:
            # bushing damper implicit in the strut-top velocity (stable for any c_b)
            mb = par[P_MB]
            cb = par[P_CB]
            zd = (sm[S_ZD + i] + dt * (par[P_KB] * (yb - sm[S_Z + i]) + cb * ybd + fstrut) / mb) / (1.0 + dt * cb / mb)
            fbush = par[P_KB] * (yb - sm[S_Z + i]) + cb * (ybd - zd)
            fb = fspring - fbush
            sm[S_ZD + i] = zd
        fwheel = -fspring - fstrut + ft
        sm[S_QDD + 2 + i] = fwheel / par[P_M1 + i]
        if i == 0:
            fbody0 = fb
        else:
            fbody1 = fb
        sm[S_PDISS] += abs(ff * dsd)
    fext = par[P_FEXT] if (par[P_TON] <= t < par[P_TOFF]) else 0.0
    sm[S_QDD] = (fbody0 + fbody1 + fext) / par[P_MS]
    sm[S_QDD + 1] = (b1 * fbody0 - b2 * fbody1 + fext * par[P_ARM]) / par[P_IS]
    for k in range(4):
        sm[S_QD + k] += dt * sm[S_QDD + k]
        sm[S_Q + k] += dt * sm[S_QD + k]
    if not rigid:
        for i in range(2):
            sm[S_Z + i] += dt * sm[S_ZD + i]


@njit(**_STEP_OPTIONS)
def _actuators(cst: tuple[float, ...], dt: float, par: np.ndarray, sm: np.ndarray) -> None:
    """Servo actuators (spool with implicit damping, clipped; pad velocity and position), then the new
    strut extensions of this step's piston motion."""
    for j in range(2):
        if j == 1 and par[P_RDRIVEN] < 0.5:
            sm[S_PAD + 1] = 0.0
            sm[S_PADV + 1] = 0.0
            sm[S_PADA + 1] = 0.0
            continue
        u = 0.0
        if par[P_ENABLED] > 0.5:
            u = par[P_KP] * (par[P_TGT_L + j] - sm[S_PAD + j]) / par[P_VMAX]
            if u > 1.0:
                u = 1.0
                sm[S_FSAT] += 1.0
            elif u < -1.0:
                u = -1.0
                sm[S_FSAT] += 1.0
        wsv = par[P_WSV]
        spd = (sm[S_SPD + j] + dt * wsv * wsv * (u - sm[S_SP + j])) / (1.0 + 2.0 * par[P_ZSV] * wsv * dt)
        sp = sm[S_SP + j] + dt * spd
        if sp > 1.0:
            sp = 1.0
            spd = 0.0
        elif sp < -1.0:
            sp = -1.0
            spd = 0.0
        sm[S_SP + j] = sp
        sm[S_SPD + j] = spd
        vnew = par[P_VMAX] * sp
        pad = sm[S_PAD + j] + dt * vnew
        if pad > par[P_STROKE]:
            pad = par[P_STROKE]
            vnew = 0.0
            sm[S_FEND] += 1.0
        elif pad < -par[P_STROKE]:
            pad = -par[P_STROKE]
            vnew = 0.0
            sm[S_FEND] += 1.0
        sm[S_PADA + j] = (vnew - sm[S_PADV + j]) / dt
        sm[S_PADV + j] = vnew
        sm[S_PAD + j] = pad
    b1 = cst[0]
    b2 = cst[1]
    rigid = cst[2] > 0.5
    for i in range(2):
        bi = b1 if i == 0 else -b2
        if rigid:
            sm[S_DS + i] = sm[S_Q] + bi * sm[S_Q + 1] - sm[S_Q + 2 + i]
        else:
            sm[S_DS + i] = sm[S_Z + i] - sm[S_Q + 2 + i]


@njit(**_STEP_OPTIONS)
def _valve_alone(
    v0: int,
    dt: float,
    cmp_: np.ndarray,
    pstar: np.ndarray,
    qv: np.ndarray,
    hfin: np.ndarray,
    valve_a: np.ndarray,
    valve_b: np.ndarray,
    valve_k: np.ndarray,
    valve_qt: np.ndarray,
    valve_lin: np.ndarray,
) -> None:
    """Damper valves, a valve alone in its group: the Newton of :func:`_valve_group` in scalars, the
    same operations in the same order."""
    av = valve_a[v0]
    bv = valve_b[v0]
    vk = valve_k[v0]
    vqt = valve_qt[v0]
    vlin = valve_lin[v0]
    x = 0.0
    x += 1.0 / cmp_[av]
    if av == bv:
        x -= 1.0 / cmp_[av]
    if bv == av:
        x -= 1.0 / cmp_[bv]
    x += 1.0 / cmp_[bv]
    bm = dt * x
    dp = pstar[av] - pstar[bv]
    q = qv[v0]
    hv, dh = _valve_h(q, vk, vqt, vlin)
    r = hv - dp
    r += bm * q
    norm_old = 0.0
    norm_old += r * r
    for _it in range(40):
        if norm_old <= RES_TOL2:
            break
        jv = bm
        jv += dh
        step_q = -r
        step_q = step_q / jv
        lam = 1.0
        norm_new = 0.0
        q_try = q
        for _ls in range(30):
            norm_new = 0.0
            q_try = q + lam * step_q
            hv, dh = _valve_h(q_try, vk, vqt, vlin)
            r = hv - dp
            r += bm * q_try
            norm_new += r * r
            if norm_new <= norm_old or lam < 1e-6:
                break
            lam *= 0.5
        big = 0.0
        scale = 0.0
        big = max(big, abs(q_try - q))
        scale = max(scale, abs(q_try))
        q = q_try
        norm_old = norm_new
        if big <= 1e-14 + 1e-11 * scale or norm_new <= RES_TOL2:
            break
    qv[v0] = q
    hfin[v0] = hv


@njit(**_STEP_OPTIONS)
def _valve_group(
    v0: int,
    m_: int,
    dt: float,
    cmp_: np.ndarray,
    pstar: np.ndarray,
    qv: np.ndarray,
    hfin: np.ndarray,
    valve_a: np.ndarray,
    valve_b: np.ndarray,
    valve_k: np.ndarray,
    valve_qt: np.ndarray,
    valve_lin: np.ndarray,
    jac: np.ndarray,
    bmat: np.ndarray,
    res: np.ndarray,
    dq: np.ndarray,
    qtry: np.ndarray,
) -> None:
    """Damper valves of one coupled group: backward Euler on their flows, Newton with the SPD Jacobian
    ``diag(dh/dQ) + dt B`` and backtracking."""
    for iv in range(m_):
        v = v0 + iv
        av = valve_a[v]
        bv = valve_b[v]
        for iu in range(m_):
            u_ = v0 + iu
            au = valve_a[u_]
            bu = valve_b[u_]
            x = 0.0
            if av == au:
                x += 1.0 / cmp_[av]
            if av == bu:
                x -= 1.0 / cmp_[av]
            if bv == au:
                x -= 1.0 / cmp_[bv]
            if bv == bu:
                x += 1.0 / cmp_[bv]
            bmat[iv, iu] = dt * x
    # Newton with backtracking on the valve flows of this group
    norm_old = 0.0
    for iv in range(m_):
        v = v0 + iv
        hv, _ = _valve_h(qv[v], valve_k[v], valve_qt[v], valve_lin[v])
        hfin[v] = hv
        r = hv - (pstar[valve_a[v]] - pstar[valve_b[v]])
        for iu in range(m_):
            r += bmat[iv, iu] * qv[v0 + iu]
        res[iv] = r
        norm_old += r * r
    for _it in range(40):
        if norm_old <= RES_TOL2:
            break
        for iv in range(m_):
            v = v0 + iv
            _, dh = _valve_h(qv[v], valve_k[v], valve_qt[v], valve_lin[v])
            for iu in range(m_):
                jac[iv, iu] = bmat[iv, iu]
            jac[iv, iv] += dh
            dq[iv] = -res[iv]
        if m_ == 1:
            dq[0] = dq[0] / jac[0, 0]
        else:
            _solve(jac, dq, m_)
        lam = 1.0
        norm_new = 0.0
        for _ls in range(30):
            norm_new = 0.0
            for iv in range(m_):
                qtry[iv] = qv[v0 + iv] + lam * dq[iv]
            for iv in range(m_):
                v = v0 + iv
                hv, _ = _valve_h(qtry[iv], valve_k[v], valve_qt[v], valve_lin[v])
                hfin[v] = hv
                r = hv - (pstar[valve_a[v]] - pstar[valve_b[v]])
                for iu in range(m_):
                    r += bmat[iv, iu] * qtry[iu]
                res[iv] = r
                norm_new += r * r
            if norm_new <= norm_old or lam < 1e-6:
                break
            lam *= 0.5
        big = 0.0
        scale = 0.0
        for iv in range(m_):
            v = v0 + iv
            big = max(big, abs(qtry[iv] - qv[v]))
            scale = max(scale, abs(qtry[iv]))
            qv[v] = qtry[iv]
        norm_old = norm_new
        if big <= 1e-14 + 1e-11 * scale or norm_new <= RES_TOL2:
            break


@njit(**_STEP_OPTIONS)
def _lines_and_predictor(
    cst: tuple[float, ...], dt: float, pdiss: float, par: np.ndarray, sm: np.ndarray, p: np.ndarray, vg: np.ndarray, ql: np.ndarray,
    w: np.ndarray, cmp_: np.ndarray, pstar: np.ndarray, inflow: np.ndarray, node_c0: np.ndarray,
    node_port: np.ndarray, node_gas: np.ndarray, port_g: np.ndarray, port_v0: np.ndarray, port_node: np.ndarray,
    link_a: np.ndarray, link_b: np.ndarray, link_i: np.ndarray, link_den: np.ndarray, link_ri: np.ndarray,
    link_r: np.ndarray, fr_alpha: np.ndarray, fr_beta: np.ndarray,
) -> float:  # fmt: skip
    """Node compliances (oil and gas), line-segment flows with implicit friction, the pistons' flows
    and the explicit node pressure predictor ``pstar``; returns ``pdiss`` plus the lines' loss [W]."""
    b1 = cst[0]
    b2 = cst[1]
    rigid = cst[2] > 0.5
    beta = cst[3]
    pbar_abs = cst[4]
    npoly = cst[5]
    nn = cmp_.shape[0]
    nt = fr_alpha.shape[0]
    for n in range(nn):
        c = node_c0[n]
        k = node_port[n]
        if k >= 0:
            vol = port_v0[k] - port_g[k] * sm[S_DS + k // 2]
            vol = max(vol, par[P_VFLOOR])
            c += vol / beta
        g = node_gas[n]
        if g >= 0:
            c = vg[g] / (npoly * (pbar_abs + p[n]))
        cmp_[n] = c
        inflow[n] = 0.0
    for k in range(ql.shape[0]):
        a = link_a[k]
        b = link_b[k]
        acc = p[a] - p[b]
        for m in range(nt):
            acc += link_ri[k, m] * fr_alpha[m] * w[k, m]
        qn = (ql[k] + dt * acc / link_i[k]) / link_den[k]
        for m in range(nt):
            w[k, m] = fr_alpha[m] * w[k, m] + fr_beta[m] * qn
        ql[k] = qn
        inflow[a] -= qn
        inflow[b] += qn
        pdiss += link_r[k] * qn * qn
    for k in range(4):
        nk = port_node[k]
        if nk >= 0:
            i = k // 2
            if rigid:
                bi = b1 if i == 0 else -b2
                dsd = sm[S_QD] + bi * sm[S_QD + 1] - sm[S_QD + 2 + i]
            else:
                dsd = sm[S_ZD + i] - sm[S_QD + 2 + i]
            inflow[nk] += port_g[k] * dsd
    for n in range(nn):
        pstar[n] = p[n] + dt * inflow[n] / cmp_[n]
    return pdiss


@njit(**_STEP_OPTIONS)
def _valves(
    dt: float, pdiss: float, vg: np.ndarray, qv: np.ndarray, cmp_: np.ndarray, pstar: np.ndarray, hfin: np.ndarray,
    node_gas: np.ndarray, valve_a: np.ndarray, valve_b: np.ndarray, valve_k: np.ndarray, valve_qt: np.ndarray,
    valve_lin: np.ndarray, group_start: np.ndarray, jac: np.ndarray, bmat: np.ndarray, res: np.ndarray,
    dq: np.ndarray, qtry: np.ndarray,
) -> float:  # fmt: skip
    """All damper valves by backward Euler (group by group), then their flows into the predicted node
    pressures and the gas volumes; returns ``pdiss`` plus the valves' loss [W]."""
    for gi in range(group_start.shape[0] - 1):
        v0 = group_start[gi]
        m_ = group_start[gi + 1] - v0
        if m_ == 1:
            _valve_alone(v0, dt, cmp_, pstar, qv, hfin, valve_a, valve_b, valve_k, valve_qt, valve_lin)
        else:
            _valve_group(
                v0, m_, dt, cmp_, pstar, qv, hfin, valve_a, valve_b, valve_k, valve_qt, valve_lin, jac, bmat, res,
                dq, qtry,
            )  # fmt: skip
    for v in range(qv.shape[0]):
        av = valve_a[v]
        bv = valve_b[v]
        pstar[av] -= dt * qv[v] / cmp_[av]
        pstar[bv] += dt * qv[v] / cmp_[bv]
        pdiss += qv[v] * hfin[v]  # h at the final flow, from the last Newton evaluation
        g = node_gas[bv]
        if g >= 0:
            vg[g] -= dt * qv[v]
        g = node_gas[av]
        if g >= 0:
            vg[g] += dt * qv[v]
    return pdiss


@njit(**_STEP_OPTIONS)
def _node_pressures(
    cst: tuple[float, ...], par: np.ndarray, sm: np.ndarray, p: np.ndarray, vg: np.ndarray, pstar: np.ndarray, node_gas: np.ndarray,
    gas_vbar: np.ndarray,
) -> None:  # fmt: skip
    """Node pressures: the exact gas law ``p V^n = const`` at gas volumes, else the corrected
    predictor; counts the steps with a cavitating node in ``sm[S_FCAV]``."""
    pbar_abs = cst[4]
    npoly = cst[5]
    for n in range(p.shape[0]):
        g = node_gas[n]
        if g >= 0:
            p[n] = pbar_abs * ((gas_vbar[g] / vg[g]) ** npoly - 1.0)
        else:
            p[n] = pstar[n]
            if par[P_PBAR] + p[n] < par[P_PVAP]:
                sm[S_FCAV] += 1.0


@njit(**_STEP_OPTIONS)
def _heat_and_outputs(
    cst: tuple[float, ...],
    s: int,
    n_steps: int,
    dt: float,
    pdiss: float,
    par: np.ndarray,
    sm: np.ndarray,
    p: np.ndarray,
    port_node: np.ndarray,
    ch: np.ndarray,
    out: np.ndarray,
    filt: np.ndarray,
    ch_filtered: np.ndarray,
) -> None:
    """Oil temperature from the dissipated power, the truth outputs and the anti-alias filters (the
    outputs only at the last step of a call when the filters are off)."""
    b1 = cst[0]
    b2 = cst[1]
    sm[S_WORK] += dt * pdiss
    sm[S_TEMP] += dt * (pdiss - par[P_HLOSS] * (sm[S_TEMP] - par[P_TAMB])) / par[P_CTH]
    aa = par[P_AA_ON] > 0.5
    if aa or s == n_steps - 1:
        ch[0] = sm[S_PAD]
        ch[1] = sm[S_PAD + 1]
        ch[2] = par[P_T1] + sm[S_FT] + par[P_MPAD] * (par[P_G] + sm[S_PADA])
        ch[3] = sm[S_Q] + b1 * sm[S_Q + 1]
        ch[4] = sm[S_Q] - b2 * sm[S_Q + 1]
        ch[5] = sm[S_QDD] + b1 * sm[S_QDD + 1]
        ch[6] = sm[S_QDD] - b2 * sm[S_QDD + 1]
        ch[7] = sm[S_Q + 2]
        ch[8] = sm[S_Q + 3]
        for k in range(4):
            nk = port_node[k]
            ch[9 + k] = par[P_PBAR] + p[nk] if nk >= 0 else 0.0
        ch[13] = sm[S_TEMP]
        ch[14] = par[P_TGT_L]
        ch[15] = sm[S_PAD]
        for c in range(N_CH):
            out[c] = ch[c]
        if aa:
            for c in range(N_CH):
                if ch_filtered[c] > 0.5:
                    x0 = filt[c, 0]
                    x1 = filt[c, 1]
                    filt[c, 0] = par[P_AA_P00] * x0 + par[P_AA_P01] * x1 + par[P_AA_G0] * ch[c]
                    filt[c, 1] = par[P_AA_P10] * x0 + par[P_AA_P11] * x1 + par[P_AA_G1] * ch[c]
                else:
                    filt[c, 0] = ch[c]
                    filt[c, 1] = 0.0


@njit(**_ENTRY_OPTIONS)
def run(n_steps: int, step0: int, st: np.ndarray) -> int:
    """Advance the packed state ``st`` by ``n_steps`` steps; returns 1 when a fault flag was raised.

    The fault counters ``sm[S_FSAT..S_FEND]`` are cleared first (they count the steps of this call
    with each condition), so the return value is 0 exactly when they all stay 0.  ``st`` is laid out
    as :func:`packed_sizes` says; the steps are described in the module docstring.
    """
    nl = int(st[H_NL])
    nt = int(st[H_NT])
    nv = int(st[H_NV])
    lengths = region_lengths(int(st[H_NN]), int(st[H_NG]), nl, nt, nv, int(st[H_NGR]))
    nn = lengths[R_P]
    # the views in REGIONS order, offsets summed here (sums of the counts, which the compiler keeps in
    # registers and uses to tell regions apart; an offset read from memory slows every step)
    o = N_HDR
    par = st[o : o + lengths[R_PAR]]
    o += lengths[R_PAR]
    dt = par[P_DT]
    sm = st[o : o + lengths[R_SM]]
    o += lengths[R_SM]
    p = st[o : o + lengths[R_P]]
    o += lengths[R_P]
    vg = st[o : o + lengths[R_VG]]
    o += lengths[R_VG]
    ql = st[o : o + lengths[R_QL]]
    o += lengths[R_QL]
    w = st[o : o + lengths[R_W]].reshape((nl, nt))
    o += lengths[R_W]
    qv = st[o : o + lengths[R_QV]]
    o += lengths[R_QV]
    filt = st[o : o + lengths[R_FILT]].reshape((N_CH, 2))
    o += lengths[R_FILT]
    out = st[o : o + lengths[R_OUT]]
    o += lengths[R_OUT]
    cmp_ = st[o : o + lengths[R_CMP]]
    o += lengths[R_CMP]
    pstar = st[o : o + lengths[R_PSTAR]]
    o += lengths[R_PSTAR]
    inflow = st[o : o + lengths[R_INFLOW]]
    o += lengths[R_INFLOW]
    jac = st[o : o + lengths[R_JAC]].reshape((nv, nv))
    o += lengths[R_JAC]
    bmat = st[o : o + lengths[R_BMAT]].reshape((nv, nv))
    o += lengths[R_BMAT]
    res = st[o : o + lengths[R_RES]]
    o += lengths[R_RES]
    dq = st[o : o + lengths[R_DQ]]
    o += lengths[R_DQ]
    qtry = st[o : o + lengths[R_QTRY]]
    o += lengths[R_QTRY]
    hfin = st[o : o + lengths[R_HFIN]]  # h(Q) of each valve at its final flow of the step
    o += lengths[R_HFIN]
    ch = st[o : o + lengths[R_CH]]
    o += lengths[R_CH]
    node_c0 = st[o : o + lengths[R_NODE_C0]]
    o += lengths[R_NODE_C0]
    port_g = st[o : o + lengths[R_PORT_G]]
    o += lengths[R_PORT_G]
    port_v0 = st[o : o + lengths[R_PORT_V0]]
    o += lengths[R_PORT_V0]
    link_i = st[o : o + lengths[R_LINK_I]]
    o += lengths[R_LINK_I]
    link_den = st[o : o + lengths[R_LINK_DEN]]
    o += lengths[R_LINK_DEN]
    link_ri = st[o : o + lengths[R_LINK_RI]].reshape((nl, nt))
    o += lengths[R_LINK_RI]
    link_r = st[o : o + lengths[R_LINK_R]]
    o += lengths[R_LINK_R]
    fr_alpha = st[o : o + lengths[R_FR_ALPHA]]
    o += lengths[R_FR_ALPHA]
    fr_beta = st[o : o + lengths[R_FR_BETA]]
    o += lengths[R_FR_BETA]
    valve_k = st[o : o + lengths[R_VALVE_K]]
    o += lengths[R_VALVE_K]
    valve_qt = st[o : o + lengths[R_VALVE_QT]]
    o += lengths[R_VALVE_QT]
    valve_lin = st[o : o + lengths[R_VALVE_LIN]]
    o += lengths[R_VALVE_LIN]
    gas_vbar = st[o : o + lengths[R_GAS_VBAR]]
    o += lengths[R_GAS_VBAR]
    ch_filtered = st[o : o + lengths[R_CH_FILTERED]]
    o += lengths[R_CH_FILTERED]
    n_int = 0
    for r in range(R_NODE_PORT, R_NOISE):
        n_int += lengths[r]
    neti = st[o : o + n_int].view(np.int64)  # one int64 view, sliced (a view per region is slower)
    o = 0
    node_port = neti[o : o + lengths[R_NODE_PORT]]
    o += lengths[R_NODE_PORT]
    node_gas = neti[o : o + lengths[R_NODE_GAS]]
    o += lengths[R_NODE_GAS]
    port_node = neti[o : o + lengths[R_PORT_NODE]]
    o += lengths[R_PORT_NODE]
    link_a = neti[o : o + lengths[R_LINK_A]]
    o += lengths[R_LINK_A]
    link_b = neti[o : o + lengths[R_LINK_B]]
    o += lengths[R_LINK_B]
    valve_a = neti[o : o + lengths[R_VALVE_A]]
    o += lengths[R_VALVE_A]
    valve_b = neti[o : o + lengths[R_VALVE_B]]
    o += lengths[R_VALVE_B]
    group_start = neti[o : o + lengths[R_GROUP_START]]
    o += lengths[R_GROUP_START]
    for k in range(S_FSAT, S_FEND + 1):
        sm[k] = 0.0
    cst = (par[P_B1], par[P_B2], par[P_RIGID], par[P_BETA], par[P_PBAR_ABS], par[P_NPOLY])  # read once a call
    for s in range(n_steps):
        t = (step0 + s) * dt
        _mechanics(cst, t, dt, par, sm, p, port_node, port_g)
        _actuators(cst, dt, par, sm)
        pdiss = sm[S_PDISS]
        if nn > 0:
            pdiss = _lines_and_predictor(cst, dt, pdiss, par, sm, p, vg, ql, w, cmp_, pstar, inflow, node_c0, node_port, node_gas, port_g,
                port_v0, port_node, link_a, link_b, link_i, link_den, link_ri, link_r, fr_alpha, fr_beta,
            )  # fmt: skip
            pdiss = _valves(
                dt, pdiss, vg, qv, cmp_, pstar, hfin, node_gas, valve_a, valve_b, valve_k, valve_qt, valve_lin,
                group_start, jac, bmat, res, dq, qtry,
            )  # fmt: skip
            _node_pressures(cst, par, sm, p, vg, pstar, node_gas, gas_vbar)
        _heat_and_outputs(cst, s, n_steps, dt, pdiss, par, sm, p, port_node, ch, out, filt, ch_filtered)
    for k in range(S_FSAT, S_FEND + 1):
        if sm[k] > 0.0:
            return 1
    return 0


@njit(**_ENTRY_OPTIONS)
def run_read(n_steps: int, step0: int, st: np.ndarray, dst: np.ndarray) -> int:
    """:func:`run` (when ``n_steps`` > 0), then one sensor sample into ``dst``.

    The sample is the sensor model's raw channels (anti-alias filter outputs when the filter is on,
    else the truth outputs) plus the next row of the noise block, with ``dst[14]`` the setpoint
    reading ``st[H_SETPOINT]``; the noise position advances by one row.

    Returns
    -------
    int
        1 when :func:`run` raised a fault flag, 0 when not; -1 (and nothing done, not even the
        integration) when the noise block is used up or ``dst`` does not hold ``N_CH`` values.
    """
    pos = int(st[H_NOISE_POS])
    if pos >= NOISE_ROWS or dst.shape[0] != N_CH:
        return -1
    raised = 0
    if n_steps > 0:
        raised = run(n_steps, step0, st)
    lengths = region_lengths(int(st[H_NN]), int(st[H_NG]), int(st[H_NL]), int(st[H_NT]), int(st[H_NV]), int(st[H_NGR]))
    o_raw = N_HDR  # filt[:, 0], stride 2
    for r in range(R_FILT - 1):
        o_raw += lengths[1 + r]
    stride = 2
    if st[N_HDR + P_AA_ON] <= 0.5:
        o_raw += lengths[R_FILT]  # out
        stride = 1
    o_noise = st.shape[0] - (NOISE_ROWS - pos) * N_CH
    for c in range(N_CH):
        dst[c] = st[o_raw + stride * c] + st[o_noise + c]
    dst[14] = st[H_SETPOINT]
    st[H_NOISE_POS] = pos + 1
    return raised
