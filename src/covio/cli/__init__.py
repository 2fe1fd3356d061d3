"""The ``covio`` command. Thin: each subcommand module parses its arguments and calls the library.

Each module listed in :data:`SUBCOMMANDS` defines ``register(subparsers)``, which adds its parser
and sets ``func`` (called with the parsed namespace, returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from covio import __version__
from covio.data.frame import DataError

# Module names under covio.cli, in the order they appear in `covio --help`.
SUBCOMMANDS = [
    "synth",
    "demo",
    "evaluate",
    "report",
    "checkpoint",
    "infer",
    "pretrain",
    "adapt",
    "run",
    "data",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="covio",
        description="Online continual learning for visual-inertial odometry (CoVIO).",
    )
    parser.add_argument("--version", action="version", version=f"covio {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"covio.cli.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from covio.accel import tune_allocator

    tune_allocator()  # the commands' processes keep freed tensor memory (see covio.accel)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except DataError as exc:
        print(f"covio {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
