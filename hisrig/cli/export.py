"""``hisrig export FILE --out FILE.(parquet|csv)``: decoded SI signals of a recording."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hisrig.cli._common import add_force_argument, add_json_argument, print_json, print_warnings_on_error

TIME_FORMAT = "%.9f"
"""CSV time column [s]: nanosecond resolution, so absolute (epoch) times keep every sample distinct."""

VALUE_FORMAT = "%.9g"
"""CSV signal values: 9 significant digits (above the resolution of any DBC signal)."""


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``export``."""
    p = subparsers.add_parser(
        "export",
        help="decoded SI signals of a recording to Parquet or CSV",
        description="Decode a recording with its DBC (vectorised), write the SI signals aligned "
        "on the fastest message's timestamps, to Parquet or CSV (first column: time [s]). "
        "The output is written atomically; an existing one is kept unless --force.",
    )
    p.add_argument("file", help="recording (.mcap or any python-can log)")
    p.add_argument("--out", required=True, help="output .parquet or .csv")
    p.add_argument("--start", type=float, default=None, help="first time [s]")
    p.add_argument("--end", type=float, default=None, help="end time [s] (exclusive)")
    p.add_argument("--dbc", default=None, help="CAN database (default: the attached one)")
    p.add_argument("--include-counters", action="store_true", help="also export alive counters")
    add_force_argument(p)
    add_json_argument(p)
    p.set_defaults(func=_run)


def write_signals_csv(df: Any, path: str | Path) -> None:
    """Write decoded signals as a CSV of contract §2 (``time`` first, full time resolution)."""
    import numpy as np

    out = df.copy(deep=False)
    out.index = np.char.mod(TIME_FORMAT, np.asarray(df.index, dtype=np.float64))
    out.to_csv(path, index_label="time", float_format=VALUE_FORMAT)


def _run(args: argparse.Namespace) -> int:
    import warnings

    from hisrig.atomic import atomic_output, check_output
    from hisrig.errors import HisrigWarning
    from hisrig.io import open_recording
    from hisrig.io.dbc_check import dbc_coverage, frame_coverage

    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ValueError(f"--out {args.out!r}: expected a .parquet or .csv file")
    check_output(out, force=args.force, inputs=[args.file], option="--out")  # before the work
    with warnings.catch_warnings(record=True) as caught, print_warnings_on_error(caught):
        warnings.simplefilter("always", HisrigWarning)
        with open_recording(args.file, dbc=args.dbc) as rec:
            dbc = rec.dbc
            if dbc is not None:
                start_ns = None if args.start is None else round(args.start * 1e9)
                end_ns = None if args.end is None else round(args.end * 1e9)
                known, unknown = frame_coverage(rec.frames_between(start_ns, end_ns), dbc)
                dbc_coverage(args.file, known, unknown, strict=True, dbc=dbc)
            df = rec.signals(args.start, args.end, include_counters=args.include_counters)
    msgs = [str(w.message) for w in caught if issubclass(w.category, HisrigWarning)]
    for w in caught:
        if not issubclass(w.category, HisrigWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if len(df) == 0:
        raise ValueError(f"{args.file}: no decoded samples in the window to export")
    with atomic_output(out, force=args.force, inputs=[args.file], option="--out") as tmp:
        if suffix == ".parquet":
            df.attrs = {}
            df.to_parquet(tmp)
        else:
            write_signals_csv(df, tmp)
    doc = {"out": str(out), "rows": len(df), "columns": list(df.columns), "warnings": msgs}
    if args.json:
        print_json(doc)
        return 0
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)
    print(f"wrote {len(df)} rows x {len(df.columns)} signals to {out}")
    return 0
