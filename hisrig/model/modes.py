"""Free vibration: roots of the characteristic equation ``det D(s) = 0`` (docs/impedance-model.md §4.2).

``D(s)`` is transcendental (hyperbolic and Bessel functions of ``s``), so the roots are found by a
seeded search: the eigenvalues of the lumped R-I-C approximation (:mod:`hisrig.model.lumped`) seed
Newton iterations on ``d/ds log det D(s)`` of the exact model, with deflation by the roots already
found so that two seeds never converge to one root (the fluid modes come in near-degenerate
pairs).  An argument-principle count over the search region (:func:`count_roots`) checks that no
root was missed; if the count says more roots exist, a grid scan adds seeds.

Each root ``s_r = -zeta w_n + j w_n sqrt(1 - zeta^2)`` gives ``f_d = Im s_r / 2 pi``,
``f_n = |s_r| / 2 pi``, ``zeta = -Re s_r / |s_r|`` and the mode shape (null vector of ``D(s_r)``).
Modes are classified from their energy: a mode whose peak energy lies mostly in the fluid (oil
inertia and compliance, gas) is ``fluid``; the others are named after the modal coordinate with
the largest kinetic energy (``bounce``, ``roll``, ``wheel_hop_sync``, ``wheel_hop_opp``), and a
second mode claiming a name already taken is ``other`` (e.g. a bushing mode).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hisrig._typing import ComplexArray, FloatArray
from hisrig.errors import HisrigWarning
from hisrig.model.circuit import CircuitModel
from hisrig.model.lumped import lumped_model
from hisrig.model.params import RigParams
from hisrig.model.system import PORT_NAMES, HalfCarModel

MODE_NAMES = ("bounce", "roll", "wheel_hop_sync", "wheel_hop_opp", "fluid", "other")
FLUID_ENERGY_THRESHOLD = 0.5
"""A mode with more than this fraction of its energy in the fluid is classified ``fluid``."""


@dataclass(frozen=True, slots=True)
class Mode:
    """One root of the characteristic equation.

    Attributes
    ----------
    name : str
        One of :data:`MODE_NAMES`.
    s : complex
        The root [rad/s].
    f_n_hz, f_d_hz : float
        Undamped and damped natural frequency [Hz].
    zeta : float
        Damping ratio [-].
    shape : complex array, shape (4,)
        Null vector of ``D(s)`` over ``[y_s [m], theta [rad], y_1 [m], y_2 [m]]``, scaled so that
        the largest of ``|y_s|, |b theta|, |y_1|, |y_2|`` is 1 (real).
    fluid_energy_fraction : float
        Share of the mode's peak energy stored in the fluid [-].
    participation : dict of str to float
        Kinetic-energy share of each modal coordinate (bounce, roll, wheel_hop_sync, wheel_hop_opp).
    equivalent_stiffness, equivalent_damping : float
        Parameters of the "equivalent" conventional strut for this mode [N/m], [N s/m]: the real
        ``k_eq``, ``c_eq`` with ``k_eq + s_r c_eq = phi^H (s_r H(s_r)) phi / (phi^H phi)`` for the
        strut-deflection pattern ``phi = L x_r``, plus the support spring and damper (the
        Rayleigh-quotient definition of docs/impedance-model.md §4.2; the thesis' own definition of
        Table 4.3 is not known).  The line oil's inertia acts like mass on the strut, so wheel-hop
        modes can show a negative equivalent stiffness.  NaN for fluid modes.
    """

    name: str
    s: complex
    f_n_hz: float
    f_d_hz: float
    zeta: float
    shape: ComplexArray = field(repr=False)
    fluid_energy_fraction: float = 0.0
    participation: dict[str, float] = field(default_factory=dict, repr=False)
    equivalent_stiffness: float = float("nan")
    equivalent_damping: float = float("nan")

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping (contract keys first)."""
        return {
            "name": self.name,
            "f_n_hz": self.f_n_hz,
            "f_d_hz": self.f_d_hz,
            "zeta": self.zeta,
            "s_re": self.s.real,
            "s_im": self.s.imag,
            "fluid_energy_fraction": self.fluid_energy_fraction,
            "participation": self.participation,
            "equivalent_stiffness": self.equivalent_stiffness,
            "equivalent_damping": self.equivalent_damping,
            "shape": {
                k: {"re": float(v.real), "im": float(v.imag)}
                for k, v in zip(("y_s", "theta", "y_1", "y_2"), self.shape, strict=True)
            },
        }


# ----------------------------------------------------------------------------- determinant


def log_det(model: HalfCarModel, s: ComplexArray) -> ComplexArray:
    """``log det D(s)`` (complex, branch arbitrary) for an array of ``s``."""
    sign, logabs = np.linalg.slogdet(model.dynamic_matrix(np.atleast_1d(s)))
    return np.log(sign) + logabs


