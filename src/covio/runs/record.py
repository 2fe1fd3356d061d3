"""What a run produced on one sequence, and the one writer of a sequence folder.

:class:`SequenceRecord` collects, frame by frame, the estimated pose, timestamp, ground truth
and log row of every frame a learner (synchronous or asynchronous) processed; it can be saved
mid-sequence and restored (:meth:`SequenceRecord.save` / :meth:`SequenceRecord.load`), which is
how resumable runs keep their progress. :func:`sequence_metrics` is the one evaluation of a
sequence (KITTI t_err / r_err over the run's segment lengths, ATE, RPE, frame counts, timing)
and :func:`write_sequence_folder` the one writer of the folder layout that ``covio evaluate``
and ``covio report`` read (:mod:`covio.evaluation.rundir`)::

    NN_<name>/
      trajectory_kitti.txt, trajectory_tum.txt   the estimate, T_world_cam per frame, anchored
                                                 at the ground truth's first pose when there is one
      gt_kitti.txt, gt_tum.txt                   the ground truth, where the source has it
      log.csv                                    one row per frame (columns: the learner's log)
      metrics.json                               sequence_metrics()
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from covio.evaluation.errors import EvaluationError
from covio.evaluation.kitti import kitti_errors
from covio.evaluation.metrics import TrajectoryMetrics, evaluate_trajectory
from covio.evaluation.rundir import write_run_sequence
from covio.evaluation.trajectory import Trajectory
from covio.io import atomic_write_bytes

__all__ = ["SequenceRecord", "scale_ratio", "sequence_metrics", "write_sequence_folder"]

_FORMAT = 1


@dataclass
class SequenceRecord:
    """Per-frame results of one sequence, in frame order.

    Attributes:
        name: the sequence's name.
        indices: each recorded frame's index in its source (frames skipped as unreadable are
            absent; see ``bad_frames``).
        poses: ``(4, 4)`` ``T_world_cam`` per frame, in the run's own frame (the first frame
            is the origin; :meth:`trajectories` anchors it at the ground truth).
        stamps: timestamps in seconds.
        ground_truth: ``(4, 4)`` ``T_world_cam`` per frame, or ``None`` where the source has
            none.
        rows: one log row per frame (column → number; NaN where not applicable).
        seconds: wall time spent on the sequence so far.
        bad_frames: ``(index, message)`` of frames skipped because they could not be decoded.
    """

    name: str
    indices: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    ground_truth: list[np.ndarray | None] = field(default_factory=list)
    rows: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0
    bad_frames: list[tuple[int, str]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.poses)

    def add(
        self,
        index: int,
        T_world_cam: np.ndarray,
        timestamp_s: float,
        row: Mapping[str, float],
        ground_truth: np.ndarray | None = None,
    ) -> None:
        """Append one frame."""
        pose = np.asarray(T_world_cam, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"{self.name} frame {index}: T_world_cam must be (4, 4)")
        self.indices.append(int(index))
        self.poses.append(pose)
        self.stamps.append(float(timestamp_s))
        self.ground_truth.append(
            None if ground_truth is None else np.asarray(ground_truth, dtype=np.float64)
        )
        self.rows.append(dict(row))

    @property
    def has_ground_truth(self) -> bool:
        return bool(self.ground_truth) and all(g is not None for g in self.ground_truth)

    def trajectories(self) -> tuple[Trajectory, Trajectory | None]:
        """``(estimate, ground truth or None)``; the estimate is anchored at the ground truth's
        first pose (``T_gt_0 · T_est_i``) when there is a ground truth."""
        if not self.poses:
            raise EvaluationError(f"{self.name}: no frame recorded")
        stamps = np.asarray(self.stamps, dtype=np.float64)
        estimate = np.stack(self.poses)
        if not self.has_ground_truth:
            return Trajectory(estimate, stamps, source=self.name), None
        gt = np.stack([np.asarray(g) for g in self.ground_truth])
        return (
            Trajectory(gt[0] @ estimate, stamps, source=self.name),
            Trajectory(gt, stamps, source=f"{self.name} ground truth"),
        )

    def evaluate(self, lengths_m: tuple[float, ...]) -> TrajectoryMetrics | None:
        """:func:`covio.evaluation.evaluate_trajectory` against the ground truth (``None``
        without one); a sequence without a full segment gets KITTI errors ``None`` and a note."""
        estimate, gt = self.trajectories()
        if gt is None:
            return None
        return evaluate_trajectory(
            gt, estimate, sequence=self.name, lengths_m=lengths_m, require_segments=False
        )

    def log_columns(self) -> dict[str, np.ndarray]:
        """The rows as columns (``frame`` first, then in order of first appearance; NaN where a
        row lacks a column)."""
        names: dict[str, None] = {"frame": None}
        for row in self.rows:
            names.update(dict.fromkeys(row))
        columns = {
            name: np.array([row.get(name, math.nan) for row in self.rows], dtype=np.float64)
            for name in names
        }
        if any("frame" not in row for row in self.rows):
            columns["frame"] = np.asarray(self.indices, dtype=np.float64)
        return columns

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """Write the record as one ``.npz`` file (atomically)."""
        path = Path(path)
        columns = self.log_columns()
        has_gt = np.array([g is not None for g in self.ground_truth], dtype=bool)
        gt = (
            np.stack([np.eye(4) if g is None else g for g in self.ground_truth])
            if self.ground_truth
            else np.zeros((0, 4, 4))
        )
        meta = {
            "format": _FORMAT,
            "name": self.name,
            "seconds": self.seconds,
            "bad_frames": [[i, m] for i, m in self.bad_frames],
            "columns": list(columns),
            "row_keys": [list(row) for row in self.rows],
        }
        data = io.BytesIO()
        np.savez(
            data,
            meta=np.array(json.dumps(meta)),
            indices=np.asarray(self.indices, dtype=np.int64),
            poses=np.stack(self.poses) if self.poses else np.zeros((0, 4, 4)),
            stamps=np.asarray(self.stamps, dtype=np.float64),
            ground_truth=gt,
            has_ground_truth=has_gt,
            log=np.column_stack(list(columns.values())) if self.rows else np.zeros((0, 0)),
        )
        atomic_write_bytes(path, data.getvalue())
        return path

    @classmethod
    def load(cls, path: str | Path) -> SequenceRecord:
        """Read a file written by :meth:`save` (ValueError naming the file if it is not one)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                if meta.get("format") != _FORMAT:
                    raise ValueError(f"unknown format {meta.get('format')!r}")
                log = data["log"]
                record = cls(
                    name=str(meta["name"]),
                    indices=[int(i) for i in data["indices"]],
                    poses=list(data["poses"]),
                    stamps=[float(t) for t in data["stamps"]],
                    ground_truth=[
                        g if has else None
                        for g, has in zip(
                            data["ground_truth"], data["has_ground_truth"], strict=True
                        )
                    ],
                    seconds=float(meta["seconds"]),
                    bad_frames=[(int(i), str(m)) for i, m in meta["bad_frames"]],
                )
        except (OSError, KeyError, ValueError, json.JSONDecodeError) as exc:
            raise EvaluationError(f"{path}: not a sequence record ({exc})") from None
        columns = meta["columns"]
        for values, keys in zip(log, meta["row_keys"], strict=True):
            full = dict(zip(columns, (float(v) for v in values), strict=True))
            record.rows.append({key: full[key] for key in keys})
        return record


