"""KITTI odometry errors: hand-computable cases and agreement with the official devkit."""

from __future__ import annotations

import numpy as np
import pytest

from covio.evaluation import EvaluationError, Trajectory, evaluate_kitti, kitti_errors, read_kitti
from covio.evaluation.kitti import parse_lengths, segment_errors, trajectory_distances

from .conftest import integrate, straight, wiggly


@pytest.mark.parametrize("precision", ["float64", "devkit"])
def test_straight_path_with_scale_error_gives_that_error(precision: str) -> None:
    gt, est = straight(301), straight(301, scale=1.1)
    result = kitti_errors(gt, est, lengths_m=(100.0, 200.0), precision=precision)  # type: ignore[arg-type]
    # The devkit's end frame is the first one *beyond* start + L: 101 (201) frames of 1 m, so
    # the gt segment is 101 m (201 m) and the estimate 10 % longer: an error of 10.1 m per 100 m
    # (20.1 m per 200 m), both divided by the nominal length.
    per_length = result.per_length()
    assert per_length[100.0].t_err_percent == pytest.approx(10.1, rel=1e-6)
    assert per_length[200.0].t_err_percent == pytest.approx(10.05, rel=1e-6)
    assert result.overall.r_err_deg_per_100m == pytest.approx(0.0, abs=1e-9)
    # starts 0, 10, ..., 190 for 100 m (end ≤ 300), 0..90 for 200 m
    assert per_length[100.0].segments == 20
    assert per_length[200.0].segments == 10
    assert result.overall.segments == 30


def test_constant_yaw_drift_gives_known_rotation_error() -> None:
    yaw = 0.001  # rad per frame, the estimate turns while the ground truth goes straight
    gt, est = straight(250), integrate(250, 1.0, yaw)
    result = kitti_errors(gt, est, lengths_m=(100.0,), precision="float64")
    # each segment spans 101 frames, so the heading error is 101·yaw over 100 m
    expected_rad_per_m = 101 * yaw / 100.0
    assert result.overall.r_err_rad_per_m == pytest.approx(expected_rad_per_m, rel=1e-9)
    assert result.overall.r_err_deg_per_m == pytest.approx(np.degrees(expected_rad_per_m))
    assert result.overall.r_err_deg_per_100m == pytest.approx(100 * np.degrees(expected_rad_per_m))
    devkit = kitti_errors(gt, est, lengths_m=(100.0,))
    assert devkit.overall.r_err_rad_per_m == pytest.approx(expected_rad_per_m, rel=1e-3)


def test_identical_trajectories_give_zero() -> None:
    gt = wiggly(400)
    result = kitti_errors(gt, gt, lengths_m=(50.0, 100.0))
    assert result.overall.t_err_percent == pytest.approx(0.0, abs=1e-12)  # inverse round-off
    assert result.overall.r_err_deg_per_100m == 0.0
    assert result.overall.segments > 0


def test_errors_do_not_depend_on_the_world_frame() -> None:
    gt, est = wiggly(300, seed=1), wiggly(300, seed=2)
    shift = np.eye(4)
    shift[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    shift[:3, 3] = [5.0, -3.0, 2.0]
    moved = Trajectory(shift @ est.poses)
    a = kitti_errors(gt, est, lengths_m=(50.0,), precision="float64").overall
    b = kitti_errors(gt, moved, lengths_m=(50.0,), precision="float64").overall
    assert a.t_err_percent == pytest.approx(b.t_err_percent, rel=1e-9)
    assert a.r_err_rad_per_m == pytest.approx(b.r_err_rad_per_m, rel=1e-9)


def test_pooled_mean_is_over_all_segments_of_all_sequences() -> None:
    sequences = {
        "a": (straight(150), straight(150, scale=1.2)),
        "b": (straight(400), straight(400)),
    }
    result = evaluate_kitti(sequences, lengths_m=(100.0,), precision="float64")
    per_sequence = result.per_sequence()
    assert per_sequence["a"].segments == 5  # starts 0..40
    assert per_sequence["b"].segments == 30  # starts 0..290
    expected = 5 * per_sequence["a"].t_err_percent / 35
    assert result.overall.t_err_percent == pytest.approx(expected, rel=1e-12)
    data = result.to_dict()
    assert data["segments"] == 35
    assert data["per_sequence"]["a"]["per_length"]["100"]["segments"] == 5  # type: ignore[index]


def test_short_sequence_has_no_segment_and_says_so() -> None:
    gt = straight(60)  # 59 m
    with pytest.raises(EvaluationError, match=r"no segment of 100, .* 59\.0 m long.*--lengths"):
        kitti_errors(gt, gt, sequence="short")
    result = kitti_errors(gt, gt, lengths_m=parse_lengths("10,20,30,40,50"))
    assert set(result.per_length()) == {10.0, 20.0, 30.0, 40.0, 50.0}


def test_lengths_and_sizes_are_checked() -> None:
    with pytest.raises(EvaluationError, match="positive"):
        parse_lengths("10,-5")
    with pytest.raises(EvaluationError, match="comma-separated"):
        parse_lengths("10;20")
    with pytest.raises(EvaluationError, match="has 99 poses but the ground truth has 100"):
        segment_errors(straight(100), straight(99))


def test_distances_are_cumulative() -> None:
    distances = trajectory_distances(straight(5, step_m=2.0).poses, precision="float64")
    np.testing.assert_allclose(distances, [0.0, 2.0, 4.0, 6.0, 8.0])


@pytest.mark.needs_shared
def test_agrees_with_the_official_devkit_on_orb_slam2_sequence_00(kitti_trajectories) -> None:
    gt = read_kitti(kitti_trajectories / "00_gt.txt")
    est = read_kitti(kitti_trajectories / "00_orb_slam2.txt")
    overall = kitti_errors(gt, est).overall
    assert overall.segments == 3283
    assert round(overall.t_err_percent, 4) == 0.6997
    assert round(overall.r_err_deg_per_100m, 4) == 0.2534
    assert round(overall.r_err_rad_per_m, 6) == 0.000044
    # In double precision the rotation error differs from the devkit's float32 in the 4th digit.
    double = kitti_errors(gt, est, precision="float64").overall
    assert double.segments == 3283
    assert double.t_err_percent == pytest.approx(overall.t_err_percent, abs=1e-4)
    assert double.r_err_deg_per_100m == pytest.approx(overall.r_err_deg_per_100m, abs=1e-4)
