"""Rig description: TOML rig files (docs/contract.md §1) loaded into typed, validated, immutable parameters.

A rig is one TOML file.  :func:`load_rig` accepts a path or the name of an embedded rig
(``uts-half-car``), applies ``--set KEY=VALUE`` overrides by dotted key, and validates every value:
an out-of-range, inconsistent, unknown or missing field raises :class:`~hisrig.errors.RigFileError`
naming the dotted key and the reason.

All quantities are SI; pressures in the file are gauge.  The parameter objects are frozen
dataclasses; :meth:`RigParams.with_values` makes a modified copy (used by fitting and sweeps) and
:meth:`RigParams.to_dict` gives the nested mapping that ``hisrig rig show --json`` prints.

Tables not listed in the contract:

``[simulator]``
    Options of the nonlinear time-domain simulated rig (:mod:`hisrig.sim`).  Kept here as a frozen
    mapping and validated by :mod:`hisrig.sim`; the impedance model ignores it.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal, cast, get_args, get_type_hints

from hisrig.errors import HisrigWarning, RigFileError

Arrangement = Literal["anti-oppositional", "anti-synchronous", "none"]
LineModel = Literal["dissipative", "linear-friction", "lossless"]
Orientation = Literal["rod-up", "rod-down"]

EMBEDDED_RIGS = ("uts-half-car",)
"""Names of the rigs shipped in ``hisrig/data``."""

# ----------------------------------------------------------------------------- checks


_SI_MIN, _SI_MAX = 1e-12, 1e15
"""Magnitudes a rig quantity may take [SI]: far beyond any rig, inside what the model's arithmetic holds."""


def _positive(v: Any) -> str | None:
    if not v > 0:
        return "must be > 0"
    if not _SI_MIN <= v <= _SI_MAX:
        return f"must lie in [{_SI_MIN:g}, {_SI_MAX:g}] (SI units): the model cannot be evaluated beyond"
    return None


def _non_negative(v: Any) -> str | None:
    if not v >= 0:
        return "must be >= 0"
    return None if v == 0 else _positive(v)


def _polytropic(v: Any) -> str | None:
    return None if 1.0 <= v <= 1.67 else "must lie in [1.0, 1.67] (isothermal .. monatomic adiabatic)"


def _pressure_gauge(v: Any) -> str | None:
    return None if v > -101325.0 else "must be above -101325 Pa gauge (vacuum)"


def _pair(check: Callable[[Any], str | None]) -> Callable[[Any], str | None]:
    def _check(v: Any) -> str | None:
        for side, x in zip(("left", "right"), v, strict=True):
            msg = check(x)
            if msg:
                return f"{side} value {x!r} {msg}"
        return None

    return _check


def _meta(unit: str, check: Callable[[Any], str | None] | None = None, doc: str = "") -> Any:
    return field(metadata={"unit": unit, "check": check, "doc": doc})


# ----------------------------------------------------------------------------- tables


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """Mechanical subsystem (4-DOF roll-plane half-car). Pairs are ``(left, right)``."""

    sprung_mass: float = _meta("kg", _positive)
    roll_inertia: float = _meta("kg m^2", _positive)
    unsprung_mass: tuple[float, float] = _meta("kg", _pair(_positive))
    half_track: tuple[float, float] = _meta("m", _pair(_positive))
    spring_stiffness: tuple[float, float] = _meta("N/m", _pair(_non_negative))
    spring_damping: tuple[float, float] = _meta("N s/m", _pair(_non_negative))
    tyre_stiffness: tuple[float, float] = _meta("N/m", _pair(_positive))
    tyre_damping: tuple[float, float] = _meta("N s/m", _pair(_non_negative))


@dataclass(frozen=True, slots=True)
class FluidParams:
    """Hydraulic oil."""

    density: float = _meta("kg/m^3", _positive)
    viscosity: float = _meta("Pa s", _positive)
    bulk_modulus: float = _meta("Pa", _positive, "effective, line wall compliance included")
    line_model: LineModel = _meta("")

    @property
    def wave_speed(self) -> float:
        """Lossless wave speed ``sqrt(beta/rho)`` [m/s]."""
        return math.sqrt(self.bulk_modulus / self.density)

    @property
    def kinematic_viscosity(self) -> float:
        """``mu / rho`` [m^2/s]."""
        return self.viscosity / self.density


