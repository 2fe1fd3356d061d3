"""Frames of a synthetic drive with its exact IMU and poses and random images, for the tests
of what the learner does with the inertial data (baselines, the gyro's uses)."""

from __future__ import annotations

import numpy as np

from covio.data.frame import Frame, Imu


def drive_frames(
    count: int = 40, gyro: bool = True, height: int = 64, width: int = 64, seed: int = 4
) -> list[Frame]:
    """``count`` frames at 10 Hz of a ``forest_road`` drive with its exact (noise-free) 200 Hz
    IMU (no gyro with ``gyro=False``) and poses; random ``height × width`` images."""
    from covio.synth.domains import load_domain
    from covio.synth.trajectory import make_drive

    drive = make_drive(load_domain("forest_road"), count / 10 + 1, np.random.default_rng(seed))
    t = np.arange(0, count / 10 + 0.5, 0.005)
    speed, omega, _ = drive.imu_truth(t)
    times = np.arange(count) / 10
    poses = drive.poses(times)
    rng = np.random.default_rng(0)
    frames, start = [], 0
    for k, when in enumerate(times):
        end = int(np.searchsorted(t, when, side="right"))
        sl = slice(start, max(end, start + 1))
        imu = Imu(t[sl], speed[sl], omega[sl] if gyro else None)
        image = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
        intrinsics = np.array([[50.0, 0, width / 2], [0, 50.0, height / 2], [0, 0, 1]])
        frames.append(Frame(image, float(when), intrinsics, imu, pose=poses[k]))
        start = end
    return frames
