"""The `teasim` command line: a thin layer over the library.

Each subcommand lives in `harvest/commands/<name>.py` and exposes
`register(subparsers)`, which adds its parser and sets `func` to a callable
taking the parsed namespace and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import signal
import sys
import threading

import sim  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)
from harvest import commands
from sim.errors import TeasimError


def version() -> str:
    """The installed teasim version."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _v

    try:
        return _v("teasim")
    except PackageNotFoundError:  # running from a source tree
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="teasim",
        description="Simulation-in-the-loop testbed for robotic harvesting of arbor-type Pu-erh tea.",
    )
    parser.add_argument("--version", action="version", version=f"teasim {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        module = importlib.import_module(f"harvest.commands.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def _terminate(signum: int, frame) -> None:
    """SIGTERM unwinds like Ctrl-C, so every half-built output is removed and earlier results stay."""
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `teasim` console script."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        return _run(argv)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a flag argparse refused (its message names the flag): the exit code
        return exc.code if isinstance(exc.code, int) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except TeasimError as exc:
        print(f"teasim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an --out that is a file, a read-only or full disk, a missing input file
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"teasim {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # half-built outputs were removed on the way out; earlier results are intact
        print(f"teasim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