@dataclass(frozen=True, slots=True)
class CylinderParams:
    """Double-acting strut cylinder (identical at both wheel stations)."""

    bore: float = _meta("m", _positive)
    rod: float = _meta("m", _positive)
    orientation: Orientation = _meta("")
    chamber_volume_top: float = _meta("m^3", _non_negative)
    chamber_volume_bottom: float = _meta("m^3", _non_negative)

    @property
    def area_piston(self) -> float:
        """Full-bore area ``pi D^2/4`` [m^2]."""
        return math.pi * self.bore**2 / 4.0

    @property
    def area_rod(self) -> float:
        """Rod area [m^2]."""
        return math.pi * self.rod**2 / 4.0

    @property
    def area_top(self) -> float:
        """Effective area facing the top chamber [m^2] (annulus for ``rod-up``)."""
        if self.orientation == "rod-up":
            return self.area_piston - self.area_rod
        return self.area_piston

    @property
    def area_bottom(self) -> float:
        """Effective area facing the bottom chamber [m^2] (annulus for ``rod-down``)."""
        if self.orientation == "rod-up":
            return self.area_piston
        return self.area_piston - self.area_rod


@dataclass(frozen=True, slots=True)
class LineParams:
    """Hydraulic line of each circuit (cylinder port to cylinder port)."""

    diameter: float = _meta("m", _positive, "inner diameter")
    length: float = _meta("m", _positive)

    @property
    def area(self) -> float:
        """Bore area of the line [m^2]."""
        return math.pi * self.diameter**2 / 4.0


@dataclass(frozen=True, slots=True)
class ValveParams:
    """Linear loss coefficients of the damper valves."""

    cylinder: float = _meta("Pa s/m^3", _non_negative, "each cylinder-port damper valve")
    accumulator: float = _meta("Pa s/m^3", _non_negative, "each accumulator damper valve")
    cylinder_position: float = _meta("m", _non_negative, "from the cylinder port along the line")


@dataclass(frozen=True, slots=True)
class AccumulatorParams:
    """Gas-charged accumulator of each circuit."""

    gas_volume: float = _meta("m^3", _positive, "gas volume at pre-charge")
    precharge: float = _meta("Pa", _pressure_gauge, "gauge")
    polytropic_index: float = _meta("", _polytropic)
    position: float = _meta("m", _non_negative, "along the line from the circuit's left cylinder")


@dataclass(frozen=True, slots=True)
class HydraulicsParams:
    """The interconnected hydraulic system: two circuits of identical layout."""

    arrangement: Arrangement = _meta("")
    mean_pressure: float = _meta("Pa", _pressure_gauge, "gauge")
    fluid: FluidParams = _meta("")
    cylinder: CylinderParams = _meta("")
    line: LineParams = _meta("")
    valves: ValveParams = _meta("")
    accumulator: AccumulatorParams = _meta("")

    @property
    def accumulator_active(self) -> bool:
        """False when the mean pressure is at or below the pre-charge (accumulator bottomed out)."""
        return self.mean_pressure > self.accumulator.precharge

    def warn_bottomed_accumulator(self, stacklevel: int = 2) -> None:
        """Warn (:class:`~hisrig.errors.HisrigWarning`) when the accumulators of a hydraulic
        arrangement are bottomed out (:attr:`accumulator_active` false): they add no gas
        compliance to the model."""
        if self.arrangement != "none" and not self.accumulator_active:
            warnings.warn(
                "mean_pressure <= accumulator precharge: the accumulator is bottomed out and adds no "
                "gas compliance",
                HisrigWarning,
                stacklevel=stacklevel + 1,
            )


@dataclass(frozen=True, slots=True)
class BushingParams:
    """Series rubber top mount of each strut; ``stiffness = 0`` means rigid."""

    stiffness: float = _meta("N/m", _non_negative)
    damping: float = _meta("N s/m", _non_negative)

    @property
    def rigid(self) -> bool:
        """True for a rigid mount (no bushing)."""
        return self.stiffness == 0.0


@dataclass(frozen=True, slots=True)
class CanParams:
    """CAN side of the rig."""

    dbc: str = _meta("", None, "CAN database, relative to the rig file or embedded")
    bitrate: int = _meta("bit/s", _positive)


