"""The `tendonplan` command line: one sub-command module per pipeline stage."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from tendonplan import interrupts
from tendonplan.cli.common import OneLineParser
from tendonplan.errors import TendonplanError

# Each module defines `register(subparsers)`; its sub-commands set `func(args) -> int`.
COMMAND_MODULES = ("arm", "scene", "analyze", "ik", "plan", "time", "check", "stops", "inspect", "design",
                   "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(  # sub-parsers inherit its class, so every error is one line
        prog="tendonplan",
        description=(
            "Motion and inspection planning for tendon-driven, self-insulating robot arms "
            "that inspect live high-voltage cables in power tunnels. Units: metres, radians "
            "(unless --deg), kilograms, newtons, seconds."
        ),
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks for errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"tendonplan.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"tendonplan.cli.{name}":
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        # SIGINT/SIGTERM raise Interrupted, also out of an IPOPT solve that swallowed them.
        with interrupts.handling():
            return int(args.func(args) or 0)
    except TendonplanError as exc:
        if args.debug:
            raise
        print(f"tendonplan: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        return _stopped(exc)
    except BrokenPipeError:
        # The reader went away (`| head`): stop quietly, and keep Python's exit flush quiet too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _stopped(exc: KeyboardInterrupt) -> int:
    """One line, no traceback (even with --debug: the user asked to stop); 130 SIGINT, 143 SIGTERM."""
    code = interrupts.exit_code(exc)
    print(interrupts.message(code - 128), file=sys.stderr)
    return code


def run() -> None:
    """Console-script entry point."""
    # For the whole process: a signal during start-up or interpreter exit is handled as well.
    interrupts.install()
    try:
        code = main()
    except KeyboardInterrupt as exc:  # during the imports and parsing, before main's own `try`
        code = _stopped(exc)
    if "ompl" in sys.modules:
        # OMPL 2's nanobind bindings report reference "leaks" at interpreter teardown, dozens of
        # lines on the user's terminal: everything is written, so leave without the teardown.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
