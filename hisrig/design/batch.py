"""Ride indices of many designs at once, vectorised over designs and frequencies.

The same physics as :mod:`hisrig.model` (docs/impedance-model.md §3-§5: the element chain of
each circuit (§3.3-§3.5), ``H = G^T Z_sys G`` and the series bushing (§4.1), ``D(s)`` (§4.2), the
FRFs of §5.1 and the ISO 8608 / ISO 2631-1 ride indices of §5.2-§5.4), written for arrays of
parameters: a design is one row, every dotted rig key it changes is a column, and one call
evaluates a whole batch on a ``(designs, frequencies)`` grid with batched linear algebra.  :func:`hisrig.model.ride.ride_indices`
is the reference implementation; the tests hold this kernel to it.

Every quantity is a :class:`~hisrig.design.dual.Dual`, so a derivative seed per row
(``tangents``) gives exact derivatives of every index with respect to one parameter per row.

Also computed: the static roll stiffness, the roll moment on the body per roll angle with the
wheels held and the body free to bounce, at ``s -> 0`` (each circuit then acts through its total
compliance ``C_tot = C_a + C_line + (V_a + V_b)/beta``, docs/impedance-model.md §4.4) [N m/rad].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hisrig.design import dual
from hisrig.design.dual import Dual
from hisrig.errors import RigFileError
from hisrig.model.params import RigParams
from hisrig.model.ride import RIDE_INDICES, iso2631_weighting, road_psd
from hisrig.units import gauge_to_absolute

__all__ = [
    "CATEGORICAL_KEYS",
    "INDEX_NAMES",
    "NUMERIC_KEYS",
    "BatchResult",
    "RideSettings",
    "evaluate_designs",
    "validate_design",
]

PAIR_KEYS = (
    "vehicle.unsprung_mass",
    "vehicle.half_track",
    "vehicle.spring_stiffness",
    "vehicle.spring_damping",
    "vehicle.tyre_stiffness",
    "vehicle.tyre_damping",
)
"""Keys of ``[left, right]`` pairs (a design column sets both sides)."""

NUMERIC_KEYS = (
    "vehicle.sprung_mass",
    "vehicle.roll_inertia",
    *PAIR_KEYS,
    "hydraulics.mean_pressure",
    "hydraulics.fluid.density",
    "hydraulics.fluid.viscosity",
    "hydraulics.fluid.bulk_modulus",
    "hydraulics.cylinder.bore",
    "hydraulics.cylinder.rod",
    "hydraulics.cylinder.chamber_volume_top",
    "hydraulics.cylinder.chamber_volume_bottom",
    "hydraulics.line.diameter",
    "hydraulics.line.length",
    "hydraulics.valves.cylinder",
    "hydraulics.valves.accumulator",
    "hydraulics.valves.cylinder_position",
    "hydraulics.accumulator.gas_volume",
    "hydraulics.accumulator.precharge",
    "hydraulics.accumulator.polytropic_index",
    "hydraulics.accumulator.position",
    "bushing.stiffness",
    "bushing.damping",
)
"""Every numeric rig key the model uses; each can be a design column."""

CATEGORICAL_KEYS = (
    "hydraulics.arrangement",
    "hydraulics.fluid.line_model",
    "hydraulics.cylinder.orientation",
)
"""String keys; designs are grouped by their values."""

INDEX_NAMES = (*RIDE_INDICES, "bounce_acc", "roll_acc", "roll_stiffness")
"""Everything :func:`evaluate_designs` returns per design (ride indices as in ``model ride``, plus
the static roll stiffness [N m/rad])."""

_PORTS = {"anti-oppositional": ((0, 3), (1, 2)), "anti-synchronous": ((0, 2), (1, 3))}


@dataclass(frozen=True, slots=True)
class RideSettings:
    """Road, band and weightings of the ride evaluation (the options of ``model ride``).

    Attributes
    ----------
    road_class : str
        ISO 8608 class ``A``..``H``.
    speed : float
        Vehicle speed [m/s].
    coherence : float
        Real coherence of the left and right tracks, 0..1 (0 = uncorrelated).
    f_min_hz, f_max_hz : float
        Integration band [Hz].
    n : int
        Number of log-spaced frequencies.
    bounce_weighting, roll_weighting : str
        ISO 2631-1 weightings of the bounce and roll accelerations.
    """

    road_class: str = "C"
    speed: float = 20.0
    coherence: float = 0.0
    f_min_hz: float = 0.5
    f_max_hz: float = 20.0
    n: int = 256
    bounce_weighting: str = "Wk"
    roll_weighting: str = "We"

    def __post_init__(self) -> None:
        if not 0 < self.f_min_hz < self.f_max_hz:
            raise ValueError(f"need 0 < f_min_hz ({self.f_min_hz}) < f_max_hz ({self.f_max_hz})")
        if self.n < 8:
            raise ValueError(f"n must be at least 8 frequencies, got {self.n}")
        if not 0.0 <= self.coherence <= 1.0:
            raise ValueError(f"coherence must lie in [0, 1], got {self.coherence}")
        road_psd(np.array([1.0]), self.road_class, self.speed)  # validates class and speed

    def frequencies(self) -> np.ndarray:
        """The log-spaced frequency grid [Hz]."""
        return np.geomspace(self.f_min_hz, self.f_max_hz, self.n)

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping (for JSON and checkpoints)."""
        return {
            "road_class": self.road_class,
            "speed_m_s": self.speed,
            "coherence": self.coherence,
            "f_min_hz": self.f_min_hz,
            "f_max_hz": self.f_max_hz,
            "n": self.n,
            "bounce_weighting": self.bounce_weighting,
            "roll_weighting": self.roll_weighting,
        }


