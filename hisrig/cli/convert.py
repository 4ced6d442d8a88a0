"""``hisrig convert IN OUT``: between MCAP and python-can's log formats, by suffix."""

from __future__ import annotations

import argparse
import sys

from hisrig.cli._common import add_force_argument, add_json_argument, print_json


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``convert``."""
    p = subparsers.add_parser(
        "convert",
        help="convert between MCAP and python-can log formats (.blf .asc .trc .csv .log)",
        description="Convert a CAN recording by suffix: .mcap <-> .blf .asc .trc .csv .log "
        "(python-can's readers and writers). What a target format cannot hold is counted in "
        "warnings. OUT is written atomically; an existing OUT is kept unless --force.",
    )
    p.add_argument("input", help="input recording")
    p.add_argument("output", help="output recording (its suffix selects the writer)")
    p.add_argument("--rig", default=None, help="rig to attach when writing MCAP (name or TOML)")
    p.add_argument("--dbc", default=None, help="DBC to attach when writing MCAP")
    add_force_argument(p)
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hisrig.io.convert import convert

    rep = convert(args.input, args.output, rig=args.rig, dbc=args.dbc, force=args.force)
    if args.json:
        print_json(rep)
        return 0
    print(f"{args.input} -> {args.output}: {rep['frames']} frames")
    for w in rep["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0
