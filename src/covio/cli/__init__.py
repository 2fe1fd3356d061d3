"""The ``covio`` command. Thin: each command's module parses its arguments and calls the library.

The commands are a static table (:data:`covio.cli.commands.COMMANDS`: name, module, one-line
help). Each module defines ``register(subparsers)``, which adds its parser and sets ``func``
(called with the parsed namespace, returning an exit code). ``covio --help`` is built from the
table alone; ``covio CMD ...`` imports only ``covio.cli.CMD`` (and what it needs), so torch is
imported only by the commands that run networks.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from covio import __version__
from covio.cli.commands import COMMANDS, Command, find_command
from covio.errors import CovioError, OptionError

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

# Module names under covio.cli, in the order they appear in `covio --help`.
SUBCOMMANDS = [command.module for command in COMMANDS]

# The OS errors that name a path the user gave (a missing checkpoint, an unreadable image, a
# file where a folder belongs): reported as one line when they carry a file name.
_USER_OS_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)


def _chosen_command(argv: Sequence[str]) -> Command | None:
    """The command that ``argv`` runs: its first word that is not an option (the top level
    has only ``--help`` and ``--version``, which take no value)."""
    for word in argv:
        if not word.startswith("-"):
            return find_command(word)
    return None


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``covio`` parser. ``argv=None``: every command's full parser (each module imported;
    for tests and the CLI reference). With ``argv``: only the command it names gets its full
    parser, the others are entries in ``covio --help`` (nothing of theirs imported)."""
    parser = argparse.ArgumentParser(
        prog="covio",
        description="Online continual learning for visual-inertial odometry (CoVIO).",
    )
    parser.add_argument("--version", action="version", version=f"covio {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = None if argv is None else _chosen_command(argv)
    for command in COMMANDS:
        if argv is None or command is chosen:
            importlib.import_module(f"covio.cli.{command.module}").register(subparsers)
        else:
            subparsers.add_parser(command.name, help=command.help, aliases=list(command.aliases))
    return parser


def _command_name(args: argparse.Namespace) -> str:
    """``covio data info``-style name of the command that ran, for error messages."""
    words = ["covio", str(args.command)]
    for key in (
        "data_command",
        "checkpoint_command",
        "export_command",
        "buffer_command",
        "ros2_command",
    ):
        if getattr(args, key, None):
            words.append(str(getattr(args, key)))
    return " ".join(words)


def _os_error_message(exc: OSError) -> str:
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

    Exit status:

    * 0: success.
    * 1: a user error, reported as one line ``covio CMD: error: MESSAGE`` on stderr: a
      :class:`covio.errors.CovioError` (the library's user-facing errors: ``DataError``,
      ``CheckpointError``, ``EvaluationError``, ...), or a ``FileNotFoundError``,
      ``PermissionError``, ``IsADirectoryError`` or ``NotADirectoryError`` that names a file
      (a path the user gave that is missing, unreadable or of the wrong kind), as
      ``PATH: REASON``.
    * 2: a usage error: argparse's (it exits with ``SystemExit(2)``), a required option given
      under no spelling, or a :class:`covio.errors.OptionError`.
    * 130: interrupted (Ctrl-C); 141: stdout closed by its reader (a pipe into ``head``),
      quietly.

    Any other exception is a bug and keeps its traceback — a ``ValueError`` too: the library
    raises a ``CovioError`` subclass for bad input. ``COVIO_TRACEBACK=1`` shows the traceback
    of user errors too.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(argv)
        args = parser.parse_args(argv)
    except KeyboardInterrupt:  # while the command's modules were still being imported
        print("covio: interrupted", file=sys.stderr)
        return 130
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    from covio.cli.options import check_required_options

    name = _command_name(args)
    missing = check_required_options(args)
    if missing is not None:
        print(f"{name}: error: {missing}", file=sys.stderr)
        return 2
    command = find_command(args.command)
    if command is not None and command.torch:
        from covio.accel import tune_allocator

        tune_allocator()  # the commands' processes keep freed tensor memory (see covio.accel)
    debug = os.environ.get("COVIO_TRACEBACK", "") not in ("", "0")
    show_export_progress(name)
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return status
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except (CovioError, *_USER_OS_ERRORS) as exc:
        if debug or (isinstance(exc, OSError) and exc.filename is None):
            raise
        if isinstance(exc, OSError):
            message = _os_error_message(exc)
        else:
            message = str(exc).strip() or type(exc).__name__
        print(f"{name}: error: {' '.join(message.split())}", file=sys.stderr)
        return 2 if isinstance(exc, OptionError) else 1


class _Stderr(logging.Handler):
    """``PREFIX: message`` on whatever ``sys.stderr`` is when a record comes."""

    def __init__(self, prefix: str) -> None:
        super().__init__(logging.INFO)
        self.prefix = prefix

    def emit(self, record: logging.LogRecord) -> None:
        print(f"{self.prefix}: {record.getMessage()}", file=sys.stderr)


def show_export_progress(prefix: str) -> None:
    """Let ``covio.export``'s INFO lines through to stderr: a command that exports or quantises
    PoseNet's encoder for ONNX Runtime (``--predictor-backend auto``, the default of ``covio run
    --async`` and ``covio ros2 node``) says so, instead of pausing silently for the 15–20 s of a
    first export."""
    logger = logging.getLogger("covio.export")
    for handler in [h for h in logger.handlers if isinstance(h, _Stderr)]:
        logger.removeHandler(handler)  # one per process: the last command's prefix
    logger.addHandler(_Stderr(prefix))
    logger.setLevel(logging.INFO)


if __name__ == "__main__":
    sys.exit(main())
