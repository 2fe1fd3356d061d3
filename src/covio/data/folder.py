"""A plain folder of images with a CSV of timestamps and speeds and an intrinsics YAML.

The format for anything covio has no reader for::

    my_recording/
      frames.csv         header "filename,timestamp_s,speed_mps"; filename relative to the folder
                         (speed_mps may be left out when imu.csv is present)
      intrinsics.yaml    fx, fy, cx, cy (pixels, pixel centres at integers); optional width and
                         height (checked against the images), distortion_model ("radtan" or
                         "equidistant") and distortion_coefficients (then images are undistorted)
      images/...         the images (PNG, JPEG, anything Pillow reads)
      imu.csv            optional: covio's IMU CSV (see covio.data.imu), used instead of the
                         speed column
      poses.txt          optional: T_world_cam per frame, KITTI format (3x4 row-major)

Example ``intrinsics.yaml``::

    fx: 718.856
    fy: 718.856
    cx: 607.19
    cy: 185.22
    width: 1241
    height: 376
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from covio.data._common import (
    SkipLog,
    check_on_error,
    coverage_problems,
    load_rgb,
    probe_image,
    read_opencv_yaml,
    sort_problems,
)
from covio.data.frame import DataError, Frame, Imu, Sequence, validate_intrinsics
from covio.data.imu import ImuStream, read_imu_csv, split_imu_by_frames
from covio.data.kitti import read_kitti_poses
from covio.data.undistort import Distortion, Undistorter, undistort_or_pass

__all__ = ["FOLDER_COLUMNS", "FolderSequence", "read_intrinsics_yaml"]

FOLDER_COLUMNS = ("filename", "timestamp_s", "speed_mps")


def read_intrinsics_yaml(
    path: Path,
) -> tuple[np.ndarray, tuple[int, int] | None, Distortion | None]:
    """``(K, (H, W) or None, distortion or None)`` from a folder's ``intrinsics.yaml``."""
    data = read_opencv_yaml(path)
    values = []
    for key in ("fx", "fy", "cx", "cy"):
        if key not in data:
            raise DataError("missing field", source=str(path), field=key)
        try:
            values.append(float(data[key]))
        except (TypeError, ValueError):
            raise DataError(f"not a number: {data[key]!r}", source=str(path), field=key) from None
    fx, fy, cx, cy = values
    hw = None
    if "width" in data or "height" in data:
        try:
            hw = (int(data["height"]), int(data["width"]))
        except (KeyError, TypeError, ValueError):
            raise DataError(
                "width and height must be integers, both given", source=str(path)
            ) from None
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    try:
        K = validate_intrinsics(K, hw)
        distortion = None
        if data.get("distortion_model") not in (None, "none", "pinhole"):
            distortion = Distortion(
                str(data["distortion_model"]), tuple(data.get("distortion_coefficients") or ())
            )
    except DataError as exc:
        raise exc.with_context(source=str(path)) from None
    return K, hw, distortion


