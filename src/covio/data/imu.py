"""IMU sample streams on disk (covio's IMU CSV) and their split into per-frame :class:`Imu`.

The CSV has a header line and one sample per row::

    timestamp_s,speed_mps,gyro_x_radps,gyro_y_radps,gyro_z_radps,accel_x_mps2,accel_y_mps2,accel_z_mps2

Only ``timestamp_s`` and ``speed_mps`` are required; the gyro and accelerometer columns come as
complete triples or not at all. Axes are the camera's (x right, y down, z forward); the
accelerometer column holds specific force (at rest it reads about (0, -9.81, 0)).

A sample with time ``t`` belongs to frame ``k`` when ``t_{k-1} < t <= t_k``; samples up to
``t_0`` belong to frame 0 and samples after the last frame are dropped. A frame without a sample
of its own in that window gets the speed interpolated at its timestamp.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from covio.data.frame import DataError, Imu
from covio.io import atomic_write_text

__all__ = [
    "IMU_CSV_COLUMNS",
    "GyroNoise",
    "ImuStream",
    "imu_from_poses",
    "read_imu_csv",
    "split_imu_by_frames",
    "write_imu_csv",
]

GYRO_COLUMNS = ("gyro_x_radps", "gyro_y_radps", "gyro_z_radps")
ACCEL_COLUMNS = ("accel_x_mps2", "accel_y_mps2", "accel_z_mps2")
IMU_CSV_COLUMNS = ("timestamp_s", "speed_mps", *GYRO_COLUMNS, *ACCEL_COLUMNS)


@dataclass(frozen=True)
class ImuStream:
    """A whole recording of IMU samples (same fields and units as :class:`Imu`)."""

    timestamps_s: np.ndarray
    speed_mps: np.ndarray
    angular_velocity_radps: np.ndarray | None = None
    linear_acceleration_mps2: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.timestamps_s.size)


def write_imu_csv(path: str | Path, stream: ImuStream) -> None:
    """Write ``stream`` as covio's IMU CSV (atomically)."""
    columns = ["timestamp_s", "speed_mps"]
    data = [stream.timestamps_s[:, None], stream.speed_mps[:, None]]
    if stream.angular_velocity_radps is not None:
        columns += GYRO_COLUMNS
        data.append(stream.angular_velocity_radps)
    if stream.linear_acceleration_mps2 is not None:
        columns += ACCEL_COLUMNS
        data.append(stream.linear_acceleration_mps2)
    table = np.concatenate(data, axis=1)
    lines = [",".join(columns)]
    lines += [
        ",".join(f"{v:.9f}" if j == 0 else f"{v:.7g}" for j, v in enumerate(row)) for row in table
    ]
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_imu_csv(path: str | Path) -> ImuStream:
    """Read covio's IMU CSV; errors name the file, line and column."""
    path = Path(path)
    if not path.is_file():
        raise DataError("IMU file not found", source=str(path))
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise DataError("empty file (expected a header line)", source=str(path))
        header = [h.strip() for h in header]
        for required in ("timestamp_s", "speed_mps"):
            if required not in header:
                raise DataError(f"header lacks column '{required}': {header}", source=str(path))
        unknown = [h for h in header if h not in IMU_CSV_COLUMNS]
        if unknown:
            raise DataError(f"unknown columns {unknown}", source=str(path))
        for group in (GYRO_COLUMNS, ACCEL_COLUMNS):
            present = [c in header for c in group]
            if any(present) and not all(present):
                raise DataError(f"columns {group} must come together", source=str(path))
        rows = []
        for line_number, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(header):
                raise DataError(
                    f"line {line_number}: expected {len(header)} values, got {len(row)}",
                    source=str(path),
                )
            values = []
            for column, cell in zip(header, row, strict=True):
                try:
                    value = float(cell)
                except ValueError:
                    raise DataError(
                        f"line {line_number}: not a number: {cell!r}",
                        source=str(path),
                        field=column,
                    ) from None
                if not np.isfinite(value):
                    raise DataError(
                        f"line {line_number}: not finite: {cell!r}", source=str(path), field=column
                    )
                values.append(value)
            rows.append(values)
    if not rows:
        raise DataError("no samples", source=str(path))
    table = np.array(rows, dtype=np.float64)
    col = {name: i for i, name in enumerate(header)}
    t = table[:, col["timestamp_s"]]
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise DataError(
            f"line {i + 2}: timestamps must increase strictly ({t[i]!r} after {t[i - 1]!r})",
            source=str(path),
            field="timestamp_s",
        )
    gyro = table[:, [col[c] for c in GYRO_COLUMNS]] if GYRO_COLUMNS[0] in col else None
    accel = table[:, [col[c] for c in ACCEL_COLUMNS]] if ACCEL_COLUMNS[0] in col else None
    return ImuStream(t, table[:, col["speed_mps"]], gyro, accel)


