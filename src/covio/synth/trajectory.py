"""The vehicle's drive: a smooth road path, a speed profile with stops, camera poses and IMU.

World frame: the first camera frame (KITTI axes: x right, y down, z forward), so the first pose
is the identity and the ground is the plane ``y = camera height``. The path lies in the x–z
plane, parametrised by arc length ``s`` with heading ``theta(s)`` (0 = +z, positive turns right,
towards +x). The heading stays within ±80°, so the path never turns back on itself.

Curvature is piecewise constant (straights and curves both ways) and low-pass filtered, which
gives clothoid-like transitions. Speed follows random targets with smooth (raised-cosine)
transitions and occasional full stops. Camera body motion adds small pitch and roll wobble.
Velocities, accelerations and angular rates are analytic, so the IMU is exact before noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from covio.data.imu import ImuStream
from covio.synth.domains import DomainConfig, NoiseConfig, TrajectoryConfig

__all__ = ["Drive", "make_drive", "rotation_x", "rotation_y", "rotation_z"]

GRAVITY_MPS2 = 9.81
PATH_STEP_M = 0.05
TIME_STEP_S = 0.002
MAX_HEADING_RAD = np.deg2rad(80.0)


def rotation_x(a: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1), np.stack([zero, s, c], -1)],
        -2,
    )


def rotation_y(a: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)],
        -2,
    )


def rotation_z(a: np.ndarray | float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1), np.stack([zero, zero, one], -1)],
        -2,
    )


def _curvature_profile(
    cfg: TrajectoryConfig, length_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Curvature (1/m) on the path grid: straights and curves, steering back near ±25°."""
    n = int(np.ceil(length_m / PATH_STEP_M)) + 1
    kappa = np.zeros(n)
    theta = 0.0
    i = 0
    while i < n:
        seg_len = rng.uniform(*cfg.segment_length_m)
        if rng.random() < cfg.straight_probability:
            target = 0.0
        else:
            magnitude = cfg.max_curvature_per_m * rng.uniform(0.35, 1.0)
            sign = rng.choice([-1.0, 1.0])
            if abs(theta) > np.deg2rad(25.0):
                sign = -np.sign(theta)
            target = sign * magnitude
            seg_len = min(seg_len, np.deg2rad(55.0) / magnitude)
        m = max(1, int(seg_len / PATH_STEP_M))
        kappa[i : i + m] = target
        theta += target * m * PATH_STEP_M
        i += m
    # First-order low pass (time constant 12 m): smooth curvature onsets, like clothoids.
    alpha = PATH_STEP_M / 12.0
    smooth = np.empty_like(kappa)
    acc = 0.0
    for j in range(n):
        acc += alpha * (kappa[j] - acc)
        smooth[j] = acc
    # Keep the first metres straight so that the first pose is the identity with no yaw rate.
    ramp = np.clip(np.arange(n) * PATH_STEP_M / 10.0 - 0.5, 0.0, 1.0)
    return smooth * ramp


