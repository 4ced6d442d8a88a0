"""Nonlinear damper-valve law, its equivalent linearisation, and the harmonic-balance rig.

The simulated damper valves follow a turbulent orifice law with a laminar region near zero flow::

    Δp(Q) = K · Q · sqrt(Q² + Q_t²)

- for |Q| ≪ Q_t it is laminar, Δp ≈ (K Q_t) Q;
- for |Q| ≫ Q_t it is the turbulent orifice Δp ≈ K Q|Q| (docs/impedance-model.md §6).

**Calibration.** The rig file gives one *linear* loss coefficient R per valve group.  The simulator
reads it as the valve's equivalent linear coefficient at the reference flow amplitude
``Q_ref = simulator.valve_reference_flow``: K is chosen so that ``R_eq(Q_ref) = R`` exactly.  The
impedance model and the simulator therefore agree for sinusoidal valve flows of amplitude Q_ref,
and the simulator is stiffer-damped above it and softer-damped below it.

**Equivalent linearisation.** For a sinusoidal flow of amplitude Q̂ the first-harmonic describing
function (equal energy dissipated per cycle) is::

    R_eq(Q̂) = (4 / (π Q̂)) ∫₀^{π/2} Δp(Q̂ sin φ) sin φ dφ

evaluated here by Gauss-Legendre quadrature (numerically exact: the integrand is smooth); it tends
to 8 K Q̂/(3π) for Q_t → 0 and to K·Q_t for Q̂ → 0.  For Gaussian random flow of RMS σ the
statistical linearisation is ``E[Q Δp(Q)] / σ²`` (Gauss-Hermite quadrature).

:func:`equivalent_linear_rig` iterates the linear impedance model (harmonic balance): valve flow
amplitudes from :func:`hisrig.model.frequency_response` → R_eq per valve → the rig with those
effective coefficients → repeat until the coefficients settle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from hisrig._typing import FloatArray
from hisrig.errors import ModelError
from hisrig.model.params import RigParams
from hisrig.sim.config import SimulatorConfig, simulator_config

_GL_X, _GL_W = np.polynomial.legendre.leggauss(96)
_PHI = (_GL_X + 1.0) * (math.pi / 4.0)  # nodes on [0, pi/2]
_PHI_W = _GL_W * (math.pi / 4.0)
_SIN_PHI = np.sin(_PHI)
_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(80)  # probabilists' Hermite: weight exp(-x^2/2)
_GH_W = _GH_W / math.sqrt(2.0 * math.pi)



@dataclass(frozen=True, slots=True)
class ValveLaw:
    """A damper valve ``Δp = K·Q·sqrt(Q² + Q_t²)`` (or linear ``Δp = R·Q`` when ``linear``).

    Attributes
    ----------
    k : float
        Quadratic coefficient K [Pa s²/m⁶] (for ``linear``: the linear coefficient R [Pa s/m³]).
    q_t : float
        Laminar transition flow Q_t [m³/s] (unused for ``linear``).
    linear : bool
        True for the linear law.
    """

    k: float
    q_t: float
    linear: bool = False

    @classmethod
    def from_linear(
        cls,
        r: float,
        *,
        q_ref: float,
        q_t: float,
        law: Literal["quadratic", "linear"] = "quadratic",
    ) -> ValveLaw:
        """The valve whose describing function at amplitude ``q_ref`` equals ``r``.

        Parameters
        ----------
        r : float
            Linear loss coefficient [Pa s/m³] (>= 0; 0 is an open passage).
        q_ref : float
            Reference flow amplitude [m³/s].
        q_t : float
            Laminar transition flow [m³/s].
        law : {"quadratic", "linear"}
            ``linear`` returns ``Δp = r·Q``.
        """
        if not r >= 0:
            raise ValueError(f"{r=} must be >= 0")
        if not (q_ref > 0 and q_t > 0):
            raise ValueError(f"{q_ref=} and {q_t=} must be > 0")
        if law == "linear":
            return cls(k=float(r), q_t=float(q_t), linear=True)
        unit = cls(k=1.0, q_t=float(q_t))
        return cls(k=float(r) / float(unit.equivalent_resistance(q_ref)), q_t=float(q_t))

    def pressure_drop(self, q: FloatArray | float) -> FloatArray:
        """Δp [Pa] for the flow ``q`` [m³/s] (same shape)."""
        q = np.asarray(q, dtype=float)
        if self.linear:
            return self.k * q
        return self.k * q * np.sqrt(q * q + self.q_t * self.q_t)

    def equivalent_resistance(self, q_amplitude: FloatArray | float) -> FloatArray:
        """First-harmonic equivalent linear coefficient R_eq(Q̂) [Pa s/m³] for sinusoidal flow.

        Parameters
        ----------
        q_amplitude : float or array
            Flow amplitude Q̂ >= 0 [m³/s].

        Returns
        -------
        ndarray
            R_eq, same shape; ``K·Q_t`` at Q̂ = 0, → 8KQ̂/(3π) for Q̂ ≫ Q_t.
        """
        qa = np.abs(np.asarray(q_amplitude, dtype=float))
        if self.linear:
            return np.full_like(qa, self.k)
        q = qa[..., None] * _SIN_PHI
        integrand = self.k * q * q * np.sqrt(q * q + self.q_t**2)  # Δp(q)·q, q = Q̂ sin φ
        with np.errstate(invalid="ignore", divide="ignore"):
            r = (4.0 / math.pi) * (integrand @ _PHI_W) / np.where(qa > 0, qa * qa, 1.0)
        return np.where(qa > 0, r, self.k * self.q_t)

    def random_equivalent_resistance(self, q_rms: FloatArray | float) -> FloatArray:
        """Statistical linearisation ``E[Q Δp(Q)] / σ²`` for zero-mean Gaussian flow of RMS σ."""
        s = np.abs(np.asarray(q_rms, dtype=float))
        if self.linear:
            return np.full_like(s, self.k)
        q = s[..., None] * _GH_X
        num = (q * self.pressure_drop(q)) @ _GH_W
        with np.errstate(invalid="ignore", divide="ignore"):
            r = num / np.where(s > 0, s * s, 1.0)
        return np.where(s > 0, r, self.k * self.q_t)


def valve_laws(rig: RigParams, config: SimulatorConfig | None = None) -> tuple[ValveLaw, ValveLaw]:
    """The simulator's (cylinder, accumulator) valve laws for ``rig``."""
    cfg = config or simulator_config(rig)
    v = rig.hydraulics.valves
    mk = ValveLaw.from_linear
    kw = {"q_ref": cfg.valve_reference_flow, "q_t": cfg.valve_laminar_flow, "law": cfg.valve_law}
    return mk(v.cylinder, **kw), mk(v.accumulator, **kw)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- harmonic balance


