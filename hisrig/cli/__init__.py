"""The ``hisrig`` command line (docs/contract.md §3).

Each command lives in its own module of this package, which exports ``add_subparser(subparsers)``
and keeps its heavy imports inside the function that runs the command.  Commands are listed
explicitly in :data:`COMMANDS`.  A command whose module cannot be imported (a missing optional
extra) still appears and fails with an actionable ``error:`` message.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings
from collections.abc import Sequence

from hisrig.errors import HisrigError

COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("demo", "demo", "run the whole simulated test campaign of the default rig, with a report"),
    ("rig", "rig", "show the resolved rig description"),
    ("model", "model", "impedance model: modes, FRFs, ride indices, sensitivity sweeps"),
    ("check", "check", "pre-test check: go/no-go per signal, losses, bus load, the actuator's answer"),
    ("record", "record", "acquire (and drive the actuator) to an MCAP log"),
    ("info", "info", "what a recording holds"),
    ("replay", "replay", "play a recording onto a bus"),
    ("convert", "convert", "convert between MCAP and python-can log formats"),
    ("export", "export", "decoded signals of a recording to Parquet or CSV"),
    ("recover", "recover", "salvage a truncated or damaged recording"),
    ("identify", "identify", "free-decay modal fit, transmissibility estimation"),
    ("fit", "fit", "fit effective valve loss coefficients against the impedance model"),
    ("sim", "sim", "simulated rig: compare its modes with the impedance model"),
    ("sim-server", "sim_server", "the simulated rig as a socketcand server on loopback"),
    ("campaign", "campaign", "run and analyse test campaigns"),
    ("optimise", "optimise", "Pareto-optimal designs and sensitivities on the impedance model (thesis ch. 8)"),
)


def _add_unavailable(subparsers: argparse._SubParsersAction, name: str, help_: str, err: Exception) -> None:
    p = subparsers.add_parser(name, help=f"{help_} (unavailable: {err})", add_help=False)
    p.add_argument("rest", nargs=argparse.REMAINDER)

    def _fail(_args: argparse.Namespace) -> int:
        raise HisrigError(
            f"the '{name}' command is unavailable: {err}. "
            "Install hisrig with its extras: pip install 'hisrig[all]'"
        )

    p.set_defaults(func=_fail)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered command."""
    from hisrig import __version__

    parser = argparse.ArgumentParser(
        prog="hisrig",
        description="Test campaigns and identification for a half-car HIS suspension rig.",
    )
    parser.add_argument("--version", action="version", version=f"hisrig {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of 'error:' lines")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name, module, help_ in COMMANDS:
        try:
            mod = importlib.import_module(f"hisrig.cli.{module}")
        except ImportError as err:
            _add_unavailable(subparsers, name, help_, err)
            continue
        mod.add_subparser(subparsers)
    return parser


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: object = None, line: str | None = None) -> None:
    """Warnings as ``warning: ...`` lines on stderr (no source paths)."""
    print(f"warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``hisrig`` command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    with warnings.catch_warnings():
        if not args.debug:
            warnings.showwarning = _show_warning
        try:
            return int(func(args) or 0)
        except KeyboardInterrupt:
            print("error: interrupted", file=sys.stderr)
            return 130
        except (HisrigError, OSError, ValueError) as err:
            if args.debug:
                raise
            print(f"error: {_describe(err)}", file=sys.stderr)
            return 1
        except MemoryError:
            if args.debug:
                raise
            print("error: out of memory: the request is too large for this machine", file=sys.stderr)
            return 1
        except Exception as err:  # no traceback on any path a user can reach
            if args.debug:
                raise
            print(f"error: {type(err).__name__}: {err} (an internal error: please report it; "
                  "--debug shows the traceback)", file=sys.stderr)
            return 1


def _describe(err: BaseException) -> str:
    """An error's message; an OSError names its file (``[Errno 2] ...: 'x'`` becomes ``x: ...``)."""
    if isinstance(err, OSError) and not isinstance(err, HisrigError) and err.strerror:
        names = [str(f) for f in (err.filename, err.filename2) if f is not None]
        return f"{' -> '.join(names)}: {err.strerror}" if names else err.strerror
    return str(err)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