def _speed_waypoints(
    cfg: TrajectoryConfig, duration_s: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Times and target speeds; the speed blends between consecutive targets."""
    times, speeds = [0.0], [cfg.cruise_speed_mps * rng.uniform(0.8, 1.1)]
    t = 0.0
    next_stop = rng.exponential(cfg.mean_stop_interval_s)
    while t < duration_s + 10.0:
        if t >= next_stop:
            decel = max(2.0, speeds[-1] / 2.5)
            times += [t + decel, t + decel + rng.uniform(*cfg.stop_duration_s)]
            speeds += [0.0, 0.0]
            t = times[-1]
            next_stop = t + rng.exponential(cfg.mean_stop_interval_s)
            accel_time = 5.0
            target = cfg.cruise_speed_mps * rng.uniform(
                1 - cfg.speed_variation, 1 + cfg.speed_variation
            )
            times.append(t + accel_time)
            speeds.append(target)
            t += accel_time
            continue
        t += rng.uniform(*cfg.speed_change_interval_s)
        times.append(t)
        speeds.append(
            cfg.cruise_speed_mps * rng.uniform(1 - cfg.speed_variation, 1 + cfg.speed_variation)
        )
    return np.array(times), np.array(speeds)


def _blend(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raised-cosine blend between waypoints: value and its time derivative at ``t``."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    t0, t1 = times[k], times[k + 1]
    v0, v1 = values[k], values[k + 1]
    tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    value = v0 + (v1 - v0) * 0.5 * (1 - np.cos(np.pi * tau))
    rate = (v1 - v0) * 0.5 * np.pi * np.sin(np.pi * tau) / (t1 - t0)
    return value, rate


@dataclass
class Drive:
    """A continuous-time drive; evaluate it at any time in ``[0, duration_s]``."""

    path_s: np.ndarray  # (M,) arc length grid (m)
    path_xz: np.ndarray  # (M, 2) positions (m)
    path_theta: np.ndarray  # (M,) heading (rad)
    path_kappa: np.ndarray  # (M,) curvature (1/m)
    time_grid_s: np.ndarray  # (T,) fine time grid
    distance_grid_m: np.ndarray  # (T,) arc length driven at each time
    speed_times_s: np.ndarray
    speed_values_mps: np.ndarray
    pitch_amplitude_rad: float
    roll_amplitude_rad: float
    pitch_freq_hz: float
    roll_freq_hz: float
    camera_height_m: float
    duration_s: float
    camera_pitch_rad: float = 0.0  # static pitch (positive: looking up), added to the wobble

    # --- continuous quantities -------------------------------------------------------------
    def speed(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Speed (m/s) and longitudinal acceleration (m/s²) at times ``t``."""
        return _blend(self.speed_times_s, self.speed_values_mps, np.asarray(t, dtype=np.float64))

    def distance(self, t: np.ndarray) -> np.ndarray:
        """Arc length driven (m) at times ``t``."""
        return np.interp(t, self.time_grid_s, self.distance_grid_m)

    def _wobble(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        wp, wr = 2 * np.pi * self.pitch_freq_hz, 2 * np.pi * self.roll_freq_hz
        pitch = self.camera_pitch_rad + self.pitch_amplitude_rad * np.sin(wp * t)
        roll = self.roll_amplitude_rad * np.sin(wr * t)
        return (
            pitch,
            roll,
            self.pitch_amplitude_rad * wp * np.cos(wp * t),
            (self.roll_amplitude_rad * wr * np.cos(wr * t)),
        )

    def poses(self, t: np.ndarray) -> np.ndarray:
        """``(N, 4, 4)`` camera poses ``T_world_cam`` at times ``t``."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s = self.distance(t)
        x = np.interp(s, self.path_s, self.path_xz[:, 0])
        z = np.interp(s, self.path_s, self.path_xz[:, 1])
        theta = np.interp(s, self.path_s, self.path_theta)
        pitch, roll, _, _ = self._wobble(t)
        T = np.tile(np.eye(4), (t.size, 1, 1))
        T[:, :3, :3] = rotation_y(theta) @ rotation_x(pitch) @ rotation_z(roll)
        T[:, 0, 3] = x
        T[:, 2, 3] = z
        return T

    def imu_truth(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free speed (N,), angular velocity (N, 3) and specific force (N, 3) in the
        camera frame at times ``t``."""
        t = np.asarray(t, dtype=np.float64)
        v, a_long = self.speed(t)
        s = self.distance(t)
        theta = np.interp(s, self.path_s, self.path_theta)
        # theta(s) is piecewise linear on the path grid: its exact slope on each cell.
        cell = np.clip(np.searchsorted(self.path_s, s, side="right") - 1, 0, self.path_s.size - 2)
        kappa = (self.path_theta[cell + 1] - self.path_theta[cell]) / (
            self.path_s[cell + 1] - self.path_s[cell]
        )
        pitch, roll, pitch_rate, roll_rate = self._wobble(t)
        yaw_rate = kappa * v
        Rx, Rz = rotation_x(pitch), rotation_z(roll)
        # omega_body = Rz^T Rx^T (yaw_rate e_y) + Rz^T (pitch_rate e_x) + roll_rate e_z
        e_y = np.zeros((t.size, 3))
        e_y[:, 1] = yaw_rate
        e_x = np.zeros((t.size, 3))
        e_x[:, 0] = pitch_rate
        RzT = np.swapaxes(Rz, -1, -2)
        RxT = np.swapaxes(Rx, -1, -2)
        omega = np.einsum("nij,njk,nk->ni", RzT, RxT, e_y) + np.einsum("nij,nj->ni", RzT, e_x)
        omega[:, 2] += roll_rate
        tangent = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], -1)
        normal = np.stack([np.cos(theta), np.zeros_like(theta), -np.sin(theta)], -1)
        accel_world = a_long[:, None] * tangent + (v * v * kappa)[:, None] * normal
        gravity_world = np.array([0.0, GRAVITY_MPS2, 0.0])  # y points down
        R = rotation_y(theta) @ Rx @ Rz
        specific_force = np.einsum("nji,nj->ni", R, accel_world - gravity_world)
        return v, omega, specific_force

    def measure_imu(self, noise: NoiseConfig, rng: np.random.Generator) -> ImuStream:
        """Noisy IMU samples at ``noise.imu_rate_hz`` over the whole drive."""
        count = int(np.floor(self.duration_s * noise.imu_rate_hz + 1e-9)) + 1
        t = np.arange(count) / noise.imu_rate_hz
        v, omega, force = self.imu_truth(t)
        speed = v + noise.speed_bias_mps + rng.normal(0.0, noise.speed_std_mps, count)
        # Wheel odometry reads exactly zero at standstill, and never a negative speed.
        speed = np.where(v > 1e-2, np.maximum(speed, 0.0), 0.0)
        omega = omega + noise.gyro_bias_radps + rng.normal(0.0, noise.gyro_std_radps, (count, 3))
        force = force + noise.accel_bias_mps2 + rng.normal(0.0, noise.accel_std_mps2, (count, 3))
        return ImuStream(t, speed, omega, force)