@dataclass(frozen=True, slots=True)
class BatchResult:
    """Indices of a batch of designs.

    Attributes
    ----------
    indices : dict of str to float array, shape (n_designs,)
        :data:`INDEX_NAMES`: RMS ride indices (units as in ``model ride``) and ``roll_stiffness``
        [N m/rad].
    derivatives : dict of str to float array, or None
        With ``tangents``: the derivative of each index along each row's tangent.
    accumulator_active : bool array, shape (n_designs,)
        False where the mean pressure is at or below the pre-charge (accumulator bottomed out).
    """

    indices: dict[str, np.ndarray]
    derivatives: dict[str, np.ndarray] | None
    accumulator_active: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def row(self, i: int) -> dict[str, float]:
        """The indices of design ``i``."""
        return {k: float(v[i]) for k, v in self.indices.items()}


def validate_design(rig: RigParams, design: Mapping[str, Any]) -> RigParams:
    """The rig with one design's values, validated (raises RigFileError naming the key)."""
    unknown = [k for k in design if k not in NUMERIC_KEYS and k not in CATEGORICAL_KEYS]
    if unknown:
        rig.with_values({unknown[0]: design[unknown[0]]})  # names a missing key
        raise RigFileError(f"{unknown[0]}: does not enter the impedance model (model keys: {', '.join(NUMERIC_KEYS)})")
    return rig.with_values(design)


