"""Impedance model versus nonlinear simulation: modal parameters from pad step inputs (thesis ch. 6).

Two step tests per amplitude, run on the simulated rig with both pad actuators driven:

- **bounce test**: both pads step up by the amplitude; the free response after the pads have
  settled gives the *bounce* and *synchronous wheel-hop* modes (signals: body bounce y_s and the
  mean wheel displacement (y_1 + y_2)/2, fitted jointly with shared poles);
- **roll test**: opposite pads, left up and right down by the amplitude; gives the *roll* and
  *oppositional wheel-hop* modes (signals: b̄·θ and (y_1 − y_2)/2).

The impedance-model side is :func:`hisrig.model.find_modes` of the same rig (its linear
coefficients).  With quadratic valves the simulated damping depends on the step amplitude: the
valve flows, hence the equivalent valve coefficients R_eq = 8KQ̂/(3π), grow with it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from hisrig._typing import FloatArray
from hisrig.errors import IdentificationError
from hisrig.identification.damped import DampedFit, fit_damped_sinusoids
from hisrig.model.params import RigParams
from hisrig.sim.simulator import RigSimulator

StepPattern = Literal["bounce", "roll"]

TEST_MODES: dict[str, tuple[str, str]] = {"bounce": ("bounce", "wheel_hop_sync"), "roll": ("roll", "wheel_hop_opp")}
"""Modes each step test identifies."""


@dataclass(frozen=True, slots=True)
class StepResponse:
    """A simulated pad step: time [s] from the step, signals, and when the pads settled.

    Attributes
    ----------
    t : ndarray, shape (n,)
    signals : Mapping[str, ndarray]
        ``primary`` (y_s [m] or b̄θ [m]), ``wheel`` (mean or half-difference wheel
        displacement [m]), ``road_left``, ``road_right`` [m].
    t_settled : float
        First time both pads stay within 2 % of the step [s].
    """

    t: FloatArray
    signals: Mapping[str, FloatArray]
    t_settled: float


def step_response(
    rig: RigParams,
    amplitude: float,
    pattern: StepPattern,
    *,
    duration: float = 3.0,
    sample_rate: float = 250.0,
    seed: int = 0,
) -> StepResponse:
    """Simulate a pad step from static equilibrium.

    Parameters
    ----------
    rig : RigParams
        The rig (``simulator.right_pad_driven`` is switched on here).
    amplitude : float
        Step height [m] (left pad; right pad the same or opposite).
    pattern : {"bounce", "roll"}
        Both pads up, or left up / right down.
    duration : float
        Record length after the step [s].
    sample_rate : float
        Sampling of the truth signals [Hz].
    seed : int
        Simulator seed.
    """
    if pattern not in TEST_MODES:
        raise ValueError(f"{pattern=} must be one of {', '.join(TEST_MODES)}")
    if not amplitude > 0 or not duration > 0:
        raise ValueError(f"{amplitude=} and {duration=} must be > 0")
    sim = RigSimulator(rig.with_values({"simulator.right_pad_driven": True}), seed=seed)
    b_mean = 0.5 * sum(rig.vehicle.half_track)
    right = amplitude if pattern == "bounce" else -amplitude
    sim.set_pad_target(left=amplitude, right=right)
    n = round(duration * sample_rate)
    t = np.arange(1, n + 1) / sample_rate
    out = np.zeros((n, 4))
    for k in range(n):
        sim.advance(t[k])
        tr = sim.truth()
        y1, y2 = tr["wheel_disp_left"], tr["wheel_disp_right"]
        if pattern == "bounce":
            out[k] = tr["bounce"], 0.5 * (y1 + y2), tr["road_left"], tr["road_right"]
        else:
            out[k] = b_mean * tr["roll"], 0.5 * (y1 - y2), tr["road_left"], tr["road_right"]
    off = np.maximum(np.abs(out[:, 2] - amplitude), np.abs(out[:, 3] - right)) > 0.02 * amplitude
    last_off = int(np.flatnonzero(off)[-1]) if off.any() else -1
    t_settled = float(t[last_off + 1]) if last_off + 1 < n else float(t[-1])
    sig = {"primary": out[:, 0], "wheel": out[:, 1], "road_left": out[:, 2], "road_right": out[:, 3]}
    return StepResponse(t, sig, t_settled)


@dataclass(frozen=True, slots=True)
class SimulatedMode:
    """A mode fitted to a simulated step response.

    Attributes
    ----------
    f_n_hz, zeta : float
        Fitted undamped natural frequency [Hz] and damping ratio [-].
    f_n_std, zeta_std : float
        One-sigma fit uncertainties.
    identifiable : bool
        False when the fit cannot resolve the mode (relative uncertainty of f_n above 10 % or of
        ζ above 30 %, a negligible amplitude, or a joint fit below 90 %).
    fit_percent : float
        Goodness of the joint damped-sinusoid fit of the test's two signals [%].
    """

    f_n_hz: float
    zeta: float
    f_n_std: float
    zeta_std: float
    identifiable: bool
    fit_percent: float = float("nan")


@dataclass(frozen=True, slots=True)
class ModeComparison:
    """One mode: impedance model versus simulated steps of each amplitude."""

    name: str
    test: StepPattern
    model_f_n_hz: float
    model_zeta: float
    simulated: Mapping[float, SimulatedMode]
    linear_reference: SimulatedMode | None = None

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        sim: dict[str, object] = {}
        for amp, m in self.simulated.items():
            sim[f"{amp * 1e3:g}mm"] = {
                "amplitude_m": amp,
                "f_n_hz": m.f_n_hz,
                "zeta": m.zeta,
                "f_n_std": m.f_n_std,
                "zeta_std": m.zeta_std,
                "identifiable": m.identifiable,
                "fit_percent": m.fit_percent,
                "f_n_diff_percent": 100.0 * (m.f_n_hz / self.model_f_n_hz - 1.0),
                "zeta_diff_percent": 100.0 * (m.zeta / self.model_zeta - 1.0),
            }
        return {
            "name": self.name,
            "test": self.test,
            "model": {"f_n_hz": self.model_f_n_hz, "zeta": self.model_zeta},
            "simulated": sim,
            "linear_valve_reference": None
            if self.linear_reference is None
            else {
                "f_n_hz": self.linear_reference.f_n_hz,
                "zeta": self.linear_reference.zeta,
                "f_n_diff_percent": 100.0 * (self.linear_reference.f_n_hz / self.model_f_n_hz - 1.0),
                "zeta_diff_percent": 100.0 * (self.linear_reference.zeta / self.model_zeta - 1.0),
            },
        }


@dataclass(frozen=True, slots=True)
class StepComparison:
    """Result of :func:`compare_steps`."""

    amplitudes: tuple[float, ...]
    modes: tuple[ModeComparison, ...]
    line_model: str
    valve_law: str
    excitation: Mapping[str, str]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping."""
        return {
            "amplitudes_m": list(self.amplitudes),
            "line_model": self.line_model,
            "valve_law": self.valve_law,
            "excitation": dict(self.excitation),
            "modes": [m.to_dict() for m in self.modes],
        }