def make_drive(config: DomainConfig, duration_s: float, rng: np.random.Generator) -> Drive:
    """Generate a drive of ``duration_s`` seconds for a domain."""
    cfg = config.trajectory
    speed_times, speed_values = _speed_waypoints(cfg, duration_s, rng)
    time_grid = np.arange(0.0, duration_s + 1.0 + TIME_STEP_S, TIME_STEP_S)
    v, _ = _blend(speed_times, speed_values, time_grid)
    distance = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(time_grid))])
    # The path extends well beyond the last position so the scene ahead is always populated.
    length = float(distance[-1]) + 250.0
    kappa = _curvature_profile(cfg, length, rng)
    s = np.arange(kappa.size) * PATH_STEP_M
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * PATH_STEP_M)])
    if np.any(np.abs(theta) > MAX_HEADING_RAD):
        theta = np.clip(theta, -MAX_HEADING_RAD, MAX_HEADING_RAD)
        kappa = np.gradient(theta, PATH_STEP_M)
    dx, dz = np.sin(theta), np.cos(theta)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * PATH_STEP_M)])
    z = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]) * PATH_STEP_M)])
    return Drive(
        path_s=s,
        path_xz=np.stack([x, z], -1),
        path_theta=theta,
        path_kappa=kappa,
        time_grid_s=time_grid,
        distance_grid_m=distance,
        speed_times_s=speed_times,
        speed_values_mps=speed_values,
        pitch_amplitude_rad=float(np.deg2rad(cfg.pitch_wobble_deg)),
        roll_amplitude_rad=float(np.deg2rad(cfg.roll_wobble_deg)),
        pitch_freq_hz=float(rng.uniform(0.4, 0.9)),
        roll_freq_hz=float(rng.uniform(0.3, 0.7)),
        camera_height_m=config.camera.height_m,
        duration_s=float(duration_s),
        camera_pitch_rad=float(np.deg2rad(config.camera.pitch_deg)),
    )
