"""The ``dynmanip`` command: one argparse parser with a subcommand per module.

Each subcommand lives in its own module, which exposes ``register(subparsers)``: it adds its
parser to ``subparsers`` and sets ``func`` (called with the parsed arguments; returns the exit
status, None meaning 0).  A module named in :data:`SUBCOMMAND_MODULES` that does not exist
(yet) is skipped, so adding a subcommand is one line here; any other import error is raised.

Bad input (a missing file, an unknown name) raises :class:`dynmanip_core.UsageError`; the
command prints ``dynmanip <command>: error: <message>`` and exits with status 2, as argparse
does for malformed arguments.

>>> main(["--help"])  # doctest: +SKIP
"""
from __future__ import annotations

import argparse
import importlib
import sys

from dynmanip_core import UsageError

SUBCOMMAND_MODULES = [
    "dynmanip_core.cli_simulate",  # dynmanip simulate
    "dynmanip_core.cli_plan",  # dynmanip plan
    "dynmanip_ros.cli_ros",  # dynmanip bringup, dynmanip demo
]


def load_subcommands(names=None) -> list:
    """Import the subcommand modules that exist; a module that is missing itself is skipped
    (a missing dependency *inside* a module is an error and is raised)."""
    modules = []
    for name in SUBCOMMAND_MODULES if names is None else names:
        try:
            modules.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
    return modules


def build_parser(names=None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dynmanip",
        description="Dynamic nonprehensile manipulation with a one-joint arm (Lynch and "
                    "Mason 1996): plan, simulate and run tasks.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in load_subcommands(names):
        module.register(subparsers)
    return parser


def main(argv=None) -> int:
    """Run ``dynmanip`` with ``argv`` (default: the process's arguments); returns the exit
    status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        status = func(args)
    except UsageError as exc:
        print(f"dynmanip {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0 if status is None else int(status)


if __name__ == "__main__":
    sys.exit(main())