class FolderSequence(Sequence):
    """A folder in covio's plain format (see the module docstring), loaded lazily.

    Args:
        root: the folder.
        domain: domain label (default: the folder's name).
        undistort: undistort where ``intrinsics.yaml`` has a distortion model.
        on_error: ``"raise"`` or ``"skip"`` (drop and count rows with missing or unreadable
            images, duplicate or unsorted timestamps, or without IMU coverage).
    """

    def __init__(
        self,
        root: str | Path,
        *,
        domain: str | None = None,
        undistort: bool = True,
        on_error: str = "raise",
    ) -> None:
        self.on_error = check_on_error(on_error)
        self.skipped = SkipLog()
        self.root = Path(root)
        csv_path = self.root / "frames.csv"
        if not csv_path.is_file():
            raise DataError("frames file not found", source=str(csv_path))
        self.intrinsics, self.image_hw, self.distortion = read_intrinsics_yaml(
            self.root / "intrinsics.yaml"
        )
        imu_path = self.root / "imu.csv"
        has_imu = imu_path.is_file()
        paths: list[Path] = []
        times: list[float] = []
        speeds: list[float] = []
        with csv_path.open(newline="") as handle:
            reader = csv.reader(handle)
            header = [h.strip() for h in next(reader, [])]
            required = ["filename", "timestamp_s"] + ([] if has_imu else ["speed_mps"])
            for column in required:
                if column not in header:
                    raise DataError(
                        f"header lacks column '{column}': {header}", source=str(csv_path)
                    )
            col = {name: i for i, name in enumerate(header)}
            for line_number, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise DataError(
                        f"line {line_number}: expected {len(header)} values, got {len(row)}",
                        source=str(csv_path),
                    )
                paths.append(self.root / row[col["filename"]].strip())
                for column, target in (("timestamp_s", times), ("speed_mps", speeds)):
                    if column not in col:
                        continue
                    try:
                        value = float(row[col[column]])
                    except ValueError:
                        raise DataError(
                            f"line {line_number}: not a number: {row[col[column]]!r}",
                            source=str(csv_path),
                            frame=len(paths) - 1,
                            field=column,
                        ) from None
                    if not np.isfinite(value):
                        raise DataError(
                            f"line {line_number}: not finite",
                            source=str(csv_path),
                            frame=len(paths) - 1,
                            field=column,
                        )
                    target.append(value)
        if not paths:
            raise DataError("no frames", source=str(csv_path))
        t = np.array(times)
        keep = np.ones(len(paths), dtype=bool)
        for row_index, message in sort_problems(t):
            error = DataError(message, source=str(csv_path), frame=row_index, field="timestamp_s")
            self.skipped.handle(error, "bad timestamp", self.on_error)
            keep[row_index] = False
        for i, path in enumerate(paths):
            if not keep[i]:
                continue
            try:
                hw = probe_image(path)
            except DataError as exc:
                self.skipped.handle(exc.with_context(frame=i), "unreadable image", self.on_error)
                keep[i] = False
                continue
            if self.image_hw is None:
                self.image_hw = hw
            elif hw != self.image_hw:
                error = DataError(
                    f"image is {hw[1]}x{hw[0]}, intrinsics.yaml says "
                    f"{self.image_hw[1]}x{self.image_hw[0]}",
                    source=str(path),
                    frame=i,
                    field="image",
                )
                self.skipped.handle(error, "wrong image size", self.on_error)
                keep[i] = False
        self.poses: np.ndarray | None = None
        poses_path = self.root / "poses.txt"
        if poses_path.is_file():
            poses = read_kitti_poses(poses_path)
            if len(poses) != len(paths):
                raise DataError(
                    f"{len(poses)} poses for {len(paths)} frames", source=str(poses_path)
                )
            self.poses = poses
        if has_imu:
            stream = read_imu_csv(imu_path)
            # Five median sample spacings: the largest gap still counted as coverage.
            gap = 5 * float(np.median(np.diff(stream.timestamps_s))) if len(stream) > 1 else 1.0
            for frame, message in coverage_problems(t, stream.timestamps_s, max(gap, 1e-3)):
                if keep[frame]:
                    error = DataError(
                        f"no IMU coverage: {message}", source=str(imu_path), frame=frame
                    )
                    self.skipped.handle(error, "no IMU coverage", self.on_error)
                    keep[frame] = False
            self.imu_source = "imu.csv"
        else:
            stream = ImuStream(t[keep], np.array(speeds)[keep])
            self.imu_source = "frames.csv speed_mps"
        if self.poses is not None:
            self.poses = self.poses[keep]
        self.frame_numbers = np.flatnonzero(keep)
        self._paths = [p for p, k in zip(paths, keep, strict=True) if k]
        self._times = t[keep]
        if not self._paths:
            raise DataError("no usable frames", source=str(csv_path))
        self.imu_stream = stream
        self._imu: list[Imu] = split_imu_by_frames(stream, self._times)
        self.undistorter: Undistorter | None = None
        if undistort and self.distortion is not None and not self.distortion.is_identity:
            assert self.image_hw is not None
            self.undistorter = Undistorter.from_distortion(
                self.intrinsics, self.distortion, self.image_hw
            )
        self.skipped.warn_if_any(str(self.root))
        super().__init__(self.root.name, domain or self.root.name)

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    def _load(self, index: int) -> Frame:
        image = load_rgb(self._paths[index])
        image, mask = undistort_or_pass(self.undistorter, image)
        return Frame(
            image=image,
            timestamp_s=float(self._times[index]),
            intrinsics=self.intrinsics,
            imu=self._imu[index],
            pose=None if self.poses is None else self.poses[index],
            mask=mask,
        )
