"""Trajectories and their errors: the :class:`Trajectory` record, Umeyama alignment, ATE and RPE.

Conventions (as everywhere in covio): a pose is ``T_world_cam`` (4×4, float64), mapping points
from the camera frame to the world frame; positions are in metres, rotation errors in degrees.

* ATE (absolute trajectory error): the estimate is first aligned to the ground truth with no
  alignment, a rigid SE(3) or a similarity Sim(3) transform (Umeyama, least squares on the
  positions); ATE is then the root-mean-square of the per-frame position differences, in metres.
* RPE (relative pose error) per frame pair ``(i, i + delta)``: the error pose
  ``E_i = (G_i⁻¹·G_{i+delta})⁻¹ · (P_i⁻¹·P_{i+delta})``; its translation norm (m) and rotation
  angle (deg, from the robust ``atan2`` form). RPE is invariant to a rigid alignment but not to
  scale: pass the Sim(3)-aligned estimate to measure it after scale correction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from covio.evaluation.errors import EvaluationError

__all__ = [
    "ALIGNMENTS",
    "ROTATION_TOLERANCE",
    "AbsoluteTrajectoryError",
    "Alignment",
    "RelativePoseError",
    "Similarity",
    "Trajectory",
    "absolute_trajectory_error",
    "align_trajectory",
    "associate_by_time",
    "check_same_length",
    "relative_pose_error",
    "rotation_angle_rad",
    "rotation_angle_robust_rad",
    "rotation_problem",
    "umeyama_alignment",
]

Alignment = Literal["none", "se3", "sim3"]
ALIGNMENTS: tuple[Alignment, ...] = ("none", "se3", "sim3")

# Max |RᵀR − I| entry and |det R − 1| accepted for a rotation read from a file (files carry
# 6–9 significant digits, so a real rotation is off by about 1e-6).
ROTATION_TOLERANCE = 1e-3


def rotation_problem(rotation: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> str | None:
    """Why the 3×3 ``rotation`` is not a rotation matrix (within ``tolerance``), or ``None``."""
    orthogonality = float(np.max(np.abs(rotation.T @ rotation - np.eye(3))))
    if orthogonality > tolerance:
        return f"not a rotation matrix (max |RᵀR − I| = {orthogonality:.3g} > {tolerance:g})"
    det = float(np.linalg.det(rotation))
    if abs(det - 1.0) > tolerance:
        return f"not a rotation matrix (det R = {det:.6g}, a reflection or scaled)"
    return None


def rotation_angle_rad(rotations: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) of rotation matrices ``(..., 3, 3)``, as the KITTI devkit: acos of
    ``(trace − 1) / 2`` clamped to [−1, 1]."""
    trace = np.trace(rotations, axis1=-2, axis2=-1)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def rotation_angle_robust_rad(rotations: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) of ``(..., 3, 3)`` as ``atan2(‖vee(R − Rᵀ)‖ / 2, (trace − 1) / 2)``.

    Unlike acos of the trace alone, this stays accurate for small angles when the matrices are
    only nearly orthonormal (poses read from files with 6–9 digits), where ``1 − cos θ`` is as
    small as the rounding error.
    """
    skew = np.stack(
        [
            rotations[..., 2, 1] - rotations[..., 1, 2],
            rotations[..., 0, 2] - rotations[..., 2, 0],
            rotations[..., 1, 0] - rotations[..., 0, 1],
        ],
        axis=-1,
    )
    sine = np.linalg.norm(skew, axis=-1) / 2.0
    cosine = (np.trace(rotations, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arctan2(sine, cosine)


@dataclass(frozen=True)
class Trajectory:
    """A sequence of camera poses.

    poses: ``(N, 4, 4)`` float64, ``T_world_cam`` (``(N, 3, 4)`` is accepted and completed).
    timestamps_s: ``(N,)`` seconds, strictly increasing, or ``None`` (KITTI files carry none).
    source: where it came from (a file name), used in error messages.
    """

    poses: np.ndarray
    timestamps_s: np.ndarray | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)):
            raise EvaluationError(
                f"poses must have shape (N, 4, 4) or (N, 3, 4), got {poses.shape}",
                source=self.source,
            )
        if poses.shape[1] == 3:
            bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (poses.shape[0], 1, 4))
            poses = np.concatenate([poses, bottom], axis=1)
        bad = ~np.all(np.isfinite(poses), axis=(1, 2))
        bad |= np.any(np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]) > 1e-9, axis=1)
        rotations = np.where(bad[:, None, None], np.eye(3), poses[:, :3, :3])
        gram = np.swapaxes(rotations, 1, 2) @ rotations
        bad |= np.max(np.abs(gram - np.eye(3)), axis=(1, 2)) > ROTATION_TOLERANCE
        bad |= np.abs(np.linalg.det(rotations) - 1.0) > ROTATION_TOLERANCE
        if np.any(bad):  # name the first bad pose and why
            index = int(np.argmax(bad))
            problem = _pose_problem(poses[index]) or "not a rigid pose"
            raise EvaluationError(f"pose {index}: {problem}", source=self.source)
        poses.setflags(write=False)
        object.__setattr__(self, "poses", poses)
        if self.timestamps_s is not None:
            times = np.asarray(self.timestamps_s, dtype=np.float64)
            if times.shape != (poses.shape[0],):
                raise EvaluationError(
                    f"timestamps_s must have shape ({poses.shape[0]},), got {times.shape}",
                    source=self.source,
                )
            if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
                raise EvaluationError(
                    "timestamps must be finite and strictly increasing", source=self.source
                )
            times.setflags(write=False)
            object.__setattr__(self, "timestamps_s", times)

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions(self) -> np.ndarray:
        """``(N, 3)`` camera centres in the world frame, metres."""
        return self.poses[:, :3, 3]

    @property
    def path_length_m(self) -> float:
        """Length of the polyline through the positions, metres."""
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))

    def subset(self, indices: np.ndarray) -> Trajectory:
        times = None if self.timestamps_s is None else self.timestamps_s[indices]
        return Trajectory(self.poses[indices], times, self.source)


def _pose_problem(pose: np.ndarray) -> str | None:
    if not np.all(np.isfinite(pose)):
        return "non-finite value"
    if np.any(np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]) > 1e-9):
        return f"last row must be [0, 0, 0, 1], got {pose[3].tolist()}"
    return rotation_problem(pose[:3, :3])


def check_same_length(gt: Trajectory, est: Trajectory) -> None:
    """Raise :class:`EvaluationError` unless ``gt`` and ``est`` have the same number of poses."""
    if len(gt) != len(est):
        where = f" ({gt.source})" if gt.source else ""
        # The line is the first pose without a counterpart in the other file.
        raise EvaluationError(
            f"has {len(est)} poses but the ground truth{where} has {len(gt)}",
            source=est.source or "estimate",
            line=min(len(gt), len(est)) + 1,
        )
    if len(gt) == 0:
        raise EvaluationError("empty trajectory", source=gt.source)


def associate_by_time(
    gt: Trajectory, est: Trajectory, max_diff_s: float = 0.01
) -> tuple[Trajectory, Trajectory]:
    """Pair poses by timestamp: each estimate with the nearest ground-truth pose within
    ``max_diff_s`` seconds, each ground-truth pose used at most once (first come, in time order).

    Returns the two matched sub-trajectories, of equal length. Needs timestamps on both.
    """
    if gt.timestamps_s is None or est.timestamps_s is None:
        raise EvaluationError(
            "association by time needs timestamps on both trajectories",
            source=est.source if est.timestamps_s is None else gt.source,
        )
    gt_times, est_times = gt.timestamps_s, est.timestamps_s
    right = np.clip(np.searchsorted(gt_times, est_times), 0, len(gt_times) - 1)
    left = np.clip(right - 1, 0, len(gt_times) - 1)
    nearest = np.where(
        np.abs(gt_times[left] - est_times) <= np.abs(gt_times[right] - est_times), left, right
    )
    gt_indices, est_indices, used = [], [], set()
    for est_index, gt_index in enumerate(nearest):
        if abs(gt_times[gt_index] - est_times[est_index]) <= max_diff_s and gt_index not in used:
            used.add(int(gt_index))
            gt_indices.append(int(gt_index))
            est_indices.append(est_index)
    if len(est_indices) < 2:
        raise EvaluationError(
            f"only {len(est_indices)} poses match the ground truth {gt.source or ''} in time "
            f"(max difference {max_diff_s} s)",
            source=est.source,
        )
    return gt.subset(np.array(gt_indices)), est.subset(np.array(est_indices))


@dataclass(frozen=True)
class Similarity:
    """``x ↦ scale · rotation · x + translation`` (scale 1 for a rigid transform)."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0

    @classmethod
    def identity(cls) -> Similarity:
        return cls(np.eye(3), np.zeros(3), 1.0)

    @property
    def matrix(self) -> np.ndarray:
        """4×4 homogeneous matrix ``[s·R | t]``."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out

    def apply_to_points(self, points: np.ndarray) -> np.ndarray:
        """points: ``(N, 3)`` → ``(N, 3)``."""
        return self.scale * points @ self.rotation.T + self.translation

    def apply_to_poses(self, poses: np.ndarray) -> np.ndarray:
        """poses ``(N, 4, 4)`` ``T_world_cam`` → ``T_world'_cam``: rotations turned by R, positions
        mapped as points (so the poses stay rigid, only their positions are scaled)."""
        out = np.array(poses, dtype=np.float64, copy=True)
        out[:, :3, :3] = self.rotation @ out[:, :3, :3]
        out[:, :3, 3] = self.apply_to_points(out[:, :3, 3])
        return out

    def to_dict(self) -> dict[str, object]:
        return {
            "rotation": self.rotation.tolist(),
            "translation_m": self.translation.tolist(),
            "scale": float(self.scale),
        }


def umeyama_alignment(
    source: np.ndarray, target: np.ndarray, with_scale: bool = False
) -> Similarity:
    """The similarity (or, without scale, rigid) transform minimising
    ``Σ_i ‖target_i − (s·R·source_i + t)‖²`` (Umeyama 1991, closed form via an SVD).

    source, target: ``(N, 3)`` corresponding points, metres, N ≥ 2. For degenerate point sets
    (all collinear) the rotation about the common line is not determined; one valid minimiser
    is returned.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise EvaluationError(
            f"source and target must both be (N, 3), got {source.shape} and {target.shape}"
        )
    if source.shape[0] < 2:
        raise EvaluationError(f"alignment needs at least 2 points, got {source.shape[0]}")
    mean_source, mean_target = source.mean(axis=0), target.mean(axis=0)
    centred_source, centred_target = source - mean_source, target - mean_target
    variance_source = float(np.mean(np.sum(centred_source**2, axis=1)))
    if variance_source == 0.0:
        raise EvaluationError("alignment needs points that are not all the same")
    covariance = centred_target.T @ centred_source / source.shape[0]
    u, singular_values, vt = np.linalg.svd(covariance)
    signs = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        signs[2] = -1.0  # the best proper rotation, not a reflection
    rotation = u @ np.diag(signs) @ vt
    scale = float(np.sum(singular_values * signs) / variance_source) if with_scale else 1.0
    translation = mean_target - scale * rotation @ mean_source
    return Similarity(rotation, translation, scale)


