"""The vehicle's drive: a smooth road path, a speed profile with stops, camera poses and IMU.

World frame: the first camera frame (KITTI axes: x right, y down, z forward), so the first pose
is the identity and the ground is the plane ``y = camera height``. The path lies in the x–z
plane, parametrised by arc length ``s`` with heading ``theta(s)`` (0 = +z, positive turns right,
towards +x). The heading stays within ±80°, so the path never turns back on itself.

Curvature is piecewise constant (straights and curves both ways, or straights and turns of a
set angle and radius: the intersection and U-turn drives of :mod:`covio.synth.drives`) and
low-pass filtered, which gives clothoid-like transitions. Speed follows random targets with
smooth (raised-cosine) transitions and occasional full stops; with a lateral-acceleration limit
the vehicle also slows down for curves (braking and accelerating at bounded rates). Camera body
motion adds small pitch and roll wobble, and optionally a nose-down pitch while braking.
Velocities, accelerations and angular rates are analytic (or, with the curve limit, sampled
every 2 ms), so the IMU is exact before noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.signal import lfilter

from covio.data.imu import GyroNoise, ImuStream
from covio.synth.domains import DomainConfig, NoiseConfig, TrajectoryConfig

__all__ = ["Drive", "make_drive", "rotation_x", "rotation_y", "rotation_z"]

GRAVITY_MPS2 = 9.81
PATH_STEP_M = 0.05
TIME_STEP_S = 0.002
MAX_HEADING_RAD = np.deg2rad(80.0)
PITCH_RESPONSE_S = 0.3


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


def _turn_profile(cfg: TrajectoryConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """Curvature (1/m) of straights and turns of ``turn_angle_deg`` at a radius drawn from
    ``turn_radius_m``; each turn goes either way unless that would leave ±``max_heading_deg``."""
    assert cfg.turn_radius_m is not None
    kappa = np.zeros(n)
    angle = np.deg2rad(cfg.turn_angle_deg)
    max_heading = np.deg2rad(cfg.max_heading_deg) + 1e-9
    theta = 0.0
    i = int(15.0 / PATH_STEP_M)  # straight first: the first pose has no yaw rate
    while i < n:
        radius = rng.uniform(*cfg.turn_radius_m)
        sign = float(rng.choice([-1.0, 1.0]))
        if abs(theta + sign * angle) > max_heading:
            sign = -sign
        m = max(1, round(angle * radius / PATH_STEP_M))
        kappa[i : i + m] = sign * angle / (m * PATH_STEP_M)  # exactly `angle` per turn
        theta += sign * angle
        i += m + max(1, int(rng.uniform(*cfg.turn_interval_m) / PATH_STEP_M))
    return kappa


def _curvature_profile(
    cfg: TrajectoryConfig, length_m: float, rng: np.random.Generator
) -> np.ndarray:
    """Curvature (1/m) on the path grid: straights and curves, steering back near ±25° (or
    straights and turns, :func:`_turn_profile`), low-pass filtered."""
    n = int(np.ceil(length_m / PATH_STEP_M)) + 1
    if cfg.turn_radius_m is not None:
        return _smooth_curvature(_turn_profile(cfg, n, rng), cfg.curvature_smoothing_m)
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
    return _smooth_curvature(kappa, cfg.curvature_smoothing_m)


def _smooth_curvature(kappa: np.ndarray, length_m: float) -> np.ndarray:
    """First-order low pass over ``length_m`` (12 m for the domains' own drives): smooth
    curvature onsets, like clothoids; the first metres are kept straight."""
    n = kappa.size
    alpha = PATH_STEP_M / length_m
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


def _blend_second_derivative(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The second time derivative of :func:`_blend` at ``t`` (0 outside the waypoints)."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    t0, t1 = times[k], times[k + 1]
    inside = (t >= t0) & (t <= t1)
    tau = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    second = (values[k + 1] - values[k]) * 0.5 * np.pi**2 * np.cos(np.pi * tau) / (t1 - t0) ** 2
    return np.where(inside, second, 0.0)


def _curve_limited_speed(
    speed_targets: np.ndarray,
    time_grid: np.ndarray,
    path_kappa: np.ndarray,
    max_lateral_accel_mps2: float,
) -> np.ndarray:
    """Speed on ``time_grid``: the planned speed, but never above what keeps the lateral
    acceleration ``v² |κ|`` within the limit, with the slow-down begun early enough to brake at
    2.5 m/s² and the speed regained at 1.5 m/s² at most (the usual velocity-profile passes)."""
    ds = PATH_STEP_M
    limit = np.sqrt(max_lateral_accel_mps2 / np.maximum(np.abs(path_kappa), 1e-6))
    for i in range(1, limit.size):  # accelerate out of curves at <= 1.5 m/s²
        limit[i] = min(limit[i], np.sqrt(limit[i - 1] ** 2 + 2 * 1.5 * ds))
    for i in range(limit.size - 2, -1, -1):  # brake into them at <= 2.5 m/s²
        limit[i] = min(limit[i], np.sqrt(limit[i + 1] ** 2 + 2 * 2.5 * ds))
    speed = np.empty_like(time_grid)
    s = 0.0
    last = limit.size - 1
    for j in range(time_grid.size):
        x = s / ds  # the limit interpolated between the path grid's points
        cell = min(int(x), last - 1)
        u = min(x - cell, 1.0)
        speed[j] = min(speed_targets[j], (1.0 - u) * limit[cell] + u * limit[cell + 1])
        if j + 1 < time_grid.size:
            s += speed[j] * (time_grid[j + 1] - time_grid[j])
    return speed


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
    # Sampled speed and acceleration on time_grid_s (curve-limited drives); None: the waypoints'
    # analytic blend.
    speed_grid_mps: np.ndarray | None = None
    accel_grid_mps2: np.ndarray | None = None
    braking_pitch_rad_per_mps2: float = 0.0  # pitch = this × longitudinal acceleration

    @cached_property
    def _suspension_accel(self) -> np.ndarray:
        """The sampled acceleration through the suspension's first-order low pass, on
        ``time_grid_s`` (filtered once: every pose and IMU query reads it)."""
        assert self.accel_grid_mps2 is not None
        alpha = TIME_STEP_S / PITCH_RESPONSE_S
        return np.asarray(lfilter([alpha], [1.0, alpha - 1.0], self.accel_grid_mps2))

    def _pitch_accel(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The acceleration the body pitches with, and its rate. With a sampled speed the
        acceleration jumps where a curve's limit starts to act; the suspension answers over
        ``PITCH_RESPONSE_S`` (a first-order low pass), not at once."""
        if self.accel_grid_mps2 is None:
            a = self.speed(t)[1]
            return a, _blend_second_derivative(self.speed_times_s, self.speed_values_mps, t)
        smooth = self._suspension_accel
        # The slope of the linear interpolation in t's cell: the exact derivative of the pitch.
        grid = self.time_grid_s
        cell = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, grid.size - 2)
        rate = (smooth[cell + 1] - smooth[cell]) / (grid[cell + 1] - grid[cell])
        return np.interp(t, grid, smooth), rate

    # --- continuous quantities -------------------------------------------------------------
    def speed(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Speed (m/s) and longitudinal acceleration (m/s²) at times ``t``."""
        t = np.asarray(t, dtype=np.float64)
        if self.speed_grid_mps is not None and self.accel_grid_mps2 is not None:
            return (
                np.interp(t, self.time_grid_s, self.speed_grid_mps),
                np.interp(t, self.time_grid_s, self.accel_grid_mps2),
            )
        return _blend(self.speed_times_s, self.speed_values_mps, t)

    def distance(self, t: np.ndarray) -> np.ndarray:
        """Arc length driven (m) at times ``t``."""
        return np.interp(t, self.time_grid_s, self.distance_grid_m)

    def _wobble(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        wp, wr = 2 * np.pi * self.pitch_freq_hz, 2 * np.pi * self.roll_freq_hz
        pitch = self.camera_pitch_rad + self.pitch_amplitude_rad * np.sin(wp * t)
        roll = self.roll_amplitude_rad * np.sin(wr * t)
        pitch_rate = self.pitch_amplitude_rad * wp * np.cos(wp * t)
        if self.braking_pitch_rad_per_mps2:  # nose down while braking, up while accelerating
            accel, accel_rate = self._pitch_accel(np.asarray(t, dtype=np.float64))
            pitch = pitch + self.braking_pitch_rad_per_mps2 * accel
            pitch_rate = pitch_rate + self.braking_pitch_rad_per_mps2 * accel_rate
        return (pitch, roll, pitch_rate, (self.roll_amplitude_rad * wr * np.cos(wr * t)))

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

    def measure_imu(
        self,
        noise: NoiseConfig,
        rng: np.random.Generator,
        bias_rng: np.random.Generator | None = None,
    ) -> ImuStream:
        """Noisy IMU samples at ``noise.imu_rate_hz`` over the whole drive: white noise from
        ``rng``; the gyro's turn-on bias and bias random walk from ``bias_rng`` (a stream of
        its own, so that the white noise of every sensor stays what it was without them;
        ``None``: no turn-on bias and no random walk)."""
        count = int(np.floor(self.duration_s * noise.imu_rate_hz + 1e-9)) + 1
        t = np.arange(count) / noise.imu_rate_hz
        v, omega, force = self.imu_truth(t)
        speed = v + noise.speed_bias_mps + rng.normal(0.0, noise.speed_std_mps, count)
        # Wheel odometry reads exactly zero at standstill, and never a negative speed.
        speed = np.where(v > 1e-2, np.maximum(speed, 0.0), 0.0)
        omega = omega + noise.gyro_bias_radps + rng.normal(0.0, noise.gyro_std_radps, (count, 3))
        if bias_rng is not None:
            gyro = GyroNoise(
                random_walk_radps2_sqrthz=noise.gyro_random_walk_radps2_sqrthz,
                turn_on_bias_std_radps=noise.gyro_turn_on_bias_std_radps,
                rate_hz=noise.imu_rate_hz,
            )
            omega = gyro.add_bias(omega, bias_rng)
        force = force + noise.accel_bias_mps2 + rng.normal(0.0, noise.accel_std_mps2, (count, 3))
        return ImuStream(t, speed, omega, force)


def make_drive(config: DomainConfig, duration_s: float, rng: np.random.Generator) -> Drive:
    """Generate a drive of ``duration_s`` seconds for a domain."""
    cfg = config.trajectory
    speed_times, speed_values = _speed_waypoints(cfg, duration_s, rng)
    time_grid = np.arange(0.0, duration_s + 1.0 + TIME_STEP_S, TIME_STEP_S)
    v, _ = _blend(speed_times, speed_values, time_grid)
    distance = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(time_grid))])
    # The path extends well beyond the last position so the scene ahead is always populated
    # (slowing for curves only shortens the drive).
    length = float(distance[-1]) + 250.0
    kappa = _curvature_profile(cfg, length, rng)
    s = np.arange(kappa.size) * PATH_STEP_M
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * PATH_STEP_M)])
    max_heading = np.deg2rad(cfg.max_heading_deg)  # MAX_HEADING_RAD for the domains' drives
    tolerance = 0.0 if cfg.turn_radius_m is None else 1e-6  # turns end on the limit exactly
    if np.any(np.abs(theta) > max_heading + tolerance):
        theta = np.clip(theta, -max_heading, max_heading)
        kappa = np.gradient(theta, PATH_STEP_M)
    speed_grid = accel_grid = None
    if cfg.max_lateral_accel_mps2 is not None:
        speed_grid = _curve_limited_speed(v, time_grid, kappa, cfg.max_lateral_accel_mps2)
        accel_grid = np.gradient(speed_grid, time_grid)
        distance = np.concatenate(
            [[0.0], np.cumsum(0.5 * (speed_grid[1:] + speed_grid[:-1]) * np.diff(time_grid))]
        )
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
        speed_grid_mps=speed_grid,
        accel_grid_mps2=accel_grid,
        braking_pitch_rad_per_mps2=float(np.deg2rad(cfg.braking_pitch_deg_per_mps2)),
    )
