"""``hisrig recover FILE.mcap --out FILE.mcap``: salvage a truncated or damaged recording."""

from __future__ import annotations

import argparse

from hisrig.cli._common import add_json_argument, print_json


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``recover``."""
    p = subparsers.add_parser(
        "recover",
        help="salvage a truncated or damaged MCAP recording",
        description="Copy every intact record (schemas, channels, metadata, attachments and the "
        "messages of every complete chunk, and the intact start of a chunk the file ends in) of a "
        "truncated or damaged MCAP file into a new, valid, indexed MCAP file that records what was "
        "lost.  Nothing to recover is an error.",
    )
    p.add_argument("file", help="damaged .mcap")
    p.add_argument("--out", required=True, help="output .mcap (must differ from FILE)")
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hisrig.io import recover_mcap

    rep = recover_mcap(args.file, args.out)
    doc = {
        "out": args.out,
        "messages": rep.messages,
        "frames": rep.frames,
        "lost_chunks": rep.chunks_lost,
        "lost_bytes": rep.lost_bytes,
        "lost_time_s": rep.lost_time_s,
        "lost_spans_s": [[a / 1e9, b / 1e9] for a, b in rep.lost_spans],
        "salvaged_bytes": rep.salvaged_bytes,
        "was_complete": rep.was_complete,
        "problems": list(rep.problems),
    }
    if args.json:
        print_json(doc)
        return 0
    state = "was intact" if rep.was_complete and not rep.problems else "was damaged"
    print(f"{args.file} {state}: wrote {rep.messages} messages ({rep.frames} CAN frames) to {args.out}")
    print(f"lost: {rep.chunks_lost} chunk(s), {rep.lost_bytes} bytes, {rep.lost_time_s:.3f} s of log time")
    for p in rep.problems:
        print(f"  {p}")
    return 0
