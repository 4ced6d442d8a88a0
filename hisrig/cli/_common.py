"""Helpers shared by the command modules: rig arguments, JSON output, progress bars."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from hisrig.jsondoc import dumps, to_jsonable
from hisrig.model.params import RigParams, load_rig

__all__ = [
    "add_command_group",
    "add_json_argument",
    "add_rig_arguments",
    "format_table",
    "print_json",
    "progress",
    "rig_from_args",
    "to_jsonable",
]

T = TypeVar("T")


def add_command_group(
    subparsers: argparse._SubParsersAction, name: str, *, metavar: str = "SUBCOMMAND", **kwargs: Any
) -> argparse._SubParsersAction:
    """Register the command ``name`` whose subcommand is required; returns its subparsers.

    The chosen subcommand is ``args.NAME_command`` (``-`` in ``name`` as ``_``); ``kwargs`` go to
    ``add_parser`` (``help``, ``description``).
    """
    p = subparsers.add_parser(name, **kwargs)
    sub = p.add_subparsers(dest=f"{name.replace('-', '_')}_command", metavar=metavar)
    sub.required = True
    return sub


def add_rig_arguments(parser: argparse.ArgumentParser) -> None:
    """``--rig R`` and repeatable ``--set KEY=VALUE``."""
    parser.add_argument(
        "--rig", default="uts-half-car", help="rig file (TOML) or embedded rig name [uts-half-car]"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a rig field by dotted key, e.g. hydraulics.valves.cylinder=4e8 (repeatable)",
    )


def rig_from_args(args: argparse.Namespace) -> RigParams:
    """Load the rig named by ``--rig`` with the ``--set`` overrides."""
    return load_rig(args.rig, args.overrides)


def add_force_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--force``: allow replacing existing output files (refused otherwise)."""
    parser.add_argument("--force", action="store_true", help="overwrite existing output files")


def check_outputs(args: argparse.Namespace, *options: str) -> None:
    """Refuse, before any work, the output files of ``options`` (``--plot``, ``--csv``) that exist
    (unless ``--force``); see :func:`hisrig.atomic.check_output`."""
    from hisrig.atomic import check_output

    for opt in options:
        path = getattr(args, opt.lstrip("-").replace("-", "_"), None)
        if path:
            check_output(path, force=bool(getattr(args, "force", False)), option=opt)


@contextlib.contextmanager
def output_file(args: argparse.Namespace, option: str) -> Iterator[Path]:
    """The temporary path to write the file of ``option`` to; renamed into place on success
    (:func:`hisrig.atomic.atomic_output`)."""
    from hisrig.atomic import atomic_output

    path = getattr(args, option.lstrip("-").replace("-", "_"))
    with atomic_output(path, force=bool(getattr(args, "force", False)), option=option) as tmp:
        yield tmp


@contextlib.contextmanager
def print_warnings_on_error(caught: list[Any]) -> Iterator[None]:
    """When the block fails, print the warnings ``caught`` so far as ``warning: ...`` lines on
    stderr before the error propagates (they often explain it: a DBC that is not the recording's
    own, then nothing decodes)."""
    try:
        yield
    except BaseException:
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        raise


def add_json_argument(parser: argparse.ArgumentParser) -> None:
    """``--json``: print one JSON document on stdout and nothing else there."""
    parser.add_argument("--json", action="store_true", help="print the result as one JSON document")


def print_json(obj: Any) -> None:
    """Print ``obj`` as one JSON document on stdout (:func:`hisrig.jsondoc.dumps`, NaN/inf as null)."""
    sys.stdout.write(dumps(obj, indent=2))
    sys.stdout.write("\n")


def progress(iterable: Iterable[T], *, total: int | None = None, desc: str = "", enabled: bool = True) -> Iterator[T]:
    """A tqdm progress bar on stderr when available (and stderr is a terminal or forced)."""
    if not enabled:
        yield from iterable
        return
    try:
        from tqdm import tqdm
    except ImportError:
        yield from iterable
        return
    yield from tqdm(iterable, total=total, desc=desc, file=sys.stderr, leave=False, dynamic_ncols=True)


def format_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A plain fixed-width text table."""
    cells = [[str(h) for h in headers]] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v == 0 or 1e-3 <= abs(v) < 1e5:
            return f"{v:.4g}"
        return f"{v:.3e}"
    return str(v)