@dataclass(frozen=True, slots=True)
class RigParams:
    """A complete, validated rig description (docs/contract.md §1).

    Attributes
    ----------
    name : str
        Rig name.
    vehicle, hydraulics, bushing, can
        The tables of the rig file.
    simulator : Mapping[str, Any]
        The optional ``[simulator]`` table (read-only), validated by :mod:`hisrig.sim`.
    source : str or None
        Where the rig was loaded from (a path, ``embedded:NAME``, or None when built in code).
    """

    name: str = _meta("")
    vehicle: VehicleParams = _meta("")
    hydraulics: HydraulicsParams = _meta("")
    bushing: BushingParams = _meta("")
    can: CanParams = _meta("")
    simulator: Mapping[str, Any] = field(
        default_factory=lambda: types.MappingProxyType({}), metadata={"optional": True}
    )
    source: str | None = field(default=None, compare=False, metadata={"internal": True})

    # -- derived geometry ---------------------------------------------------------------
    @property
    def strut_matrix(self) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
        """``L`` of docs/impedance-model.md §2.1: strut extensions ``Delta = L x``, x = [y_s, theta, y_1, y_2]."""
        b1, b2 = self.vehicle.half_track
        return ((1.0, b1, -1.0, 0.0), (1.0, -b2, 0.0, -1.0))

    def to_dict(self) -> dict[str, Any]:
        """The resolved rig as a nested mapping exactly like the TOML (for ``rig show --json``)."""
        return _to_dict(self)

    def with_values(self, values: Mapping[str, Any]) -> RigParams:
        """A validated copy with dotted keys replaced, e.g. ``{"hydraulics.valves.cylinder": 4e8}``."""
        data = self.to_dict()
        for key, value in values.items():
            _set_dotted(data, key, value)
        return _build(RigParams, data, "", source=self.source)

    def get(self, key: str) -> Any:
        """Value of a dotted key, e.g. ``rig.get("hydraulics.valves.cylinder")``."""
        obj: Any = self
        for part in key.split("."):
            if isinstance(obj, Mapping):
                if part not in obj:
                    raise RigFileError(f"{key}: no such key")
                obj = obj[part]
            elif dataclasses.is_dataclass(obj) and part in _field_names(type(obj)):
                obj = getattr(obj, part)
            else:
                raise RigFileError(f"{key}: no such key")
        return obj


# ----------------------------------------------------------------------------- building


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if not f.metadata.get("internal")]


