"""Umeyama alignment, ATE and RPE; evo as an independent check where installed."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from covio.evaluation import (
    EvaluationError,
    Similarity,
    Trajectory,
    absolute_trajectory_error,
    align_trajectory,
    read_kitti,
    relative_pose_error,
    umeyama_alignment,
)
from covio.evaluation.trajectory import associate_by_time

from .conftest import integrate, straight, wiggly

KNOWN = Similarity(
    rotation=Rotation.from_euler("zyx", [30.0, -20.0, 10.0], degrees=True).as_matrix(),
    translation=np.array([4.0, -2.0, 7.5]),
    scale=2.5,
)


def test_umeyama_recovers_a_known_similarity() -> None:
    points = np.random.default_rng(0).normal(size=(50, 3)) * 10.0
    fitted = umeyama_alignment(points, KNOWN.apply_to_points(points), with_scale=True)
    np.testing.assert_allclose(fitted.rotation, KNOWN.rotation, atol=1e-12)
    np.testing.assert_allclose(fitted.translation, KNOWN.translation, atol=1e-10)
    assert fitted.scale == pytest.approx(2.5, rel=1e-12)


def test_umeyama_without_scale_recovers_a_rigid_transform() -> None:
    rigid = Similarity(KNOWN.rotation, KNOWN.translation, 1.0)
    points = np.random.default_rng(1).normal(size=(20, 3))
    fitted = umeyama_alignment(points, rigid.apply_to_points(points))
    np.testing.assert_allclose(fitted.matrix, rigid.matrix, atol=1e-12)
    assert fitted.scale == 1.0


def test_umeyama_returns_a_rotation_not_a_reflection() -> None:
    points = np.random.default_rng(2).normal(size=(30, 3))
    mirrored = points * [1.0, 1.0, -1.0]
    fitted = umeyama_alignment(points, mirrored, with_scale=True)
    assert np.linalg.det(fitted.rotation) == pytest.approx(1.0)


def test_ate_after_alignment_removes_a_similarity_exactly() -> None:
    gt = wiggly(200)
    moved = Trajectory(KNOWN.apply_to_poses(gt.poses))
    assert absolute_trajectory_error(gt, moved, "sim3").rmse_m == pytest.approx(0.0, abs=1e-9)
    rigid = Trajectory(Similarity(KNOWN.rotation, KNOWN.translation).apply_to_poses(gt.poses))
    assert absolute_trajectory_error(gt, rigid, "se3").rmse_m == pytest.approx(0.0, abs=1e-9)
    assert absolute_trajectory_error(gt, rigid, "none").rmse_m > 1.0
    aligned, transform = align_trajectory(gt, moved, "sim3")
    assert transform.scale == pytest.approx(1 / 2.5)
    np.testing.assert_allclose(aligned.poses, gt.poses, atol=1e-9)


def test_ate_without_alignment_is_the_rms_position_difference() -> None:
    gt, est = straight(4), straight(4, scale=2.0)  # errors 0, 1, 2, 3 m
    ate = absolute_trajectory_error(gt, est, "none")
    assert ate.rmse_m == pytest.approx(np.sqrt((0 + 1 + 4 + 9) / 4))
    assert ate.stats_m["max"] == 3.0
    assert ate.stats_m["mean"] == 1.5


def test_rpe_per_frame_pair() -> None:
    yaw = np.radians(2.0)
    gt, est = straight(11), integrate(11, 1.1, yaw)
    rpe = relative_pose_error(gt, est, delta_frames=1)
    # every pair: 0.1 m too far forward and 2 degrees of extra yaw
    np.testing.assert_allclose(rpe.translation_m, 0.1, atol=1e-12)
    np.testing.assert_allclose(rpe.rotation_deg, 2.0, atol=1e-9)
    assert relative_pose_error(gt, est, delta_frames=2).translation_m.shape == (9,)
    with pytest.raises(EvaluationError, match="delta_frames"):
        relative_pose_error(gt, est, delta_frames=11)


def test_association_by_time() -> None:
    gt = Trajectory(straight(10).poses, np.arange(10) * 0.1)
    est = Trajectory(straight(10).poses[::2], np.arange(0, 10, 2) * 0.1 + 0.004)
    gt_matched, est_matched = associate_by_time(gt, est, max_diff_s=0.01)
    assert len(gt_matched) == len(est_matched) == 5
    np.testing.assert_allclose(gt_matched.positions, est_matched.positions)
    with pytest.raises(EvaluationError, match="match the ground truth"):
        associate_by_time(gt, est, max_diff_s=0.001)


def test_trajectory_rejects_bad_poses() -> None:
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, 0, 0] = 2.0
    with pytest.raises(EvaluationError, match="pose 1: not a rotation matrix"):
        Trajectory(poses, source="x.txt")
    poses[1, 0, 0] = np.nan
    with pytest.raises(EvaluationError, match=r"x\.txt: pose 1: non-finite"):
        Trajectory(poses, source="x.txt")
    with pytest.raises(EvaluationError, match="shape"):
        Trajectory(np.zeros((3, 3, 3)))


@pytest.mark.needs_shared
def test_ate_and_rpe_agree_with_evo(kitti_trajectories) -> None:
    evo_metrics = pytest.importorskip("evo.core.metrics", reason="evo (test-only check) missing")
    from evo.core.trajectory import PosePath3D

    gt = read_kitti(kitti_trajectories / "00_gt.txt")
    est = read_kitti(kitti_trajectories / "00_orb_slam2.txt")
    for alignment, correct_scale in (("se3", False), ("sim3", True)):
        reference = PosePath3D(poses_se3=list(gt.poses))
        estimate = PosePath3D(poses_se3=list(est.poses))
        estimate.align(reference, correct_scale=correct_scale)
        ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        ape.process_data((reference, estimate))
        expected = ape.get_statistic(evo_metrics.StatisticsType.rmse)
        ate = absolute_trajectory_error(gt, est, alignment)  # type: ignore[arg-type]
        assert ate.rmse_m == pytest.approx(expected, rel=1e-9)
    reference = PosePath3D(poses_se3=list(gt.poses))
    estimate = PosePath3D(poses_se3=list(est.poses))
    rpe = relative_pose_error(gt, est, delta_frames=1)
    for relation, ours in (
        (evo_metrics.PoseRelation.translation_part, rpe.translation_rmse_m),
        (evo_metrics.PoseRelation.rotation_angle_deg, rpe.rotation_rmse_deg),
    ):
        metric = evo_metrics.RPE(relation, delta=1, delta_unit=evo_metrics.Unit.frames)
        metric.process_data((reference, estimate))
        assert ours == pytest.approx(
            metric.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-6
        )
