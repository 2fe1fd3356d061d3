"""The baselines beside PoseNet (constant-velocity, speed-only, imu) and ``gyro="rotation"``:
against a synthetic drive's exact poses, closed forms and the only-source learner itself."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from covio.data.frame import DataError, Frame
from covio.inertial import imu_rotation, so3_log
from covio.models.bundle import ModelConfig, Networks
from covio.online import Learner, OnlineConfig
from helpers.drives import drive_frames

pytestmark = pytest.mark.usefixtures("one_torch_thread")
H = W = 64


@pytest.fixture(scope="module")
def networks() -> Networks:
    torch.manual_seed(0)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny"))


def _drive_frames(count: int = 40, gyro: bool = True) -> list[Frame]:
    return drive_frames(count, gyro, H, W)


def _run(networks, config, frames):
    learner = Learner(copy.deepcopy(networks), config)
    learner.begin_sequence("s")
    return [learner.step(f, i) for i, f in enumerate(frames)]


def test_speed_only_drives_straight_by_the_imu_distance(networks):
    frames = _drive_frames()
    results = _run(networks, OnlineConfig(adapt=False, baseline="speed-only"), frames)
    kept = [r for r in results if r.kept]
    path = sum(np.linalg.norm(np.linalg.inv(r.pose)[:3, 3]) for r in kept[1:])
    assert path == pytest.approx(sum(r.distance_m for r in kept[1:]), rel=1e-12)
    final = kept[-1].T_world_cam
    assert np.allclose(final[:3, :3], np.eye(3))
    assert final[:3, 3] == pytest.approx([0.0, 0.0, path])


def test_imu_dead_reckoning_follows_the_true_drive(networks):
    frames = _drive_frames()
    results = _run(networks, OnlineConfig(adapt=False, baseline="imu"), frames)
    kept = [(i, r) for i, r in enumerate(results) if r.kept]
    first = frames[kept[0][0]].pose
    length = sum(r.distance_m for _, r in kept)
    for i, r in kept:
        truth = np.linalg.inv(first) @ frames[i].pose
        assert np.linalg.norm(so3_log(truth[:3, :3].T @ r.T_world_cam[:3, :3])) < 2e-3
        # the IMU's distance is the arc's; pitch wobble and sampling leave < 1 % of the path
        assert np.linalg.norm(truth[:3, 3] - r.T_world_cam[:3, 3]) < 0.01 * length
    turned = np.degrees(np.linalg.norm(so3_log(kept[-1][1].T_world_cam[:3, :3])))
    assert turned > 20  # the drive turns (38 degrees in 4 s): the test is not of a straight line


def test_constant_velocity_repeats_the_previous_pairs_estimate(networks):
    frames = _drive_frames(20)
    source = _run(networks, OnlineConfig(adapt=False), frames)
    repeated = _run(networks, OnlineConfig(adapt=False, baseline="constant-velocity"), frames)
    estimates = [r.pose for r in source if r.kept][1:]
    outputs = [r.pose for r in repeated if r.kept][1:]
    np.testing.assert_array_equal(outputs[0], estimates[0])
    for k in range(1, len(outputs)):
        np.testing.assert_array_equal(outputs[k], estimates[k - 1])


def test_gyro_rotation_keeps_posenets_direction_only(networks):
    frames = _drive_frames(20)
    source = _run(networks, OnlineConfig(adapt=False), frames)
    gyro = _run(networks, OnlineConfig(adapt=False, gyro="rotation"), frames)
    kept = [i for i, r in enumerate(source) if r.kept]
    assert kept == list(range(len(frames)))  # driving > 2 m/s: every frame passes the gate
    for b in kept[1:]:
        posenet = np.linalg.inv(source[b].pose)
        out = np.linalg.inv(gyro[b].pose)
        assert np.allclose(out[:3, :3], imu_rotation(frames[b - 1], frames[b]), atol=1e-12)
        assert np.linalg.norm(out[:3, 3]) == pytest.approx(gyro[b].distance_m, rel=1e-9)
        direction = posenet[:3, 3] / np.linalg.norm(posenet[:3, 3])
        assert np.allclose(out[:3, 3] / np.linalg.norm(out[:3, 3]), direction)


def test_a_resumed_imu_baseline_continues_exactly(networks, tmp_path):
    frames = _drive_frames(16)
    config = OnlineConfig(adapt=False, baseline="imu", min_distance_m=1.5)  # skips frames
    expected = _run(networks, config, frames)
    first = Learner(copy.deepcopy(networks), config)
    first.begin_sequence("s")
    for i, f in enumerate(frames[:9]):
        first.step(f, i)
    first.save(tmp_path / "state")
    again = Learner.load(tmp_path / "state", copy.deepcopy(networks))
    got = [again.step(f, i) for i, f in enumerate(frames[9:], start=9)]
    assert any(not r.kept for r in got) and any(r.kept for r in got)
    for a, b in zip(expected[9:], got, strict=True):
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)


def test_settings_that_cannot_work_are_refused(networks):
    with pytest.raises(ValueError, match="adapt=False"):
        OnlineConfig(baseline="imu")
    with pytest.raises(ValueError, match="baseline"):
        OnlineConfig(adapt=False, baseline="imu", gyro="rotation")
    with pytest.raises(ValueError, match="baseline"):
        OnlineConfig(adapt=False, baseline="zero")
    frames = _drive_frames(4, gyro=False)
    learner = Learner(copy.deepcopy(networks), OnlineConfig(adapt=False, baseline="imu"))
    learner.begin_sequence("s")
    with pytest.raises(DataError, match="angular_velocity_radps"):
        learner.step(frames[0], 0)


def test_the_cli_runs_a_baseline_and_refuses_it_where_posenet_predicts(networks, tmp_path, capsys):
    import json

    from covio.cli import main
    from covio.models.checkpoint import save_checkpoint

    ckpt = save_checkpoint(networks, tmp_path / "ckpt")
    spec = "synth:forest_road:seed=4:frames=20"
    common = ["--checkpoint", str(ckpt), "--lengths-m", "5", "--no-progress"]
    run = tmp_path / "imu"
    assert main(["adapt", spec, *common, "--mode", "imu", "--out", str(run), "--no-weights"]) == 0
    (metrics_file,) = run.glob("*/metrics.json")
    metrics = json.loads(metrics_file.read_text())
    assert metrics["t_err_percent"] < 5  # dead reckoning with the synthetic IMU
    capsys.readouterr()
    assert (
        main(["run", spec, *common, "--async", "--mode", "imu", "--out", str(tmp_path / "a")]) == 2
    )
    assert "--async" in capsys.readouterr().err
    assert main(["adapt", spec, *common, "--gyro-from-poses", "--out", str(tmp_path / "g")]) == 2
    assert "KITTI layouts only" in capsys.readouterr().err