def _to_dict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out: dict[str, Any] = {}
        for f in dataclasses.fields(obj):
            if f.metadata.get("internal"):
                continue
            value = getattr(obj, f.name)
            if f.metadata.get("optional") and not value:
                continue
            out[f.name] = _to_dict(value)
        return out
    if isinstance(obj, Mapping):
        return {k: _to_dict(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return [_to_dict(v) for v in obj]
    return obj


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return types.MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = get_type_hints(cls)
    return _HINTS[cls]


def _coerce(key: str, hint: Any, value: Any) -> Any:
    """Check the type of one value against its annotation and convert ints to floats."""
    origin = getattr(hint, "__origin__", None)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise RigFileError(f"{key}: expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise RigFileError(f"{key}: must be finite, got {value!r}")
        return v
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
            raise RigFileError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if hint is str:
        if not isinstance(value, str):
            raise RigFileError(f"{key}: expected a string, got {value!r}")
        return value
    if origin is Literal:
        choices = get_args(hint)
        if value not in choices:
            raise RigFileError(
                f"{key}: {value!r} is not one of {', '.join(repr(c) for c in choices)}"
            )
        return value
    if origin is tuple:
        n = len(get_args(hint))
        if isinstance(value, int | float) and not isinstance(value, bool):
            value = [value] * n  # a scalar sets both sides
        if not isinstance(value, list | tuple) or len(value) != n:
            raise RigFileError(f"{key}: expected [left, right] (a list of {n} numbers), got {value!r}")
        return tuple(_coerce(f"{key}[{i}]", a, v) for i, (a, v) in enumerate(zip(get_args(hint), value, strict=True)))
    raise RigFileError(f"{key}: unsupported type {hint!r}")  # pragma: no cover


def _build(cls: type, data: Any, prefix: str, source: str | None = None) -> Any:
    if not isinstance(data, Mapping):
        raise RigFileError(f"{prefix or '<rig>'}: expected a table, got {data!r}")
    hints = _hints(cls)
    names = _field_names(cls)
    unknown = sorted(set(data) - set(names))
    if unknown:
        where = prefix or "top level"
        raise RigFileError(
            f"{(prefix + '.') if prefix else ''}{unknown[0]}: unknown key in {where} "
            f"(known: {', '.join(names)})"
        )
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.metadata.get("internal"):
            continue
        key = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in data:
            if f.metadata.get("optional"):
                continue
            raise RigFileError(f"{key}: missing")
        hint = hints[f.name]
        value = data[f.name]
        if dataclasses.is_dataclass(hint):
            kwargs[f.name] = _build(cast(type, hint), value, key)
            continue
        if f.metadata.get("optional"):
            if not isinstance(value, Mapping):
                raise RigFileError(f"{key}: expected a table, got {value!r}")
            kwargs[f.name] = _freeze(value)
            continue
        value = _coerce(key, hint, value)
        check = f.metadata.get("check")
        if check is not None:
            msg = check(value)
            if msg:
                raise RigFileError(f"{key}: {msg}, got {value!r}")
        kwargs[f.name] = value
    if cls is RigParams:
        kwargs["source"] = source
    obj = cls(**kwargs)
    _check_consistency(obj, prefix)
    return obj


def _check_consistency(obj: Any, prefix: str) -> None:
    p = (prefix + ".") if prefix else ""
    if isinstance(obj, CylinderParams) and obj.rod >= obj.bore:
        raise RigFileError(f"{p}rod: must be smaller than the bore ({obj.bore!r} m), got {obj.rod!r}")
    if isinstance(obj, HydraulicsParams):
        length = obj.line.length
        if obj.accumulator.position > length:
            raise RigFileError(
                f"{p}accumulator.position: {obj.accumulator.position!r} m lies beyond the line "
                f"length {length!r} m"
            )
        if 2.0 * obj.valves.cylinder_position > length:
            raise RigFileError(
                f"{p}valves.cylinder_position: {obj.valves.cylinder_position!r} m puts the two "
                f"cylinder valves of a circuit past each other on a {length!r} m line"
            )


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    if not all(parts):
        raise RigFileError(f"{key}: not a dotted key")
    node = data
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            if parts[0] == "simulator":
                nxt = node[part] = {}
            else:
                raise RigFileError(f"{key}: no table {'.'.join(parts[: i + 1])!r}")
        if not isinstance(nxt, dict):
            raise RigFileError(f"{key}: {'.'.join(parts[: i + 1])!r} is not a table")
        node = nxt
    if parts[-1] not in node and parts[0] != "simulator":
        raise RigFileError(f"{key}: no such key")
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one ``KEY=VALUE`` override; VALUE is read as a TOML value, or else as a bare string.

    Examples
    --------
    >>> parse_override("hydraulics.valves.cylinder=4e8")
    ('hydraulics.valves.cylinder', 400000000.0)
    >>> parse_override("hydraulics.arrangement=anti-synchronous")
    ('hydraulics.arrangement', 'anti-synchronous')
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise RigFileError(f"--set {text!r}: expected KEY=VALUE")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def _read_toml(rig: str | Path) -> tuple[dict[str, Any], str]:
    text_path = Path(rig)
    if text_path.suffix == "" and str(rig) in EMBEDDED_RIGS and not text_path.exists():
        data = resources.files("hisrig.data").joinpath(f"{rig}.toml").read_text(encoding="utf-8")
        source = f"embedded:{rig}"
    else:
        if not text_path.exists():
            raise RigFileError(
                f"rig {str(rig)!r}: no such file and not an embedded rig "
                f"(embedded: {', '.join(EMBEDDED_RIGS)})"
            )
        source = str(text_path)
        try:
            data = text_path.read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            raise RigFileError(f"rig {source}: not a TOML text file (byte {err.start} is not UTF-8)") from err
    try:
        return tomllib.loads(data), source
    except tomllib.TOMLDecodeError as err:
        raise RigFileError(f"rig {source}: not valid TOML: {err}") from err


def load_rig(
    rig: str | Path = "uts-half-car",
    overrides: Iterable[str] | Mapping[str, Any] = (),
) -> RigParams:
    """Load and validate a rig description.

    Parameters
    ----------
    rig : str or Path
        A path to a TOML rig file, or the name of an embedded rig (``"uts-half-car"``).
    overrides : iterable of "KEY=VALUE" strings, or mapping of dotted key to value
        ``--set`` overrides applied before validation.

    Returns
    -------
    RigParams

    Raises
    ------
    RigFileError
        With the dotted key and the reason, for any invalid, missing or unknown value.
    """
    data, source = _read_toml(rig)
    items = overrides.items() if isinstance(overrides, Mapping) else map(parse_override, overrides)
    for key, value in items:
        _set_dotted(data, key, value)
    return cast(RigParams, _build(RigParams, data, "", source=source))


def default_rig() -> RigParams:
    """The embedded ``uts-half-car`` rig."""
    return load_rig("uts-half-car")


def resolve_dbc_path(rig: RigParams) -> Path:
    """Path of the rig's CAN database: relative to the rig file, else the embedded one."""
    name = rig.can.dbc
    if rig.source and not rig.source.startswith("embedded:"):
        candidate = Path(rig.source).parent / name
        if candidate.exists():
            return candidate
    if Path(name).is_absolute() and Path(name).exists():
        return Path(name)
    embedded = resources.files("hisrig.data").joinpath(Path(name).name)
    if embedded.is_file():
        return Path(str(embedded))
    raise RigFileError(f"can.dbc: {name!r} not found next to the rig file nor embedded")
