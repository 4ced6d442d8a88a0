"""``hisrig export FILE --out FILE.(parquet|csv)``: decoded SI signals of a recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from hisrig.cli._common import add_json_argument, print_json


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``export``."""
    p = subparsers.add_parser(
        "export",
        help="decoded SI signals of a recording to Parquet or CSV",
        description="Decode a recording with its DBC (vectorised), write the SI signals aligned "
        "on the fastest message's timestamps, to Parquet or CSV (first column: time [s]).",
    )
    p.add_argument("file", help="recording (.mcap or any python-can log)")
    p.add_argument("--out", required=True, help="output .parquet or .csv")
    p.add_argument("--start", type=float, default=None, help="first time [s]")
    p.add_argument("--end", type=float, default=None, help="end time [s] (exclusive)")
    p.add_argument("--dbc", default=None, help="CAN database (default: the attached one)")
    p.add_argument("--include-counters", action="store_true", help="also export alive counters")
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hisrig.io import open_recording

    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ValueError(f"--out {args.out!r}: expected a .parquet or .csv file")
    with open_recording(args.file, dbc=args.dbc) as rec:
        df = rec.signals(args.start, args.end, include_counters=args.include_counters)
    if suffix == ".parquet":
        df.attrs = {}
        df.to_parquet(out)
    else:
        df.to_csv(out, index_label="time", float_format="%.9g")
    doc = {"out": str(out), "rows": len(df), "columns": list(df.columns)}
    if args.json:
        print_json(doc)
        return 0
    print(f"wrote {len(df)} rows x {len(df.columns)} signals to {out}")
    return 0
