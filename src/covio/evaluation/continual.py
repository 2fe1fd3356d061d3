"""Continual-learning metrics: adaptation and retention quality, and the transfer matrix.

Errors are KITTI errors (:mod:`covio.evaluation.kitti`): ``t_err`` in % and ``r_err`` in
deg/100 m.

* Adaptation quality (Continual SLAM), over the cases where a model meets a sequence it has not
  seen before: ``AQ_trans = 1 − mean_i min(1, t_i / 100)``, ``AQ_rot = 1 − mean_i min(1, r_i /
  180)``; 1 is perfect, 0 is useless.
* Retention quality, over cases where a domain is met again after another domain was learned in
  between: ``RQ_trans = mean_i (t_without_i − t_with_i) / 100`` and ``RQ_rot`` likewise with
  180, where ``with`` is the error with the intermediate domain learned and ``without`` the error
  without it; positive means learning the other domain did not hurt.
* Transfer matrix (the paper's Table 1): starting from the source-only model, adapt on the
  target sequences in order; before the first step and after each step, evaluate the current
  model, without adapting, on every sequence. Rows are sequences, columns are ``only source``
  and then ``after <sequence>``; the cell of the sequence being adapted on holds the online
  adaptation result itself (the diagonal when every sequence is adapted on once).
  :func:`build_transfer_matrix` takes the two steps as callables, so any learner plugs in.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from covio.evaluation.errors import EvaluationError
from covio.io import atomic_write_text

__all__ = [
    "SOURCE_COLUMN",
    "ErrorsLike",
    "TransferMatrix",
    "adaptation_quality",
    "build_transfer_matrix",
    "retention_quality",
]

SOURCE_COLUMN = "only source"


class _HasKittiErrors(Protocol):
    @property
    def t_err_percent(self) -> float: ...
    @property
    def r_err_deg_per_100m(self) -> float: ...


# (t_err %, r_err deg/100 m), or any record with those two attributes (a KittiSummary).
ErrorsLike = tuple[float, float] | _HasKittiErrors


def _as_pair(value: ErrorsLike, what: str) -> tuple[float, float]:
    if isinstance(value, tuple):
        if len(value) != 2:
            raise EvaluationError(
                f"{what}: expected (t_err_percent, r_err_deg_per_100m), got {value}"
            )
        pair = (float(value[0]), float(value[1]))
    else:
        pair = (float(value.t_err_percent), float(value.r_err_deg_per_100m))
    if not all(np.isfinite(pair)) or min(pair) < 0:
        raise EvaluationError(f"{what}: errors must be finite and ≥ 0, got {pair}")
    return pair


def _errors_array(values: Sequence[float], name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1 or array.size == 0:
        raise EvaluationError(
            f"{name} must be a non-empty list of numbers, got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise EvaluationError(f"{name} must be finite and ≥ 0, got {array.tolist()}")
    return array


def adaptation_quality(
    t_err_percent: Sequence[float], r_err_deg_per_100m: Sequence[float]
) -> tuple[float, float]:
    """``(AQ_trans, AQ_rot)`` over the cases where a model meets an unseen sequence.

    t_err_percent, r_err_deg_per_100m: one value per case, the same number of each.
    """
    t = _errors_array(t_err_percent, "t_err_percent")
    r = _errors_array(r_err_deg_per_100m, "r_err_deg_per_100m")
    if t.shape != r.shape:
        raise EvaluationError(f"got {t.size} translation errors but {r.size} rotation errors")
    aq_trans = 1.0 - float(np.mean(np.minimum(1.0, t / 100.0)))
    aq_rot = 1.0 - float(np.mean(np.minimum(1.0, r / 180.0)))
    return aq_trans, aq_rot


def retention_quality(
    with_intermediate: Sequence[tuple[float, float]],
    without_intermediate: Sequence[tuple[float, float]],
) -> tuple[float, float]:
    """``(RQ_trans, RQ_rot)``.

    with_intermediate, without_intermediate: ``(t_err %, r_err deg/100 m)`` per case, the same
    cases in the same order: the error on a domain met again after another domain was learned
    in between, and the error on that domain without the intermediate domain.
    """
    with_ = np.asarray(with_intermediate, dtype=np.float64)
    without = np.asarray(without_intermediate, dtype=np.float64)
    for name, array in (("with_intermediate", with_), ("without_intermediate", without)):
        if array.ndim != 2 or array.shape[1] != 2 or array.shape[0] == 0:
            raise EvaluationError(
                f"{name} must be a non-empty list of (t_err, r_err) pairs, got shape {array.shape}"
            )
        if not np.all(np.isfinite(array)) or np.any(array < 0):
            raise EvaluationError(f"{name} must be finite and ≥ 0, got {array.tolist()}")
    if with_.shape != without.shape:
        raise EvaluationError(
            f"with_intermediate has {len(with_)} cases but without_intermediate {len(without)}"
        )
    rq_trans = float(np.mean(without[:, 0] - with_[:, 0]) / 100.0)
    rq_rot = float(np.mean(without[:, 1] - with_[:, 1]) / 180.0)
    return rq_trans, rq_rot


@dataclass(frozen=True, eq=False)  # arrays: compare the fields, not the records
class TransferMatrix:
    """Errors of the model after each adaptation step, on every sequence.

    sequences: row names, each sequence once, in order of first appearance.
    steps: the sequences adapted on, in order (a sequence may appear more than once).
    t_err_percent, r_err_deg_per_100m: ``(len(sequences), 1 + len(steps))``; column 0 is the
    source-only model, column ``k + 1`` the model after step ``k``.
    """

    sequences: tuple[str, ...]
    steps: tuple[str, ...]
    t_err_percent: np.ndarray
    r_err_deg_per_100m: np.ndarray

    def __post_init__(self) -> None:
        shape = (len(self.sequences), 1 + len(self.steps))
        for name in ("t_err_percent", "r_err_deg_per_100m"):
            array = np.asarray(getattr(self, name), dtype=np.float64)
            if array.shape != shape:
                raise EvaluationError(f"{name} must have shape {shape}, got {array.shape}")
            object.__setattr__(self, name, array)
        if len(set(self.sequences)) != len(self.sequences):
            raise EvaluationError(f"sequence names must be unique, got {list(self.sequences)}")
        unknown = [step for step in self.steps if step not in self.sequences]
        if unknown:
            raise EvaluationError(f"steps {unknown} are not among the sequences")

    @property
    def columns(self) -> tuple[str, ...]:
        """Column labels: ``only source``, then ``after <step>`` (numbered where repeated)."""
        labels = [SOURCE_COLUMN]
        for index, step in enumerate(self.steps):
            repeats = self.steps[: index + 1].count(step)
            labels.append(f"after {step}" + (f" ({repeats})" if repeats > 1 else ""))
        return tuple(labels)

    @property
    def adapted_cells(self) -> tuple[tuple[int, int], ...]:
        """``(row, column)`` of each online adaptation result."""
        return tuple(
            (self.sequences.index(step), index + 1) for index, step in enumerate(self.steps)
        )

    def adaptation_results(self) -> list[tuple[str, float, float]]:
        """``(sequence, t_err %, r_err deg/100 m)`` of each adaptation step, in order."""
        return [
            (self.sequences[row], *self.cell(row, column)) for row, column in self.adapted_cells
        ]

    def transfer(self) -> dict[str, float]:
        """Forward and backward transfer of the t_err (``fwt_t_err``, ``bwt_t_err``, in
        percentage points) and the r_err (``fwt_r_err``, ``bwt_r_err``, deg/100 m), with
        errors in place of GEM's accuracies, signed so that positive is good:

        * forward: over the steps ``k ≥ 1``, the only-source error on the step's sequence minus
          the error on it just before step ``k`` (after step ``k − 1``, not yet adapted on):
          what the earlier adaptation did for a sequence not seen yet;
        * backward: over the steps ``k`` before the last, the online error of step ``k`` minus
          the error on its sequence after the last step: negative is forgetting.

        NaN where there is no such step (one step only) or a needed cell is NaN.
        """
        out: dict[str, float] = {}
        for key, errors in (("t_err", self.t_err_percent), ("r_err", self.r_err_deg_per_100m)):
            forward = [
                errors[self.sequences.index(step), 0] - errors[self.sequences.index(step), k]
                for k, step in enumerate(self.steps)
                if k >= 1
            ]
            last = len(self.steps)
            backward = [
                errors[self.sequences.index(step), k + 1] - errors[self.sequences.index(step), last]
                for k, step in enumerate(self.steps[:-1])
            ]
            out[f"fwt_{key}"] = float(np.mean(forward)) if forward else float("nan")
            out[f"bwt_{key}"] = float(np.mean(backward)) if backward else float("nan")
        return out

    def cell(self, row: int, column: int) -> tuple[float, float]:
        return float(self.t_err_percent[row, column]), float(self.r_err_deg_per_100m[row, column])

    def to_dict(self) -> dict[str, object]:
        def rows(array: np.ndarray) -> list[list[float | None]]:
            return [[None if np.isnan(v) else float(v) for v in row] for row in array]

        return {
            "sequences": list(self.sequences),
            "steps": list(self.steps),
            "columns": list(self.columns),
            "t_err_percent": rows(self.t_err_percent),
            "r_err_deg_per_100m": rows(self.r_err_deg_per_100m),
            "adapted_cells": [list(cell) for cell in self.adapted_cells],
        }

    @classmethod
    def from_dict(cls, data: dict[str, object], source: str | Path | None = None) -> TransferMatrix:
        try:
            sequences = tuple(str(name) for name in data["sequences"])  # type: ignore[attr-defined]
            steps = tuple(str(name) for name in data["steps"])  # type: ignore[attr-defined]
            t = np.array(data["t_err_percent"], dtype=np.float64)
            r = np.array(data["r_err_deg_per_100m"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise EvaluationError(f"not a transfer matrix ({exc!r})", source=source) from None
        try:
            return cls(sequences, steps, t, r)
        except EvaluationError as exc:
            raise EvaluationError(exc.message, source=source) from None

    @classmethod
    def load(cls, path: str | Path) -> TransferMatrix:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise EvaluationError(f"cannot read transfer matrix ({exc})", source=path) from None
        return cls.from_dict(data, source=path)

    def to_markdown(self) -> str:
        """A Markdown table, cells ``t_err / r_err``; adaptation results in bold."""
        adapted = set(self.adapted_cells)
        lines = [
            "t_err in %, r_err in deg/100 m (cells: t_err / r_err); **bold**: online "
            "adaptation result",
            "",
            "| sequence | " + " | ".join(self.columns) + " |",
            "|---|" + "---:|" * len(self.columns),
        ]
        for row, name in enumerate(self.sequences):
            cells = []
            for column in range(len(self.columns)):
                t, r = self.cell(row, column)
                text = "–" if np.isnan(t) else f"{t:.2f} / {r:.2f}"
                cells.append(f"**{text}**" if (row, column) in adapted else text)
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def save(self, out_dir: str | Path, stem: str = "transfer") -> dict[str, Path]:
        """Write ``<stem>.md``, ``<stem>.json`` and the heat map ``<stem>.png`` (atomically)."""
        # One way only (plots never import this module); here, so that the numbers load
        # without matplotlib.
        from covio.evaluation.plots import save_figure, transfer_heatmap_figure

        out_dir = Path(out_dir)
        paths = {
            "markdown": out_dir / f"{stem}.md",
            "json": out_dir / f"{stem}.json",
            "png": out_dir / f"{stem}.png",
        }
        atomic_write_text(paths["markdown"], self.to_markdown())
        atomic_write_text(paths["json"], json.dumps(self.to_dict(), indent=2) + "\n")
        save_figure(transfer_heatmap_figure(self), paths["png"])
        return paths


def build_transfer_matrix(
    sequences: Sequence[str],
    adapt: Callable[[str], ErrorsLike],
    evaluate: Callable[[str], ErrorsLike],
    on_cell: Callable[[str, str, tuple[float, float]], None] | None = None,
) -> TransferMatrix:
    """Run the transfer experiment.

    sequences: the target sequences in adaptation order.
    adapt(name): adapt the current model online on ``name`` (changing it) and return the errors
        of that online run.
    evaluate(name): evaluate the current model on ``name`` without adapting (must not change the
        model) and return its errors.
    on_cell(sequence, column, (t_err, r_err)): called after each cell, e.g. to log progress.

    Errors are ``(t_err %, r_err deg/100 m)`` or a :class:`~covio.evaluation.KittiSummary`.
    """
    steps = tuple(sequences)
    if not steps:
        raise EvaluationError("the transfer matrix needs at least one sequence")
    rows = tuple(dict.fromkeys(steps))
    t = np.full((len(rows), 1 + len(steps)), np.nan)
    r = np.full_like(t, np.nan)
    labels = TransferMatrix(rows, steps, t, r).columns

    def record(row: int, column: int, value: ErrorsLike) -> None:
        pair = _as_pair(value, f"sequence {rows[row]!r}, column {labels[column]!r}")
        t[row, column], r[row, column] = pair
        if on_cell is not None:
            on_cell(rows[row], labels[column], pair)

    for row, name in enumerate(rows):
        record(row, 0, evaluate(name))
    for index, step in enumerate(steps):
        column = index + 1
        adapted_row = rows.index(step)
        record(adapted_row, column, adapt(step))
        for row, name in enumerate(rows):
            if row != adapted_row:
                record(row, column, evaluate(name))
    return TransferMatrix(rows, steps, t, r)
