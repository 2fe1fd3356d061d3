"""benchmarks/retention_imu_scale.py: re-scaling recorded motions to the IMU distance, by hand."""

from __future__ import annotations

import importlib.util
import itertools
from pathlib import Path

import numpy as np

from covio.inertial import so3_exp

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "retention_imu_scale.py"


def _module():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("retention_imu_scale", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pose(rotvec: list[float], t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.array(rotvec))
    T[:3, 3] = t
    return T


def test_each_kept_motion_gets_the_imu_length_and_keeps_its_rotation_and_direction() -> None:
    motions = [_pose([0, 0.1, 0], [0.0, 0.0, 2.0]), np.eye(4), _pose([0, -0.2, 0], [0.3, 0, 0.4])]
    poses = [np.eye(4)]
    for T in motions:
        poses.append(poses[-1] @ T)
    distances = np.array([0.0, 1.0, 0.0, 2.5])
    kept = np.array([True, True, False, True])
    out = _module().imu_scaled(np.stack(poses), distances, kept)
    relative = [np.linalg.inv(a) @ b for a, b in itertools.pairwise(out)]
    np.testing.assert_allclose(relative[0], _pose([0, 0.1, 0], [0, 0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(relative[1], np.eye(4), atol=1e-12)  # not kept: no motion
    # 0.3, 0, 0.4 has length 0.5: five times longer to 2.5 m, the same direction and turn.
    np.testing.assert_allclose(relative[2], _pose([0, -0.2, 0], [1.5, 0, 2.0]), atol=1e-12)
    np.testing.assert_allclose(out[0], np.eye(4))