@dataclass(frozen=True, slots=True)
class SineExcitation:
    """Sinusoidal pad motion of one frequency.

    Attributes
    ----------
    amplitude : float
        Pad displacement amplitude [m].
    f_hz : float
        Frequency [Hz].
    pads : {"left", "bounce", "roll"}
        ``left``: left pad only (the rig's forced tests); ``bounce``: both pads in phase;
        ``roll``: left up while right down.
    """

    amplitude: float
    f_hz: float
    pads: Literal["left", "bounce", "roll"] = "left"


@dataclass(frozen=True, slots=True)
class RandomExcitation:
    """Band-limited Gaussian pad motion with a flat displacement PSD.

    Attributes
    ----------
    rms : float
        RMS pad displacement [m] over the band.
    f_min_hz, f_max_hz : float
        Band [Hz].
    pads : {"left", "bounce", "roll"}
        As in :class:`SineExcitation`.
    """

    rms: float
    f_min_hz: float
    f_max_hz: float
    pads: Literal["left", "bounce", "roll"] = "left"


Excitation = SineExcitation | RandomExcitation

CYLINDER_VALVES = ("left_top", "left_bottom", "right_top", "right_bottom")
ACCUMULATOR_VALVES = ("accumulator_a", "accumulator_b")


@dataclass(frozen=True, slots=True)
class EquivalentLinearRig:
    """Result of :func:`equivalent_linear_rig`.

    Attributes
    ----------
    rig : RigParams
        The rig with the effective *group* coefficients ``hydraulics.valves.cylinder`` and
        ``hydraulics.valves.accumulator`` (energy-weighted over the valves of a group) and, with
        seal friction, the equivalent ``vehicle.spring_damping``: what a fit of the rig-file
        coefficients to this test should find.
    model : HalfCarModel
        The impedance model with a separate R_eq for each of the six valves (the harmonic-balance
        solution itself; pass it to :func:`hisrig.model.frequency_response`).
    cylinder, accumulator : float
        The effective group coefficients [Pa s/m³].
    r_eq : Mapping[str, float]
        R_eq per valve [Pa s/m³] (keys ``left_top`` ... ``right_bottom``, ``accumulator_a/b``).
    q_amplitude : Mapping[str, float]
        Flow amplitude (sine) or RMS (random) per valve [m³/s].
    seal_damping : tuple[float, float]
        Equivalent viscous damping of the seal friction added per strut [N s/m].
    iterations : int
    converged : bool
    """

    rig: RigParams
    model: Any
    cylinder: float
    accumulator: float
    r_eq: Mapping[str, float]
    q_amplitude: Mapping[str, float]
    seal_damping: tuple[float, float]
    iterations: int
    converged: bool


