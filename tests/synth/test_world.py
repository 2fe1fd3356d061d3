"""The synthetic world: IMU consistency, determinism, domain differences, drive properties."""

from __future__ import annotations

import hashlib
import itertools

import numpy as np
import pytest

from covio.data import Frame, imu_distance_m
from covio.synth import SyntheticSequence, list_domains, load_domain
from covio.synth.trajectory import rotation_y


def test_at_least_four_domains() -> None:
    names = list_domains()
    assert len(names) >= 4
    assert {"sunny_city", "night_city", "forest_road", "snowy_road"} <= set(names)
    for name in names:
        assert load_domain(name).name == name


def test_unknown_domain_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="unknown domain 'mars'"):
        load_domain("mars")


def test_first_pose_is_identity_and_poses_are_rigid() -> None:
    seq = SyntheticSequence("sunny_city", frames=50, height=32, width=96, seed=0)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    R = seq.poses[:, :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    # The camera stays at its height above the ground plane (y = 0 in the first camera frame).
    np.testing.assert_allclose(seq.poses[:, 1, 3], 0.0, atol=1e-12)


def test_imu_speed_integrates_to_the_ground_truth_path_length() -> None:
    seq = SyntheticSequence("forest_road", frames=200, height=16, width=48, seed=2)
    positions = seq.poses[:, :3, 3]
    gt_steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    frames = [
        Frame(np.zeros((16, 48, 3), np.uint8), t, seq.intrinsics, imu)
        for t, imu in zip(seq.timestamps_s, seq._imu, strict=True)
    ]
    imu_steps = np.array([imu_distance_m(a, b) for a, b in itertools.pairwise(frames)])
    noise = seq.config.noise
    # Per step, the error is the integrated white noise: about std * dt / sqrt(samples per step).
    samples_per_step = noise.imu_rate_hz / seq.config.camera.rate_hz
    step_tolerance = 5 * noise.speed_std_mps * 0.1 / np.sqrt(samples_per_step) + 1e-4
    moving = gt_steps > 0.05
    assert np.all(np.abs(imu_steps[moving] - gt_steps[moving]) < step_tolerance)
    total_error = abs(imu_steps.sum() - gt_steps.sum())
    assert (
        total_error
        < 5 * noise.speed_std_mps * np.sqrt(len(seq.imu_stream)) / noise.imu_rate_hz + 1e-3
    )
    assert gt_steps.sum() > 100.0


def test_drive_has_stops_and_curves_both_ways() -> None:
    seq = SyntheticSequence("night_city", frames=600, height=16, width=48, seed=1)
    speed = seq.imu_stream.speed_mps
    assert np.any(speed == 0.0), "the vehicle should stop at least once in a minute"
    assert speed.max() > 5.0
    yaw_rate = seq.imu_stream.angular_velocity_radps[:, 1]
    assert yaw_rate.max() > 0.05 and yaw_rate.min() < -0.05


def test_gyro_rates_match_pose_differences() -> None:
    cfg = load_domain("sunny_city")
    cfg = cfg.model_copy(
        update={
            "noise": cfg.noise.model_copy(
                update={"gyro_std_radps": 0.0, "accel_std_mps2": 0.0, "speed_std_mps": 0.0}
            )
        }
    )
    seq = SyntheticSequence(cfg, frames=120, height=16, width=48, seed=4)
    t = np.linspace(1.0, 10.0, 50)
    h = 1e-4
    R_minus = seq.drive.poses(t - h)[:, :3, :3]
    R_plus = seq.drive.poses(t + h)[:, :3, :3]
    dR = np.swapaxes(R_minus, 1, 2) @ R_plus  # body-frame increment
    omega_fd = np.stack(
        [dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1
    ) / (4 * h)
    _, omega, force = seq.drive.imu_truth(t)
    # Within 0.1 % (the drive interpolates distance on a 2 ms grid); gyro noise is 0.002 rad/s.
    np.testing.assert_allclose(omega, omega_fd, rtol=1e-3, atol=5e-5)
    # Specific force = R^T (a - g): check it against finite differences of position.
    p = lambda tt: seq.drive.poses(tt)[:, :3, 3]  # noqa: E731
    h = 0.02
    accel_fd = (p(t + h) - 2 * p(t) + p(t - h)) / h**2
    R = seq.drive.poses(t)[:, :3, :3]
    expected = np.einsum("nji,nj->ni", R, accel_fd - np.array([0.0, 9.81, 0.0]))
    # Accelerometer noise is 0.05 m/s^2; the finite difference is good to about 0.01.
    np.testing.assert_allclose(force, expected, atol=0.02)


def test_the_synthetic_gyro_has_the_adis16448s_errors() -> None:
    """White noise, a turn-on bias and a bias random walk of the ADIS16448 (NoiseConfig), the
    bias from a stream of its own: the white noise and the other sensors are unchanged by it."""
    from covio.data.imu import GyroNoise

    adis, noise = GyroNoise(), load_domain("sunny_city").noise
    assert noise.gyro_std_radps == pytest.approx(adis.noise_density_radps_sqrthz * 10.0)
    assert noise.gyro_random_walk_radps2_sqrthz == adis.random_walk_radps2_sqrthz
    assert noise.gyro_turn_on_bias_std_radps == adis.turn_on_bias_std_radps
    seq = SyntheticSequence("sunny_city", frames=601, height=16, width=48, seed=3)
    t = seq.imu_stream.timestamps_s
    _, truth, _ = seq.drive.imu_truth(t)
    error = seq.imu_stream.angular_velocity_radps - truth
    white = np.diff(error, axis=0) / np.sqrt(2)  # the slow bias cancels in differences
    assert white.std(0) == pytest.approx([noise.gyro_std_radps] * 3, rel=0.05)
    # The bias by hand: the same draws from the same stream as the sequence.
    rng = np.random.default_rng([3, 7])
    turn_on = rng.normal(0.0, noise.gyro_turn_on_bias_std_radps, 3)
    steps = rng.normal(0.0, noise.gyro_random_walk_radps2_sqrthz / 10.0, (t.size, 3))
    bias = turn_on + np.cumsum(steps, axis=0)
    assert np.abs(bias.mean(0)).max() > 1e-5  # the bias is there
    # The speed and the accelerometer are untouched by the bias's stream.
    exact = seq.drive.measure_imu(seq.config.noise, np.random.default_rng([3, 2]))
    np.testing.assert_array_equal(exact.speed_mps, seq.imu_stream.speed_mps)
    np.testing.assert_allclose(
        seq.imu_stream.angular_velocity_radps - exact.angular_velocity_radps, bias, atol=1e-12
    )


def test_same_seed_same_bytes_and_other_seed_differs() -> None:
    def digest(seed: int) -> str:
        seq = SyntheticSequence("snowy_road", frames=12, height=48, width=160, seed=seed)
        h = hashlib.sha256()
        for k in (0, 11):
            f = seq[k]
            h.update(f.image.tobytes())
            h.update(f.depth.tobytes())
            h.update(f.imu.speed_mps.tobytes())
        return h.hexdigest()

    assert digest(5) == digest(5)
    assert digest(5) != digest(6)


def test_domains_differ_in_colour_and_texture_statistics() -> None:
    stats = {}
    for name in list_domains():
        seq = SyntheticSequence(name, frames=21, height=48, width=160, seed=0)
        images = np.stack([seq[k].image for k in (0, 10, 20)]).astype(np.float64)
        gray = images.mean(axis=-1)
        gradient = np.abs(np.diff(gray, axis=2)).mean()
        stats[name] = np.concatenate([images.mean(axis=(0, 1, 2)), [gradient]])
    names = sorted(stats)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            distance = np.abs(stats[a][:3] - stats[b][:3]).max()
            assert distance > 8.0 or abs(stats[a][3] - stats[b][3]) > 1.0, (
                a,
                b,
                stats[a],
                stats[b],
            )
    assert stats["night_city"][:3].mean() < stats["sunny_city"][:3].mean() - 20


def test_camera_differs_between_domains() -> None:
    heights = {load_domain(n).camera.height_m for n in list_domains()}
    fovs = {load_domain(n).camera.hfov_deg for n in list_domains()}
    assert len(heights) > 2 and len(fovs) > 2


def test_depth_is_zero_only_for_sky_and_matches_flat_ground() -> None:
    seq = SyntheticSequence("desert_road", frames=3, height=96, width=320, seed=0)
    f = seq[0]
    # At the first frame the camera looks along the road; the bottom row sees flat ground at
    # depth h * fy / (v - cy) (unless an object is in the way).
    K = f.intrinsics
    v = 95
    expected = seq.config.camera.height_m * K[1, 1] / (v - K[1, 2])
    centre = f.depth[v, 140:180]
    assert np.median(centre) == pytest.approx(expected, rel=1e-4)
    assert np.mean(f.depth[0] == 0) > 0.9  # the top row is mostly sky in the desert


def test_heading_stays_bounded() -> None:
    seq = SyntheticSequence("forest_road", frames=1200, height=8, width=16, seed=9)
    heading = np.arctan2(seq.poses[:, 0, 2], seq.poses[:, 2, 2])
    assert np.abs(heading).max() < np.deg2rad(85)
    np.testing.assert_allclose(rotation_y(0.0), np.eye(3))
