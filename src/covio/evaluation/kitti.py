"""KITTI odometry errors, computed as the official devkit (``evaluate_odometry.cpp``) does.

For ground-truth poses ``G`` and estimated poses ``P`` (``T_world_cam``, one per frame, the same
number of frames):

1. the cumulative path length ``d`` along the ground truth;
2. start frames ``0, 10, 20, …``; for each segment length ``L`` (100, 200, …, 800 m by default)
   the end frame is the first frame whose ``d`` exceeds ``d[start] + L``; where there is no such
   frame the segment is skipped;
3. the error pose ``E = (P_start⁻¹·P_end)⁻¹ · (G_start⁻¹·G_end)``; the translation error
   ``‖t_E‖ / L`` and the rotation error ``acos(clamp((trace(R_E) − 1)/2, −1, 1)) / L``;
4. the mean over all segments of all sequences together (the devkit's pooled mean), and also
   per sequence and per segment length.

Units: ``t_err_percent`` (100 · m/m), ``r_err_deg_per_100m`` (the unit of the paper's tables),
``r_err_deg_per_m`` and ``r_err_rad_per_m`` (the devkit's raw unit).

Precision: the devkit keeps path lengths and per-segment errors in single precision and takes
the rotation angle as a single-precision ``acos`` of a value near 1, where float32 resolves
angles only to about ``6e-8 / θ`` rad. This moves the published numbers in the fourth digit
(ORB-SLAM2 on sequence 00: r_err 0.25335 deg/100 m as the devkit, 0.25333 in float64), so the
default ``precision="devkit"`` reproduces those float32 steps, including the sequential float32
sums of the mean; ``precision="float64"`` computes everything in double precision.

A sequence with no segment at all (shorter than the shortest length) raises an
:class:`~covio.evaluation.EvaluationError` that says so, rather than reporting a silent zero.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from covio.evaluation.errors import EvaluationError
from covio.evaluation.trajectory import Trajectory, check_same_length, rotation_angle_rad

__all__ = [
    "DEFAULT_LENGTHS_M",
    "STEP_FRAMES",
    "KittiEvaluation",
    "KittiSummary",
    "Precision",
    "SegmentErrors",
    "evaluate_kitti",
    "kitti_errors",
    "parse_lengths",
    "segment_errors",
    "trajectory_distances",
]

DEFAULT_LENGTHS_M: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
STEP_FRAMES = 10  # the devkit's "every second" at KITTI's 10 Hz
Precision = Literal["devkit", "float64"]
_F32 = np.float32


def _norm_f32(vectors: np.ndarray) -> np.ndarray:
    """Row norms as the devkit: components cast to float, ``sqrt(dx*dx + dy*dy + dz*dz)``."""
    v = vectors.astype(_F32)
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])


def trajectory_distances(poses: np.ndarray, precision: Precision = "devkit") -> np.ndarray:
    """Cumulative path length (m) along the positions of ``poses`` ``(N, 4, 4)`` → ``(N,)``,
    starting at 0 (float32 values, summed in order, for ``precision="devkit"``)."""
    differences = np.diff(poses[:, :3, 3], axis=0)
    if precision == "devkit":
        return np.concatenate([[_F32(0.0)], np.cumsum(_norm_f32(differences), dtype=_F32)])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(differences, axis=1))])


def _rotation_error_f32(rotations: np.ndarray) -> np.ndarray:
    """The devkit's ``rotationError``: float diagonal, ``d = 0.5*(a+b+c-1.0)`` stored as float,
    float ``acos`` of ``d`` clamped to [−1, 1]."""
    a, b, c = (rotations[:, i, i].astype(_F32) for i in range(3))
    d = (0.5 * ((a + b + c).astype(np.float64) - 1.0)).astype(_F32)
    return np.arccos(np.clip(d, _F32(-1.0), _F32(1.0)))


def _mean(values: np.ndarray, precision: Precision) -> float:
    if precision == "devkit":  # float accumulator, summed in order, divided by float(count)
        return float(np.cumsum(values.astype(_F32), dtype=_F32)[-1] / _F32(len(values)))
    return float(np.mean(values))


def parse_lengths(text: str) -> tuple[float, ...]:
    """``"10,20,30"`` → ``(10.0, 20.0, 30.0)``; every length must be a positive number."""
    try:
        lengths = tuple(float(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise EvaluationError(
            f"segment lengths must be comma-separated numbers in metres, got {text!r}"
        ) from None
    _check_lengths(lengths)
    return lengths


def _check_lengths(lengths: Sequence[float]) -> None:
    if not lengths or any(not np.isfinite(length) or length <= 0 for length in lengths):
        raise EvaluationError(f"segment lengths must be positive metres, got {list(lengths)}")


@dataclass(frozen=True)
class SegmentErrors:
    """One entry per evaluated segment (all arrays ``(M,)``).

    sequence: sequence names; first_frame, last_frame: frame indices; length_m: the nominal
    segment length; t_err: translation error per metre (m/m); r_err_rad_per_m: rotation error.
    """

    sequence: tuple[str, ...]
    first_frame: np.ndarray
    last_frame: np.ndarray
    length_m: np.ndarray
    t_err: np.ndarray
    r_err_rad_per_m: np.ndarray

    def __len__(self) -> int:
        return len(self.sequence)

    @classmethod
    def concatenate(cls, parts: Sequence[SegmentErrors]) -> SegmentErrors:
        return cls(
            tuple(name for part in parts for name in part.sequence),
            np.concatenate([part.first_frame for part in parts]),
            np.concatenate([part.last_frame for part in parts]),
            np.concatenate([part.length_m for part in parts]),
            np.concatenate([part.t_err for part in parts]),
            np.concatenate([part.r_err_rad_per_m for part in parts]),
        )

    def select(self, mask: np.ndarray) -> SegmentErrors:
        indices = np.flatnonzero(mask)
        return SegmentErrors(
            tuple(self.sequence[i] for i in indices),
            self.first_frame[indices],
            self.last_frame[indices],
            self.length_m[indices],
            self.t_err[indices],
            self.r_err_rad_per_m[indices],
        )


@dataclass(frozen=True)
class KittiSummary:
    """Mean errors over ``segments`` segments."""

    t_err_percent: float
    r_err_deg_per_100m: float
    r_err_deg_per_m: float
    r_err_rad_per_m: float
    segments: int

    @classmethod
    def of(cls, errors: SegmentErrors, precision: Precision = "devkit") -> KittiSummary:
        if len(errors) == 0:
            raise EvaluationError("no segment to average")
        r_rad_per_m = _mean(errors.r_err_rad_per_m, precision)
        return cls(
            t_err_percent=100.0 * _mean(errors.t_err, precision),
            r_err_deg_per_100m=100.0 * float(np.degrees(r_rad_per_m)),
            r_err_deg_per_m=float(np.degrees(r_rad_per_m)),
            r_err_rad_per_m=r_rad_per_m,
            segments=len(errors),
        )

    def to_dict(self) -> dict[str, float | int]:
        return {
            "t_err_percent": self.t_err_percent,
            "r_err_deg_per_100m": self.r_err_deg_per_100m,
            "r_err_deg_per_m": self.r_err_deg_per_m,
            "r_err_rad_per_m": self.r_err_rad_per_m,
            "segments": self.segments,
        }


def segment_errors(
    gt: Trajectory,
    est: Trajectory,
    lengths_m: Sequence[float] = DEFAULT_LENGTHS_M,
    step_frames: int = STEP_FRAMES,
    sequence: str = "",
    precision: Precision = "devkit",
) -> SegmentErrors:
    """Per-segment errors of one sequence (the devkit's ``calcSequenceErrors``).

    Raises :class:`EvaluationError` when the lengths differ or when there is no segment at all.
    """
    check_same_length(gt, est)
    _check_lengths(lengths_m)
    if step_frames < 1:
        raise EvaluationError(f"step_frames must be ≥ 1, got {step_frames}")
    distances = trajectory_distances(gt.poses, precision)
    firsts, lasts, lengths = [], [], []
    # Order as the devkit: by start frame, then by length.
    for first in range(0, len(gt), step_frames):
        for length in lengths_m:
            # First frame whose distance exceeds d[first] + L (d is non-decreasing); the sum
            # is a float in the devkit.
            target = distances[first] + (_F32(length) if precision == "devkit" else length)
            last = int(np.searchsorted(distances, target, side="right"))
            if last < len(gt):
                firsts.append(first)
                lasts.append(last)
                lengths.append(float(length))
    if not firsts:
        name = f"sequence '{sequence}'" if sequence else "sequence"
        raise EvaluationError(
            f"{name} has no segment of {_format_lengths(lengths_m)} m: its ground-truth path is "
            f"{distances[-1]:.1f} m long (a segment of L m needs a frame more than L m beyond a "
            f"start frame, one every {step_frames} frames); choose shorter segment lengths, "
            f"e.g. --lengths 10,20,30,40,50",
            source=est.source,
        )
    first_idx, last_idx = np.array(firsts), np.array(lasts)
    length_arr = np.array(lengths)
    delta_gt = np.linalg.inv(gt.poses[first_idx]) @ gt.poses[last_idx]
    delta_est = np.linalg.inv(est.poses[first_idx]) @ est.poses[last_idx]
    error = np.linalg.inv(delta_est) @ delta_gt
    if precision == "devkit":
        length_f32 = length_arr.astype(_F32)
        t_err = (_norm_f32(error[:, :3, 3]) / length_f32).astype(np.float64)
        r_err = (_rotation_error_f32(error[:, :3, :3]) / length_f32).astype(np.float64)
    elif precision == "float64":
        t_err = np.linalg.norm(error[:, :3, 3], axis=1) / length_arr
        r_err = rotation_angle_rad(error[:, :3, :3]) / length_arr
    else:
        raise EvaluationError(f"precision must be 'devkit' or 'float64', got {precision!r}")
    return SegmentErrors(
        sequence=(sequence,) * len(firsts),
        first_frame=first_idx,
        last_frame=last_idx,
        length_m=length_arr,
        t_err=t_err,
        r_err_rad_per_m=r_err,
    )


def _format_lengths(lengths: Sequence[float]) -> str:
    return ", ".join(f"{length:g}" for length in lengths)


@dataclass(frozen=True)
class KittiEvaluation:
    """The segments of one or more sequences, with the pooled, per-sequence and per-length
    means."""

    segments: SegmentErrors
    lengths_m: tuple[float, ...]
    precision: Precision = "devkit"

    @property
    def overall(self) -> KittiSummary:
        """The devkit's number: the mean over all segments of all sequences."""
        return KittiSummary.of(self.segments, self.precision)

    def per_sequence(self) -> dict[str, KittiSummary]:
        names = list(dict.fromkeys(self.segments.sequence))
        sequence = np.array(self.segments.sequence, dtype=object)
        return {
            name: KittiSummary.of(self.segments.select(sequence == name), self.precision)
            for name in names
        }

    def per_length(self, sequence: str | None = None) -> dict[float, KittiSummary]:
        """Means by segment length (lengths without any segment are left out), pooled over all
        sequences or for ``sequence`` only."""
        segments = self.segments
        if sequence is not None:
            segments = segments.select(np.array(segments.sequence, dtype=object) == sequence)
        return {
            length: KittiSummary.of(segments.select(segments.length_m == length), self.precision)
            for length in self.lengths_m
            if np.any(segments.length_m == length)
        }

    def to_dict(self) -> dict[str, object]:
        """JSON-ready: the overall means at top level, then ``per_length`` and ``per_sequence``
        (each with its own ``per_length``). Length keys are strings of metres (``"100"``)."""
        return {
            **self.overall.to_dict(),
            "lengths_m": list(self.lengths_m),
            "precision": self.precision,
            "per_length": {
                f"{length:g}": summary.to_dict() for length, summary in self.per_length().items()
            },
            "per_sequence": {
                name: {
                    **summary.to_dict(),
                    "per_length": {
                        f"{length:g}": item.to_dict()
                        for length, item in self.per_length(name).items()
                    },
                }
                for name, summary in self.per_sequence().items()
            },
        }


def evaluate_kitti(
    sequences: Mapping[str, tuple[Trajectory, Trajectory]],
    lengths_m: Sequence[float] = DEFAULT_LENGTHS_M,
    step_frames: int = STEP_FRAMES,
    precision: Precision = "devkit",
) -> KittiEvaluation:
    """KITTI errors of several sequences, ``{name: (ground_truth, estimate)}``, pooled as the
    devkit does. Every sequence must have at least one segment."""
    if not sequences:
        raise EvaluationError("no sequence to evaluate")
    parts = [
        segment_errors(gt, est, lengths_m, step_frames, name, precision)
        for name, (gt, est) in sequences.items()
    ]
    lengths = tuple(float(length) for length in lengths_m)
    return KittiEvaluation(SegmentErrors.concatenate(parts), lengths, precision)


def kitti_errors(
    gt: Trajectory,
    est: Trajectory,
    lengths_m: Sequence[float] = DEFAULT_LENGTHS_M,
    step_frames: int = STEP_FRAMES,
    sequence: str = "sequence",
    precision: Precision = "devkit",
) -> KittiEvaluation:
    """KITTI errors of a single sequence (see :func:`evaluate_kitti`)."""
    return evaluate_kitti({sequence: (gt, est)}, lengths_m, step_frames, precision)
