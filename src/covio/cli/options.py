"""Options shared by the commands that run networks: ``--device`` and ``--precision``."""

from __future__ import annotations

import argparse

from covio.accel import PRECISIONS
from covio.errors import OptionError

DEVICE_HELP = "auto (CUDA when present, else CPU), cpu, cuda or cuda:N (default: auto)"
PRECISION_HELP = (
    "fp32 (default), bf16 (bfloat16 autocast, CPU and CUDA) or fp16 (CUDA, gradient scaling); "
    "losses, poses and optimiser state stay float32"
)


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
