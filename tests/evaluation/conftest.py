"""Shared helpers for the evaluation tests: synthetic trajectories and the shared data folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from covio.evaluation import Trajectory

# The folder shared/data beside the repository root (../shared/data from the project root).
SHARED_DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
KITTI_TRAJECTORIES = SHARED_DATA / "kitti_trajectories"


@pytest.fixture
def kitti_trajectories() -> Path:
    if not (KITTI_TRAJECTORIES / "00_gt.txt").is_file():
        pytest.skip(f"shared data not found at {KITTI_TRAJECTORIES}")
    return KITTI_TRAJECTORIES


def rot_y(angle_rad: float) -> np.ndarray:
    """Rotation about the camera y axis (yaw in KITTI camera axes, y pointing down)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def straight(frames: int, step_m: float = 1.0, scale: float = 1.0) -> Trajectory:
    """Driving straight along z (forward), ``scale · step_m`` metres per frame."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = scale * step_m * np.arange(frames)
    return Trajectory(poses)


def integrate(frames: int, step_m: float, yaw_per_frame_rad: float) -> Trajectory:
    """Each frame: ``step_m`` forward, then a yaw of ``yaw_per_frame_rad`` (a circular arc)."""
    motion = np.eye(4)
    motion[:3, :3] = rot_y(yaw_per_frame_rad)
    motion[2, 3] = step_m
    poses = [np.eye(4)]
    for _ in range(frames - 1):
        poses.append(poses[-1] @ motion)
    return Trajectory(np.stack(poses))


def wiggly(frames: int, seed: int = 0) -> Trajectory:
    """A smooth random-ish drive with roll, pitch and yaw, about 1 m per frame."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    angles = np.cumsum(rng.normal(0.0, 0.02, size=(frames, 3)), axis=0)
    rotations = Rotation.from_euler("yxz", angles).as_matrix()
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = np.cumsum(rotations[:, :, 2], axis=0)  # move along the camera's z
    return Trajectory(poses)
