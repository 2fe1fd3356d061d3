"""The gyro's part: rotation integrated over a frame interval, and inertial dead reckoning.

Frames of reference: the gyro reads the angular velocity ``ω`` of the camera in the camera's
own axes (x right, y down, z forward), so the camera's orientation ``R_world_cam(t)`` follows
``dR/dt = R [ω]×`` and the rotation from frame ``k-1`` to frame ``k`` is the ordered product
``R_prev_cur = Π exp([ω(t)] dt)`` (maps directions in the current camera to the previous one).

``ω`` is interpolated linearly between samples (held before the first and after the last),
as :func:`covio.data.gating.imu_distance_m` does with the speed, and each piece between two
knots is integrated exactly for its mean rate (the trapezoid rule on ``ω``).

Dead reckoning (:func:`dead_reckoning_pose`) moves the camera along its forward axis by the
IMU distance, turned by half the interval's rotation: exact for a constant turn rate in the
plane (an arc's chord points along the mean heading).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from covio.data.frame import DataError, Imu

__all__ = [
    "RotationIntegrator",
    "dead_reckoning_pose",
    "imu_rotation",
    "so3_exp",
    "so3_log",
    "speed_only_pose",
    "with_gyro_rotation",
]


class _Timed(Protocol):
    @property
    def timestamp_s(self) -> float: ...

    @property
    def imu(self) -> Imu: ...


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: ``(3,)`` axis × angle (rad) → ``(3, 3)`` rotation matrix."""
    v = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(v))
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    if theta < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + np.sin(theta) / theta * k + (1.0 - np.cos(theta)) / theta**2 * (k @ k)


