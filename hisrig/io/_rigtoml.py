"""Rig parameters to TOML text and back (for the ``rig.toml`` attachment of a recording)."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

from hisrig.model.params import RigParams, load_rig


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def dict_to_toml(data: dict[str, Any]) -> str:
    """A nested mapping (tables as dicts) as TOML text."""
    lines: list[str] = []

    def emit(table: dict[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        tables = {k: v for k, v in table.items() if isinstance(v, dict)}
        if prefix and (scalars or not tables):
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in tables.items():
            emit(v, f"{prefix}.{_key(k)}" if prefix else _key(k))

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def rig_to_toml(rig: RigParams) -> str:
    """The resolved rig (overrides applied) as a rig TOML file."""
    return dict_to_toml(rig.to_dict())


def rig_from_toml(text: str) -> RigParams:
    """Load a rig from TOML text (validated like any rig file)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "rig.toml"
        p.write_text(text, encoding="utf-8")
        rig = load_rig(p)
    return rig
