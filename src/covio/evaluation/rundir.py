"""The run directory that the evaluation reads (``covio evaluate RUN_DIR``, ``covio report``).

A learner (``covio adapt``) writes, for each sequence it ran on, one folder::

    RUN_DIR/
      run.json                  optional: a JSON object describing the run (configuration,
                                checkpoint, ...); shown as a table in the report; its
                                ``lengths_m`` (KITTI segment lengths, metres) is the run's
                                default for the evaluation
      transfer.json             optional: a transfer matrix, as TransferMatrix.save writes it
      <sequence>/               one folder per sequence, any name (sorted by name)
        trajectory_kitti.txt    the estimate, KITTI format (or trajectory_tum.txt, TUM format)
        gt_kitti.txt            its ground truth, same format (gt_tum.txt); optional: without
                                it the sequence is plotted but has no errors
        metrics.json            optional: a JSON object of further numbers recorded by the
                                learner (e.g. {"fps": 12.5, "adaptation_steps": 600}); shown as is;
                                its ``lengths_m`` are the segment lengths the learner evaluated
                                the sequence with (they win over run.json's)
        log.csv                 optional: a per-frame log, comma-separated with a header line;
                                column ``frame`` required, ``loss`` and ``buffer_size`` plotted,
                                other numeric columns ignored

A folder counts as a sequence when it holds one of the two estimate files; where it holds
both, the one with a ground truth beside it is read, KITTI first. The poses of each
frame are ``T_world_cam``; the estimate and ground truth have one pose per frame (KITTI) or are
associated by timestamp (TUM). :func:`write_run_sequence` writes this layout.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from covio.evaluation.errors import EvaluationError
from covio.evaluation.formats import FORMATS, TrajectoryFormat, write_trajectory
from covio.evaluation.trajectory import Trajectory
from covio.io import atomic_write_text

__all__ = [
    "LOG_FILE",
    "METRICS_FILE",
    "RUN_FILE",
    "TRANSFER_FILE",
    "RunSequence",
    "estimate_file",
    "find_run_sequences",
    "ground_truth_file",
    "read_json_object",
    "read_log",
    "recorded_lengths_m",
    "write_run_sequence",
]

RUN_FILE = "run.json"
TRANSFER_FILE = "transfer.json"
METRICS_FILE = "metrics.json"
LOG_FILE = "log.csv"


def estimate_file(format: TrajectoryFormat) -> str:
    return f"trajectory_{format}.txt"


def ground_truth_file(format: TrajectoryFormat) -> str:
    return f"gt_{format}.txt"


@dataclass(frozen=True)
class RunSequence:
    """The files of one sequence in a run directory (``None`` where absent)."""

    name: str
    directory: Path
    format: TrajectoryFormat
    estimate: Path
    ground_truth: Path | None
    metrics: Path | None
    log: Path | None


def find_run_sequences(run_dir: str | Path) -> list[RunSequence]:
    """The sequences of ``run_dir``, sorted by name; raises if there is none."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise EvaluationError("run directory does not exist", source=run_dir)
    found = []
    for directory in sorted(path for path in run_dir.iterdir() if path.is_dir()):
        present = [f for f in FORMATS if (directory / estimate_file(f)).is_file()]
        if not present:
            continue
        # A learner writes both formats (KITTI for the devkit, TUM for evo and other tools);
        # the evaluation reads the one with a ground truth beside it, KITTI first.
        with_gt = [f for f in present if (directory / ground_truth_file(f)).is_file()]
        format = (with_gt or present)[0]

        def optional(name: str, directory: Path = directory) -> Path | None:
            return directory / name if (directory / name).is_file() else None

        found.append(
            RunSequence(
                name=directory.name,
                directory=directory,
                format=format,
                estimate=directory / estimate_file(format),
                ground_truth=optional(ground_truth_file(format)),
                metrics=optional(METRICS_FILE),
                log=optional(LOG_FILE),
            )
        )
    if not found:
        raise EvaluationError(
            f"no sequence folder with {' or '.join(estimate_file(f) for f in FORMATS)}",
            source=run_dir,
        )
    return found


