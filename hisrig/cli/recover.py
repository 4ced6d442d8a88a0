"""``hisrig recover FILE.mcap --out FILE.mcap``: salvage a truncated or damaged recording."""

from __future__ import annotations

import argparse

from hisrig.cli._common import add_force_argument, add_json_argument, print_json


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
    p.add_argument("--out", required=True, help="output .mcap (must differ from FILE; written atomically)")
    add_force_argument(p)
    add_json_argument(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hisrig.atomic import atomic_output
    from hisrig.io import recover_mcap

    with atomic_output(args.out, force=args.force, inputs=[args.file], option="--out") as tmp:
        rep = recover_mcap(args.file, tmp)
    doc = {
        "out": args.out,
        "messages": rep.messages,
        "frames": rep.frames,
        "lost_chunks": rep.chunks_lost,
        "lost_bytes": rep.lost_bytes,
        "lost_time_s": rep.lost_time_s,
        "lost_spans_s": [[a / 1e9, b / 1e9] for a, b in rep.lost_spans],
        "salvaged_bytes": rep.salvaged_bytes,
        "salvaged_frames": rep.salvaged_frames,
        "lost_record_bytes": rep.lost_record_bytes,
        "was_complete": rep.was_complete,
        "problems": list(rep.problems),
    }
    if args.json:
        print_json(doc)
        return 0
    state = "was intact" if rep.was_complete and not rep.problems else "was damaged"
    print(f"{args.file} {state}: wrote {rep.messages} messages ({rep.frames} CAN frames) to {args.out}")
    if rep.salvaged_bytes:
        print(
            f"salvaged: {rep.salvaged_frames} CAN frames ({rep.salvaged_bytes} record bytes) from the intact "
            "start of the chunk the file ends in"
        )
    spans = ", ".join(f"{a / 1e9:.6f}..{b / 1e9:.6f}" for a, b in rep.lost_spans)
    cut = f", {rep.lost_record_bytes} record bytes of the cut-off chunk" if rep.lost_record_bytes else ""
    print(
        f"lost: {rep.lost_time_s:.3f} s of log time{f' ({spans} s)' if spans else ''}; "
        f"{rep.chunks_lost} chunk(s) and {rep.lost_bytes} bytes of the file{cut}"
    )
    for p in rep.problems:
        print(f"  {p}")
    return 0