def _bushing_stiffness(model: HalfCarModel, s: ComplexArray) -> ComplexArray:
    """``K_b + s C_b`` of the two top-mount bushings, shape ``(n, 2, 2)`` [N/m]."""
    m = model.mech
    return np.diag(m.kb)[None] + s[:, None, None] * np.diag(m.cb)[None]


def characteristic_matrix(
    model: HalfCarModel, s: ComplexArray, circuits: list[CircuitModel] | None = None
) -> ComplexArray:
    """The matrix whose determinant, times ``prod_k T21_k(s)``, is the characteristic function.

    For a rigid top mount this is ``D(s)`` itself, shape ``(n, 4, 4)``.  With a bushing
    ``K_b + s C_b`` in series with each strut, ``D(s)`` has poles where ``det(K_b + s H(s)) = 0``;
    keeping the two bushing forces ``f`` as unknowns gives the ``(n, 6, 6)`` pencil ::

        [ s^2 M + s C + K        L^T            ] [ x ]
        [ -s H L          I + s H K_b^-1        ] [ f ]  = 0

    whose Schur complement is ``D`` and whose determinant is ``det(I + s H K_b^-1) det D``: the
    roots of ``det D`` and no poles but those of ``H`` (the circuits' blocked-port resonances,
    removed by ``prod T21``).  It tends to ``D`` of the rigid mount as ``K_b`` grows, without the
    cancellation of forming ``K_b`` and its Schur complement.
    """
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    cms = model.circuit_models(s) if circuits is None else circuits
    if not cms:
        return model.dynamic_matrix(s)
    sh = s[:, None, None] * model.hydraulic_matrix(s, model.fluid_impedance(s, cms))
    m = model.mech
    if not np.any(m.kb):
        return model.dynamic_matrix(s, sh)
    kb = _bushing_stiffness(model, s)
    out = np.empty((s.size, 6, 6), dtype=complex)
    out[:, :4, :4] = (s**2)[:, None, None] * m.M + s[:, None, None] * m.C + m.K
    out[:, :4, 4:] = m.L.T
    out[:, 4:, :4] = -(sh @ m.L)
    out[:, 4:, 4:] = np.eye(2) + sh @ np.linalg.inv(kb)
    return out


def log_characteristic(model: HalfCarModel, s: ComplexArray) -> ComplexArray:
    """``log [det A(s) * prod_k T21_k(s)]``: the characteristic function without its poles.

    ``A`` is :func:`characteristic_matrix` (``D`` for a rigid top mount).  ``det D`` has simple
    poles at the zeros of each circuit's ``T21`` (blocked-port resonances); multiplying by them
    gives a function analytic in the search region with the same zeros, on which Newton's method
    converges from much farther away.
    """
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    cms = model.circuit_models(s) if model.circuits else []
    sign, logabs = np.linalg.slogdet(characteristic_matrix(model, s, cms))
    with np.errstate(divide="ignore", invalid="ignore"):  # -inf exactly at a root is the answer
        out = np.log(sign) + logabs
        for cm in cms:
            out = out + np.log(cm.transfer.c)
    return out


def _log_derivative(model: HalfCarModel, s: ComplexArray) -> ComplexArray:
    """``f'(s) / f(s)`` of the pole-free characteristic function by a central difference.

    Forming the ratios ``f(s +- h) / f(s)`` (in log space, so nothing overflows) keeps the
    estimate accurate right at a root, where ``log f`` itself is singular.
    """
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    h = 1e-6 * np.abs(s) + 1e-9
    n = s.size
    lf = log_characteristic(model, np.concatenate([s, s + h, s - h]))
    with np.errstate(all="ignore"):  # non-finite where s is exactly a root: the callers stop there
        plus = np.exp(lf[n : 2 * n] - lf[:n])
        minus = np.exp(lf[2 * n :] - lf[:n])
        return (plus - minus) / (2.0 * h)


def _newton(
    model: HalfCarModel, seed: complex, known: list[complex], *, max_iter: int = 60, tol: float = 1e-11
) -> complex | None:
    s = complex(seed)
    for _ in range(max_iter):
        g = complex(_log_derivative(model, np.array([s]))[0])
        if known:
            g -= sum(1.0 / (s - r) for r in known)
        if not np.isfinite(g) or g == 0:
            return None
        step = -1.0 / g
        limit = 0.25 * abs(s)
        if abs(step) > limit:
            step *= limit / abs(step)
        s += step
        if s.imag <= 0:
            return None
        if abs(step) < tol * abs(s):
            return s
    return None


def _is_root(model: HalfCarModel, s: complex) -> bool:
    """Whether ``|det D|`` at ``s`` is far below its value a hair away.

    A zero of the characteristic function that sits exactly on a blocked-port pole (where ``D``
    itself is not finite) is not a root of ``det D``.
    """
    with np.errstate(all="ignore"):
        la = np.linalg.slogdet(model.dynamic_matrix(np.array([s, s * 1.001])))[1]
    return bool(np.all(np.isfinite(la)) and la[0] - la[1] < math.log(1e-4))