def align_trajectory(
    gt: Trajectory, est: Trajectory, alignment: Alignment = "se3"
) -> tuple[Trajectory, Similarity]:
    """``est`` moved onto ``gt`` by ``alignment`` (``none``, ``se3`` or ``sim3``, fitted on the
    positions of corresponding frames), and the transform used."""
    check_same_length(gt, est)
    if alignment == "none":
        transform = Similarity.identity()
    elif alignment in ("se3", "sim3"):
        transform = umeyama_alignment(est.positions, gt.positions, with_scale=alignment == "sim3")
    else:
        raise EvaluationError(f"alignment must be one of {ALIGNMENTS}, got {alignment!r}")
    aligned = Trajectory(transform.apply_to_poses(est.poses), est.timestamps_s, est.source)
    return aligned, transform


def _stats(values: np.ndarray) -> dict[str, float]:
    return {
        "rmse": float(np.sqrt(np.mean(values**2))),
        "mean": float(np.mean(values)),
        "median": float(np.median(values)),
        "std": float(np.std(values)),
        "min": float(np.min(values)),
        "max": float(np.max(values)),
    }


@dataclass(frozen=True)
class AbsoluteTrajectoryError:
    """ATE after ``alignment``. errors_m: ``(N,)`` per-frame position error, metres."""

    alignment: Alignment
    transform: Similarity
    errors_m: np.ndarray
    stats_m: Mapping[str, float] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "stats_m", _stats(self.errors_m))

    @property
    def rmse_m(self) -> float:
        return self.stats_m["rmse"]

    def to_dict(self) -> dict[str, object]:
        return {
            "alignment": self.alignment,
            **{f"{key}_m": value for key, value in self.stats_m.items()},
            "transform": self.transform.to_dict(),
        }