def evaluate_designs(
    rig: RigParams,
    designs: Mapping[str, Any],
    settings: RideSettings | None = None,
    *,
    tangents: Mapping[str, Any] | None = None,
) -> BatchResult:
    """Ride indices and static roll stiffness of a batch of designs.

    Parameters
    ----------
    rig : RigParams
        The base rig: every key not in ``designs`` keeps its value.
    designs : mapping of dotted key to array, shape (n_designs,)
        One column per key of :data:`NUMERIC_KEYS` (floats; a pair key sets both sides, or give
        shape ``(n_designs, 2)``) or :data:`CATEGORICAL_KEYS` (strings).  Values are not
        validated here (see :func:`validate_design`).
    settings : RideSettings, optional
        Road and band (default: class C at 20 m/s, uncorrelated tracks, 0.5-20 Hz, 256 points).
    tangents : mapping of dotted key to array, shape (n_designs,), optional
        Derivative seeds: row ``i`` differentiates along ``sum_k tangents[k][i] * d/d(key k)``.

    Returns
    -------
    BatchResult

    Raises
    ------
    ValueError
        For ragged columns, an unknown key, or a circuit layout the batch cannot order
        (it needs ``cylinder_position <= accumulator.position <= length - cylinder_position``).
    """
    st = settings or RideSettings()
    n_d = _n_designs(designs)
    for key in list(designs) + list(tangents or {}):
        if key not in NUMERIC_KEYS and key not in CATEGORICAL_KEYS:
            raise ValueError(f"{key}: not a model key of the batch evaluation (model keys: {', '.join(NUMERIC_KEYS)})")
    for key in tangents or {}:
        if key in CATEGORICAL_KEYS:
            raise ValueError(f"{key}: a string key has no derivative")
    cat_cols = {k: np.asarray(designs[k], dtype=object).reshape(-1) for k in CATEGORICAL_KEYS if k in designs}
    for k, col in cat_cols.items():
        if col.size == 1 and n_d > 1:
            cat_cols[k] = np.repeat(col, n_d)
    groups: dict[tuple[str, ...], list[int]] = {}
    for i in range(n_d):
        groups.setdefault(tuple(str(cat_cols[k][i]) for k in cat_cols), []).append(i)
    out = {k: np.empty(n_d) for k in INDEX_NAMES}
    der = {k: np.empty(n_d) for k in INDEX_NAMES} if tangents else None
    active = np.empty(n_d, dtype=bool)
    for values, rows in groups.items():
        base = rig.with_values(dict(zip(cat_cols, values, strict=True))) if cat_cols else rig
        idx = np.asarray(rows)
        params = {k: _param(base, designs, tangents, k, idx, n_d) for k in NUMERIC_KEYS}
        kb = np.broadcast_to(params["bushing.stiffness"].v, (idx.size,))
        for rigid in (True, False):
            sel = np.flatnonzero((kb == 0) == rigid)
            if sel.size == 0:
                continue
            sub = {k: p[sel] for k, p in params.items()}
            res, act = _evaluate(base, sub, st, rigid)
            for k, v in res.items():
                out[k][idx[sel]] = v.v
                if der is not None:
                    der[k][idx[sel]] = v.d if v.d is not None else 0.0
            active[idx[sel]] = act
    return BatchResult(out, der, active)


# ----------------------------------------------------------------------------- internals


def _n_designs(designs: Mapping[str, Any]) -> int:
    sizes = {k: np.shape(v)[0] for k, v in designs.items() if np.ndim(v) >= 1}
    if not sizes:
        return 1
    n = max(sizes.values())
    bad = [k for k, m in sizes.items() if m != n]
    if bad:
        raise ValueError(f"design column {bad[0]!r} has {sizes[bad[0]]} rows, expected {n}")
    return int(n)


def _param(
    rig: RigParams, designs: Mapping[str, Any], tangents: Mapping[str, Any] | None, key: str, idx: np.ndarray, n_d: int
) -> Dual:
    pair = key in PAIR_KEYS
    if key in designs:
        v = np.asarray(designs[key], dtype=float)
        if v.ndim == 0:
            v = np.full(n_d, float(v))
        v = v[idx]
        if pair and v.ndim == 1:
            v = np.stack([v, v], axis=-1)
    else:
        base = rig.get(key)
        v = np.broadcast_to(np.asarray(base, dtype=float), (idx.size, 2) if pair else (idx.size,))
    d = None
    if tangents and key in tangents:
        t = np.asarray(tangents[key], dtype=float)
        if t.ndim == 0:
            t = np.full(n_d, float(t))
        d = t[idx]
        if pair:
            d = np.stack([d, d], axis=-1)
    return Dual(v, d)


def _mat(entries: Sequence[Sequence[Any]], shape: tuple[int, ...]) -> Dual:
    """Assemble a matrix Dual of shape ``shape + (rows, cols)`` from entries (Dual or number)."""
    vals, ders, any_d, cplx = [], [], False, False
    for row in entries:
        for e in row:
            e = dual.lift(e)
            v = np.broadcast_to(e.v, shape)
            cplx = cplx or np.iscomplexobj(v)
            vals.append(v)
            ders.append(e.d)
            any_d = any_d or e.d is not None
    r, c = len(entries), len(entries[0])
    dtype = complex if cplx else float
    v = np.stack(vals, axis=-1).astype(dtype, copy=False).reshape(*shape, r, c)
    if not any_d:
        return Dual(v)
    d = np.stack([np.broadcast_to(x, shape) if x is not None else np.zeros(shape, dtype) for x in ders], axis=-1)
    return Dual(v, d.reshape(*shape, r, c))