# ----------------------------------------------------------------------------- counting


def search_contour(f_min_hz: float, f_max_hz: float, zeta_max: float, n: int = 6000) -> ComplexArray:
    """Closed counter-clockwise polygon around ``f_min < |s|/2pi < f_max``, ``-0.01 < zeta < zeta_max``.

    Two rays of constant damping ratio (log-spaced points, as roots cluster at low ``|s|``) joined
    by arcs of constant ``|s|``.  The right ray lies at ``zeta = -0.01``, slightly in the right
    half-plane, so that undamped roots on the imaginary axis are inside and well clear of it.
    The points are the vertices of the polygon that :func:`count_roots` integrates around (the
    last vertex joins the first); the arcs of neighbouring frequency bands share their vertices,
    so that bands tile the wedge exactly.
    """
    w_lo, w_hi = 2 * math.pi * f_min_hz, 2 * math.pi * f_max_hz
    ang_r = math.pi / 2 - math.asin(0.01)
    ang_l = math.pi / 2 + math.asin(zeta_max)
    n_ray = max(16, int(0.4 * n))
    n_arc = max(64, int(0.1 * n))
    radii = np.geomspace(w_lo, w_hi, n_ray + 1)
    arc = np.linspace(ang_r, ang_l, n_arc + 1)
    right = radii[:-1] * np.exp(1j * ang_r)
    top = w_hi * np.exp(1j * arc[:-1])
    left = radii[::-1][:-1] * np.exp(1j * ang_l)
    bottom = w_lo * np.exp(1j * arc[::-1][:-1])
    return np.concatenate([right, top, left, bottom])


def _unit_characteristic(model: HalfCarModel, s: ComplexArray) -> ComplexArray:
    """``F(s) / |F(s)|`` of the pole-free characteristic function (NaN where it is not finite)."""
    cms = model.circuit_models(s) if model.circuits else []
    with np.errstate(all="ignore"):
        sign = np.linalg.slogdet(characteristic_matrix(model, s, cms))[0]
        for cm in cms:
            c = cm.transfer.c
            sign = sign * c / np.abs(c)
    return np.where(np.isfinite(sign) & (sign != 0), sign, np.nan + 0j)


@dataclass(frozen=True, slots=True)
class RootCount:
    """An argument-principle count of the characteristic function's zeros in one region.

    Attributes
    ----------
    count : int
        Winding number of ``F`` around the region's polygon (zeros inside, with multiplicity).
    resolved : bool
        False when the phase of ``F`` could not be followed along the whole contour (a zero on or
        within a hair of the contour, or a non-finite value): the count is then not reliable.
    points : int
        Number of contour points evaluated.
    """

    count: int
    resolved: bool
    points: int


MAX_PHASE_STEP = 0.5
"""Largest phase change of ``F(s)`` between neighbouring contour points [rad]; finer steps are inserted."""


def _count_polygon(model: HalfCarModel, vertices: ComplexArray, max_points: int = 200_000) -> RootCount:
    """Winding number of ``F`` around the closed polygon ``vertices``, refined adaptively.

    Wherever the phase of ``F`` turns by more than :data:`MAX_PHASE_STEP` between neighbouring
    points, the chord between them is bisected (which leaves the polygon unchanged) until every
    step is small enough or ``max_points`` is reached.
    """
    s = np.asarray(vertices, dtype=complex)
    u = _unit_characteristic(model, s)
    while True:
        nxt = np.roll(u, -1)
        step = np.angle(nxt / u)
        bad = ~np.isfinite(step) | (np.abs(step) > MAX_PHASE_STEP)
        if not bad.any() or s.size >= max_points:
            break
        idx = np.flatnonzero(bad)
        mid = 0.5 * (s[idx] + np.roll(s, -1)[idx])
        if np.any(np.abs(mid - s[idx]) < 1e-12 * np.abs(s[idx])):
            break  # a zero sits on the contour: no bisection resolves it
        u_mid = _unit_characteristic(model, mid)
        s = np.insert(s, idx + 1, mid)
        u = np.insert(u, idx + 1, u_mid)
    step = np.angle(np.roll(u, -1) / u)
    finite = np.isfinite(step)
    total = float(np.sum(step[finite])) / (2.0 * math.pi)
    resolved = bool(finite.all() and np.all(np.abs(step) <= MAX_PHASE_STEP + 1e-12))
    return RootCount(round(total), resolved and abs(total - round(total)) < 0.05, int(s.size))