def _pad_vector(pads: str) -> tuple[float, float]:
    table = {"left": (1.0, 0.0), "bounce": (1.0, 1.0), "roll": (1.0, -1.0)}
    if pads not in table:
        raise ValueError(f"{pads=} must be one of {', '.join(table)}")
    return table[pads]




def per_valve_model(rig: RigParams, r: Mapping[str, float]) -> Any:
    """A :class:`hisrig.model.HalfCarModel` of ``rig`` with one loss coefficient per valve.

    Parameters
    ----------
    rig : RigParams
    r : Mapping[str, float]
        R [Pa s/m³] by valve name (``left_top`` ... ``right_bottom``, ``accumulator_a/b``); valves
        not named keep the rig's group coefficient.
    """
    from hisrig.model import HalfCarModel

    return HalfCarModel(rig, valve_coefficients={k: float(v) for k, v in r.items()})


def equivalent_linear_rig(
    rig: RigParams,
    excitation: SineExcitation | RandomExcitation,
    *,
    tol: float = 1e-5,
    max_iter: int = 60,
    n_band: int = 200,
) -> EquivalentLinearRig:
    """Harmonic balance: the linear model whose valve coefficients equal the simulator's R_eq.

    Parameters
    ----------
    rig : RigParams
        The rig (its valve coefficients are the simulator's nominal R at ``valve_reference_flow``).
    excitation : SineExcitation or RandomExcitation
        Pad motion.  A sine uses first-harmonic describing functions at its frequency; a random
        input uses Gaussian statistical linearisation with the flow RMS over the band.
    tol : float
        Largest relative change of any coefficient at which the iteration stops.
    max_iter : int
        Iteration limit.
    n_band : int
        Frequencies over the band of a random excitation.

    Returns
    -------
    EquivalentLinearRig

    Notes
    -----
    Each of the six valves gets its own R_eq(Q̂_i) (:attr:`EquivalentLinearRig.model`).  The rig
    file has one coefficient per valve group, so :attr:`EquivalentLinearRig.rig` combines the four
    cylinder valves (and the two accumulator valves) with energy weights, ``R = Σ R_i Q̂_i² / Σ
    Q̂_i²``, which keeps the power dissipated by the group.  Seal friction F_c
    (``simulator.seal_friction``) is added as the describing-function viscous damping
    ``4 F_c / (π ω X̂)`` (sine) or ``sqrt(2/π) F_c / σ_v`` (random) of each strut to
    ``vehicle.spring_damping``.  Iteration: geometric relaxation of the coefficients
    (``R ← sqrt(R · R_eq(Q̂(R)))``), a contraction for these monotone laws.
    """
    from hisrig.model import frequency_response

    cfg = simulator_config(rig)
    law_c, law_a = valve_laws(rig, cfg)
    left, right = _pad_vector(excitation.pads)
    if isinstance(excitation, SineExcitation):
        if not (excitation.amplitude > 0 and excitation.f_hz > 0):
            raise ValueError(f"{excitation=}: amplitude and f_hz must be > 0")
        f = np.array([float(excitation.f_hz)])
        weights = np.array([excitation.amplitude])
        sine = True
    else:
        if not (excitation.rms > 0 and 0 < excitation.f_min_hz < excitation.f_max_hz):
            raise ValueError(f"{excitation=}: need rms > 0 and 0 < f_min_hz < f_max_hz")
        f = np.linspace(excitation.f_min_hz, excitation.f_max_hz, n_band)
        psd = excitation.rms**2 / (excitation.f_max_hz - excitation.f_min_hz)
        weights = np.sqrt(psd * (f[1] - f[0])) * np.ones_like(f)  # RMS per band line
        sine = False
    hydraulic = rig.hydraulics.arrangement != "none"
    valves: tuple[str, ...] = (CYLINDER_VALVES + ACCUMULATOR_VALVES) if hydraulic else ()
    if hydraulic and not rig.hydraulics.accumulator_active:
        valves = CYLINDER_VALVES
    laws = {n: (law_a if n.startswith("accumulator") else law_c) for n in valves}
    nominal = {
        n: (rig.hydraulics.valves.accumulator if n.startswith("accumulator") else rig.hydraulics.valves.cylinder)
        for n in valves
    }
    outputs = [f"flow_valve_{n}" for n in valves] + ["susp_defl_left", "susp_defl_right"]
    base_damping = rig.vehicle.spring_damping
    r = dict(nominal)
    c_seal = (0.0, 0.0)
    q_amp: dict[str, float] = {}
    r_new: dict[str, float] = {}
    converged = False
    it = 0
    current_rig = rig
    model = per_valve_model(rig, r)
    for it in range(1, max_iter + 1):
        fr = frequency_response(model, f, outputs=outputs)

        def amplitude(name: str, fr: Any = fr, scale: FloatArray | None = None) -> float:
            h = fr.get(name, "road_left") * left + fr.get(name, "road_right") * right
            mag = np.abs(h) * weights * (1.0 if scale is None else scale)
            return float(mag[0]) if sine else float(np.sqrt(np.sum(mag**2)))

        change = 0.0
        for n in valves:
            q_amp[n] = amplitude(f"flow_valve_{n}")
            fn = laws[n].equivalent_resistance if sine else laws[n].random_equivalent_resistance
            r_new[n] = float(fn(q_amp[n]))
            if r[n] > 0 and r_new[n] > 0:
                change = max(change, abs(math.log(r_new[n] / r[n])))
        seal = [0.0, 0.0]
        # the simulator has cylinders (and their seal friction) only with the hydraulic system
        if cfg.seal_friction > 0 and rig.hydraulics.arrangement != "none":
            for i, side in enumerate(("left", "right")):
                if sine:
                    v = 2 * math.pi * float(f[0]) * amplitude(f"susp_defl_{side}")
                    seal[i] = 4.0 * cfg.seal_friction / (math.pi * max(v, cfg.seal_friction_velocity))
                else:
                    v = amplitude(f"susp_defl_{side}", scale=2 * math.pi * f)
                    seal[i] = math.sqrt(2.0 / math.pi) * cfg.seal_friction / max(v, cfg.seal_friction_velocity)
            change = max(change, *(abs(a - b) / (a + b + 1.0) for a, b in zip(seal, c_seal, strict=True)))
        if change < tol:
            converged = True
            break
        for n in valves:
            r[n] = math.sqrt(r[n] * r_new[n]) if r[n] > 0 and r_new[n] > 0 else r_new[n]
        c_seal = (seal[0], seal[1]) if it == 1 else (0.5 * (c_seal[0] + seal[0]), 0.5 * (c_seal[1] + seal[1]))
        current_rig = rig.with_values(
            {"vehicle.spring_damping": [base_damping[0] + c_seal[0], base_damping[1] + c_seal[1]]}
        )
        model = per_valve_model(current_rig, r)
    if not all(math.isfinite(v) for v in r.values()):
        raise ModelError(f"harmonic balance diverged for {excitation=}")
    r_c = (
        _energy_mean(
            [r[n] for n in CYLINDER_VALVES if n in r],
            [q_amp[n] for n in CYLINDER_VALVES if n in q_amp],
            rig.hydraulics.valves.cylinder,
            law_c,
        )
        if hydraulic
        else rig.hydraulics.valves.cylinder
    )
    acc = [n for n in ACCUMULATOR_VALVES if n in r]
    r_a = (
        _energy_mean([r[n] for n in acc], [q_amp[n] for n in acc], rig.hydraulics.valves.accumulator, law_a)
        if acc
        else rig.hydraulics.valves.accumulator
    )
    group_rig = current_rig.with_values({"hydraulics.valves.cylinder": r_c, "hydraulics.valves.accumulator": r_a})
    return EquivalentLinearRig(group_rig, model, r_c, r_a, dict(r), dict(q_amp), (c_seal[0], c_seal[1]), it, converged)