def split_imu_by_frames(stream: ImuStream, frame_times_s: np.ndarray) -> list[Imu]:
    """Split a stream into one :class:`Imu` per frame (see the module docstring for the rule).

    Raises :class:`DataError` naming the frame when a frame lies outside the stream's time span
    (no IMU coverage).
    """
    t = stream.timestamps_s
    times = np.asarray(frame_times_s, dtype=np.float64)
    if times.size == 0:
        return []
    tolerance = 1e-6
    for k in (0, times.size - 1):
        if times[k] < t[0] - 0.5 or times[k] > t[-1] + 0.5:
            raise DataError(
                f"no IMU coverage at t={times[k]:.6f} s (IMU spans {t[0]:.6f}..{t[-1]:.6f} s)",
                frame=k,
                field="imu",
            )
    ends = np.searchsorted(t, times + tolerance, side="right")
    starts = np.concatenate([[0], ends[:-1]])
    result = []
    for k in range(times.size):
        a, b = int(starts[k]), int(ends[k])
        if b > a:
            sl = slice(a, b)
            result.append(
                Imu(
                    t[sl].copy(),
                    stream.speed_mps[sl].copy(),
                    None
                    if stream.angular_velocity_radps is None
                    else stream.angular_velocity_radps[sl].copy(),
                    None
                    if stream.linear_acceleration_mps2 is None
                    else stream.linear_acceleration_mps2[sl].copy(),
                )
            )
        else:
            speed = float(np.interp(times[k], t, stream.speed_mps))
            result.append(Imu.constant_speed(float(times[k]), speed))
    return result


@dataclass(frozen=True)
class GyroNoise:
    """A MEMS gyro's errors, per axis (defaults: the ADIS16448 of the EuRoC MAV data set).

    Attributes:
        noise_density_radps_sqrthz: white rate noise; at ``rate_hz`` each sample's standard
            deviation is ``noise_density · √rate_hz``. Default 1.6968e-4 rad/s/√Hz (0.58 °/√h
            angular random walk), EuRoC's ``mav0/imu0/sensor.yaml``.
        random_walk_radps2_sqrthz: bias random walk; the bias moves by
            ``random_walk · √(1/rate_hz)`` per sample. Default 1.9393e-5 rad/s²/√Hz (same file).
        turn_on_bias_std_radps: the bias left at the start of a run, drawn once per axis.
            Default 7.0e-5 rad/s (14.5 °/h): chosen as the bias that remains after estimating
            it at standstill, of the order of the ADIS16448's in-run bias stability; the EuRoC
            file gives no value.
        rate_hz: samples per second.
    """

    noise_density_radps_sqrthz: float = 1.6968e-4
    random_walk_radps2_sqrthz: float = 1.9393e-5
    turn_on_bias_std_radps: float = 7.0e-5
    rate_hz: float = 100.0

    def __post_init__(self) -> None:
        for name in (
            "noise_density_radps_sqrthz",
            "random_walk_radps2_sqrthz",
            "turn_on_bias_std_radps",
        ):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise DataError(
                    f"must be a finite number >= 0, got {getattr(self, name)}", field=name
                )
        if not np.isfinite(self.rate_hz) or self.rate_hz <= 0:
            raise DataError(f"must be > 0, got {self.rate_hz}", field="rate_hz")

    def add_bias(self, rates: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``rates`` ``(N, 3)`` at ``rate_hz`` plus the slow part of the error: the turn-on
        bias (drawn first from ``rng``) and the bias random walk (drawn next)."""
        turn_on = rng.normal(0.0, self.turn_on_bias_std_radps, 3)
        steps = rng.normal(0.0, self.random_walk_radps2_sqrthz / np.sqrt(self.rate_hz), rates.shape)
        return rates + turn_on + np.cumsum(steps, axis=0)


def imu_from_poses(
    times_s: np.ndarray,
    poses: np.ndarray,
    noise: GyroNoise | None = GyroNoise(),
    seed: int = 0,
) -> ImuStream:
    """An IMU stream derived from ground-truth poses: speed and gyro at ``noise.rate_hz``.

    Between frames ``k-1`` and ``k`` the camera is taken to move at a constant speed
    ``|p_k − p_{k−1}| / Δt`` and to turn at a constant rate ``log(R_{k−1}ᵀ R_k) / Δt`` (camera
    axes), sampled at ``rate_hz`` (the last sample of each interval at ``t_k``). The gyro then
    gets ``noise`` (white noise, a random-walk bias and a turn-on bias, from
    ``np.random.default_rng(seed)``); ``noise=None`` gives the exact rates. The speed stays
    noise free: it is what ``speed_from_poses`` gives, a ground-truth quantity on purpose.

    Args:
        times_s: ``(N,)`` frame times, strictly increasing, ``N >= 2``.
        poses: ``(N, 4, 4)`` ``T_world_cam``.
    """
    from scipy.spatial.transform import Rotation

    t = np.asarray(times_s, dtype=np.float64)
    T = np.asarray(poses, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or T.shape != (t.size, 4, 4):
        raise DataError(
            f"needs N >= 2 frame times and (N, 4, 4) poses, got {t.shape} and {T.shape}",
            field="pose",
        )
    if np.any(np.diff(t) <= 0):
        raise DataError("frame times must be strictly increasing", field="timestamp_s")
    rate = GyroNoise().rate_hz if noise is None else noise.rate_hz
    dt = np.diff(t)
    speeds = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) / dt
    relative = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    rates = Rotation.from_matrix(relative).as_rotvec() / dt[:, None]
    times, speed, omega = [t[:1]], [speeds[:1]], [rates[:1]]
    for k in range(dt.size):
        count = max(1, round(float(dt[k] * rate)))
        times.append(t[k] + dt[k] * np.arange(1, count + 1) / count)
        speed.append(np.full(count, speeds[k]))
        omega.append(np.tile(rates[k], (count, 1)))
    sample_t = np.concatenate(times)
    gyro = np.concatenate(omega)
    if noise is not None:
        rng = np.random.default_rng(seed)
        gyro = noise.add_bias(gyro, rng)
        gyro = gyro + rng.normal(0.0, noise.noise_density_radps_sqrthz * np.sqrt(rate), gyro.shape)
    return ImuStream(sample_t, np.concatenate(speed), gyro)