def count_roots(
    model: HalfCarModel, f_min_hz: float, f_max_hz: float, zeta_max: float = 0.95, n: int = 6000
) -> int:
    """Number of zeros of the pole-free characteristic function in the search wedge.

    The argument principle applied to ``det A(s) * prod_k T21_k(s)`` (see
    :func:`log_characteristic`; ``A = D`` for a rigid top mount, the augmented pencil of
    :func:`characteristic_matrix` with bushings): the winding number of ``det A`` plus those of
    the circuits' ``T21``, followed with an adaptively refined contour.  This counts every root
    of ``det D`` plus the spurious zeros where two circuits' blocked-port poles coincide and enter
    ``D`` as one.
    """
    return _count_polygon(model, search_contour(f_min_hz, f_max_hz, zeta_max, n)).count


def _inside(vertices: ComplexArray, points: list[complex]) -> list[bool]:
    """Whether each point lies inside the closed polygon ``vertices`` (winding number 1)."""
    if not points:
        return []
    p = np.asarray(points, dtype=complex)[:, None]
    v = np.asarray(vertices, dtype=complex)[None, :]
    with np.errstate(all="ignore"):
        turn = np.angle((np.roll(v, -1, axis=1) - p) / (v - p)).sum(axis=1) / (2 * math.pi)
    return [bool(t > 0.5) for t in turn]


@dataclass(frozen=True, slots=True)
class RegionCheck:
    """The root search checked against the argument principle in one frequency band.

    Attributes
    ----------
    f_lo_hz, f_hi_hz : float
        Band of undamped natural frequency ``|s| / 2 pi`` [Hz].
    zeta_max : float
        Largest damping ratio of the region [-].
    counted : int
        Zeros of the characteristic function counted by the argument principle.
    found : int
        Zeros found by the search (roots and spurious zeros) inside the region.
    resolved : bool
        Whether the count itself is reliable (see :class:`RootCount`).
    """

    f_lo_hz: float
    f_hi_hz: float
    zeta_max: float
    counted: int
    found: int
    resolved: bool

    @property
    def ok(self) -> bool:
        """True when the count is reliable and equals the number of zeros found."""
        return self.resolved and self.counted == self.found

    def message(self) -> str:
        """One sentence naming the region and what disagrees."""
        where = f"{self.f_lo_hz:.4g}-{self.f_hi_hz:.4g} Hz (zeta < {self.zeta_max:g})"
        if not self.resolved:
            return (f"modes in {where}: the argument-principle count could not be resolved (a root "
                    f"on the search contour?); {self.found} roots found there may be incomplete")
        return (f"modes in {where}: the argument principle counts {self.counted} roots, the search "
                f"found {self.found}; modes may be missing there")


def search_regions(f_min_hz: float, f_max_hz: float, roots: list[complex] | None = None) -> list[tuple[float, float]]:
    """Frequency bands [Hz] in which roots are counted and searched, about a factor 3 wide.

    Each inner boundary is moved, within 15 % of its nominal place, to the frequency farthest (in
    ``log |s|``) from the roots already found, so that no known root sits near a band edge.
    """
    n_band = max(1, math.ceil(math.log(f_max_hz / f_min_hz) / math.log(3.0)))
    edges = list(np.geomspace(f_min_hz, f_max_hz, n_band + 1))
    logs = np.log(np.abs(np.asarray(roots, dtype=complex)) / (2 * math.pi)) if roots else np.empty(0)
    for k in range(1, n_band):
        cand = np.log(edges[k]) + np.linspace(-0.15, 0.15, 61)
        if logs.size:
            gap = np.min(np.abs(cand[:, None] - logs[None, :]), axis=1)
            edges[k] = float(np.exp(cand[int(np.argmax(gap))]))
    return [(edges[k], edges[k + 1]) for k in range(n_band)]


# ----------------------------------------------------------------------------- classification


def _null_vector(d: ComplexArray) -> ComplexArray:
    scale = np.abs(np.diag(d)).max()
    _, _, vh = np.linalg.svd(d / scale)
    return np.conj(vh[-1])


def _energies(model: HalfCarModel, s: complex, x: ComplexArray) -> tuple[float, float, dict[str, float]]:
    m = model.mech
    ke_mech = 0.5 * abs(s) ** 2 * float(np.real(np.conj(x) @ m.M @ x))
    pe_mech = 0.5 * float(np.real(np.conj(x) @ m.K @ x))
    m_w = m.M[2, 2] + m.M[3, 3]
    coords = {
        "bounce": m.M[0, 0] * abs(x[0]) ** 2,
        "roll": m.M[1, 1] * abs(x[1]) ** 2,
        "wheel_hop_sync": m_w * abs((x[2] + x[3]) / 2) ** 2,
        "wheel_hop_opp": m_w * abs((x[2] - x[3]) / 2) ** 2,
    }
    total_c = sum(coords.values()) or 1.0
    participation = {k: float(v / total_c) for k, v in coords.items()}
    fluid = 0.0
    if model.circuits:
        sa = np.array([s])
        cms = model.circuit_models(sa)
        h = model.hydraulic_matrix(sa, model.fluid_impedance(sa, cms))
        delta = m.L @ x
        strut = model.bushing_transfer(sa, h)[0] @ delta
        if np.any(m.kb):
            pe_mech += 0.5 * float(np.sum(m.kb * np.abs(delta - strut) ** 2))
        q_ports = s * (m.G @ strut)
        z = model.fluid_impedance(sa, cms)[0]
        p_ports = z @ q_ports
        for cm in cms:
            a = cm.layout.ports[0]
            ke, pe = cm.energies(np.array([p_ports[a]]), np.array([q_ports[a]]))
            fluid += ke + pe
    mech = ke_mech + pe_mech
    return mech, fluid, participation