def read_json_object(path: str | Path) -> dict[str, object]:
    """A JSON file that must hold an object."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise EvaluationError(f"cannot read ({exc.strerror})", source=path) from None
    except json.JSONDecodeError as exc:
        raise EvaluationError(f"invalid JSON ({exc.msg})", source=path, line=exc.lineno) from None
    if not isinstance(data, dict):
        raise EvaluationError(f"expected a JSON object, got {type(data).__name__}", source=path)
    return data


def _lengths_in(path: Path) -> tuple[float, ...] | None:
    data = read_json_object(path)
    if "lengths_m" not in data or data["lengths_m"] is None:
        return None
    value = data["lengths_m"]
    try:
        if not isinstance(value, (list, tuple)):
            raise TypeError
        lengths = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise EvaluationError(
            f"lengths_m must be a list of numbers, got {value!r}", source=path
        ) from None
    if not lengths or any(not np.isfinite(x) or x <= 0 for x in lengths):
        raise EvaluationError(f"lengths_m must be positive numbers, got {value!r}", source=path)
    return lengths


def recorded_lengths_m(sequence: RunSequence) -> tuple[float, ...] | None:
    """The KITTI segment lengths (metres) the run used for ``sequence``: ``lengths_m`` of its
    ``metrics.json``, else of the run's ``run.json``; ``None`` where neither records them."""
    if sequence.metrics is not None:
        lengths = _lengths_in(sequence.metrics)
        if lengths is not None:
            return lengths
    run_file = sequence.directory.parent / RUN_FILE
    return _lengths_in(run_file) if run_file.is_file() else None


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """A per-frame CSV log → ``{column: (N,) float64}``; needs a ``frame`` column."""
    path = Path(path)
    try:
        lines = [line for line in path.read_text().splitlines()]
    except OSError as exc:
        raise EvaluationError(f"cannot read ({exc.strerror})", source=path) from None
    if not lines or not lines[0].strip():
        raise EvaluationError("empty log, expected a header line", source=path, line=1)
    header = [name.strip() for name in lines[0].split(",")]
    if "frame" not in header:
        raise EvaluationError(f"no 'frame' column in header {header}", source=path, line=1)
    rows = []
    for line_number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != len(header):
            raise EvaluationError(
                f"expected {len(header)} columns, got {len(fields)}", source=path, line=line_number
            )
        try:
            rows.append([float(value) if value.strip() else np.nan for value in fields])
        except ValueError as exc:
            raise EvaluationError(f"not a number ({exc})", source=path, line=line_number) from None
    table = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    return {name: table[:, index] for index, name in enumerate(header)}


def write_run_sequence(
    run_dir: str | Path,
    name: str,
    estimate: Trajectory,
    ground_truth: Trajectory | None = None,
    format: TrajectoryFormat = "kitti",
    metrics: Mapping[str, object] | None = None,
    log: Mapping[str, Sequence[float] | np.ndarray] | None = None,
) -> Path:
    """Write one sequence folder of the layout above (atomically, file by file)."""
    directory = Path(run_dir) / name
    write_trajectory(directory / estimate_file(format), estimate, format)
    if ground_truth is not None:
        write_trajectory(directory / ground_truth_file(format), ground_truth, format)
    if metrics is not None:
        atomic_write_text(directory / METRICS_FILE, json.dumps(dict(metrics), indent=2) + "\n")
    if log is not None:
        if "frame" not in log:
            raise EvaluationError("the log needs a 'frame' column", source=directory / LOG_FILE)
        columns = list(log)
        table = np.column_stack([np.asarray(log[column], dtype=np.float64) for column in columns])
        body = "".join(",".join(f"{value:.9g}" for value in row) + "\n" for row in table)
        atomic_write_text(directory / LOG_FILE, ",".join(columns) + "\n" + body)
    return directory
