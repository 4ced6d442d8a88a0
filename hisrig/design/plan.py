"""The optimisation plan: design variables, design sets, road, objectives, budget (TOML).

A plan is one TOML file; ``thesis-ch8`` is embedded (the thesis ch. 8 problem on the default
rig).  :func:`parse_plan` validates a plan mapping and names the offending key in every error;
:func:`load_plan` reads a path or an embedded name.  Every design variable and fixed value is a
dotted rig key; the bounds of each variable are checked against the rig's own validation.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hisrig.design.batch import CATEGORICAL_KEYS, NUMERIC_KEYS, RideSettings
from hisrig.design.objectives import OBJECTIVES
from hisrig.errors import HisrigError, RigFileError
from hisrig.model.params import RigParams, load_rig

__all__ = ["EMBEDDED_PLANS", "DesignSet", "Plan", "PlanError", "Variable", "load_plan", "parse_plan"]

EMBEDDED_PLANS = ("thesis-ch8",)

RollMode = Literal["constraint", "objective", "none"]


class PlanError(HisrigError):
    """An invalid optimisation plan (the message names the key)."""


@dataclass(frozen=True, slots=True)
class Variable:
    """One design variable: a dotted rig key with bounds and a scale.

    ``to_unit``/``from_unit`` map between the value and ``u`` in [0, 1] (log scale: linear in
    ``log(value)``); the optimisers work in ``u``.
    """

    key: str
    lower: float
    upper: float
    scale: Literal["log", "linear"] = "linear"

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Values for unit coordinates ``u`` in [0, 1]."""
        u = np.asarray(u, dtype=float)
        if self.scale == "log":
            return np.exp(math.log(self.lower) + u * (math.log(self.upper) - math.log(self.lower)))
        return self.lower + u * (self.upper - self.lower)

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """Unit coordinates of values ``x``."""
        x = np.asarray(x, dtype=float)
        if self.scale == "log":
            return (np.log(x) - math.log(self.lower)) / (math.log(self.upper) - math.log(self.lower))
        return (x - self.lower) / (self.upper - self.lower)

    def dvalue_du(self, x: np.ndarray) -> np.ndarray:
        """``d value / d u`` at values ``x`` (chain rule from value derivatives to unit ones)."""
        x = np.asarray(x, dtype=float)
        if self.scale == "log":
            return x * (math.log(self.upper) - math.log(self.lower))
        return np.full_like(x, self.upper - self.lower)

    def to_dict(self) -> dict[str, Any]:
        """``{"key", "lower", "upper", "scale"}``."""
        return {"key": self.key, "lower": self.lower, "upper": self.upper, "scale": self.scale}


