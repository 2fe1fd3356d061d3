"""All trajectory metrics of one sequence at once: KITTI t_err/r_err, ATE and RPE.

:func:`evaluate_trajectory` is what ``covio evaluate`` and the report compute; its
:meth:`TrajectoryMetrics.to_dict` is the JSON schema of ``metrics`` in their outputs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from covio.evaluation.errors import EvaluationError
from covio.evaluation.formats import TrajectoryFormat, read_trajectory
from covio.evaluation.kitti import (
    DEFAULT_LENGTHS_M,
    KittiEvaluation,
    Precision,
    SegmentErrors,
    kitti_errors,
)
from covio.evaluation.rundir import RunSequence, recorded_lengths_m
from covio.evaluation.trajectory import (
    AbsoluteTrajectoryError,
    Alignment,
    RelativePoseError,
    Trajectory,
    absolute_trajectory_error,
    align_trajectory,
    associate_by_time,
    check_same_length,
    relative_pose_error,
)

__all__ = ["TrajectoryMetrics", "evaluate_run", "evaluate_trajectory", "load_pair", "pool_kitti"]


@dataclass(frozen=True)
class TrajectoryMetrics:
    """The metrics of one estimate against its ground truth.

    kitti is ``None`` where the sequence has no segment of the requested lengths, and
    kitti_note then says why.
    """

    sequence: str
    frames: int
    path_length_m: float
    kitti: KittiEvaluation | None
    kitti_note: str | None
    ate: AbsoluteTrajectoryError
    rpe: RelativePoseError

    def to_dict(self) -> dict[str, object]:
        """JSON-ready. Top-level keys: ``t_err_percent``, ``r_err_deg_per_100m``,
        ``r_err_deg_per_m``, ``segments`` (``None`` without a segment, see ``kitti_note``),
        ``ate_m`` (RMSE after ``alignment``), ``rpe_trans_m`` and ``rpe_rot_deg`` (RMSE), then
        the details under ``kitti``, ``ate`` and ``rpe``."""
        overall = self.kitti.overall.to_dict() if self.kitti is not None else {}
        return {
            "sequence": self.sequence,
            "frames": self.frames,
            "path_length_m": self.path_length_m,
            "t_err_percent": overall.get("t_err_percent"),
            "r_err_deg_per_100m": overall.get("r_err_deg_per_100m"),
            "r_err_deg_per_m": overall.get("r_err_deg_per_m"),
            "segments": overall.get("segments"),
            "kitti_note": self.kitti_note,
            "ate_m": self.ate.rmse_m,
            "alignment": self.ate.alignment,
            "rpe_trans_m": self.rpe.translation_rmse_m,
            "rpe_rot_deg": self.rpe.rotation_rmse_deg,
            "kitti": self.kitti.to_dict() if self.kitti is not None else None,
            "ate": self.ate.to_dict(),
            "rpe": self.rpe.to_dict(),
        }


def load_pair(
    ground_truth: str | Path,
    estimate: str | Path,
    format: TrajectoryFormat = "kitti",
    max_time_diff_s: float = 0.01,
) -> tuple[Trajectory, Trajectory]:
    """Read a ground-truth and an estimate file in ``format``, frame-matched: KITTI files must
    have the same number of poses; TUM files are associated by timestamp (within
    ``max_time_diff_s``)."""
    gt = read_trajectory(ground_truth, format)
    est = read_trajectory(estimate, format)
    if format == "tum":
        return associate_by_time(gt, est, max_time_diff_s)
    check_same_length(gt, est)
    return gt, est


def evaluate_trajectory(
    gt: Trajectory,
    est: Trajectory,
    *,
    sequence: str = "sequence",
    lengths_m: Sequence[float] = DEFAULT_LENGTHS_M,
    alignment: Alignment = "se3",
    rpe_delta_frames: int = 1,
    require_segments: bool = True,
    precision: Precision = "devkit",
) -> TrajectoryMetrics:
    """KITTI errors (on the unaligned estimate, as the devkit), ATE after ``alignment`` and RPE
    of the aligned estimate (so ``sim3`` also corrects its scale).

    With ``require_segments=False`` a sequence without any segment gets ``kitti=None`` and a
    note instead of an :class:`EvaluationError`.
    """
    check_same_length(gt, est)
    kitti: KittiEvaluation | None = None
    note: str | None = None
    try:
        kitti = kitti_errors(gt, est, lengths_m, sequence=sequence, precision=precision)
    except EvaluationError as exc:
        if require_segments or "no segment" not in exc.message:
            raise
        note = exc.message
    aligned, _ = align_trajectory(gt, est, alignment)
    return TrajectoryMetrics(
        sequence=sequence,
        frames=len(gt),
        path_length_m=gt.path_length_m,
        kitti=kitti,
        kitti_note=note,
        ate=absolute_trajectory_error(gt, est, alignment),
        rpe=relative_pose_error(gt, aligned, rpe_delta_frames),
    )


def evaluate_run(
    sequences: Sequence[RunSequence],
    lengths_m: Sequence[float] | None = None,
    alignment: Alignment = "se3",
    precision: Precision = "devkit",
    require_segments: bool = False,
    rpe_delta_frames: int = 1,
) -> dict[str, TrajectoryMetrics]:
    """Metrics of every sequence of a run directory that has a ground truth (the others are
    left out), by sequence name.

    ``lengths_m``: KITTI segment lengths in metres; ``None``: each sequence's own, as the run
    recorded them (:func:`covio.evaluation.rundir.recorded_lengths_m`), else the devkit's
    100..800 m.
    """
    results = {}
    for sequence in sequences:
        if sequence.ground_truth is None:
            continue
        lengths = lengths_m
        if lengths is None:
            lengths = recorded_lengths_m(sequence) or DEFAULT_LENGTHS_M
        gt, est = load_pair(sequence.ground_truth, sequence.estimate, sequence.format)
        results[sequence.name] = evaluate_trajectory(
            gt,
            est,
            sequence=sequence.name,
            lengths_m=lengths,
            alignment=alignment,
            rpe_delta_frames=rpe_delta_frames,
            require_segments=require_segments,
            precision=precision,
        )
    return results


def pool_kitti(results: Mapping[str, TrajectoryMetrics]) -> KittiEvaluation | None:
    """The devkit's pooled evaluation over every sequence that has segments (``None`` where
    none has): the mean over all their segments, by length over the union of their lengths."""
    evaluations = [m.kitti for m in results.values() if m.kitti is not None]
    if not evaluations:
        return None
    segments = SegmentErrors.concatenate([e.segments for e in evaluations])
    lengths = tuple(sorted({length for e in evaluations for length in e.lengths_m}))
    return KittiEvaluation(segments, lengths, evaluations[0].precision)