def _classify(modes: list[Mode]) -> list[Mode]:
    out: list[Mode] = []
    taken: dict[str, float] = {}
    for mode in modes:
        if mode.fluid_energy_fraction > FLUID_ENERGY_THRESHOLD:
            continue
        name = max(mode.participation, key=lambda k: mode.participation[k])
        share = mode.participation[name]
        if name not in taken or taken[name] < share:
            taken[name] = share
    claimed: set[str] = set()
    for mode in modes:
        if mode.fluid_energy_fraction > FLUID_ENERGY_THRESHOLD:
            name = "fluid"
        else:
            name = max(mode.participation, key=lambda k: mode.participation[k])
            if name in claimed or taken.get(name) != mode.participation[name]:
                name = "other"
            else:
                claimed.add(name)
        keq, ceq = (mode.equivalent_stiffness, mode.equivalent_damping) if name != "fluid" else (float("nan"), float("nan"))
        out.append(
            Mode(name, mode.s, mode.f_n_hz, mode.f_d_hz, mode.zeta, mode.shape, mode.fluid_energy_fraction, mode.participation, keq, ceq)
        )
    return out


def _equivalent_strut(model: HalfCarModel, s: complex, x: ComplexArray) -> tuple[float, float]:
    phi = model.mech.L @ x
    k_s = float(np.mean(model.rig.vehicle.spring_stiffness))
    c_s = float(np.mean(model.rig.vehicle.spring_damping))
    if not model.circuits:
        return k_s, c_s
    k_eff = model.strut_stiffness(np.array([s]))[0]
    z = complex(np.conj(phi) @ k_eff @ phi / (np.conj(phi) @ phi))
    c_eq = z.imag / s.imag
    return z.real - s.real * c_eq + k_s, c_eq + c_s


# ----------------------------------------------------------------------------- search


@dataclass(frozen=True, slots=True)
class ModeSearch:
    """The outcome of a root search, with what was checked.

    Attributes
    ----------
    modes : tuple of Mode
        The roots of ``det D(s) = 0`` in the search band, sorted by damped frequency.
    spurious : tuple of complex
        Zeros of the pole-free characteristic function that are not roots of ``det D`` [rad/s]
        (coinciding blocked-port resonances of identical circuits, see :func:`_refine`).
    regions : tuple of RegionCheck
        The argument-principle check of each frequency band (empty when not verified).
    """

    modes: tuple[Mode, ...]
    spurious: tuple[complex, ...]
    regions: tuple[RegionCheck, ...]

    @property
    def complete(self) -> bool:
        """True when every band was verified and its count matches the zeros found."""
        return bool(self.regions) and all(r.ok for r in self.regions)


def find_modes(
    rig: RigParams | HalfCarModel,
    *,
    f_max_hz: float = 1000.0,
    f_min_hz: float = 0.05,
    zeta_max: float = 0.95,
    verify: bool = True,
    progress: Callable[[float], None] | None = None,
) -> tuple[Mode, ...]:
    """Every root of ``det D(s) = 0`` with ``f_min < f_n < f_max`` and ``zeta < zeta_max``.

    The modes of :func:`search_modes`; see there for the parameters.  A band in which the roots
    found and the argument-principle count disagree is a :class:`~hisrig.errors.HisrigWarning`
    naming the band.

    Returns
    -------
    tuple of Mode
        Sorted by damped frequency.
    """
    return _search(rig, f_max_hz, f_min_hz, zeta_max, verify, progress, stacklevel=3).modes


