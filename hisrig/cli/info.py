"""``hisrig info FILE [--json]``: what a recording holds."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hisrig.cli._common import add_json_argument, format_table, print_json, print_warnings_on_error


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``info``."""
    p = subparsers.add_parser(
        "info",
        help="what a recording holds (MCAP or any python-can log)",
        description="Frames, duration, losses, topics, metadata, frame rates per id and bus load "
        "of a recording. Truncated or damaged MCAP files are read as far as they are intact.",
    )
    p.add_argument("file", help="recording: .mcap, .blf, .asc, .trc, .csv, .log")
    p.add_argument(
        "--bitrate",
        type=float,
        default=None,
        help="nominal bit rate for the bus load [bit/s] (default: the recording's, else the rig's, else 1e6)",
    )
    p.add_argument(
        "--data-bitrate",
        type=float,
        default=None,
        help="CAN FD data-phase bit rate [bit/s] for frames with bit-rate switch",
    )
    p.add_argument("--dbc", default=None, help="CAN database (default: the attached one)")
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import warnings

    from hisrig.errors import HisrigWarning
    from hisrig.io import open_recording
    from hisrig.io.dbc_check import dbc_coverage, frame_coverage

    with warnings.catch_warnings(record=True) as caught, print_warnings_on_error(caught):
        warnings.simplefilter("always", HisrigWarning)
        rec = open_recording(args.file, dbc=args.dbc)
        try:
            info = rec.info(bitrate=args.bitrate, data_bitrate=args.data_bitrate)
            dbc = rec.dbc
            if dbc is not None:
                # a DBC asked for by --dbc that decodes nothing is an error; the default one
                # (the rig's, for a foreign log) only a warning: info still describes the frames
                known, unknown = frame_coverage(rec.frames, dbc)
                dbc_coverage(args.file, known, unknown, strict=args.dbc is not None, dbc=dbc)
        finally:
            rec.close()
    info["warnings"] = [str(w.message) for w in caught if issubclass(w.category, HisrigWarning)]
    if args.json:
        print_json(info)
        return 0
    _print_text(info)
    return 0


def _print_text(info: dict[str, Any]) -> None:
    load = info["bus_load_percent"]
    print(f"{info['path']}  ({info['format']})")
    print(f"frames      {info['frames']}")
    print(f"duration    {info['duration_s']:.6g} s")
    print(f"dropped     {info['dropped']}")
    print(f"bus load    {'-' if load is None else f'{load:.3g} %'} at {info['bitrate']:.6g} bit/s")
    peak = info.get("bus_load_peak_percent")
    if peak is not None:
        print(f"bus load    {peak:.3g} % peak (busiest 100 ms)")
    if info["channels"]:
        print(f"channels    {', '.join(info['channels'])}")
    rows = [[k, v["name"] or "(not in DBC)", v["frames"], v["rate_hz"] or 0.0] for k, v in info["rates_hz"].items()]
    if rows:
        print()
        print(format_table(["id", "message", "frames", "rate [Hz]"], rows))
    print()
    print(
        format_table(
            ["topic", "messages", "encoding"],
            [[t, v["messages"], v["encoding"]] for t, v in info["topics"].items()],
        )
    )
    losses = info["losses"]
    print()
    print("losses")
    for k, v in losses.items():
        if k == "file_damage":
            for kk, vv in v.items():
                if kk == "problems":
                    for p in vv:
                        print(f"  problem: {p}")
                elif kk == "recovered_from":
                    if vv:
                        t = "unknown" if vv["lost_time_s"] is None else f"{vv['lost_time_s']:.3f}"
                        print(
                            f"  recovered from: {vv['source']} ({t} s of log time, {vv['lost_chunks']} "
                            f"chunk(s), {vv['lost_bytes']} bytes of the file and {vv['lost_record_bytes'] or 0} "
                            f"record bytes of a cut-off chunk lost; {vv['salvaged_frames'] or 0} frames "
                            "salvaged from it)"
                        )
                        for a, b in vv["lost_spans_s"]:
                            print(f"  lost log time of the source: {a:.6f} .. {b:.6f} s")
                        for p in vv["problems"]:
                            print(f"  problem of the source: {p}")
                elif kk == "lost_spans_s":
                    for a, b in vv:
                        print(f"  lost log time: {a:.6f} .. {b:.6f} s")
                else:
                    print(f"  {kk}: {vv}")
        else:
            print(f"  {k}: {v}")
    if info["metadata"]:
        print()
        print("metadata")
        for name, data in info["metadata"].items():
            print(f"  [{name}]")
            for k, v in data.items():
                print(f"    {k} = {v}")
    if info["attachments"]:
        print()
        print("attachments")
        for name, a in info["attachments"].items():
            print(f"  {name}  {a['media_type']}  {a['bytes']} bytes")
    for w in info["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
