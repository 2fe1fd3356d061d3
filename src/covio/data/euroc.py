"""EuRoC MAV and TUM-VI recordings in the ASL layout.

Layout (under a sequence folder; ``mav0`` itself may be given)::

    mav0/cam0/data.csv        "#timestamp [ns],filename", one row per image
    mav0/cam0/data/*.png      the images (grayscale for EuRoC)
    mav0/cam0/sensor.yaml     intrinsics [fu, fv, cu, cv], distortion_model and
                              distortion_coefficients, resolution [W, H], T_BS (camera -> body)
    mav0/imu0/data.csv        timestamp [ns], w_RS_S x y z [rad/s], a_RS_S x y z [m/s²]
    mav0/imu0/sensor.yaml     T_BS of the IMU
    mav0/state_groundtruth_estimate0/data.csv   timestamp [ns], p_RS_R (3) [m],
                              q_RS (w, x, y, z), v_RS_R (3) [m/s], gyro and accel biases (EuRoC)
    mav0/mocap0/data.csv      timestamp [ns], p (3) [m], q (w, x, y, z) (TUM-VI; no velocity)

Timestamps become seconds (``ns * 1e-9``). IMU rates and accelerations are rotated into the camera
frame with the two ``T_BS`` (lever arms ignored). The speed is the norm of the ground-truth
velocity interpolated at the IMU sample times when the recording has one; otherwise it comes
from IMU integration (``speed_from_imu=True``: gravity aligned from the first samples, which
assumes the recording starts at rest, and drifting) or from differentiated mocap positions
(``speed_from_poses=True``). ``Frame.pose`` is ``T_world_cam`` in the ground truth's world frame
where ground truth covers the frame.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from covio.data._common import (
    SkipLog,
    check_on_error,
    coverage_problems,
    interpolate_poses,
    interpolate_rows,
    load_rgb,
    probe_image,
    read_opencv_yaml,
    rotation_from_quaternion_wxyz,
    sort_problems,
)
from covio.data.frame import DataError, Frame, Imu, Sequence, validate_intrinsics
from covio.data.imu import ImuStream, split_imu_by_frames
from covio.data.undistort import Distortion, Undistorter, undistort_or_pass

__all__ = ["EurocSequence", "find_mav0", "read_asl_csv"]


def find_mav0(root: str | Path) -> Path:
    """The ``mav0`` folder of an ASL recording (``root`` itself or ``root/mav0``)."""
    root = Path(root)
    if root.name == "mav0" and root.is_dir():
        return root
    if (root / "mav0").is_dir():
        return root / "mav0"
    raise DataError("no mav0 folder (ASL layout)", source=str(root))


def read_asl_csv(path: Path, min_columns: int) -> tuple[np.ndarray, list[list[str]]]:
    """Read an ASL CSV: ``(timestamps_ns int64 (N,), rows of the remaining cells)``.

    Comment lines (``#``) are skipped; errors name the file and line.
    """
    if not path.is_file():
        raise DataError("CSV file not found", source=str(path))
    stamps: list[int] = []
    rows: list[list[str]] = []
    for line_number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) < min_columns:
            raise DataError(
                f"line {line_number}: expected at least {min_columns} values, got {len(cells)}",
                source=str(path),
            )
        try:
            stamps.append(int(cells[0]))
        except ValueError:
            raise DataError(
                f"line {line_number}: not an integer timestamp [ns]: {cells[0]!r}",
                source=str(path),
                field="timestamp",
            ) from None
        rows.append(cells[1:])
    if not stamps:
        raise DataError("no rows", source=str(path))
    return np.array(stamps, dtype=np.int64), rows


def _numeric(path: Path, rows: list[list[str]], columns: int) -> np.ndarray:
    try:
        table = np.array([[float(v) for v in row[:columns]] for row in rows], dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"non-numeric value ({exc})", source=str(path)) from None
    if not np.all(np.isfinite(table)):
        bad = int(np.argwhere(~np.isfinite(table))[0, 0])
        raise DataError(f"non-finite value in data row {bad + 1}", source=str(path))
    return table


def _strictly_increasing(path: Path, stamps_ns: np.ndarray) -> None:
    problems = sort_problems(stamps_ns)
    if problems:
        row, message = problems[0]
        raise DataError(f"data row {row + 1}: {message}", source=str(path), field="timestamp")


def _read_T_BS(path: Path) -> np.ndarray:
    data = read_opencv_yaml(path)
    T = data.get("T_BS")
    if T is None:
        return np.eye(4)
    values = T.get("data") if isinstance(T, dict) else T
    try:
        matrix = np.asarray(values, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError):
        raise DataError("T_BS must hold 16 numbers", source=str(path), field="T_BS") from None
    return matrix


def _integrate_speed(t: np.ndarray, gyro: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """Speed from strapdown integration in the IMU frame, starting at rest (drifts)."""
    from scipy.spatial.transform import Rotation

    n_init = max(1, min(len(t), 20))
    g_sensor = accel[:n_init].mean(axis=0)
    # World frame = initial sensor frame rotated so that gravity points along -z.
    R_world_sensor = Rotation.align_vectors([[0.0, 0.0, 1.0]], [g_sensor])[0]
    # The measured magnitude, not the standard one: a scale error would integrate into speed.
    g_world = np.array([0.0, 0.0, -float(np.linalg.norm(g_sensor))])
    velocity = np.zeros(3)
    speeds = np.zeros(len(t))
    for k in range(1, len(t)):
        dt = t[k] - t[k - 1]
        R_world_sensor = R_world_sensor * Rotation.from_rotvec(gyro[k - 1] * dt)
        velocity = velocity + (R_world_sensor.apply(accel[k - 1]) + g_world) * dt
        speeds[k] = np.linalg.norm(velocity)
    return speeds


class EurocSequence(Sequence):
    """An EuRoC MAV / TUM-VI recording (ASL layout), loaded lazily frame by frame.

    Args:
        root: the recording folder (holding ``mav0``) or ``mav0`` itself.
        camera: camera folder, ``"cam0"`` (left) or ``"cam1"``.
        imu: IMU folder, ``"imu0"``.
        undistort: remap images to the pinhole model (same ``K``); ``Frame.mask`` then marks the
            pixels that had a source pixel.
        speed_from_imu: allow speed from IMU integration when there is no ground-truth velocity.
        speed_from_poses: allow speed from differentiated ground-truth positions (TUM-VI mocap).
        max_imu_gap_s: a frame in a larger gap of IMU samples has no IMU coverage.
        domain: domain label (default ``"euroc"``).
        on_error: ``"raise"`` or ``"skip"`` (drop and count frames with missing or unreadable
            images, duplicate or unsorted timestamps, or without IMU / speed coverage).
    """

    def __init__(
        self,
        root: str | Path,
        camera: str = "cam0",
        imu: str = "imu0",
        *,
        undistort: bool = True,
        speed_from_imu: bool = False,
        speed_from_poses: bool = False,
        max_imu_gap_s: float = 0.05,
        domain: str = "euroc",
        on_error: str = "raise",
    ) -> None:
        self.on_error = check_on_error(on_error)
        self.skipped = SkipLog()
        self.mav0 = find_mav0(root)
        cam_dir = self.mav0 / camera
        csv_path = cam_dir / "data.csv"
        stamps_ns, rows = read_asl_csv(csv_path, 2)
        keep = np.ones(len(stamps_ns), dtype=bool)
        for row, message in sort_problems(stamps_ns):
            error = DataError(message, source=str(csv_path), frame=row, field="timestamp")
            self.skipped.handle(error, "bad timestamp", self.on_error)
            keep[row] = False
        paths = [cam_dir / "data" / r[0] for r in rows]
        sensor_path = cam_dir / "sensor.yaml"
        sensor = read_opencv_yaml(sensor_path)
        self.intrinsics, self.distortion, self.image_hw = _camera_model(sensor, sensor_path)
        T_B_cam = _read_T_BS(sensor_path)
        if self.on_error == "skip":
            for i, path in enumerate(paths):
                if keep[i]:
                    try:
                        probe_image(path)
                    except DataError as exc:
                        keep[i] = False
                        self.skipped.add("unreadable image", str(exc.with_context(frame=i)))
        else:
            missing = [i for i, p in enumerate(paths) if not p.is_file()]
            if missing:
                raise DataError(
                    "image file not found", source=str(paths[missing[0]]), frame=missing[0]
                )
        times = stamps_ns * 1e-9

        # IMU in the camera frame.
        imu_path = self.mav0 / imu / "data.csv"
        imu_ns, imu_rows = read_asl_csv(imu_path, 7)
        _strictly_increasing(imu_path, imu_ns)
        imu_table = _numeric(imu_path, imu_rows, 6)
        T_B_imu = _read_T_BS(self.mav0 / imu / "sensor.yaml")
        R_cam_imu = T_B_cam[:3, :3].T @ T_B_imu[:3, :3]
        imu_t = imu_ns * 1e-9
        gyro = imu_table[:, 0:3] @ R_cam_imu.T
        accel = imu_table[:, 3:6] @ R_cam_imu.T
        for frame, message in coverage_problems(times, imu_t, max_imu_gap_s):
            if keep[frame]:
                error = DataError(f"no IMU coverage: {message}", source=str(imu_path), frame=frame)
                self.skipped.handle(error, "no IMU coverage", self.on_error)
                keep[frame] = False

        # Ground truth: velocity and poses.
        self.poses: list[np.ndarray | None] = [None] * len(times)
        speed, self.speed_source = self._speeds(
            times, keep, imu_t, imu_table, T_B_cam, speed_from_imu, speed_from_poses
        )
        stream = ImuStream(imu_t, speed, gyro, accel)
        self.imu_stream = stream
        self.imu_source = f"{imu}/data.csv + speed from {self.speed_source}"
        self.frame_numbers = np.flatnonzero(keep)
        self._times = times[keep]
        self._paths = [p for p, k in zip(paths, keep, strict=True) if k]
        self.poses = [p for p, k in zip(self.poses, keep, strict=True) if k]
        self._imu: list[Imu] = split_imu_by_frames(stream, self._times)
        self.undistorter: Undistorter | None = None
        if undistort and self.distortion is not None and not self.distortion.is_identity:
            self.undistorter = Undistorter.from_distortion(
                self.intrinsics, self.distortion, self.image_hw
            )
        self.skipped.warn_if_any(str(self.mav0))
        name = f"{self.mav0.parent.name}/{camera}"
        super().__init__(name, domain)

    def _speeds(
        self,
        times: np.ndarray,
        keep: np.ndarray,
        imu_t: np.ndarray,
        imu_table: np.ndarray,
        T_B_cam: np.ndarray,
        speed_from_imu: bool,
        speed_from_poses: bool,
    ) -> tuple[np.ndarray, str]:
        gt_dir = self.mav0 / "state_groundtruth_estimate0"
        mocap_dir = self.mav0 / "mocap0"
        gt_t = positions = rotations = velocity = None
        gt_path: Path | None = None
        if (gt_dir / "data.csv").is_file():
            gt_path = gt_dir / "data.csv"
            ns, rows = read_asl_csv(gt_path, 10)
            table = _numeric(gt_path, rows, 10)
            velocity = table[:, 7:10]
            T_B_gt = (
                _read_T_BS(gt_dir / "sensor.yaml")
                if (gt_dir / "sensor.yaml").is_file()
                else np.eye(4)
            )
        elif (mocap_dir / "data.csv").is_file():
            gt_path = mocap_dir / "data.csv"
            ns, rows = read_asl_csv(gt_path, 7)
            table = _numeric(gt_path, rows, 7)
            T_B_gt = (
                _read_T_BS(mocap_dir / "sensor.yaml")
                if (mocap_dir / "sensor.yaml").is_file()
                else np.eye(4)
            )
        if gt_path is not None:
            _strictly_increasing(gt_path, ns)
            gt_t = ns * 1e-9
            positions = table[:, 0:3]
            rotations = rotation_from_quaternion_wxyz(table[:, 3:7])
            if len(gt_t) >= 2:
                inside = (times >= gt_t[0]) & (times <= gt_t[-1])
                T_gt_cam = np.linalg.inv(T_B_gt) @ T_B_cam
                poses = interpolate_poses(times, gt_t, positions, rotations) @ T_gt_cam
                for i in np.flatnonzero(inside):
                    self.poses[i] = poses[i]
        if velocity is not None and gt_t is not None and gt_path is not None:
            for frame, message in coverage_problems(times, gt_t, 0.5):
                if keep[frame]:
                    error = DataError(
                        f"no ground-truth velocity for the speed: {message}",
                        source=str(gt_path),
                        frame=frame,
                    )
                    self.skipped.handle(error, "no speed coverage", self.on_error)
                    keep[frame] = False
            speed = np.linalg.norm(interpolate_rows(imu_t, gt_t, velocity), axis=1)
            return speed, f"ground-truth velocity ({gt_path.parent.name})"
        if speed_from_poses and gt_t is not None and positions is not None:
            warnings.warn(f"{self.mav0}: speed derived from ground-truth positions", stacklevel=3)
            speed_gt = np.linalg.norm(np.gradient(positions, gt_t, axis=0), axis=1)
            return np.interp(imu_t, gt_t, speed_gt), "differentiated ground-truth positions"
        if speed_from_imu:
            warnings.warn(
                f"{self.mav0}: speed from IMU integration (assumes the recording starts at rest; "
                "drifts)",
                stacklevel=3,
            )
            return _integrate_speed(imu_t, imu_table[:, 0:3], imu_table[:, 3:6]), "IMU integration"
        raise DataError(
            "no ground-truth velocity (state_groundtruth_estimate0): pass speed_from_imu=True "
            "(or speed_from_poses=True where mocap0 exists) to derive the speed",
            source=str(self.mav0),
        )

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    def _load(self, index: int) -> Frame:
        path = self._paths[index]
        image = load_rgb(path)
        if image.shape[:2] != self.image_hw:
            raise DataError(
                f"image is {image.shape[1]}x{image.shape[0]}, sensor.yaml says "
                f"{self.image_hw[1]}x{self.image_hw[0]}",
                source=str(path),
                field="image",
            )
        image, mask = undistort_or_pass(self.undistorter, image)
        return Frame(
            image=image,
            timestamp_s=float(self._times[index]),
            intrinsics=self.intrinsics,
            imu=self._imu[index],
            pose=self.poses[index],
            mask=mask,
        )


def _camera_model(
    sensor: dict[str, Any], path: Path
) -> tuple[np.ndarray, Distortion | None, tuple[int, int]]:
    try:
        fu, fv, cu, cv = (float(v) for v in sensor["intrinsics"])
    except KeyError:
        raise DataError("missing field", source=str(path), field="intrinsics") from None
    except (TypeError, ValueError):
        raise DataError("expected [fu, fv, cu, cv]", source=str(path), field="intrinsics") from None
    try:
        width, height = (int(v) for v in sensor["resolution"])
    except KeyError:
        raise DataError("missing field", source=str(path), field="resolution") from None
    except (TypeError, ValueError):
        raise DataError("expected [width, height]", source=str(path), field="resolution") from None
    if sensor.get("camera_model", "pinhole") != "pinhole":
        raise DataError(
            f"unsupported camera model {sensor['camera_model']!r}",
            source=str(path),
            field="camera_model",
        )
    K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    try:
        K = validate_intrinsics(K, (height, width))
    except DataError as exc:
        raise exc.with_context(source=str(path)) from None
    distortion = None
    if "distortion_model" in sensor:
        try:
            distortion = Distortion(
                sensor["distortion_model"], tuple(sensor.get("distortion_coefficients", ()))
            )
        except DataError as exc:
            raise exc.with_context(source=str(path)) from None
    return K, distortion, (height, width)