def _line_matrix(gamma: Dual, zc: Dual, length: Dual) -> tuple[Dual, Dual, Dual] | None:
    """``(cosh G, Zc sinh G, sinh G / Zc)`` of a line segment, or None for a constant zero length."""
    if length.d is None and not np.any(length.v):
        return None
    ch, sh = dual.cosh_sinh(gamma * length)
    return ch, zc * sh, sh / zc


def _line(t: tuple[Dual, Dual, Dual, Dual], seg: tuple[Dual, Dual, Dual] | None) -> tuple[Dual, Dual, Dual, Dual]:
    if seg is None:
        return t
    ch, zsh, shz = seg
    a, b, c, d = t
    return ch * a - zsh * c, ch * b - zsh * d, ch * c - shz * a, ch * d - shz * b


def _resistance(t: tuple[Dual, Dual, Dual, Dual], r: Dual) -> tuple[Dual, Dual, Dual, Dual]:
    a, b, c, d = t
    return a - r * c, b - r * d, c, d


def _branch(t: tuple[Dual, Dual, Dual, Dual], y: Dual) -> tuple[Dual, Dual, Dual, Dual]:
    a, b, c, d = t
    return a, b, c - y * a, d - y * b


def _quad(u: Sequence[Any], k: Sequence[Sequence[Any]], w: Sequence[Any]) -> Dual:
    """``u^T K w`` for 2-vectors and a 2x2 matrix of Duals."""
    return dual.lift(u[0] * (k[0][0] * w[0] + k[0][1] * w[1]) + u[1] * (k[1][0] * w[0] + k[1][1] * w[1]))


def _mul2(a: Sequence[Sequence[Any]], b: Sequence[Sequence[Any]]) -> list[list[Dual]]:
    """Product of two 2x2 matrices of Duals."""
    return [[dual.lift(a[i][0] * b[0][j] + a[i][1] * b[1][j]) for j in range(2)] for i in range(2)]


def _inv2(a: Sequence[Sequence[Any]]) -> list[list[Dual]]:
    """Inverse of a 2x2 matrix of Duals (closed form)."""
    det = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    inv = 1.0 / det
    return [[a[1][1] * inv, -a[0][1] * inv], [-a[1][0] * inv, a[0][0] * inv]]


