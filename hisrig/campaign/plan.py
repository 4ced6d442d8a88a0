"""Campaign plans: a rig, then an ordered list of tests with their options and conditions.

A plan is a TOML document (see ``default_plan.toml`` for a complete example)::

    name = "my-campaign"
    description = "free text"

    [rig]
    rig = "uts-half-car"          # a rig file path (relative to the plan file) or an embedded name
    set = ["simulator.seal_friction=1.0"]   # --set style overrides applied to every test

    [masses.config2]              # optional named mass configurations (vehicle.* keys)
    sprung_mass = 1150.0
    roll_inertia = 470.0

    [defaults]                    # optional: default test options for every test
    settle = 0.5
    [defaults.conditions]         # optional: default conditions for every test
    mean_pressure = 20.0e5

    [[tests]]
    name = "fd-valves"            # unique; [A-Za-z0-9_.-]+
    kind = "free-decay"           # free-decay | sine | stepped-sine | sweep | random | multisine | idle
    duration = 6.0
    [tests.conditions]
    mean_pressure = 10.0e5        # [Pa] gauge -> hydraulics.mean_pressure
    arrangement = "anti-oppositional"

Test options mirror ``hisrig record --test``: ``amplitude`` [m], ``frequency`` [Hz] (sine),
``f_start`` / ``f_end`` [Hz] (sweep, stepped-sine, random), ``duration`` [s] (the excitation or
the decay record), ``settle`` [s], ``ramp`` [s], ``steps`` (stepped-sine), ``sweep``
(``log``/``linear``), ``decay`` (``pulse``/``release``/``step``), ``force`` [N], ``pulse`` [s],
``roll_arm`` [m] (free-decay pulse), ``tail`` [s] and ``seed`` (random programs and multisines).
A ``multisine`` takes ``amplitude`` as its RMS [m], ``f_start`` / ``f_end``, ``period`` [s],
``periods`` (steady periods per realisation), ``realisations`` and ``transient_periods``; its
``duration`` follows from them.

Conditions become rig overrides (dotted keys of the rig file):

==================  ===========================================  ================================
condition           rig override(s)                              note
==================  ===========================================  ================================
``mean_pressure``   ``hydraulics.mean_pressure``                 [Pa] gauge
``arrangement``     ``hydraulics.arrangement``
``hydraulics``      ``false`` -> ``hydraulics.arrangement =      hydraulic system disconnected
                    "none"``
``valves``          ``false`` -> ``hydraulics.valves.cylinder``  damper valves removed: an open
                    and ``.accumulator`` = 0                     passage (R = 0) in the model and
                                                                 in the simulator
``line_diameter``   ``hydraulics.line.diameter``                 [m]
``mass``            ``vehicle.*`` keys of ``[masses.NAME]``      mass configuration
``set``             any ``KEY=VALUE`` strings                    applied last
==================  ===========================================  ================================

Every error names the test and the key, e.g. ``test 'fd-valves' (tests[2]): conditions.valves:
expected true or false, got 'no'``.  :func:`parse_plan` is pure (no file access besides loading the
rig it names); :func:`load_plan` reads a file or the embedded ``default`` plan.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from hisrig.drivers.trajectories import DEFAULT_DT, MIN_SAMPLES_PER_CYCLE
from hisrig.errors import HisrigError, RigFileError
from hisrig.model.params import RigParams, load_rig, parse_override

_F_MAX_HZ = 1.0 / (DEFAULT_DT * MIN_SAMPLES_PER_CYCLE)
"""Highest commanded frequency a plan may ask for [Hz] (the programs' own bound)."""

__all__ = [
    "EMBEDDED_PLANS",
    "FORCED_KINDS",
    "TEST_KINDS",
    "CampaignPlan",
    "PlanError",
    "TestSpec",
    "load_plan",
    "parse_plan",
    "rig_config_label",
]

TEST_KINDS = ("free-decay", "sine", "stepped-sine", "sweep", "random", "multisine", "idle")
"""Test kinds (as ``hisrig record --test``)."""

FORCED_KINDS = ("sine", "stepped-sine", "sweep", "random", "multisine")
"""Kinds that drive the pad and give transmissibilities."""

EMBEDDED_PLANS = ("default", "examples", "bla")
"""Plans shipped in ``hisrig/campaign`` (``<name>_plan.toml``): the thesis campaign of ``hisrig demo``,
the example recordings of ``recordings/examples``, and the multisine check of the best linear
approximation (quadratic against linear valves on the simulated rig)."""

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

# option -> (type, check); numbers are SI
_FLOAT_POSITIVE = ("amplitude", "frequency", "f_start", "f_end", "duration", "pulse", "period")
_MULTISINE_INTS = {"periods": 1, "realisations": 1, "transient_periods": 0}
_FLOAT_NON_NEGATIVE = ("settle", "ramp", "tail")
_OPTION_KEYS = (
    "amplitude",
    "frequency",
    "f_start",
    "f_end",
    "duration",
    "settle",
    "ramp",
    "steps",
    "sweep",
    "decay",
    "force",
    "pulse",
    "roll_arm",
    "tail",
    "seed",
    "period",
    "periods",
    "realisations",
    "transient_periods",
)
_CONDITION_KEYS = ("mean_pressure", "arrangement", "hydraulics", "valves", "line_diameter", "mass", "set")
_TEST_KEYS = ("name", "kind", "description", "conditions", *_OPTION_KEYS)
_TOP_KEYS = ("name", "description", "rig", "masses", "defaults", "tests")
_MASS_KEYS = ("sprung_mass", "roll_inertia", "unsprung_mass", "half_track")
_OPTION_DEFAULTS: dict[str, Any] = {
    "amplitude": 0.002,
    "duration": 10.0,
    "settle": 0.5,
    "ramp": 0.5,
    "steps": 8,
    "sweep": "log",
    "force": 1000.0,
    "pulse": 0.05,
    "roll_arm": 0.25,
    "tail": 0.0,
}


class PlanError(HisrigError, ValueError):
    """A campaign plan is invalid: the message names the test and the key."""


@dataclass(frozen=True, slots=True)
class TestSpec:
    """One test of a plan.

    Attributes
    ----------
    index : int
        Position in the plan (0-based).
    name : str
        Unique test name (used in file names).
    kind : str
        One of :data:`TEST_KINDS`.
    options : Mapping[str, Any]
        Test options with defaults filled in (SI: m, Hz, s, N).
    conditions : Mapping[str, Any]
        The conditions as written (after plan defaults).
    overrides : Mapping[str, Any]
        Rig overrides (dotted key -> value) for this test, plan-wide ``[rig] set`` included.
    rig : RigParams
        The resolved rig of the test.
    description : str
    """

    __test__ = False  # not a pytest class

    index: int
    name: str
    kind: str
    options: Mapping[str, Any]
    conditions: Mapping[str, Any]
    overrides: Mapping[str, Any]
    rig: RigParams
    description: str = ""

    @property
    def forced(self) -> bool:
        """True for tests that drive the pad (transmissibility tests)."""
        return self.kind in FORCED_KINDS

    @property
    def planned_duration_s(self) -> float:
        """Approximate recorded length [s] (excitation, settle before/after, tail)."""
        o = self.options
        d = float(o["duration"]) + float(o["tail"])
        if self.kind == "idle":
            return d
        extra = 2.0 * float(o["settle"])
        if self.kind == "free-decay":
            extra = float(o["settle"]) * (2.0 if o.get("decay") == "step" else 1.0) + float(o["pulse"])
        return d + extra

    @property
    def config_label(self) -> str:
        """Short rig-configuration label for file names, e.g. ``ao-15bar-d13.3``."""
        return rig_config_label(self.rig, self.conditions)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly description (kept in the campaign index)."""
        return {
            "index": self.index,
            "name": self.name,
            "kind": self.kind,
            "description": self.description,
            "options": dict(self.options),
            "conditions": _plain(self.conditions),
            "overrides": _plain(self.overrides),
        }


@dataclass(frozen=True, slots=True)
class CampaignPlan:
    """A validated campaign plan.

    Attributes
    ----------
    name : str
    description : str
    rig_name : str
        The rig as written (path or embedded name); a relative path is resolved against the plan.
    rig_overrides : tuple of str
        Plan-wide ``--set`` style overrides.
    tests : tuple of TestSpec
        In run order.
    source : str
        Where the plan came from (path or ``embedded:default``).
    text : str
        The TOML text (for the index and its hash).
    """

    name: str
    description: str
    rig_name: str
    rig_overrides: tuple[str, ...]
    tests: tuple[TestSpec, ...]
    source: str = ""
    text: str = field(default="", repr=False)

    @property
    def digest(self) -> str:
        """SHA-256 of the resolved test list (names, kinds, options, overrides): the resume key."""
        doc = json.dumps([t.to_dict() for t in self.tests], sort_keys=True, default=str)
        return hashlib.sha256(doc.encode()).hexdigest()

    def test(self, name: str) -> TestSpec:
        """The test called ``name``."""
        for t in self.tests:
            if t.name == name:
                return t
        raise KeyError(f"{name=} is not a test of plan {self.name!r} ({[t.name for t in self.tests]})")

    @property
    def planned_duration_s(self) -> float:
        """Sum of the tests' planned record lengths [s]."""
        return sum(t.planned_duration_s for t in self.tests)


# ----------------------------------------------------------------------------- helpers


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def rig_config_label(rig: RigParams, conditions: Mapping[str, Any] | None = None) -> str:
    """A short label of a rig configuration for file names.

    ``ao`` / ``as`` / ``nohis`` for the arrangement, the mean pressure in bar, the line diameter in
    mm, ``novalves`` when both valve coefficients are 0 and the mass configuration name if any.
    """
    h = rig.hydraulics
    arr = {"anti-oppositional": "ao", "anti-synchronous": "as", "none": "nohis"}[h.arrangement]
    parts = [arr]
    if h.arrangement != "none":
        parts.append(f"{h.mean_pressure / 1e5:g}bar")
        parts.append(f"d{h.line.diameter * 1e3:g}")
        if h.valves.cylinder == 0 and h.valves.accumulator == 0:
            parts.append("novalves")
    mass = (conditions or {}).get("mass")
    if mass:
        parts.append(str(mass))
    return "-".join(parts)


def _where(i: int, name: str | None) -> str:
    return f"test {name!r} (tests[{i}])" if name else f"tests[{i}]"


def _number(where: str, key: str, value: Any, *, positive: bool = False, non_negative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise PlanError(f"{where}: {key}: expected a finite number, got {value!r}")
    v = float(value)
    if positive and not v > 0:
        raise PlanError(f"{where}: {key}: must be > 0, got {value!r}")
    if non_negative and not v >= 0:
        raise PlanError(f"{where}: {key}: must be >= 0, got {value!r}")
    return v


def _options(where: str, kind: str, raw: Mapping[str, Any]) -> dict[str, Any]:
    """Validate and complete the test options of one test."""
    opts = dict(_OPTION_DEFAULTS)
    for key, value in raw.items():
        if key in _FLOAT_POSITIVE:
            opts[key] = _number(where, key, value, positive=True)
        elif key in _FLOAT_NON_NEGATIVE:
            opts[key] = _number(where, key, value, non_negative=True)
        elif key in ("force", "roll_arm"):
            opts[key] = _number(where, key, value)
        elif key in _MULTISINE_INTS:
            if isinstance(value, bool) or not isinstance(value, int) or value < _MULTISINE_INTS[key]:
                raise PlanError(f"{where}: {key}: expected an integer >= {_MULTISINE_INTS[key]}, got {value!r}")
            opts[key] = int(value)
        elif key in ("steps", "seed"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise PlanError(f"{where}: {key}: expected an integer, got {value!r}")
            if key == "steps" and value < 1:
                raise PlanError(f"{where}: {key}: must be >= 1, got {value!r}")
            opts[key] = int(value)
        elif key == "sweep":
            if value not in ("log", "linear"):
                raise PlanError(f"{where}: sweep: {value!r} is not one of 'log', 'linear'")
            opts[key] = value
        elif key == "decay":
            if value not in ("pulse", "release", "step"):
                raise PlanError(f"{where}: decay: {value!r} is not one of 'pulse', 'release', 'step'")
            opts[key] = value
    # kind-specific consistency (as hisrig record)
    if kind == "sine":
        if "f_start" in raw or "f_end" in raw:
            raise PlanError(f"{where}: f_start/f_end are for sweep, stepped-sine and random; sine takes frequency")
        opts.setdefault("frequency", 2.0)
    elif kind in ("sweep", "stepped-sine", "random", "multisine"):
        if "frequency" in raw:
            raise PlanError(f"{where}: frequency: kind {kind!r} takes f_start/f_end, not frequency")
        opts.setdefault("f_start", 0.5)
        opts.setdefault("f_end", 20.0)
        if not opts["f_start"] < opts["f_end"] and kind in ("random", "multisine"):
            raise PlanError(f"{where}: f_start: must be below f_end ({opts['f_end']!r}), got {opts['f_start']!r}")
        if max(opts["f_start"], opts["f_end"]) > _F_MAX_HZ:
            raise PlanError(f"{where}: f_end: {max(opts['f_start'], opts['f_end'])!r} Hz: at most {_F_MAX_HZ:g} Hz "
                            f"is commanded faithfully ({MIN_SAMPLES_PER_CYCLE} samples per cycle of the "
                            f"{DEFAULT_DT * 1e3:g} ms command cycle)")
    elif "frequency" in raw or "f_start" in raw or "f_end" in raw:
        raise PlanError(f"{where}: frequency/f_start/f_end: not options of kind {kind!r}")
    if kind == "sine" and opts["frequency"] > _F_MAX_HZ:
        raise PlanError(f"{where}: frequency: {opts['frequency']!r} Hz: at most {_F_MAX_HZ:g} Hz is commanded "
                        f"faithfully ({MIN_SAMPLES_PER_CYCLE} samples per cycle of the {DEFAULT_DT * 1e3:g} ms "
                        "command cycle)")
    if kind != "free-decay":
        for key in ("decay", "pulse", "roll_arm"):
            if key in raw:
                raise PlanError(f"{where}: {key}: only for kind 'free-decay'")
    if kind != "multisine":
        for key in ("period", *_MULTISINE_INTS):
            if key in raw:
                raise PlanError(f"{where}: {key}: only for kind 'multisine'")
    else:
        if "duration" in raw:
            raise PlanError(f"{where}: duration: a multisine's follows from period, periods, realisations "
                            "and transient_periods")
        opts.setdefault("period", 20.0)
        opts.setdefault("periods", 5)
        opts.setdefault("realisations", 1)
        opts.setdefault("transient_periods", 1)
        if opts["periods"] < 2 and opts["realisations"] < 2:
            raise PlanError(f"{where}: periods: need two periods or two realisations for a variance")
        opts["duration"] = opts["realisations"] * (
            (opts["transient_periods"] + opts["periods"]) * opts["period"] + 2 * opts["ramp"])
    if kind != "stepped-sine" and "steps" in raw:
        raise PlanError(f"{where}: steps: only for kind 'stepped-sine'")
    if kind == "stepped-sine" and opts["duration"] / opts["steps"] < 1.0:
        raise PlanError(
            f"{where}: duration: {opts['duration']!r} s over {opts['steps']} steps leaves dwells under 1 s"
        )
    return opts


def _overrides(
    where: str,
    conditions: Mapping[str, Any],
    masses: Mapping[str, Mapping[str, Any]],
) -> dict[str, Any]:
    """Translate test conditions into rig overrides (dotted key -> value)."""
    out: dict[str, Any] = {}
    unknown = sorted(set(conditions) - set(_CONDITION_KEYS))
    if unknown:
        raise PlanError(
            f"{where}: conditions.{unknown[0]}: unknown condition (known: {', '.join(_CONDITION_KEYS)})"
        )
    if "mean_pressure" in conditions:
        out["hydraulics.mean_pressure"] = _number(where, "conditions.mean_pressure", conditions["mean_pressure"])
    if "arrangement" in conditions:
        arr = conditions["arrangement"]
        choices = ("anti-oppositional", "anti-synchronous", "none")
        if arr not in choices:
            raise PlanError(
                f"{where}: conditions.arrangement: {arr!r} is not one of {', '.join(repr(c) for c in choices)}"
            )
        out["hydraulics.arrangement"] = arr
    if "hydraulics" in conditions:
        hyd = conditions["hydraulics"]
        if not isinstance(hyd, bool):
            raise PlanError(f"{where}: conditions.hydraulics: expected true or false, got {hyd!r}")
        if not hyd:
            if out.get("hydraulics.arrangement", "none") != "none":
                raise PlanError(
                    f"{where}: conditions.hydraulics: false contradicts arrangement "
                    f"{out['hydraulics.arrangement']!r} (hydraulics = false means arrangement 'none')"
                )
            out["hydraulics.arrangement"] = "none"
        elif out.get("hydraulics.arrangement") == "none":
            raise PlanError(f"{where}: conditions.hydraulics: true contradicts arrangement 'none'")
    if "valves" in conditions:
        valves = conditions["valves"]
        if not isinstance(valves, bool):
            raise PlanError(f"{where}: conditions.valves: expected true or false, got {valves!r}")
        if not valves:
            out["hydraulics.valves.cylinder"] = 0.0
            out["hydraulics.valves.accumulator"] = 0.0
    if "line_diameter" in conditions:
        out["hydraulics.line.diameter"] = _number(
            where, "conditions.line_diameter", conditions["line_diameter"], positive=True
        )
    if "mass" in conditions:
        mass = conditions["mass"]
        if not isinstance(mass, str) or mass not in masses:
            raise PlanError(
                f"{where}: conditions.mass: {mass!r} is not a mass configuration of the plan "
                f"(defined: {', '.join(sorted(masses)) or 'none; add a [masses.NAME] table'})"
            )
        for key, value in masses[mass].items():
            out[f"vehicle.{key}"] = value
    if "set" in conditions:
        items = conditions["set"]
        if isinstance(items, str) or not isinstance(items, list):
            raise PlanError(f"{where}: conditions.set: expected a list of 'KEY=VALUE' strings, got {items!r}")
        for item in items:
            if not isinstance(item, str):
                raise PlanError(f"{where}: conditions.set: expected 'KEY=VALUE' strings, got {item!r}")
            try:
                key, value = parse_override(item)
            except RigFileError as err:
                raise PlanError(f"{where}: conditions.set: {err}") from err
            out[key] = value
    return out


def _merge(defaults: Mapping[str, Any], own: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(defaults)
    out.update(own)
    return out


def parse_plan(
    text: str,
    *,
    source: str = "<plan>",
    base_dir: str | Path | None = None,
    rig_overrides: Sequence[str] = (),
) -> CampaignPlan:
    """Parse and validate a campaign plan.

    Parameters
    ----------
    text : str
        The plan as TOML.
    source : str
        Name used in messages and the index (a path or ``embedded:NAME``).
    base_dir : path, optional
        Directory a relative ``[rig] rig`` path is resolved against (the plan's folder).
    rig_overrides : sequence of str
        Extra ``KEY=VALUE`` overrides applied after the plan's own ``[rig] set``
        (``hisrig campaign run --set``).

    Returns
    -------
    CampaignPlan

    Raises
    ------
    PlanError
        Naming the test and the key, for any invalid, unknown or inconsistent entry (including a
        rig override the rig file rejects).
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise PlanError(f"plan {source}: not valid TOML: {err}") from err
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise PlanError(f"plan {source}: {unknown[0]}: unknown key (known: {', '.join(_TOP_KEYS)})")
    stem = Path(source).stem if source else ""
    name = doc.get("name", stem if _NAME_RE.match(stem) else "campaign")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise PlanError(f"plan {source}: name: expected a name of letters, digits, '_', '.', '-', got {name!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise PlanError(f"plan {source}: description: expected a string, got {description!r}")

    rig_table = doc.get("rig", {})
    if isinstance(rig_table, str):
        rig_table = {"rig": rig_table}
    if not isinstance(rig_table, Mapping):
        raise PlanError(f"plan {source}: rig: expected a table or a rig name, got {rig_table!r}")
    bad = sorted(set(rig_table) - {"rig", "set"})
    if bad:
        raise PlanError(f"plan {source}: rig.{bad[0]}: unknown key (known: rig, set)")
    rig_name = rig_table.get("rig", "uts-half-car")
    if not isinstance(rig_name, str):
        raise PlanError(f"plan {source}: rig.rig: expected a path or an embedded rig name, got {rig_name!r}")
    rig_ref: str | Path = rig_name
    if base_dir is not None and not Path(rig_name).is_absolute() and (Path(base_dir) / rig_name).exists():
        rig_ref = Path(base_dir) / rig_name
    base_set = rig_table.get("set", [])
    if isinstance(base_set, str) or not isinstance(base_set, list) or not all(isinstance(s, str) for s in base_set):
        raise PlanError(f"plan {source}: rig.set: expected a list of 'KEY=VALUE' strings, got {base_set!r}")
    base_set = [*base_set, *rig_overrides]
    try:
        base_items = dict(parse_override(s) for s in base_set)
        load_rig(rig_ref, base_items)
    except RigFileError as err:
        raise PlanError(f"plan {source}: rig: {err}") from err

    masses = doc.get("masses", {})
    if not isinstance(masses, Mapping):
        raise PlanError(f"plan {source}: masses: expected tables [masses.NAME], got {masses!r}")
    for mname, mtable in masses.items():
        if not isinstance(mtable, Mapping):
            raise PlanError(f"plan {source}: masses.{mname}: expected a table, got {mtable!r}")
        badm = sorted(set(mtable) - set(_MASS_KEYS))
        if badm:
            raise PlanError(
                f"plan {source}: masses.{mname}.{badm[0]}: unknown key (known: {', '.join(_MASS_KEYS)})"
            )

    defaults = doc.get("defaults", {})
    if not isinstance(defaults, Mapping):
        raise PlanError(f"plan {source}: defaults: expected a table, got {defaults!r}")
    bad = sorted(set(defaults) - set(_OPTION_KEYS) - {"conditions"})
    if bad:
        raise PlanError(
            f"plan {source}: defaults.{bad[0]}: unknown key (known: conditions, {', '.join(_OPTION_KEYS)})"
        )
    default_conditions = defaults.get("conditions", {})
    if not isinstance(default_conditions, Mapping):
        raise PlanError(f"plan {source}: defaults.conditions: expected a table, got {default_conditions!r}")
    default_options = {k: v for k, v in defaults.items() if k != "conditions"}

    raw_tests = doc.get("tests")
    if not isinstance(raw_tests, list) or not raw_tests:
        raise PlanError(f"plan {source}: tests: expected at least one [[tests]] table")
    tests: list[TestSpec] = []
    seen: set[str] = set()
    for i, raw in enumerate(raw_tests):
        if not isinstance(raw, Mapping):
            raise PlanError(f"plan {source}: {_where(i, None)}: expected a table, got {raw!r}")
        tname = raw.get("name")
        if not isinstance(tname, str) or not _NAME_RE.match(tname):
            raise PlanError(
                f"plan {source}: {_where(i, None)}: name: expected a name of letters, digits, '_', '.', '-', "
                f"got {tname!r}"
            )
        where = f"plan {source}: {_where(i, tname)}"
        if tname in seen:
            raise PlanError(f"{where}: name: duplicate test name {tname!r}")
        seen.add(tname)
        badt = sorted(set(raw) - set(_TEST_KEYS))
        if badt:
            raise PlanError(f"{where}: {badt[0]}: unknown key (known: {', '.join(_TEST_KEYS)})")
        kind = raw.get("kind")
        if kind not in TEST_KINDS:
            raise PlanError(f"{where}: kind: {kind!r} is not one of {', '.join(TEST_KINDS)}")
        # defaults apply only where they make sense for the kind
        inherited = {
            k: v
            for k, v in default_options.items()
            if _applies(k, str(kind))
        }
        options = _options(where, str(kind), _merge(inherited, {k: raw[k] for k in _OPTION_KEYS if k in raw}))
        cond_raw = raw.get("conditions", {})
        if not isinstance(cond_raw, Mapping):
            raise PlanError(f"{where}: conditions: expected a table, got {cond_raw!r}")
        conditions = _merge(default_conditions, cond_raw)
        if "hydraulics" in cond_raw and "arrangement" not in cond_raw and cond_raw["hydraulics"] is False:
            conditions.pop("arrangement", None)  # hydraulics = false overrides a default arrangement
        overrides = {**base_items, **_overrides(where, conditions, masses)}
        try:
            rig = load_rig(rig_ref, overrides)
        except RigFileError as err:
            raise PlanError(f"{where}: conditions: {err}") from err
        desc = raw.get("description", "")
        if not isinstance(desc, str):
            raise PlanError(f"{where}: description: expected a string, got {desc!r}")
        tests.append(
            TestSpec(
                index=i,
                name=tname,
                kind=str(kind),
                options=options,
                conditions=conditions,
                overrides=overrides,
                rig=rig,
                description=desc,
            )
        )
    return CampaignPlan(
        name=name,
        description=description,
        rig_name=str(rig_ref),
        rig_overrides=tuple(base_set),
        tests=tuple(tests),
        source=source,
        text=text,
    )


def _applies(key: str, kind: str) -> bool:
    if key in ("frequency",):
        return kind == "sine"
    if key in ("f_start", "f_end"):
        return kind in ("sweep", "stepped-sine", "random", "multisine")
    if key in ("period", *_MULTISINE_INTS):
        return kind == "multisine"
    if key == "duration":
        return kind != "multisine"
    if key in ("decay", "pulse", "roll_arm"):
        return kind == "free-decay"
    if key == "steps":
        return kind == "stepped-sine"
    return True


def load_plan(plan: str | Path = "default", *, rig_overrides: Sequence[str] = ()) -> CampaignPlan:
    """Load a plan file, or the embedded plan ``default``.

    Parameters
    ----------
    plan : str or Path
        A TOML path, or the name of an embedded plan (:data:`EMBEDDED_PLANS`).
    rig_overrides : sequence of str
        Extra ``KEY=VALUE`` rig overrides for every test.

    Raises
    ------
    PlanError
        The file is missing or invalid (the message names the test and key).
    """
    path = Path(plan)
    if str(plan) in EMBEDDED_PLANS and not path.exists():
        text = resources.files("hisrig.campaign").joinpath(f"{plan}_plan.toml").read_text(encoding="utf-8")
        return parse_plan(text, source=f"embedded:{plan}", rig_overrides=rig_overrides)
    if not path.is_file():
        raise PlanError(
            f"plan {str(plan)!r}: no such file and not an embedded plan (embedded: {', '.join(EMBEDDED_PLANS)})"
        )
    return parse_plan(
        path.read_text(encoding="utf-8"), source=str(path), base_dir=path.parent, rig_overrides=rig_overrides
    )