def record_equivalent_resistance(law: ValveLaw, q: FloatArray) -> float:
    """Statistical linearisation with the flow record itself: ``E[Q Δp(Q)] / E[Q²]`` [Pa s/m³].

    The least-squares linear fit ``Δp ≈ R Q`` of the valve law over the actual flow samples (the
    mean flow removed), so it holds for any flow distribution, not only a Gaussian or a sine.
    Quadratic damping compresses the flow peaks: under random pad motion the valve flows of the
    simulated rig are platykurtic (excess kurtosis about -0.8), and the Gaussian linearisation
    :meth:`ValveLaw.random_equivalent_resistance` overstates R_eq by about 9 %.

    Parameters
    ----------
    law : ValveLaw
    q : ndarray
        Flow samples [m³/s] at a uniform rate, at least 2.

    Returns
    -------
    float
        R [Pa s/m³]; ``K·Q_t`` (the laminar limit) for a record without flow.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 1 or q.size < 2 or not np.all(np.isfinite(q)):
        raise ValueError(f"flow record of shape {q.shape} must be 1-D, finite, with at least 2 samples")
    q = q - float(np.mean(q))
    q2 = float(np.mean(q * q))
    if law.linear:
        return float(law.k)
    if q2 <= 0:
        return float(law.k * law.q_t)
    return float(np.mean(q * law.pressure_drop(q)) / q2)


def linearise_record(
    rig: RigParams,
    flows: Mapping[str, FloatArray],
    strut_velocity: tuple[FloatArray, FloatArray] | None = None,
) -> EquivalentLinearRig:
    """The equivalent linear rig of a recorded (or simulated) excitation from its valve flows.

    Parameters
    ----------
    rig : RigParams
        The rig (nominal coefficients = the simulator's R at ``valve_reference_flow``).
    flows : Mapping[str, ndarray]
        Flow record per valve [m³/s] (``left_top`` ... ``right_bottom``, ``accumulator_a/b``).
    strut_velocity : (ndarray, ndarray), optional
        Left and right strut velocity records [m/s] (the velocity across the seal); with the
        simulator's seal friction ``F_c tanh(v / v_ε)`` it is linearised the same way,
        ``E[v F(v)] / E[v²]``, and added to ``vehicle.spring_damping``.

    Returns
    -------
    EquivalentLinearRig
        ``r_eq`` from :func:`record_equivalent_resistance` per valve, ``q_amplitude`` the flow
        RMS, ``model`` the per-valve impedance model with the seal damping, ``rig`` the energy-
        weighted group coefficients (``iterations`` 0: no iteration is needed, the record is the
        solution).
    """
    cfg = simulator_config(rig)
    law_c, law_a = valve_laws(rig, cfg)
    r: dict[str, float] = {}
    q_rms: dict[str, float] = {}
    for name, q in flows.items():
        if name not in CYLINDER_VALVES + ACCUMULATOR_VALVES:
            raise ValueError(f"flow record {name!r} is not a valve (one of {CYLINDER_VALVES + ACCUMULATOR_VALVES})")
        law = law_a if name.startswith("accumulator") else law_c
        r[name] = record_equivalent_resistance(law, q)
        qq = np.asarray(q, dtype=float)
        q_rms[name] = float(np.std(qq))
    seal = (0.0, 0.0)
    if strut_velocity is not None and cfg.seal_friction > 0 and rig.hydraulics.arrangement != "none":
        c = []
        for v in strut_velocity:
            v = np.asarray(v, dtype=float)
            v2 = float(np.mean(v * v))
            f = cfg.seal_friction * np.tanh(v / cfg.seal_friction_velocity)
            c.append(float(np.mean(v * f)) / v2 if v2 > 0 else cfg.seal_friction / cfg.seal_friction_velocity)
        seal = (c[0], c[1])
    base = rig.vehicle.spring_damping
    current = rig.with_values({"vehicle.spring_damping": [base[0] + seal[0], base[1] + seal[1]]}) if any(seal) else rig
    model = per_valve_model(current, r)
    cyl = [n for n in CYLINDER_VALVES if n in r]
    acc = [n for n in ACCUMULATOR_VALVES if n in r]
    r_c = (_energy_mean([r[n] for n in cyl], [q_rms[n] for n in cyl], rig.hydraulics.valves.cylinder, law_c)
           if cyl else rig.hydraulics.valves.cylinder)
    r_a = (_energy_mean([r[n] for n in acc], [q_rms[n] for n in acc], rig.hydraulics.valves.accumulator, law_a)
           if acc else rig.hydraulics.valves.accumulator)
    group_rig = current.with_values({"hydraulics.valves.cylinder": r_c, "hydraulics.valves.accumulator": r_a})
    return EquivalentLinearRig(group_rig, model, r_c, r_a, r, q_rms, seal, 0, True)


def _energy_mean(r: list[float], q: list[float], nominal: float, law: ValveLaw) -> float:
    w = np.square(q)
    if nominal == 0:
        return 0.0
    if float(np.sum(w)) <= 0:
        return float(law.equivalent_resistance(0.0))
    return float(np.sum(np.asarray(r) * w) / np.sum(w))