def sequence_metrics(
    record: SequenceRecord,
    lengths_m: tuple[float, ...],
    extra: Mapping[str, object] | None = None,
) -> dict[str, Any]:
    """The numbers of one sequence (``metrics.json``): frames, timing, latency percentiles,
    the learner's counts where its log has them, and the evaluation against the ground truth
    (``t_err_percent``, ``r_err_deg_per_100m``, ``segments``, ``ate_m``, ``rpe_trans_m``, ...;
    absent without ground truth; ``scale_ratio``: :func:`scale_ratio`). ``extra`` is added
    last (it wins)."""
    columns = record.log_columns()
    frames = len(record)
    metrics: dict[str, Any] = {
        "sequence": record.name,
        "frames": frames,
        "bad_frames": len(record.bad_frames),
        "seconds": record.seconds,
        "seconds_per_frame": record.seconds / max(frames, 1),
    }
    for column, key in (("kept", "kept_frames"), ("adapted", "adapted_frames")):
        if column in columns:
            metrics[key] = int(np.nansum(columns[column]))
    latency = columns.get("latency_s", columns.get("seconds"))
    if latency is not None and frames:
        metrics["latency_p50_s"] = float(np.nanpercentile(latency, 50))
        metrics["latency_p95_s"] = float(np.nanpercentile(latency, 95))
    metrics["lengths_m"] = [float(x) for x in lengths_m]
    if frames and record.has_ground_truth:
        try:
            evaluation = record.evaluate(tuple(lengths_m))
        except EvaluationError as exc:  # e.g. too few frames for the alignment: KITTI only
            metrics["evaluation_note"] = exc.message
            estimate, gt = record.trajectories()
            assert gt is not None
            try:
                metrics.update(kitti_errors(gt, estimate, lengths_m).overall.to_dict())
            except EvaluationError as kitti_exc:
                metrics["kitti_note"] = kitti_exc.message
        else:
            assert evaluation is not None
            summary = evaluation.to_dict()
            if evaluation.kitti is not None:
                metrics.update(evaluation.kitti.overall.to_dict())
            else:
                metrics["kitti_note"] = summary["kitti_note"]
            for key in ("path_length_m", "ate_m", "rpe_trans_m", "rpe_rot_deg"):
                metrics[key] = summary[key]
        estimate, gt = record.trajectories()
        assert gt is not None
        metrics["scale_ratio"] = scale_ratio(estimate.poses, gt.poses)
    metrics.update(extra or {})
    return metrics


def scale_ratio(estimate: np.ndarray, gt: np.ndarray) -> float | None:
    """The estimated path's length over the true one's (``(N, 4, 4)`` poses each, frame by
    frame): 1 is the right scale; ``None`` where the true path has no length."""

    def length(poses: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())

    true = length(gt)
    return length(estimate) / true if true > 0 else None


def write_sequence_folder(
    run_dir: str | Path,
    folder: str,
    record: SequenceRecord,
    metrics: Mapping[str, object],
) -> Path:
    """Write ``run_dir/folder``: trajectories (KITTI and TUM), ground truth, ``log.csv`` and
    ``metrics.json`` (each file atomically). Returns the folder."""
    estimate, gt = record.trajectories()
    write_run_sequence(run_dir, folder, estimate, gt, "kitti", metrics, record.log_columns())
    return write_run_sequence(run_dir, folder, estimate, gt, "tum")
