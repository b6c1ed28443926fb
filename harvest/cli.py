"""The `teasim` command line: a thin layer over the library.

Each subcommand lives in `harvest/commands/<name>.py` and exposes
`register(subparsers)`, which adds its parser and sets `func` to a callable
taking the parsed namespace and returning an exit code.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import pkgutil
import signal
import sys
import threading
from pathlib import Path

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


def command_summaries() -> dict[str, str]:
    """{command: one-line help} read from each command module's `add_parser(NAME, help=...)` without importing it
    (the modules import their config classes, and through them torch and MuJoCo: seconds for `teasim --help`)."""
    out: dict[str, str] = {}
    for info in pkgutil.iter_modules(commands.__path__):
        source = Path(commands.__path__[0], f"{info.name}.py").read_text(encoding="utf-8")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_parser" and node.args \
                    and isinstance(node.args[0], ast.Constant) and node.args[0].value == info.name:
                help_kw = next((k.value for k in node.keywords if k.arg == "help"), None)
                out[info.name] = str(help_kw.value) if isinstance(help_kw, ast.Constant) else ""
    return out


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser. Every subcommand is registered in full, or with `command` given only that one and
    the others listed by name and help (their flags are parsed only when they run)."""
    parser = argparse.ArgumentParser(
        prog="teasim",
        description="Simulation-in-the-loop testbed for robotic harvesting of arbor-type Pu-erh tea.",
    )
    parser.add_argument("--version", action="version", version=f"teasim {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in sorted(command_summaries().items()):
        if command is None or name == command:
            importlib.import_module(f"harvest.commands.{name}").register(sub)
        else:
            sub.add_parser(name, help=help_text)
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
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    parser = build_parser(words[0] if words else "")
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