def so3_log(rotation: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation → ``(3,)`` axis × angle (rad), the angle in ``[0, π]``."""
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    cos = float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    theta = float(np.arccos(cos))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-6:
        return 0.5 * axis
    if np.pi - theta < 1e-4:  # near π the antisymmetric part vanishes: use the symmetric one
        b = (r + np.eye(3)) / 2.0
        j = int(np.argmax(np.diag(b)))
        a = b[:, j] / np.sqrt(max(b[j, j], 1e-12))
        if np.dot(a, axis) < 0:
            a = -a
        return a / np.linalg.norm(a) * theta
    return axis * (theta / (2.0 * np.sin(theta)))


def _gyro(frame: _Timed, role: str) -> np.ndarray:
    if frame.imu.angular_velocity_radps is None:
        raise DataError(
            f"the {role} frame (t = {frame.timestamp_s:.6f} s) has no gyro samples; "
            "the source needs a gyro (imu.angular_velocity_radps), e.g. --gyro-from-poses",
            field="imu.angular_velocity_radps",
        )
    return np.asarray(frame.imu.angular_velocity_radps, dtype=np.float64)


def imu_rotation(previous: _Timed, current: _Timed) -> np.ndarray:
    """``R_prev_cur`` ``(3, 3)``: the camera's rotation from ``previous``'s timestamp to
    ``current``'s, integrated from the gyro samples of both frames (module docstring).

    Raises :class:`covio.data.DataError` naming the field when a frame has no gyro."""
    t0, t1 = float(previous.timestamp_s), float(current.timestamp_s)
    if t1 <= t0:
        return np.eye(3)
    times = np.concatenate([previous.imu.timestamps_s, current.imu.timestamps_s])
    rates = np.concatenate([_gyro(previous, "previous"), _gyro(current, "current")])
    order = np.argsort(times, kind="stable")
    times, rates = times[order], rates[order]
    keep = np.concatenate([[True], np.diff(times) > 0])
    times, rates = times[keep], rates[keep]
    knots = np.concatenate([[t0], times[(times > t0) & (times < t1)], [t1]])
    values = np.stack([np.interp(knots, times, rates[:, i]) for i in range(3)], axis=1)
    rotation = np.eye(3)
    for k in range(knots.size - 1):
        mean_rate = 0.5 * (values[k] + values[k + 1])
        rotation = rotation @ so3_exp(mean_rate * (knots[k + 1] - knots[k]))
    return rotation


class RotationIntegrator:
    """Streaming :func:`imu_rotation` over every frame since the last kept one.

    Call :meth:`offer` with each frame in order (as :class:`covio.data.DistanceGate.offer`),
    and :meth:`take` when a frame is kept: the rotation since the previous kept frame, then
    reset. The first frame only starts the integration.
    """

    def __init__(self) -> None:
        self._previous: _Sample | None = None
        self._since_kept = np.eye(3)

    def offer(self, frame: _Timed) -> None:
        if self._previous is not None:
            self._since_kept = self._since_kept @ imu_rotation(self._previous, frame)
        else:
            _gyro(frame, "first")
        # Only what imu_rotation reads of it: not the image.
        self._previous = _Sample(float(frame.timestamp_s), frame.imu)

    def state(self) -> dict[str, object]:
        """Numbers and arrays that :meth:`load_state` continues from exactly."""
        previous = None
        if self._previous is not None:
            imu = self._previous.imu
            previous = {
                "timestamp_s": float(self._previous.timestamp_s),
                "imu_timestamps_s": np.array(imu.timestamps_s),
                "imu_speed_mps": np.array(imu.speed_mps),
                "imu_gyro_radps": np.array(imu.angular_velocity_radps),
            }
        return {"since_kept": self._since_kept.copy(), "previous": previous}

    def load_state(self, state: dict[str, object]) -> None:
        self._since_kept = np.asarray(state["since_kept"], dtype=np.float64).reshape(3, 3)
        previous = state.get("previous")
        if previous is None:
            self._previous = None
            return
        assert isinstance(previous, dict)
        self._previous = _Sample(
            float(previous["timestamp_s"]),
            Imu(
                np.asarray(previous["imu_timestamps_s"], dtype=np.float64),
                np.asarray(previous["imu_speed_mps"], dtype=np.float64),
                np.asarray(previous["imu_gyro_radps"], dtype=np.float64),
            ),
        )

    def take(self) -> np.ndarray:
        """``R_prevkept_cur`` ``(3, 3)``; the integration restarts from the current frame."""
        rotation, self._since_kept = self._since_kept, np.eye(3)
        return rotation


@dataclass(frozen=True)
class _Sample:
    timestamp_s: float
    imu: Imu


def _pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def speed_only_pose(distance_m: float) -> np.ndarray:
    """``T_prev_cur`` ``(4, 4)`` of a camera that drives ``distance_m`` straight ahead (+z):
    what a PoseNet that reads only the speed would give."""
    return _pose(np.eye(3), np.array([0.0, 0.0, float(distance_m)]))


def dead_reckoning_pose(rotation_prev_cur: np.ndarray, distance_m: float) -> np.ndarray:
    """``T_prev_cur`` ``(4, 4)``: the gyro's rotation, and ``distance_m`` along the forward
    axis turned by half of it (module docstring)."""
    half = so3_exp(0.5 * so3_log(rotation_prev_cur))
    return _pose(rotation_prev_cur, half @ np.array([0.0, 0.0, float(distance_m)]))


def with_gyro_rotation(
    pose_prev_cur: np.ndarray, rotation_prev_cur: np.ndarray, distance_m: float
) -> np.ndarray:
    """``T_prev_cur`` ``(4, 4)`` with the gyro's rotation and the IMU distance, keeping only the
    direction of ``pose_prev_cur``'s translation (straight ahead where it has none)."""
    t = np.asarray(pose_prev_cur, dtype=np.float64)[:3, 3]
    norm = float(np.linalg.norm(t))
    direction = t / norm if norm > 1e-9 else np.array([0.0, 0.0, 1.0])
    return _pose(rotation_prev_cur, direction * float(distance_m))


def imu_output_pose(
    pose_cur_prev: np.ndarray,
    rotation_prev_cur: np.ndarray | None,
    distance_m: float,
    imu_length: bool,
) -> np.ndarray:
    """A kept pair's output ``T_cur_prev`` ``(4, 4)`` from PoseNet's: with the gyro's
    rotation (``rotation_prev_cur`` given) the rotation and the IMU length
    (:func:`with_gyro_rotation`), else with ``imu_length`` PoseNet's rotation and direction at
    the IMU length, else PoseNet's as it is. Shared by the learner and the real-time predictor."""
    T_prev_cur = np.linalg.inv(pose_cur_prev)
    if rotation_prev_cur is not None:
        return np.linalg.inv(with_gyro_rotation(T_prev_cur, rotation_prev_cur, distance_m))
    if imu_length:
        return np.linalg.inv(with_gyro_rotation(T_prev_cur, T_prev_cur[:3, :3], distance_m))
    return pose_cur_prev