def _fit_modes(resp: StepResponse, guesses: Sequence[tuple[float, float]]) -> DampedFit:
    sel = resp.t >= resp.t_settled
    t = resp.t[sel]
    if t.size < 20:
        raise IdentificationError(f"the pads settled too late ({resp.t_settled:.3f} s) to fit")
    y = np.column_stack([resp.signals["primary"][sel], resp.signals["wheel"][sel]])
    return fit_damped_sinusoids(t, y, guesses)


def compare_steps(
    rig: RigParams,
    amplitudes: Sequence[float] = (0.002, 0.02),
    *,
    duration: float = 3.0,
    sample_rate: float = 250.0,
    linear_reference: bool = True,
    callback: Callable[[int, int], None] | None = None,
) -> StepComparison:
    """Modal parameters of the impedance model and of simulated pad steps (thesis Tables 6.1-6.5).

    Parameters
    ----------
    rig : RigParams
        The rig.
    amplitudes : sequence of float
        Step heights [m].
    duration : float
        Record length per step [s].
    sample_rate : float
        Sampling of the fitted signals [Hz].
    linear_reference : bool
        Also run the first amplitude with linear valves and no seal friction
        (``simulator.valve_law = "linear"``): the simulation's own fidelity to the impedance
        model, separated from the valve nonlinearity.
    callback : callable, optional
        ``callback(done, total)`` after each simulated step.

    Returns
    -------
    StepComparison
    """
    from hisrig.model import find_modes

    model_modes = {}
    for m in find_modes(rig, f_max_hz=60.0):
        if m.name != "fluid" and m.name not in model_modes:
            model_modes[m.name] = m
    runs: list[tuple[RigParams, float, str]] = [(rig, float(a), f"{a}") for a in amplitudes]
    if linear_reference:
        lin = rig.with_values({"simulator.valve_law": "linear", "simulator.seal_friction": 0.0})
        runs.append((lin, float(amplitudes[0]), "linear"))
    total = 2 * len(runs)
    done = 0
    results: dict[str, dict[float, SimulatedMode]] = {}
    reference: dict[str, SimulatedMode] = {}
    for pattern, names in TEST_MODES.items():
        present = [n for n in names if n in model_modes]
        if not present:
            continue
        guesses = [(model_modes[n].f_n_hz, model_modes[n].zeta) for n in present]
        for run_rig, amp, label in runs:
            resp = step_response(run_rig, amp, pattern, duration=duration, sample_rate=sample_rate)  # type: ignore[arg-type]
            fitted = _fit_modes(resp, guesses)
            for name, dm in zip(present, fitted.modes, strict=True):
                ok = (
                    dm.f_n_std < 0.1 * dm.f_n_hz
                    and dm.zeta_std < 0.3 * max(dm.zeta, 1e-3)
                    and dm.amplitude > 1e-3 * amp
                    and math.isfinite(dm.zeta)
                    and fitted.fit_percent >= 90.0
                )
                sm = SimulatedMode(dm.f_n_hz, dm.zeta, dm.f_n_std, dm.zeta_std, bool(ok), fitted.fit_percent)
                if label == "linear":
                    reference[name] = sm
                else:
                    results.setdefault(name, {})[amp] = sm
            done += 1
            if callback is not None:
                callback(done, total)
    order = ("bounce", "roll", "wheel_hop_sync", "wheel_hop_opp")
    comps = tuple(
        ModeComparison(
            name,
            "bounce" if name in TEST_MODES["bounce"] else "roll",
            model_modes[name].f_n_hz,
            model_modes[name].zeta,
            results[name],
            reference.get(name),
        )
        for name in order
        if name in results
    )
    from hisrig.sim.config import simulator_config

    return StepComparison(
        tuple(float(a) for a in amplitudes),
        comps,
        rig.hydraulics.fluid.line_model,
        simulator_config(rig).valve_law,
        {"bounce": "both pads step up by the amplitude", "roll": "opposite pads: left up, right down by the amplitude"},
    )
