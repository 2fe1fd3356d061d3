"""Figures of trajectories, errors and runs (matplotlib, rendered with Agg, saved as PNG).

Each ``*_figure`` function builds a :class:`matplotlib.figure.Figure` without touching pyplot's
global state (so it is safe in servers, tests and worker processes); :func:`save_figure` writes
it as a PNG atomically and :func:`figure_png` returns the PNG bytes (for the HTML report).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from covio.evaluation.errors import EvaluationError
from covio.evaluation.kitti import KittiEvaluation
from covio.evaluation.trajectory import Trajectory
from covio.io import atomic_write_bytes


class TransferTable(Protocol):
    """What :func:`transfer_heatmap_figure` draws (a
    :class:`covio.evaluation.continual.TransferMatrix`; plots do not import the numbers'
    module, which imports this one to save its figure)."""

    @property
    def sequences(self) -> tuple[str, ...]: ...

    @property
    def t_err_percent(self) -> np.ndarray: ...

    @property
    def r_err_deg_per_100m(self) -> np.ndarray: ...

    @property
    def columns(self) -> tuple[str, ...]: ...

    @property
    def adapted_cells(self) -> tuple[tuple[int, int], ...]: ...


__all__ = [
    "PLANES",
    "Plane",
    "TransferTable",
    "errors_by_length_figure",
    "figure_png",
    "run_curves_figure",
    "save_figure",
    "trajectory_figure",
    "transfer_heatmap_figure",
]

Plane = Literal["xz", "xy", "yz"]
# "xz" is the top view in KITTI camera axes (y down); "xy" in z-up worlds (TUM, EuRoC).
PLANES: dict[str, tuple[int, int]] = {"xz": (0, 2), "xy": (0, 1), "yz": (1, 2)}
_DPI = 100


def _figure(width_in: float, height_in: float) -> Figure:
    figure = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def figure_png(figure: Figure) -> bytes:
    """The figure as PNG bytes."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def save_figure(figure: Figure, path: str | Path) -> Path:
    """Write the figure as a PNG to ``path`` (atomically) and return the path."""
    atomic_write_bytes(path, figure_png(figure))
    return Path(path)


def trajectory_figure(
    ground_truth: Trajectory | None,
    estimates: Mapping[str, Trajectory],
    plane: Plane = "xz",
    title: str = "",
) -> Figure:
    """Top view of the ground truth (dashed black) and estimates, positions in metres.

    plane: the two world axes drawn, ``xz`` (KITTI camera axes, the default), ``xy`` or ``yz``.
    """
    if plane not in PLANES:
        raise EvaluationError(f"plane must be one of {list(PLANES)}, got {plane!r}")
    first, second = PLANES[plane]
    figure = _figure(6.0, 5.0)
    axes = figure.add_subplot()
    if ground_truth is not None:
        p = ground_truth.positions
        axes.plot(p[:, first], p[:, second], "k--", linewidth=1.2, label="ground truth")
        axes.plot(p[0, first], p[0, second], "ko", markersize=5)
    for name, trajectory in estimates.items():
        p = trajectory.positions
        axes.plot(p[:, first], p[:, second], linewidth=1.2, label=name)
    axes.set_xlabel(f"{plane[0]} [m]")
    axes.set_ylabel(f"{plane[1]} [m]")
    axes.set_aspect("equal", adjustable="datalim")
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize="small")
    if title:
        axes.set_title(title)
    return figure


def errors_by_length_figure(
    evaluations: Mapping[str, KittiEvaluation], sequence: str | None = None, title: str = ""
) -> Figure:
    """t_err (%) and r_err (deg/100 m) by segment length, one line per evaluation (pooled over
    its sequences, or for ``sequence`` only)."""
    figure = _figure(9.0, 3.6)
    t_axes, r_axes = figure.subplots(1, 2)
    for name, evaluation in evaluations.items():
        per_length = evaluation.per_length(sequence)
        lengths = list(per_length)
        t_axes.plot(lengths, [s.t_err_percent for s in per_length.values()], "o-", label=name)
        r_axes.plot(lengths, [s.r_err_deg_per_100m for s in per_length.values()], "o-", label=name)
    for axes, label in ((t_axes, "t_err [%]"), (r_axes, "r_err [deg/100 m]")):
        axes.set_xlabel("segment length [m]")
        axes.set_ylabel(label)
        axes.set_ylim(bottom=0)
        axes.grid(True, alpha=0.3)
    t_axes.legend(loc="best", fontsize="small")
    if title:
        figure.suptitle(title)
    return figure


def run_curves_figure(
    frames: Sequence[float] | np.ndarray,
    loss: Sequence[float] | np.ndarray | None,
    buffer_size: Sequence[float] | np.ndarray | None,
    title: str = "",
) -> Figure:
    """Per-frame loss and replay-buffer size over a run (either may be ``None``)."""
    series = [(name, values) for name, values in (("loss", loss), ("buffer size", buffer_size))]
    series = [(name, values) for name, values in series if values is not None]
    if not series:
        raise EvaluationError("run_curves_figure needs a loss or a buffer size")
    figure = _figure(9.0, 2.6 * len(series))
    axes_list = figure.subplots(len(series), 1, sharex=True, squeeze=False)[:, 0]
    for axes, (name, values) in zip(axes_list, series, strict=True):
        axes.plot(np.asarray(frames), np.asarray(values, dtype=np.float64), linewidth=1.0)
        axes.set_ylabel(name)
        axes.grid(True, alpha=0.3)
    axes_list[-1].set_xlabel("frame")
    if title:
        figure.suptitle(title)
    return figure


def transfer_heatmap_figure(matrix: TransferTable) -> Figure:
    """Heat maps of t_err (%) and r_err (deg/100 m) of a transfer matrix, values written in the
    cells, adaptation results outlined."""
    rows, columns = len(matrix.sequences), len(matrix.columns)
    figure = _figure(max(6.0, 2.0 + 1.1 * columns) * 2, 1.2 + 0.55 * rows)
    panels = (
        (matrix.t_err_percent, "t_err [%]"),
        (matrix.r_err_deg_per_100m, "r_err [deg/100 m]"),
    )
    for index, (values, label) in enumerate(panels):
        axes = figure.add_subplot(1, 2, index + 1)
        image = axes.imshow(np.ma.masked_invalid(values), cmap="viridis_r", aspect="auto")
        figure.colorbar(image, ax=axes, label=label)
        axes.set_xticks(range(columns), matrix.columns, rotation=30, ha="right")
        axes.set_yticks(range(rows), matrix.sequences)
        axes.set_title(label)
        for row in range(rows):
            for column in range(columns):
                if np.isfinite(values[row, column]):
                    red, green, blue, _ = image.cmap(image.norm(values[row, column]))
                    light = 0.299 * red + 0.587 * green + 0.114 * blue > 0.5
                    axes.text(
                        column, row, f"{values[row, column]:.2f}", ha="center", va="center",
                        color="black" if light else "white", fontsize="small",
                    )  # fmt: skip
        for row, column in matrix.adapted_cells:
            axes.add_patch(
                Rectangle(
                    (column - 0.5, row - 0.5), 1.0, 1.0, fill=False, edgecolor="red", linewidth=2.0
                )
            )
    return figure
