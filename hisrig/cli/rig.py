"""``hisrig rig show``: the resolved rig description."""

from __future__ import annotations

import argparse

from hisrig.cli._common import add_command_group, add_json_argument, add_rig_arguments, print_json, rig_from_args


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``rig``."""
    sub = add_command_group(subparsers, "rig", help="rig descriptions")
    show = sub.add_parser("show", help="the resolved rig description (after --set overrides)")
    add_rig_arguments(show)
    add_json_argument(show)
    show.set_defaults(func=_show)


def _show(args: argparse.Namespace) -> int:
    rig = rig_from_args(args)
    data = rig.to_dict()
    if args.json:
        print_json(data)
        return 0
    print(f"# {rig.name}  (from {rig.source})")
    _print_toml(data)
    if not rig.hydraulics.accumulator_active and rig.hydraulics.arrangement != "none":
        print("# warning: mean_pressure <= accumulator precharge: the accumulator is bottomed out")
    return 0


def _print_toml(data: dict, prefix: str = "") -> None:
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    if prefix and scalars:
        print(f"\n[{prefix}]")
    for k, v in scalars.items():
        print(f"{k} = {_toml_value(v)}")
    for k, v in tables.items():
        _print_toml(v, f"{prefix}.{k}" if prefix else k)


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)
