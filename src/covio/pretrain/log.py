"""The run's logs: ``log.csv`` (one row per step, :data:`LOG_FIELDS`), ``pose_warmup.csv`` and
the optional TensorBoard folder. All files are written atomically by rank 0."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from covio.io import atomic_write_text

__all__ = ["LOG_FIELDS", "WARMUP_FIELDS", "append_log", "csv_text", "tensorboard", "trim_log"]

LOG_FIELDS = [
    "epoch",
    "step",
    "loss",
    "photometric",
    "smoothness",
    "velocity",
    "rotation",
    "still",
    "lr",
    "seconds",
]
WARMUP_FIELDS = ["step", "velocity", "seconds"]


def csv_text(rows: list[dict[str, Any]], fields: list[str], header: bool = True) -> str:
    """``rows`` as CSV text with the columns ``fields`` (and their header line)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fields)
    if header:
        writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def append_log(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rows after those of ``path`` (which :func:`trim_log` put under today's header)."""
    existing = path.read_text() if path.exists() else ""
    atomic_write_text(path, existing + csv_text(rows, LOG_FIELDS, header=not existing))


def trim_log(path: Path, epochs_done: int) -> None:
    """Drop log rows of epochs after ``epochs_done`` (a run stopped mid-epoch), and write the
    rest under today's header (a column added since the log was written stays empty there)."""
    if not path.exists():
        return
    with open(path, newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if int(r["epoch"]) <= epochs_done]
    atomic_write_text(path, csv_text(rows, LOG_FIELDS))


def tensorboard(run_dir: Path) -> Any:
    """A TensorBoard writer into ``RUN/tensorboard``, or None where tensorboard is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional
        return None
    return SummaryWriter(str(run_dir / "tensorboard"))