def absolute_trajectory_error(
    gt: Trajectory, est: Trajectory, alignment: Alignment = "se3"
) -> AbsoluteTrajectoryError:
    """ATE of ``est`` against ``gt`` (same length, frame i ↔ frame i) after ``alignment``."""
    aligned, transform = align_trajectory(gt, est, alignment)
    errors = np.linalg.norm(aligned.positions - gt.positions, axis=1)
    return AbsoluteTrajectoryError(alignment, transform, errors)


@dataclass(frozen=True)
class RelativePoseError:
    """RPE over frame pairs ``(i, i + delta_frames)``.

    translation_m, rotation_deg: ``(N − delta_frames,)`` per-pair errors.
    """

    delta_frames: int
    translation_m: np.ndarray
    rotation_deg: np.ndarray
    translation_stats_m: Mapping[str, float] = field(init=False)
    rotation_stats_deg: Mapping[str, float] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "translation_stats_m", _stats(self.translation_m))
        object.__setattr__(self, "rotation_stats_deg", _stats(self.rotation_deg))

    @property
    def translation_rmse_m(self) -> float:
        return self.translation_stats_m["rmse"]

    @property
    def rotation_rmse_deg(self) -> float:
        return self.rotation_stats_deg["rmse"]

    def to_dict(self) -> dict[str, object]:
        return {
            "delta_frames": self.delta_frames,
            **{f"trans_{key}_m": value for key, value in self.translation_stats_m.items()},
            **{f"rot_{key}_deg": value for key, value in self.rotation_stats_deg.items()},
        }


def relative_motions(poses: np.ndarray, delta_frames: int) -> np.ndarray:
    """``T_i⁻¹ · T_{i+delta}`` for poses ``(N, 4, 4)`` → ``(N − delta, 4, 4)``."""
    return np.linalg.inv(poses[:-delta_frames]) @ poses[delta_frames:]


def relative_pose_error(
    gt: Trajectory, est: Trajectory, delta_frames: int = 1
) -> RelativePoseError:
    """RPE of ``est`` against ``gt`` (same length) over pairs ``delta_frames`` apart."""
    check_same_length(gt, est)
    if delta_frames < 1 or delta_frames >= len(gt):
        raise EvaluationError(
            f"delta_frames must be in [1, {len(gt) - 1}] for {len(gt)} poses, got {delta_frames}",
            source=est.source,
        )
    error = np.linalg.inv(relative_motions(gt.poses, delta_frames)) @ relative_motions(
        est.poses, delta_frames
    )
    translation = np.linalg.norm(error[:, :3, 3], axis=1)
    rotation = np.degrees(rotation_angle_robust_rad(error[:, :3, :3]))
    return RelativePoseError(delta_frames, translation, rotation)