def search_modes(
    rig: RigParams | HalfCarModel,
    *,
    f_max_hz: float = 1000.0,
    f_min_hz: float = 0.05,
    zeta_max: float = 0.95,
    verify: bool = True,
    progress: Callable[[float], None] | None = None,
) -> ModeSearch:
    """Search the roots of ``det D(s) = 0`` and check the search band by band.

    Parameters
    ----------
    rig : RigParams or HalfCarModel
    f_max_hz, f_min_hz : float
        Band of undamped natural frequency ``f_n = |s|/2 pi`` [Hz].
    zeta_max : float
        Largest damping ratio searched [-] (roots with a larger one are overdamped pairs).
    verify : bool
        Count the roots by the argument principle in each frequency band of
        :func:`search_regions`, scan a band for missed roots where the count is larger than what
        the seeded search found, and warn (:class:`~hisrig.errors.HisrigWarning`, naming the band)
        wherever the count and the roots still disagree.
    progress : callable, optional
        Called with the fraction done (0..1).

    Returns
    -------
    ModeSearch
        The modes, the spurious zeros and the check of each band.

    Warns
    -----
    HisrigWarning
        For every band where the roots found and the argument-principle count disagree, and when
        the accumulator is bottomed out.
    """
    return _search(rig, f_max_hz, f_min_hz, zeta_max, verify, progress, stacklevel=3)


def _search(
    rig: RigParams | HalfCarModel,
    f_max_hz: float,
    f_min_hz: float,
    zeta_max: float,
    verify: bool,
    progress: Callable[[float], None] | None,
    *,
    stacklevel: int,
) -> ModeSearch:
    model = rig if isinstance(rig, HalfCarModel) else HalfCarModel(rig)
    model.rig.hydraulics.warn_bottomed_accumulator(stacklevel=stacklevel)
    seeds = _lumped_seeds(model.rig, f_max_hz * 1.25, f_min_hz)
    roots, fake = _refine(model, seeds, progress)
    checks: list[RegionCheck] = []
    if verify:
        roots, fake, checks = _verify_regions(model, roots, fake, f_min_hz, f_max_hz, zeta_max)
        for check in checks:
            if not check.ok:
                warnings.warn(check.message(), HisrigWarning, stacklevel=stacklevel)
    roots = _in_band(roots, f_min_hz, f_max_hz, zeta_max)
    modes = []
    for s in sorted(roots, key=lambda r: r.imag):
        x = _null_vector(model.dynamic_matrix(np.array([s]))[0])
        weights = np.array([1.0, float(np.mean(model.rig.vehicle.half_track)), 1.0, 1.0])
        k = int(np.argmax(np.abs(x * weights)))
        x = x / (x[k] * weights[k])  # the largest of |y_s|, |b theta|, |y_1|, |y_2| is 1, real
        mech, fluid, part = _energies(model, s, x)
        keq, ceq = _equivalent_strut(model, s, x)
        modes.append(
            Mode(
                "other",
                complex(s),
                abs(s) / (2 * math.pi),
                s.imag / (2 * math.pi),
                0.0 if abs(s.real) < 1e-12 * abs(s) else -s.real / abs(s),
                x,
                fluid / (mech + fluid) if mech + fluid > 0 else 0.0,
                part,
                keq,
                ceq,
            )
        )
    if progress is not None:
        progress(1.0)
    spurious = tuple(sorted(_in_band(fake, f_min_hz, f_max_hz, zeta_max), key=lambda r: r.imag))
    return ModeSearch(tuple(_classify(modes)), spurious, tuple(checks))


def _in_band(roots: list[complex], f_min: float, f_max: float, zeta_max: float) -> list[complex]:
    """Roots with ``f_min < f_n < f_max`` [Hz], ``zeta < zeta_max`` and ``Im s > 0``."""
    out = []
    for r in roots:
        z = -r.real / abs(r)
        if r.imag > 0 and 2 * math.pi * f_min < abs(r) < 2 * math.pi * f_max and z < zeta_max:
            out.append(r)
    return out


def _lumped_seeds(rig: RigParams, f_max_hz: float, f_min_hz: float) -> list[complex]:
    ev = lumped_model(rig, segments_per_metre=max(6.0, 12.0 * f_max_hz / 1000.0)).eigenvalues()
    keep = ev[(ev.imag > 2 * math.pi * f_min_hz * 0.5) & (ev.imag < 2 * math.pi * f_max_hz)]
    return [complex(v) for v in keep[np.argsort(keep.imag)]]


def _newton_batch(model: HalfCarModel, seeds: list[complex], *, max_iter: int = 60, tol: float = 1e-11) -> list[complex | None]:
    """Newton from all seeds at once (no deflation); ``None`` where a seed did not converge."""
    s = np.array(seeds, dtype=complex)
    active = np.ones(s.size, dtype=bool)
    done = np.zeros(s.size, dtype=bool)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        g = _log_derivative(model, s[idx])
        bad = ~np.isfinite(g) | (g == 0)
        step = np.where(bad, 0, -1.0 / np.where(bad, 1, g))
        limit = 0.25 * np.abs(s[idx])
        big = np.abs(step) > limit
        step[big] *= limit[big] / np.abs(step[big])
        s[idx] += step
        conv = (np.abs(step) < tol * np.abs(s[idx])) & ~bad
        lost = bad | (s[idx].imag <= 0)
        done[idx[conv & ~lost]] = True
        active[idx[conv | lost]] = False
    return [complex(v) if ok else None for v, ok in zip(s, done, strict=True)]


