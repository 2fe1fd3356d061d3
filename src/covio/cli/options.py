"""Options shared by the ``covio`` commands, and the rules their names follow.

Rules (apply them to every command):

1. A flag is the library field it sets, ``_`` written ``-``, unit suffix included:
   ``update_cycles`` → ``--update-cycles``, ``min_distance_m`` → ``--min-distance-m``,
   ``learning_rate`` → ``--learning-rate``, ``tolerance_s`` → ``--tolerance-s``.
2. ``--out DIR`` is always a folder (created); a single output file is ``--output FILE``.
   A run directory is an output folder: ``--out DIR`` too.
3. One meaning per flag: ``--source-format`` is the format of a data source (``covio data
   info``'s formats), ``--trajectory-format`` that of a trajectory file (``kitti``/``tum``);
   ``--precision`` is the networks' numeric precision (fp32/bf16/fp16) only.
4. ``--checkpoint CKPT`` names a source model: a covio checkpoint directory, a CL-SLAM or
   Monodepth2 weights folder, a ``.covz`` file or ``shipped`` (:func:`add_checkpoint_option`).
5. ``--no-progress`` turns progress bars off; ``--device``/``--precision`` choose where and how
   the networks run (:func:`add_device_options`).
6. A renamed flag keeps its old spelling as a hidden alias for one release
   (:func:`add_hidden_alias`): it sets the same value and prints a deprecation note on stderr.

Each option group is one ``add_*`` function taking the parser (or argument group).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from covio.accel import PRECISIONS
from covio.errors import OptionError

__all__ = [
    "CHECKPOINT_HELP",
    "add_checkpoint_option",
    "add_device_options",
    "add_hidden_alias",
    "add_output_file_option",
    "add_output_folder_option",
    "add_progress_option",
    "add_source_format_option",
    "add_trajectory_format_option",
    "check_required_options",
    "resolve_device_option",
]

DEVICE_HELP = "auto (CUDA when present, else CPU), cpu, cuda or cuda:N (default: auto)"
PRECISION_HELP = (
    "fp32 (default), bf16 (bfloat16 autocast, CPU and CUDA) or fp16 (CUDA, gradient scaling); "
    "losses, poses and optimiser state stay float32"
)
CHECKPOINT_HELP = (
    "a covio checkpoint directory, a CL-SLAM or Monodepth2 weights folder, a .covz file or "
    "'shipped' (the model shipped with covio)"
)

Parser = argparse.ArgumentParser | argparse._ArgumentGroup


class _DeprecatedAlias(argparse.Action):
    """Stores like the option it stands for and says, once, which spelling to use."""

    def __init__(self, *args: Any, replacement: str, inner: type[argparse.Action], **kw: Any):
        self.replacement = replacement
        self.inner = inner
        super().__init__(*args, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(
            f"{parser.prog}: warning: {option_string} is deprecated, use {self.replacement}",
            file=sys.stderr,
        )
        if self.inner is argparse._StoreTrueAction:
            setattr(namespace, self.dest, True)
        elif self.inner is argparse._AppendAction:
            items = list(getattr(namespace, self.dest, None) or [])
            setattr(namespace, self.dest, [*items, values])
        else:
            setattr(namespace, self.dest, values)


def add_hidden_alias(parser: Parser, old: str, action: argparse.Action) -> None:
    """Accept ``old`` (e.g. ``--cycles``) for the option of ``action`` (returned by
    ``add_argument``), hidden from ``--help``, with a deprecation note when used."""
    inner = type(action)
    kwargs: dict[str, Any] = {}
    if inner is argparse._StoreTrueAction:
        kwargs["nargs"] = 0
    else:
        kwargs.update(nargs=action.nargs, type=action.type, choices=action.choices)
    parser.add_argument(
        old,
        dest=action.dest,
        action=_DeprecatedAlias,
        replacement=action.option_strings[0],
        inner=inner,
        default=argparse.SUPPRESS,
        metavar=action.metavar,
        help=argparse.SUPPRESS,
        **kwargs,
    )


def _aliases(parser: Parser, action: argparse.Action, old: Sequence[str]) -> argparse.Action:
    for name in old:
        add_hidden_alias(parser, name, action)
    return action


def add_checkpoint_option(
    parser: Parser, *, required: bool = True, default: str | None = None, help: str | None = None
) -> argparse.Action:
    """``--checkpoint CKPT`` (rule 4): a :class:`~pathlib.Path` (``shipped`` included), read by
    :func:`covio.models.checkpoint.load_checkpoint`."""
    from pathlib import Path

    text = help or "the source model"
    return parser.add_argument(
        "--checkpoint",
        type=Path,
        required=required,
        default=None if default is None else Path(default),
        metavar="CKPT",
        help=f"{text}: {CHECKPOINT_HELP}",
    )


def add_output_folder_option(
    parser: Parser,
    *,
    required: bool = True,
    default: str | None = None,
    help: str = "output folder",
    old: Sequence[str] = (),
) -> argparse.Action:
    """``--out DIR`` (rule 2), a :class:`~pathlib.Path`; ``old``: hidden aliases (``--run``)."""
    from pathlib import Path

    # argparse would not count a hidden alias as giving a required option: with aliases the
    # requirement is checked after parsing (check_required_options).
    action = parser.add_argument(
        "--out",
        type=Path,
        required=required and not old,
        default=None if default is None else Path(default),
        metavar="DIR",
        help=f"{help} (required)" if required and old else help,
    )
    if required and old:
        _require_after_parsing(parser, action)
    return _aliases(parser, action, old)


_REQUIRED = "_covio_required_options"


def _require_after_parsing(parser: Parser, action: argparse.Action) -> None:
    if not isinstance(parser, argparse.ArgumentParser):
        raise TypeError("an option with aliases that is required needs the parser itself")
    required = list(parser.get_default(_REQUIRED) or [])
    parser.set_defaults(**{_REQUIRED: [*required, (action.dest, action.option_strings[0])]})


def check_required_options(args: argparse.Namespace) -> str | None:
    """The usage error for a required option (with hidden aliases) given under no spelling,
    or ``None``."""
    missing = [flag for dest, flag in getattr(args, _REQUIRED, []) if getattr(args, dest) is None]
    if not missing:
        return None
    return f"the following arguments are required: {', '.join(missing)}"


def add_output_file_option(
    parser: Parser, *, help: str = "output file", old: Sequence[str] = ()
) -> argparse.Action:
    """``--output FILE`` (rule 2), a :class:`~pathlib.Path` (default ``None``)."""
    from pathlib import Path

    action = parser.add_argument("--output", type=Path, metavar="FILE", help=help)
    return _aliases(parser, action, old)


def add_source_format_option(
    parser: Parser, *, help: str = "default: detected from the layout", old: Sequence[str] = ()
) -> argparse.Action:
    """``--source-format F`` (rule 3): one of :data:`covio.data.FORMATS`, dest
    ``source_format``; ``old=("--format",)`` where the command called it ``--format``."""
    from covio.data.sources import FORMATS

    action = parser.add_argument(
        "--source-format", choices=FORMATS, metavar="FORMAT", help=f"{', '.join(FORMATS)}; {help}"
    )
    return _aliases(parser, action, old)


def add_trajectory_format_option(
    parser: Parser, *, default: str = "kitti", old: Sequence[str] = ()
) -> argparse.Action:
    """``--trajectory-format kitti|tum`` (rule 3), dest ``trajectory_format``."""
    from covio.evaluation.formats import FORMATS

    action = parser.add_argument(
        "--trajectory-format",
        choices=FORMATS,
        default=default,
        help=f"trajectory file format (default {default})",
    )
    return _aliases(parser, action, old)


def add_progress_option(parser: Parser) -> argparse.Action:
    """``--no-progress`` (rule 5), dest ``no_progress``."""
    return parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_device_options(parser: argparse.ArgumentParser, what: str = "the networks") -> None:
    """``--device`` and ``--precision`` (see :mod:`covio.accel`)."""
    g = parser.add_argument_group("device")
    g.add_argument("--device", default="auto", help=f"where {what} run: {DEVICE_HELP}")
    g.add_argument("--precision", choices=PRECISIONS, default="fp32", help=PRECISION_HELP)


def resolve_device_option(args: argparse.Namespace, name: str = "device") -> str:
    """The device option resolved (``auto`` → ``cuda``/``cpu``), checked against the
    precision; raises :class:`~covio.errors.OptionError` (a ``ValueError``) naming the option."""
    from covio.accel import check_precision, resolve_device

    try:
        device = resolve_device(getattr(args, name))
        check_precision(args.precision, device)
    except OptionError:
        raise
    except ValueError as exc:
        raise OptionError(f"--{name.replace('_', '-')}/--precision: {exc}") from None
    return str(device)
