"""The ``covio`` command. Thin: each subcommand module parses its arguments and calls the library.

Each module listed in :data:`SUBCOMMANDS` defines ``register(subparsers)``, which adds its parser
and sets ``func`` (called with the parsed namespace, returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from covio import __version__
from covio.errors import CovioError, OptionError

# Module names under covio.cli, in the order they appear in `covio --help`.
SUBCOMMANDS = [
    "synth",
    "demo",
    "evaluate",
    "report",
    "buffer",
    "checkpoint",
    "infer",
    "pretrain",
    "adapt",
    "run",
    "experiment",
    "data",
    "export",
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


def _command_name(args: argparse.Namespace) -> str:
    """``covio data info``-style name of the command that ran, for error messages."""
    words = ["covio", str(args.command)]
    for key in ("data_command", "checkpoint_command", "export_command", "buffer_command"):
        if getattr(args, key, None):
            words.append(str(getattr(args, key)))
    return " ".join(words)


def _os_error_message(exc: OSError) -> str:
    if exc.filename is None:
        return str(exc)
    return f"{exc.filename}: {exc.strerror or exc}"


def _quiet_broken_pipe() -> int:
    """The reader of our stdout went away (``covio synth --list | head -1``): end quietly.

    stdout is pointed at /dev/null so that the interpreter's final flush does not fail again.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout without a file descriptor (captured in tests)
        pass
    return 128 + 13  # what a shell reports for a process ended by SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``covio`` command; returns its exit status.

    Exit status: 0 success; 1 a user error (:class:`covio.errors.CovioError`, a ``ValueError``
    from a bad value, a missing or unreadable file), reported as one line
    ``covio CMD: error: MESSAGE`` on stderr; 2 a usage error (argparse, or
    :class:`covio.errors.OptionError`); 130 interrupted (Ctrl-C); 141 stdout closed by its
    reader (a pipe into ``head``), quietly. Any other exception is a bug and keeps its
    traceback; ``COVIO_TRACEBACK=1`` shows the traceback of user errors too.
    """
    from covio.accel import tune_allocator

    tune_allocator()  # the commands' processes keep freed tensor memory (see covio.accel)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    from covio.cli.options import check_required_options

    missing = check_required_options(args)
    if missing is not None:
        print(f"{_command_name(args)}: error: {missing}", file=sys.stderr)
        return 2
    name = _command_name(args)
    debug = os.environ.get("COVIO_TRACEBACK", "") not in ("", "0")
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return status
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except (
        CovioError,
        ValueError,
        FileNotFoundError,
        PermissionError,
        IsADirectoryError,
        NotADirectoryError,
    ) as exc:
        if debug:
            raise
        if isinstance(exc, OSError):
            message = _os_error_message(exc)
        else:
            message = str(exc).strip() or type(exc).__name__
        print(f"{name}: error: {message}", file=sys.stderr)
        return 2 if isinstance(exc, OptionError) else 1


if __name__ == "__main__":
    sys.exit(main())