def _refine(
    model: HalfCarModel,
    seeds: list[complex],
    progress: Callable[[float], None] | None,
    known: list[complex] | None = None,
    spurious: list[complex] | None = None,
) -> tuple[list[complex], list[complex]]:
    """Newton from each seed; returns ``(roots, spurious)``.

    All seeds are first iterated together; a seed that fails, lands on a root already found, or
    lands on a spurious zero is then iterated alone with deflation by everything found so far.
    A *spurious* zero is a zero of the pole-free characteristic function that is not a root of
    ``det D``: where two circuits have coinciding blocked-port resonances that enter ``D`` as one
    rank-1 pole (the anti-synchronous layout with identical circuits).  It is deflated like a
    root, so the seed that found it goes on to a real root.
    """
    roots = list(known or [])
    fake = list(spurious or [])

    def is_new(r: complex) -> bool:
        return all(abs(r - k) > 1e-6 * abs(r) for k in roots + fake)

    retry: list[complex] = []
    for seed, r in zip(seeds, _newton_batch(model, seeds), strict=True):
        if r is not None and is_new(r) and _is_root(model, r):
            roots.append(r)
        else:
            if r is not None and is_new(r):
                fake.append(r)
            retry.append(seed)
    if progress is not None:
        progress(0.5)
    for i, seed in enumerate(retry):
        for _ in range(3):
            r = _newton(model, seed, roots + fake)
            if r is None or not is_new(r):
                break
            if _is_root(model, r):
                roots.append(r)
                break
            fake.append(r)
        if progress is not None:
            progress(0.5 + 0.4 * (i + 1) / len(retry))
    return roots, fake


def _verify_regions(
    model: HalfCarModel, roots: list[complex], fake: list[complex], f_min: float, f_max: float, zeta_max: float
) -> tuple[list[complex], list[complex], list[RegionCheck]]:
    """Count per band, scan the bands that miss roots, and return what each band's check says."""
    checks = []
    for lo, hi in search_regions(f_min, f_max, roots):
        poly = search_contour(lo, hi, zeta_max, n=1500)
        counted = _count_polygon(model, poly)
        found = sum(_inside(poly, roots + fake))
        for density in (1, 3):
            if not counted.resolved or counted.count <= found:
                break
            roots, fake = _refine(model, _grid_seeds(model, lo, hi, zeta_max, density), None, known=roots, spurious=fake)
            found = sum(_inside(poly, roots + fake))
        checks.append(RegionCheck(lo, hi, zeta_max, counted.count, found, counted.resolved))
    return roots, fake, checks


def check_modes(
    rig: RigParams | HalfCarModel,
    modes: tuple[Mode, ...],
    *,
    f_max_hz: float = 1000.0,
    f_min_hz: float = 0.05,
    zeta_max: float = 0.95,
) -> list[RegionCheck]:
    """The argument-principle check of a set of modes, band by band (no search).

    Spurious zeros of the characteristic function (coinciding blocked-port poles of identical
    circuits, see :func:`_refine`) are not modes, so a band holding one counts one more than its
    modes; :func:`find_modes` accounts for them, this check of a given set does not.
    """
    model = rig if isinstance(rig, HalfCarModel) else HalfCarModel(rig)
    roots = [m.s for m in modes]
    out = []
    for lo, hi in search_regions(f_min_hz, f_max_hz, roots):
        poly = search_contour(lo, hi, zeta_max, n=1500)
        counted = _count_polygon(model, poly)
        out.append(RegionCheck(lo, hi, zeta_max, counted.count, sum(_inside(poly, roots)), counted.resolved))
    return out


def _grid_seeds(model: HalfCarModel, f_min: float, f_max: float, zeta_max: float, density: int = 1) -> list[complex]:
    """Local minima of ``|F|`` (the pole-free characteristic function) on a log-f x damping grid."""
    f = np.geomspace(f_min, f_max, 120 * density)
    zeta = np.linspace(0.001, zeta_max, 40 * density)
    w = 2 * math.pi * f
    s = (-zeta[:, None] * w[None, :] + 1j * w[None, :] * np.sqrt(1 - zeta[:, None] ** 2)).ravel()
    with np.errstate(all="ignore"):
        vals = np.real(log_characteristic(model, s)).reshape(zeta.size, f.size)
    vals = np.where(np.isfinite(vals), vals, np.inf)
    grid = s.reshape(zeta.size, f.size)
    seeds = []
    for i in range(zeta.size):
        for j in range(1, f.size - 1):
            v = vals[i, j]
            if np.isfinite(v) and v <= vals[max(i - 1, 0) : i + 2, j - 1 : j + 2].min():
                seeds.append(complex(grid[i, j]))
    return seeds


def mode_table(modes: tuple[Mode, ...]) -> list[dict[str, object]]:
    """The contract JSON list ``[{"name", "f_n_hz", "f_d_hz", "zeta", ...}]``."""
    return [m.to_dict() for m in modes]


