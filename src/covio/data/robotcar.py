"""Oxford RobotCar recordings: the Bumblebee centre camera with INS speed and RTK ground truth.

Layout (one recording folder, e.g. ``2014-12-09-13-21-02``)::

    stereo/centre/<timestamp_us>.png   raw Bayer (GBRG) 8-bit images, or already demosaiced RGB
    stereo.timestamps                  "<timestamp_us> <chunk>" per line (optional: else the
                                       file names give the times)
    gps/ins.csv                        header line; timestamp [us], ..., velocity_north,
                                       velocity_east, velocity_down [m/s], roll, pitch, yaw [rad]
    rtk.csv or gps/rtk.csv             optional RTK ground truth, same columns as ins.csv
                                       without ins_status (northing, easting, down in metres)

Camera models (the SDK's ``models/`` folder, given as ``models_dir``): ``<model>.txt`` whose
first line is ``fx fy cx cy`` and ``<model>_distortion_lut.bin``, ``2·H·W`` float64 values: for
every undistorted pixel (row-major) first all source columns, then all source rows. The centre
camera's model is ``stereo_narrow_left``. Images are demosaiced (bilinear) and undistorted
through the table; already undistorted RGB images are used as they are with ``undistort=False``
(``models_dir`` or ``intrinsics`` still give ``K``).

The speed is the norm of the INS NED velocity, interpolated at the image times. Poses, where
RTK data exist, are ``T_world_cam`` with the world the local NED frame and
``T_ins_cam`` (default: the axis change from the INS body axes x forward, y right, z down to the
camera's x right, y down, z forward, without lever arm).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from covio.data._common import (
    SkipLog,
    check_on_error,
    coverage_problems,
    interpolate_poses,
    probe_image,
    sort_problems,
)
from covio.data.bayer import demosaic_bilinear
from covio.data.frame import DataError, Frame, Imu, Sequence, validate_intrinsics
from covio.data.imu import ImuStream, split_imu_by_frames
from covio.data.undistort import Undistorter, undistort_or_pass

__all__ = ["CAMERA_MODELS", "T_INS_CAM_AXES", "RobotCarSequence", "read_ins_csv"]

CAMERA_MODELS = {
    "stereo/centre": "stereo_narrow_left",
    "stereo/left": "stereo_wide_left",
    "stereo/right": "stereo_wide_right",
    "mono_left": "mono_left",
    "mono_right": "mono_right",
    "mono_rear": "mono_rear",
}
T_INS_CAM_AXES = np.array(
    [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)


def read_ins_csv(path: Path) -> dict[str, np.ndarray]:
    """Columns of a RobotCar ``ins.csv`` / ``rtk.csv`` by header name (``timestamp`` in seconds).

    Errors name the file, line and column.
    """
    if not path.is_file():
        raise DataError("file not found", source=str(path))
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        header = [h.strip() for h in next(reader, [])]
        needed = ["timestamp", "velocity_north", "velocity_east", "velocity_down"]
        for column in needed:
            if column not in header:
                raise DataError(f"header lacks column '{column}'", source=str(path))
        numeric = [i for i, h in enumerate(header) if h not in ("ins_status", "utm_zone")]
        rows: list[list[float]] = []
        for line_number, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                rows.append([float(row[i]) for i in numeric])
            except (ValueError, IndexError):
                raise DataError(
                    f"line {line_number}: bad or missing value", source=str(path)
                ) from None
    if not rows:
        raise DataError("no rows", source=str(path))
    table = np.array(rows)
    columns = {header[i]: table[:, j] for j, i in enumerate(numeric)}
    problems = sort_problems(columns["timestamp"])
    if problems:
        row_index, message = problems[0]
        raise DataError(f"line {row_index + 2}: {message}", source=str(path), field="timestamp")
    columns["timestamp"] = columns["timestamp"] * 1e-6
    return columns


def _read_model(models_dir: Path, model: str) -> tuple[np.ndarray, Path]:
    path = models_dir / f"{model}.txt"
    if not path.is_file():
        raise DataError("camera model not found", source=str(path))
    try:
        fx, fy, cx, cy = (float(v) for v in path.read_text().splitlines()[0].split()[:4])
    except (ValueError, IndexError):
        raise DataError("first line must be 'fx fy cx cy'", source=str(path)) from None
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, models_dir / f"{model}_distortion_lut.bin"


class RobotCarSequence(Sequence):
    """One Oxford RobotCar recording (see the module docstring), loaded lazily.

    Args:
        root: the recording folder.
        camera: ``"stereo/centre"`` (default) or another image folder of the recording.
        models_dir: the SDK's camera models folder (intrinsics and undistortion table).
        intrinsics: ``(3, 3)`` pinhole matrix, when there are no models (undistorted images).
        undistort: undistort through the model's table (needs ``models_dir``).
        bayer_pattern: pattern of single-channel images (RobotCar: ``"gbrg"``).
        T_ins_cam: ``(4, 4)`` camera pose in the INS frame, for ``Frame.pose``.
        max_ins_gap_s: images in a larger gap of INS samples have no IMU coverage.
        domain: domain label (default ``"robotcar"``).
        on_error: ``"raise"`` or ``"skip"`` (drop and count frames with unreadable images, bad
            timestamps or no INS coverage).
    """

    def __init__(
        self,
        root: str | Path,
        camera: str = "stereo/centre",
        *,
        models_dir: str | Path | None = None,
        intrinsics: np.ndarray | None = None,
        undistort: bool = True,
        bayer_pattern: str = "gbrg",
        T_ins_cam: np.ndarray | None = None,
        max_ins_gap_s: float = 0.2,
        domain: str = "robotcar",
        on_error: str = "raise",
    ) -> None:
        self.on_error = check_on_error(on_error)
        self.skipped = SkipLog()
        self.root = Path(root)
        self.image_dir = self.root / camera
        if not self.image_dir.is_dir():
            raise DataError("image folder not found", source=str(self.image_dir))
        self.bayer_pattern = bayer_pattern
        stamps_path = self.root / f"{camera.split('/')[0]}.timestamps"
        if stamps_path.is_file():
            stamps_us = []
            for line_number, line in enumerate(stamps_path.read_text().splitlines(), start=1):
                if not line.strip():
                    continue
                try:
                    stamps_us.append(int(line.split()[0]))
                except ValueError:
                    raise DataError(
                        f"line {line_number}: not a timestamp", source=str(stamps_path)
                    ) from None
            time_source = stamps_path
        else:
            stamps_us = sorted(
                int(p.stem) for p in self.image_dir.glob("*.png") if p.stem.isdigit()
            )
            time_source = self.image_dir
        if not stamps_us:
            raise DataError("no images", source=str(self.image_dir))
        stamps = np.array(stamps_us, dtype=np.int64)
        keep = np.ones(len(stamps), dtype=bool)
        for frame, message in sort_problems(stamps):
            error = DataError(message, source=str(time_source), frame=frame, field="timestamp")
            self.skipped.handle(error, "bad timestamp", self.on_error)
            keep[frame] = False
        paths = [self.image_dir / f"{s}.png" for s in stamps_us]
        for i, path in enumerate(paths):
            if keep[i] and (self.on_error == "skip" or not path.is_file()):
                try:
                    probe_image(path)
                except DataError as exc:
                    self.skipped.handle(
                        exc.with_context(frame=i), "unreadable image", self.on_error
                    )
                    keep[i] = False
        times = stamps * 1e-6
        self.undistorter: Undistorter | None = None
        if models_dir is not None:
            model = CAMERA_MODELS.get(camera, camera.replace("/", "_"))
            K, lut_path = _read_model(Path(models_dir), model)
            if undistort:
                hw = probe_image(next(p for p, k in zip(paths, keep, strict=True) if k))
                self.undistorter = _lut_undistorter(lut_path, hw, K)
            self.intrinsics = validate_intrinsics(K)
        elif intrinsics is not None:
            self.intrinsics = validate_intrinsics(intrinsics)
        else:
            raise DataError(
                "no intrinsics: pass models_dir (the SDK's models/) or intrinsics",
                source=str(self.root),
                field="intrinsics",
            )
        ins_path = self.root / "gps" / "ins.csv"
        ins = read_ins_csv(ins_path)
        velocity = np.stack([ins["velocity_north"], ins["velocity_east"], ins["velocity_down"]], 1)
        stream = ImuStream(ins["timestamp"], np.linalg.norm(velocity, axis=1))
        for frame, message in coverage_problems(times, stream.timestamps_s, max_ins_gap_s):
            if keep[frame]:
                error = DataError(f"no IMU coverage: {message}", source=str(ins_path), frame=frame)
                self.skipped.handle(error, "no IMU coverage", self.on_error)
                keep[frame] = False
        self.imu_source = "gps/ins.csv NED velocity"
        self.imu_stream = stream
        self.frame_numbers = np.flatnonzero(keep)
        self._paths = [p for p, k in zip(paths, keep, strict=True) if k]
        self._times = times[keep]
        if not self._paths:
            raise DataError("no usable frames", source=str(self.image_dir))
        self._imu: list[Imu] = split_imu_by_frames(stream, self._times)
        self.poses: list[np.ndarray | None] = [None] * len(self._times)
        for rtk_path in (self.root / "rtk.csv", self.root / "gps" / "rtk.csv"):
            if rtk_path.is_file():
                self._read_rtk(
                    rtk_path, T_INS_CAM_AXES if T_ins_cam is None else np.asarray(T_ins_cam)
                )
                break
        self.skipped.warn_if_any(str(self.root))
        super().__init__(f"robotcar/{self.root.name}", domain)

    def _read_rtk(self, path: Path, T_ins_cam: np.ndarray) -> None:
        from scipy.spatial.transform import Rotation

        rtk = read_ins_csv(path)
        for column in ("northing", "easting", "down", "roll", "pitch", "yaw"):
            if column not in rtk:
                raise DataError(f"header lacks column '{column}'", source=str(path))
        t = rtk["timestamp"]
        positions = np.stack([rtk["northing"], rtk["easting"], rtk["down"]], axis=1)
        positions = positions - positions[0]
        angles = np.stack([rtk["yaw"], rtk["pitch"], rtk["roll"]], axis=1)
        rotations = Rotation.from_euler("ZYX", angles).as_matrix()
        if len(t) < 2:
            return
        poses = interpolate_poses(self._times, t, positions, rotations) @ T_ins_cam
        inside = (self._times >= t[0]) & (self._times <= t[-1])
        self.poses = [poses[i] if inside[i] else None for i in range(len(self._times))]

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    def _load(self, index: int) -> Frame:
        path = self._paths[index]
        from PIL import Image

        try:
            with Image.open(path) as img:
                raw = np.asarray(img)
        except OSError as exc:
            raise DataError(f"unreadable image ({exc})", source=str(path), field="image") from None
        if raw.ndim == 2:
            image = demosaic_bilinear(raw.astype(np.uint8), self.bayer_pattern)
        else:
            image = np.ascontiguousarray(raw[..., :3]).astype(np.uint8)
        image, mask = undistort_or_pass(self.undistorter, image)
        return Frame(
            image=image,
            timestamp_s=float(self._times[index]),
            intrinsics=self.intrinsics,
            imu=self._imu[index],
            pose=self.poses[index],
            mask=mask,
        )


def _lut_undistorter(path: Path, image_hw: tuple[int, int], K: np.ndarray) -> Undistorter:
    if not path.is_file():
        raise DataError("undistortion table not found", source=str(path))
    lut = np.fromfile(path, dtype=np.float64)
    H, W = image_hw
    if lut.size != 2 * H * W:
        raise DataError(
            f"table holds {lut.size} values, expected 2x{H}x{W} for the images", source=str(path)
        )
    lut = lut.reshape(2, H, W)
    return Undistorter(lut[0], lut[1], image_hw, K)
