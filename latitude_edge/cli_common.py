"""Shared plumbing for the two command-line tools.

Each subcommand is a module exposing ``HELP: str``, ``add_arguments(parser)`` and
``run(args) -> int``; a tool lists its subcommands by name and module path, so adding a command
touches one line. Only the chosen command's module is imported (``serve --help`` must not pay
for torch), except for the tool's own ``--help``, which lists them all. Errors that users can fix (bad input files, bad options) are raised as
:class:`UserError` and printed without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence


class UserError(Exception):
    """An error caused by the user's input; printed as ``error: <message>`` with exit code 2."""


def run_tool(prog: str, description: str, commands: dict[str, str], argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` for ``prog`` whose subcommands are ``{name: module path}``; run one."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    wanted = [chosen] if chosen in commands else list(commands)
    modules = {}
    for name in wanted:
        mod = importlib.import_module(commands[name])
        modules[name] = mod
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def size_argument(text: str) -> tuple[int, int]:
    """argparse ``type=`` for ``WIDTHxHEIGHT`` (positive integers, pixels) -> ``(width, height)``."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 480x240), got {text!r}") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"expected a positive size, got {text!r}")
    return w, h