def fluid_mode_shape(
    rig: RigParams | HalfCarModel, mode: Mode, n_points: int = 101
) -> dict[str, tuple[FloatArray, ComplexArray, ComplexArray]]:
    """Pressure and flow along each circuit's line for a mode (thesis Figs 4.5-4.12, "Line a").

    Returns ``{circuit: (x [m], P(x) [Pa], Q(x) [m^3/s])}`` for the mode shape scaled as in
    :class:`Mode` (per metre of the largest mechanical coordinate).
    """
    model = rig if isinstance(rig, HalfCarModel) else HalfCarModel(rig)
    sa = np.array([mode.s])
    cms = model.circuit_models(sa)
    z = model.fluid_impedance(sa, cms)
    h = model.hydraulic_matrix(sa, z)
    strut = model.bushing_transfer(sa, h)[0] @ (model.mech.L @ mode.shape)
    q_ports = mode.s * (model.mech.G @ strut)
    p_ports = z[0] @ q_ports
    out: dict[str, tuple[FloatArray, ComplexArray, ComplexArray]] = {}
    for cm in cms:
        a = cm.layout.ports[0]
        xs = np.linspace(0.0, cm.layout.length, n_points)
        ps = np.zeros(n_points, dtype=complex)
        qs = np.zeros(n_points, dtype=complex)
        for k, x in enumerate(xs):
            p, q = _state_at(cm, model, x, mode.s, p_ports[a], q_ports[a])
            ps[k], qs[k] = p, q
        out[cm.layout.name] = (xs, ps, qs)
    return out


def mode_valve_flows(rig: RigParams | HalfCarModel, mode: Mode, side: str = "left") -> dict[str, complex]:
    """Valve flows and strut velocities of a (damped) mode, per metre of body motion at one strut.

    Evaluated at the mode's own complex root ``s`` (not at ``j w``): in a heavily damped mode the
    split of flow between the cylinder and accumulator valves differs from a forced oscillation at
    the same frequency.

    Returns
    -------
    dict
        ``flow_valve_<port>`` and ``flow_valve_accumulator_<a|b>`` [m^3/s per m], and
        ``strut_vel_left`` / ``strut_vel_right`` (``s`` x strut extension) [m/s per m]; complex
        amplitudes of ``e^{s t}``, scaled to a unit body displacement at the ``side`` strut
        (``"left"`` or ``"right"``).
    """
    if side not in ("left", "right"):
        raise ValueError(f"{side=} must be 'left' or 'right'")
    model = rig if isinstance(rig, HalfCarModel) else HalfCarModel(rig)
    b1, b2 = model.rig.vehicle.half_track
    body = complex(mode.shape[0] + (b1 if side == "left" else -b2) * mode.shape[1])
    if abs(body) < 1e-12:
        raise ValueError(f"mode {mode.name!r} does not move the body at the {side} strut")
    sa = np.array([mode.s])
    defl = model.mech.L @ mode.shape
    out: dict[str, complex] = {"strut_vel_left": complex(mode.s * defl[0] / body),
                               "strut_vel_right": complex(mode.s * defl[1] / body)}
    if not model.circuits:
        return out
    cms = model.circuit_models(sa)
    z = model.fluid_impedance(sa, cms)
    h = model.hydraulic_matrix(sa, z)
    strut = model.bushing_transfer(sa, h)[0] @ defl
    q_ports = mode.s * (model.mech.G @ strut)
    p_ports = z[0] @ q_ports
    for cm in cms:
        a, b = cm.layout.ports
        fl = cm.element_flows(np.array([p_ports[a]]), np.array([q_ports[a]]))
        out[f"flow_valve_{PORT_NAMES[a]}"] = complex(fl["valve_a"][0]) / body
        out[f"flow_valve_{PORT_NAMES[b]}"] = complex(fl["valve_b"][0]) / body
        if "accumulator" in fl:
            out[f"flow_valve_accumulator_{cm.layout.name.lower()}"] = complex(fl["accumulator"][0]) / body
    return out


def _state_at(cm: CircuitModel, model: HalfCarModel, x: float, s: complex, p: complex, q: complex) -> tuple[complex, complex]:
    from hisrig.model.elements import line, line_operators

    gamma, zc = line_operators(np.array([s]), cm.layout.radius, model.rig.hydraulics.fluid)
    pos = 0.0
    pa, qa = np.array([p]), np.array([q])
    for kind, el, length, t in cm._steps:
        if kind == "line":
            if pos + length >= x:
                pa, qa = line(gamma, zc, x - pos).apply(pa, qa)
                return complex(pa[0]), complex(qa[0])
            pos += length
        elif el is not None and el.position > x:
            break
        pa, qa = t.apply(pa, qa)
    return complex(pa[0]), complex(qa[0])