@dataclass(frozen=True, slots=True)
class DesignSet:
    """One optimisation: fixed rig values and the design variables (thesis: one mean pressure)."""

    name: str
    fixed: Mapping[str, Any]
    variables: tuple[Variable, ...]

    def designs(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Design columns (dotted key -> values) for unit coordinates ``u``, shape ``(n, n_var)``."""
        u = np.atleast_2d(np.asarray(u, dtype=float))
        return {v.key: v.from_unit(u[:, i]) for i, v in enumerate(self.variables)}

    def rig(self, base: RigParams) -> RigParams:
        """The base rig with this set's fixed values."""
        return base.with_values(dict(self.fixed)) if self.fixed else base


@dataclass(frozen=True, slots=True)
class Plan:
    """A validated optimisation plan.

    Attributes
    ----------
    name, rig : str
        Plan name; the rig (path or embedded name) it runs on.
    ride : RideSettings
        Road and band of the objectives.
    objectives : tuple of str
        Objective names (``J4_roll_compliance`` added when ``roll_mode == "objective"``).
    roll_mode : str
        ``constraint``: roll stiffness >= the reference's; ``objective``; ``none``.
    reference : mapping
        Dotted rig values of the conventional reference vehicle (roll-stiffness threshold).
    sets : tuple of DesignSet
    method, budget, quick_budget, population, seed, batch_size
        Optimiser settings (budget: model evaluations per set).
    sensitivity_set, sensitivity_factors, sensitivity_mechanical
        Sensitivity analysis: base-point set, perturbation factors, mechanical keys.
    """

    name: str
    rig: str
    ride: RideSettings
    objectives: tuple[str, ...]
    roll_mode: RollMode
    reference: Mapping[str, Any]
    sets: tuple[DesignSet, ...]
    method: Literal["hisrig", "nsga2"] = "hisrig"
    budget: int = 4000
    quick_budget: int = 800
    population: int = 40
    seed: int = 1
    batch_size: int = 64
    sensitivity_set: str | None = None
    sensitivity_factors: tuple[float, ...] = (0.5, 0.79, 1.0, 1.26, 2.0)
    sensitivity_mechanical: tuple[str, ...] = ()
    source: str = field(default="", compare=False)
    rig_params: RigParams | None = field(default=None, compare=False)

    def base_rig(self) -> RigParams:
        """The rig the plan runs on (with the ``--set`` overrides it was parsed with)."""
        return self.rig_params if self.rig_params is not None else load_rig(self.rig)

    def with_options(self, **kw: Any) -> Plan:
        """A copy with optimiser options replaced (``budget``, ``seed``, ...)."""
        return replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        """A plain description (for the report and the checkpoints)."""
        return {
            "name": self.name,
            "rig": self.rig,
            "ride": self.ride.to_dict(),
            "objectives": list(self.objectives),
            "roll_stiffness": self.roll_mode,
            "reference": dict(self.reference),
            "method": self.method,
            "budget": self.budget,
            "population": self.population,
            "seed": self.seed,
            "batch_size": self.batch_size,
            "sets": [
                {"name": s.name, "fixed": dict(s.fixed), "variables": [v.to_dict() for v in s.variables]}
                for s in self.sets
            ],
        }


def _get(data: Mapping[str, Any], key: str, where: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
    if key not in data:
        if default is ...:
            raise PlanError(f"{where}{key}: missing")
        return default
    v = data[key]
    if isinstance(v, bool) and kind is not bool:
        raise PlanError(f"{where}{key}: expected {kind}, got {v!r}")
    if not isinstance(v, kind):
        raise PlanError(f"{where}{key}: expected {getattr(kind, '__name__', kind)}, got {v!r}")
    return v


def _check_known(data: Mapping[str, Any], known: Sequence[str], where: str) -> None:
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise PlanError(f"{where}{unknown[0]}: unknown key (known: {', '.join(known)})")


def _check_rig_values(rig: RigParams, values: Mapping[str, Any], where: str) -> None:
    for key in values:
        if key not in NUMERIC_KEYS and key not in CATEGORICAL_KEYS:
            raise PlanError(f"{where}{key}: not a key of the impedance model (model keys: {', '.join(NUMERIC_KEYS)})")
    try:
        rig.with_values(dict(values))
    except RigFileError as err:
        raise PlanError(f"{where}{err}") from err


def parse_plan(
    data: Mapping[str, Any], source: str = "<plan>", rig: RigParams | str | None = None, overrides: Sequence[str] = ()
) -> Plan:
    """Validate a plan mapping (as read from TOML).

    Parameters
    ----------
    data : mapping
        The plan tables.
    source : str
        Where it came from (for messages).
    rig : RigParams or str, optional
        The rig (or a rig path / embedded name) to run on and check keys and bounds against
        (default: the plan's ``rig``).
    overrides : sequence of "KEY=VALUE"
        ``--set`` overrides of the rig (when ``rig`` is not a RigParams).
    """
    w = f"plan {source}: "
    _check_known(
        data, ["name", "rig", "road", "band", "objectives", "reference", "optimiser", "sensitivity", "groups", "sets"], w
    )
    name = _get(data, "name", w, str)
    rig_name = _get(data, "rig", w, str, "uts-half-car")
    if not isinstance(rig, RigParams):
        rig_name = rig or rig_name
        try:
            rig = load_rig(rig_name, overrides)
        except RigFileError as err:
            raise PlanError(f"{w}rig: {err}") from err
    road = _get(data, "road", w, dict, {})
    band = _get(data, "band", w, dict, {})
    _check_known(road, ["class", "speed", "coherence"], w + "road.")
    _check_known(band, ["f_min", "f_max", "n"], w + "band.")
    try:
        ride = RideSettings(
            road_class=_get(road, "class", w + "road.", str, "C"),
            speed=float(_get(road, "speed", w + "road.", (int, float), 20.0)),
            coherence=float(_get(road, "coherence", w + "road.", (int, float), 0.0)),
            f_min_hz=float(_get(band, "f_min", w + "band.", (int, float), 0.5)),
            f_max_hz=float(_get(band, "f_max", w + "band.", (int, float), 20.0)),
            n=int(_get(band, "n", w + "band.", int, 200)),
        )
    except ValueError as err:
        raise PlanError(f"{w}road/band: {err}") from err
    obj = _get(data, "objectives", w, dict, {})
    _check_known(obj, ["names", "roll_stiffness"], w + "objectives.")
    names = tuple(_get(obj, "names", w + "objectives.", list, ["J1_ride", "J2_working_space", "J3_road_holding"]))
    for n in names:
        if n not in OBJECTIVES[:3]:
            raise PlanError(f"{w}objectives.names: {n!r} is not one of {', '.join(OBJECTIVES[:3])}")
    if len(set(names)) != len(names) or len(names) < 2:
        raise PlanError(f"{w}objectives.names: need at least two distinct objectives, got {list(names)}")
    roll_mode = _get(obj, "roll_stiffness", w + "objectives.", str, "constraint")
    if roll_mode not in ("constraint", "objective", "none"):
        raise PlanError(f"{w}objectives.roll_stiffness: {roll_mode!r} is not one of constraint, objective, none")
    if roll_mode == "objective":
        names = (*names, "J4_roll_compliance")
    ref = _get(data, "reference", w, dict, {})
    _check_known(ref, ["set"], w + "reference.")
    reference = dict(_get(ref, "set", w + "reference.", dict, {"hydraulics.arrangement": "none"}))
    _check_rig_values(rig, reference, w + "reference.set.")
    opt = _get(data, "optimiser", w, dict, {})
    _check_known(opt, ["method", "budget", "quick_budget", "population", "seed", "batch_size"], w + "optimiser.")
    method = _get(opt, "method", w + "optimiser.", str, "hisrig")
    if method not in ("hisrig", "nsga2"):
        raise PlanError(f"{w}optimiser.method: {method!r} is not one of hisrig, nsga2")
    ints = {}
    for key, default, lo in (("budget", 4000, 10), ("quick_budget", 800, 10), ("population", 40, 4), ("seed", 1, 0),
                             ("batch_size", 64, 1)):
        v = _get(opt, key, w + "optimiser.", int, default)
        if v < lo:
            raise PlanError(f"{w}optimiser.{key}: must be >= {lo}, got {v}")
        ints[key] = v
    groups_raw = _get(data, "groups", w, dict, {})
    groups: dict[str, tuple[Variable, ...]] = {}
    for gname, g in groups_raw.items():
        gw = f"{w}groups.{gname}."
        if not isinstance(g, dict):
            raise PlanError(f"{gw[:-1]}: expected a table")
        _check_known(g, ["variables"], gw)
        groups[gname] = tuple(_variable(v, f"{gw}variables[{i}].") for i, v in enumerate(_get(g, "variables", gw, list)))
    sets_raw = _get(data, "sets", w, list)
    if not sets_raw:
        raise PlanError(f"{w}sets: at least one set is needed")
    sets = []
    for i, sd in enumerate(sets_raw):
        sw = f"{w}sets[{i}]."
        if not isinstance(sd, dict):
            raise PlanError(f"{sw[:-1]}: expected a table")
        _check_known(sd, ["name", "group", "variables", "fixed", "bounds"], sw)
        sname = _get(sd, "name", sw, str)
        if "group" in sd:
            gname = _get(sd, "group", sw, str)
            if gname not in groups:
                raise PlanError(f"{sw}group: no group {gname!r} (groups: {', '.join(groups) or 'none'})")
            variables = groups[gname]
        else:
            variables = tuple(_variable(v, f"{sw}variables[{j}].") for j, v in enumerate(_get(sd, "variables", sw, list)))
        bounds = _get(sd, "bounds", sw, dict, {})
        keys = [v.key for v in variables]
        for key, b in bounds.items():
            if key not in keys:
                raise PlanError(f"{sw}bounds.{key}: not a variable of this set (variables: {', '.join(keys)})")
            if not (isinstance(b, list) and len(b) == 2 and all(isinstance(x, int | float) for x in b)):
                raise PlanError(f"{sw}bounds.{key}: expected [lower, upper], got {b!r}")
        variables = tuple(
            _variable({**v.to_dict(), "lower": bounds[v.key][0], "upper": bounds[v.key][1]}, f"{sw}bounds.{v.key}.")
            if v.key in bounds else v
            for v in variables
        )
        if not variables:
            raise PlanError(f"{sw}variables: a set needs at least one design variable")
        if len(set(keys)) != len(keys):
            raise PlanError(f"{sw}variables: a key appears twice")
        fixed = dict(_get(sd, "fixed", sw, dict, {}))
        both = sorted(set(fixed) & set(keys))
        if both:
            raise PlanError(f"{sw}fixed.{both[0]}: also a design variable")
        _check_rig_values(rig, fixed, sw + "fixed.")
        set_rig = rig.with_values(fixed)
        for v in variables:
            for b in (v.lower, v.upper):
                _check_rig_values(set_rig, {v.key: b}, f"{sw}variables {v.key} bound: ")
        if set_rig.hydraulics.arrangement != "none":
            pre = next((v for v in variables if v.key == "hydraulics.accumulator.precharge"), None)
            top = pre.upper if pre else set_rig.hydraulics.accumulator.precharge
            if top >= set_rig.hydraulics.mean_pressure:
                raise PlanError(
                    f"{sw}hydraulics.accumulator.precharge: its upper value {top:g} Pa must stay below the mean "
                    f"pressure {set_rig.hydraulics.mean_pressure:g} Pa (the accumulator would bottom out)"
                )
        sets.append(DesignSet(sname, fixed, variables))
    if len({s.name for s in sets}) != len(sets):
        raise PlanError(f"{w}sets: two sets share a name")
    sens = _get(data, "sensitivity", w, dict, {})
    _check_known(sens, ["set", "factors", "mechanical"], w + "sensitivity.")
    sset = _get(sens, "set", w + "sensitivity.", str, sets[0].name)
    if sset not in {s.name for s in sets}:
        raise PlanError(f"{w}sensitivity.set: no set {sset!r}")
    factors = tuple(float(x) for x in _get(sens, "factors", w + "sensitivity.", list, [0.5, 0.79, 1.0, 1.26, 2.0]))
    if not factors or any(not (f > 0) for f in factors):
        raise PlanError(f"{w}sensitivity.factors: need positive factors, got {list(factors)}")
    mech = tuple(_get(sens, "mechanical", w + "sensitivity.", list, []))
    for k in mech:
        if k not in NUMERIC_KEYS:
            raise PlanError(f"{w}sensitivity.mechanical: {k!r} is not a numeric model key")
    return Plan(
        name=name, rig=rig_name, ride=ride, objectives=names, roll_mode=roll_mode, reference=reference,
        sets=tuple(sets), method=method, budget=ints["budget"], quick_budget=ints["quick_budget"],
        population=ints["population"], seed=ints["seed"], batch_size=ints["batch_size"], sensitivity_set=sset,
        sensitivity_factors=factors, sensitivity_mechanical=mech, source=source, rig_params=rig,
    )


def _variable(v: Any, where: str) -> Variable:
    if not isinstance(v, dict):
        raise PlanError(f"{where[:-1]}: expected {{key, lower, upper, scale}}, got {v!r}")
    _check_known(v, ["key", "lower", "upper", "scale"], where)
    key = _get(v, "key", where, str)
    if key not in NUMERIC_KEYS:
        raise PlanError(f"{where}key: {key!r} is not a numeric key of the impedance model")
    lo = float(_get(v, "lower", where, (int, float)))
    hi = float(_get(v, "upper", where, (int, float)))
    scale = _get(v, "scale", where, str, "linear")
    if scale not in ("log", "linear"):
        raise PlanError(f"{where}scale: {scale!r} is not one of log, linear")
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise PlanError(f"{where}lower/upper: need lower < upper, got {lo!r}, {hi!r}")
    if scale == "log" and lo <= 0:
        raise PlanError(f"{where}lower: a log-scaled variable needs lower > 0, got {lo!r}")
    return Variable(key, lo, hi, scale)  # type: ignore[arg-type]


def load_plan(plan: str | Path = "thesis-ch8", rig: RigParams | str | None = None, overrides: Sequence[str] = ()) -> Plan:
    """Read and validate a plan file, or an embedded plan by name (``thesis-ch8``)."""
    p = Path(plan)
    if str(plan) in EMBEDDED_PLANS and not p.exists():
        text = resources.files("hisrig.design").joinpath(f"{plan}.toml").read_text(encoding="utf-8")
        source = f"embedded:{plan}"
    else:
        if not p.exists():
            raise PlanError(f"plan {str(plan)!r}: no such file and not an embedded plan ({', '.join(EMBEDDED_PLANS)})")
        text = p.read_text(encoding="utf-8")
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise PlanError(f"plan {source}: not valid TOML: {err}") from err
    return parse_plan(data, source, rig, overrides)