def _evaluate(rig: RigParams, p: Mapping[str, Dual], st: RideSettings, rigid: bool) -> tuple[dict[str, Dual], np.ndarray]:
    f = st.frequencies()
    s = 2j * np.pi * f[None, :]  # (1, n_f)
    n_d = p["vehicle.sprung_mass"].shape[0]
    shape = (n_d, f.size)

    def col(key: str, side: int | None = None) -> Dual:
        x = p[key] if side is None else p[key][:, side]
        return x[:, None]

    ms, i_s = col("vehicle.sprung_mass"), col("vehicle.roll_inertia")
    mu = [col("vehicle.unsprung_mass", i) for i in (0, 1)]
    b1, b2 = col("vehicle.half_track", 0), col("vehicle.half_track", 1)
    ks = [col("vehicle.spring_stiffness", i) for i in (0, 1)]
    cs = [col("vehicle.spring_damping", i) for i in (0, 1)]
    kt = [col("vehicle.tyre_stiffness", i) for i in (0, 1)]
    ct = [col("vehicle.tyre_damping", i) for i in (0, 1)]
    hyd = rig.hydraulics
    arrangement = hyd.arrangement

    # ---- strut stiffness K_strut(s) (2x2) and its static value
    beta = col("hydraulics.fluid.bulk_modulus")
    rho = col("hydraulics.fluid.density")
    bore, rod = col("hydraulics.cylinder.bore"), col("hydraulics.cylinder.rod")
    a_p = (math.pi / 4.0) * bore * bore
    a_ann = a_p - (math.pi / 4.0) * rod * rod
    if hyd.cylinder.orientation == "rod-up":
        g_top, g_bot = a_ann, -a_p
    else:
        g_top, g_bot = -a_p, a_ann
    vol = (col("hydraulics.cylinder.chamber_volume_top"), col("hydraulics.cylinder.chamber_volume_bottom"))
    p_mean = col("hydraulics.mean_pressure")
    p0 = col("hydraulics.accumulator.precharge")
    active = np.broadcast_to(p_mean.v > p0.v, (n_d, 1))[:, 0].copy()
    h = [[Dual(np.zeros(shape, complex)) for _ in range(2)] for _ in range(2)]
    kh0 = [[Dual(np.zeros((n_d, 1))) for _ in range(2)] for _ in range(2)]
    if arrangement != "none":
        p_abs = p_mean + gauge_to_absolute(0.0)
        p0_abs = p0 + gauge_to_absolute(0.0)
        n_poly = col("hydraulics.accumulator.polytropic_index")
        v0 = col("hydraulics.accumulator.gas_volume")
        ratio = dual.where(active[:, None], p0_abs / p_abs, 1.0)
        c_a = dual.where(active[:, None], v0 * dual.exp(dual.log(ratio) / n_poly) / (n_poly * p_abs), 0.0)
        r_a = col("hydraulics.valves.accumulator")
        r_c = col("hydraulics.valves.cylinder")
        radius = 0.5 * col("hydraulics.line.diameter")
        length = col("hydraulics.line.length")
        x_v = col("hydraulics.valves.cylinder_position")
        x_a = col("hydraulics.accumulator.position")
        if np.any(x_a.v < x_v.v) or np.any(x_a.v > (length - x_v).v):
            raise ValueError(
                "batch evaluation needs valves.cylinder_position <= accumulator.position <= "
                "line.length - valves.cylinder_position"
            )
        c0 = dual.sqrt(beta / rho)
        nu = col("hydraulics.fluid.viscosity") / rho
        model = hyd.fluid.line_model
        if model == "lossless":
            nf: Dual = Dual(np.ones(shape, complex))
        elif model == "linear-friction":
            nf = dual.sqrt(1.0 + 8.0 * nu / (radius * radius * s))
        else:
            nf = dual.dissipative_factor(1j * radius * dual.sqrt(s / nu))
        area = math.pi * radius * radius
        gamma = s * nf / c0
        zc = rho * c0 * nf / area
        y_acc = s * c_a / (1.0 + s * r_a * c_a)
        g = (g_top, g_bot)
        seg_v = _line_matrix(gamma, zc, x_v)
        seg_a = _line_matrix(gamma, zc, x_a - x_v)
        seg_b = _line_matrix(gamma, zc, length - x_v - x_a)
        for pa, pb in _PORTS[arrangement]:
            one, zero = Dual(np.ones(shape, complex)), Dual(np.zeros(shape, complex))
            t = (one, zero, zero, one)
            t = _branch(t, s * vol[pa % 2] / beta)
            t = _line(t, seg_v)
            t = _resistance(t, r_c)
            t = _line(t, seg_a)
            t = _branch(t, y_acc)
            t = _line(t, seg_b)
            t = _resistance(t, r_c)
            t = _line(t, seg_v)
            t = _branch(t, s * vol[pb % 2] / beta)
            inv_c = -1.0 / t[2]
            z = {(pa, pa): inv_c * t[3], (pa, pb): inv_c, (pb, pa): inv_c, (pb, pb): inv_c * t[0]}
            c_tot = c_a + area * length / beta + (vol[pa % 2] + vol[pb % 2]) / beta
            for (i, j), zij in z.items():
                gi, gj = g[i % 2], g[j % 2]
                h[i // 2][j // 2] = h[i // 2][j // 2] + gi * gj * zij
                kh0[i // 2][j // 2] = kh0[i // 2][j // 2] + gi * gj / c_tot
    if not rigid and arrangement != "none":
        kb = col("bushing.stiffness")
        cb = col("bushing.damping")
        sh = _mat([[s * h[0][0], s * h[0][1]], [s * h[1][0], s * h[1][1]]], shape)
        kbs = _mat([[kb + s * cb, 0.0], [0.0, kb + s * cb]], shape)
        k_eff_m = sh @ dual.solve(kbs + sh, kbs)
        k_eff = [[k_eff_m[..., i, j] for j in range(2)] for i in range(2)]
        kb0 = _mat([[kb, 0.0], [0.0, kb]], (n_d, 1))
        kh_m = _mat(kh0, (n_d, 1))
        kh_m = kh_m @ dual.solve(kb0 + kh_m, kb0)
        kh0 = [[kh_m[..., i, j] for j in range(2)] for i in range(2)]
    else:
        k_eff = [[s * h[i][j] for j in range(2)] for i in range(2)]
    kst = [[k_eff[i][j] + (ks[i] + s * cs[i] if i == j else 0.0) for j in range(2)] for i in range(2)]

    # ---- D(s) X = E (K_t + s C_t), by block elimination of the body DOFs (2x2 blocks)
    s2 = s * s
    lb = ((1.0, 1.0), (b1, -b2))  # strut-extension pattern of bounce and roll
    mb = (ms, i_s)
    a_blk = [[_quad(lb[i], kst, lb[j]) + (mb[i] * s2 if i == j else 0.0) for j in range(2)] for i in range(2)]
    b_blk = [[-(lb[i][0] * kst[0][j] + lb[i][1] * kst[1][j]) for j in range(2)] for i in range(2)]
    c_blk = [[-(kst[j][0] * lb[i][0] + kst[j][1] * lb[i][1]) for i in range(2)] for j in range(2)]
    kts = [kt[0] + s * ct[0], kt[1] + s * ct[1]]
    w_blk = [[kst[i][j] + (mu[i] * s2 + kts[i] if i == j else 0.0) for j in range(2)] for i in range(2)]
    a_inv = _inv2(a_blk)
    a_inv_b = _mul2(a_inv, b_blk)
    cab = _mul2(c_blk, a_inv_b)
    s_inv = _inv2([[w_blk[i][j] - cab[i][j] for j in range(2)] for i in range(2)])
    xw = [[s_inv[i][m] * kts[m] for m in range(2)] for i in range(2)]  # wheels, per input m
    xb = _mul2(a_inv_b, xw)
    xb = [[-x for x in row] for row in xb]
    inputs = range(2)
    outs: dict[str, tuple[Dual, Dual]] = {
        "bounce_acc": tuple(xb[0][m] * s2 for m in inputs),  # type: ignore[dict-item]
        "roll_acc": tuple(xb[1][m] * s2 for m in inputs),  # type: ignore[dict-item]
        "susp_defl_left": tuple(xb[0][m] + b1 * xb[1][m] - xw[0][m] for m in inputs),  # type: ignore[dict-item]
        "susp_defl_right": tuple(xb[0][m] - b2 * xb[1][m] - xw[1][m] for m in inputs),  # type: ignore[dict-item]
        "tyre_force_left": tuple(kts[0] * ((1.0 if m == 0 else 0.0) - xw[0][m]) for m in inputs),  # type: ignore[dict-item]
        "tyre_force_right": tuple(kts[1] * ((1.0 if m == 1 else 0.0) - xw[1][m]) for m in inputs),  # type: ignore[dict-item]
    }
    sg = road_psd(f, st.road_class, st.speed)[None, :]
    gam = st.coherence
    psd: dict[str, Dual] = {}
    for name, (h1, h2) in outs.items():
        q = dual.abs2(h1) + dual.abs2(h2)
        if gam:
            q = q + 2.0 * gam * (h1 * h2.conj()).real
        psd[name] = q * sg
    psd["bounce_acc_weighted"] = psd["bounce_acc"] * np.abs(iso2631_weighting(f, st.bounce_weighting))[None, :] ** 2  # type: ignore[arg-type]
    psd["roll_acc_weighted"] = psd["roll_acc"] * np.abs(iso2631_weighting(f, st.roll_weighting))[None, :] ** 2  # type: ignore[arg-type]
    res = {k: dual.sqrt(dual.trapezoid(v, f, axis=-1)) for k, v in psd.items()}

    # ---- static roll stiffness: wheels held, body free to bounce
    k0 = [[kh0[i][j] + (ks[i] if i == j else 0.0) for j in range(2)] for i in range(2)]
    kyy, kyt, ktt = _quad(lb[0], k0, lb[0]), _quad(lb[0], k0, lb[1]), _quad(lb[1], k0, lb[1])
    safe = np.where(kyy.v > 0, kyy.v, 1.0)
    roll = ktt - dual.where(kyy.v > 0, kyt * kyt / Dual(safe, kyy.d), 0.0)
    res["roll_stiffness"] = roll[:, 0]
    return {k: res[k] for k in INDEX_NAMES}, active
