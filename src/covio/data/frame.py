"""The core data model: frames, IMU samples and sequences, with validation at construction.

Conventions used everywhere in covio:

* Images are RGB, ``uint8``, shape ``(H, W, 3)``.
* Camera axes are KITTI's: x right, y down, z forward.
* ``pose`` is ``T_world_cam`` (4×4): it maps points from the camera frame to the world frame.
* ``intrinsics`` is the 3×3 pinhole matrix ``K`` in pixels, for the frame's own image size, with
  pixel centres at integer coordinates (the centre of the top-left pixel is ``(0, 0)``).
* ``depth`` is metres along the camera z axis, shape ``(H, W)``; ``0`` marks pixels without a
  measurement (sky, beyond range), as in KITTI's depth maps.
* IMU quantities are in SI units in the camera frame: speed in m/s, angular velocity in rad/s,
  linear acceleration (specific force, gravity included as a real accelerometer measures it) in
  m/s².

Every error raised for bad input is a :class:`DataError` that names the source (sequence or
file), the frame index and the field.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from collections.abc import Sequence as AbcSequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from covio.errors import CovioError

__all__ = ["DataError", "Frame", "FrameList", "Imu", "Sequence", "validate_intrinsics"]

ROTATION_TOLERANCE = 1e-3


class DataError(CovioError, ValueError):
    """Bad input data. Carries the source (sequence name or file), frame index and field."""

    def __init__(
        self,
        message: str,
        *,
        source: str | None = None,
        frame: int | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.source = source
        self.frame = frame
        self.field = field
        super().__init__(self._format())

    def _format(self) -> str:
        parts = []
        if self.source is not None:
            parts.append(str(self.source))
        if self.frame is not None:
            parts.append(f"frame {self.frame}")
        if self.field is not None:
            parts.append(f"field '{self.field}'")
        prefix = ", ".join(parts)
        return f"{prefix}: {self.message}" if prefix else self.message

    def with_context(self, *, source: str | None = None, frame: int | None = None) -> DataError:
        """Return a copy with the source and frame filled in where they are still unknown."""
        return DataError(
            self.message,
            source=self.source if self.source is not None else source,
            frame=self.frame if self.frame is not None else frame,
            field=self.field,
        )


def _as_float_array(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"not numeric ({exc})", field=name) from None
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=False)
    ):
        want_text = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise DataError(f"expected shape {want_text}, got {array.shape}", field=name)
    if not np.all(np.isfinite(array)):
        raise DataError("contains non-finite values", field=name)
    return array


def validate_intrinsics(
    intrinsics: object, image_hw: tuple[int, int] | None = None, name: str = "intrinsics"
) -> np.ndarray:
    """Check that ``intrinsics`` is a valid 3×3 pinhole matrix and return it as float64.

    Valid: finite, upper triangular, ``K[2] == (0, 0, 1)``, positive focal lengths and, when
    ``image_hw = (H, W)`` is given, a principal point inside the image.
    """
    K = _as_float_array(intrinsics, name, (3, 3))
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise DataError(
            f"not a pinhole matrix: must be upper triangular with K[2] = (0, 0, 1), got\n{K}",
            field=name,
        )
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(
            f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}", field=name
        )
    if image_hw is not None:
        height, width = image_hw
        if not (0 <= K[0, 2] <= width and 0 <= K[1, 2] <= height):
            raise DataError(
                f"principal point ({K[0, 2]:.2f}, {K[1, 2]:.2f}) outside the "
                f"{width}x{height} image",
                field=name,
            )
    return K


def validate_pose(pose: object, name: str = "pose") -> np.ndarray:
    """Check that ``pose`` is a rigid 4×4 transform (rotation orthonormal, det +1)."""
    T = _as_float_array(pose, name, (4, 4))
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise DataError(f"last row must be (0, 0, 0, 1), got {T[3]}", field=name)
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=ROTATION_TOLERANCE) or np.linalg.det(R) <= 0:
        raise DataError("rotation part is not a proper rotation matrix", field=name)
    return T


@dataclass(frozen=True)
class Imu:
    """IMU samples recorded since the previous frame.

    Attributes:
        timestamps_s: ``(N,)`` seconds, strictly increasing, ``N >= 1``.
        speed_mps: ``(N,)`` vehicle speed in m/s.
        angular_velocity_radps: optional ``(N, 3)`` rad/s in the camera frame.
        linear_acceleration_mps2: optional ``(N, 3)`` m/s² (specific force) in the camera frame.
    """

    timestamps_s: np.ndarray
    speed_mps: np.ndarray
    angular_velocity_radps: np.ndarray | None = None
    linear_acceleration_mps2: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = _as_float_array(self.timestamps_s, "imu.timestamps_s", (None,))
        if t.size == 0:
            raise DataError("needs at least one sample", field="imu.timestamps_s")
        if np.any(np.diff(t) <= 0):
            bad = int(np.argmax(np.diff(t) <= 0)) + 1
            raise DataError(
                f"timestamps must be strictly increasing (sample {bad}: {t[bad]!r} after "
                f"{t[bad - 1]!r})",
                field="imu.timestamps_s",
            )
        n = t.size
        object.__setattr__(self, "timestamps_s", t)
        object.__setattr__(
            self, "speed_mps", _as_float_array(self.speed_mps, "imu.speed_mps", (n,))
        )
        for name in ("angular_velocity_radps", "linear_acceleration_mps2"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _as_float_array(value, f"imu.{name}", (n, 3)))

    def __len__(self) -> int:
        return int(self.timestamps_s.size)

    @staticmethod
    def constant_speed(timestamp_s: float, speed_mps: float) -> Imu:
        """A single speed sample, e.g. for sources that give one speed per image."""
        return Imu(np.array([timestamp_s]), np.array([speed_mps]))


@dataclass(frozen=True)
class Frame:
    """One camera frame with its IMU samples and optional ground truth.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        timestamp_s: capture time in seconds.
        intrinsics: ``(3, 3)`` pinhole matrix in pixels for this image size.
        imu: samples since the previous frame (see :class:`Imu`).
        pose: optional ``(4, 4)`` ``T_world_cam``, KITTI camera axes.
        depth: optional ``(H, W)`` metres, ``0`` where unknown.
        mask: optional ``(H, W)`` bool, ``True`` where a pixel may be used for learning
            (``False`` e.g. on dynamic objects).
    """

    image: np.ndarray
    timestamp_s: float
    intrinsics: np.ndarray
    imu: Imu
    pose: np.ndarray | None = None
    depth: np.ndarray | None = None
    mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        image = self.image
        if not isinstance(image, np.ndarray):
            raise DataError(f"expected a numpy array, got {type(image).__name__}", field="image")
        if image.dtype != np.uint8:
            raise DataError(f"expected dtype uint8, got {image.dtype}", field="image")
        if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
            raise DataError(f"expected shape (H, W, 3), got {image.shape}", field="image")
        height, width = image.shape[:2]
        try:
            timestamp = float(self.timestamp_s)
        except (TypeError, ValueError):
            raise DataError(f"not a number: {self.timestamp_s!r}", field="timestamp_s") from None
        if not np.isfinite(timestamp):
            raise DataError(f"not finite: {timestamp}", field="timestamp_s")
        object.__setattr__(self, "timestamp_s", timestamp)
        object.__setattr__(
            self, "intrinsics", validate_intrinsics(self.intrinsics, (height, width))
        )
        if not isinstance(self.imu, Imu):
            raise DataError(f"expected an Imu, got {type(self.imu).__name__}", field="imu")
        if self.pose is not None:
            object.__setattr__(self, "pose", validate_pose(self.pose))
        if self.depth is not None:
            depth = np.asarray(self.depth)
            if depth.shape != (height, width):
                raise DataError(
                    f"expected shape {(height, width)} (the image's), got {depth.shape}",
                    field="depth",
                )
            if not np.issubdtype(depth.dtype, np.floating):
                raise DataError(f"expected a float dtype, got {depth.dtype}", field="depth")
            if not np.all(np.isfinite(depth)):
                raise DataError("contains non-finite values (use 0 for unknown)", field="depth")
            if np.any(depth < 0):
                raise DataError("contains negative depths", field="depth")
            object.__setattr__(self, "depth", depth.astype(np.float32, copy=False))
        if self.mask is not None:
            mask = np.asarray(self.mask)
            if mask.shape != (height, width) or mask.dtype != np.bool_:
                raise DataError(
                    f"expected bool of shape {(height, width)}, got {mask.dtype} {mask.shape}",
                    field="mask",
                )

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])


class Sequence(AbcSequence[Frame], abc.ABC):
    """An indexable stream of frames with a name and a domain label.

    Subclasses implement :meth:`_load` (one frame) and :attr:`timestamps_s` (all capture times,
    cheap). Frames are validated when loaded and errors carry the sequence name and index;
    timestamps are checked to increase strictly when the sequence is constructed.
    """

    def __init__(self, name: str, domain: str) -> None:
        self.name = str(name)
        self.domain = str(domain)
        self._check_timestamps()

    @property
    @abc.abstractmethod
    def timestamps_s(self) -> np.ndarray:
        """``(N,)`` capture times of all frames in seconds."""

    @abc.abstractmethod
    def _load(self, index: int) -> Frame:
        """Load frame ``index`` (0 <= index < len)."""

    def __len__(self) -> int:
        return len(self.timestamps_s)

    @overload
    def __getitem__(self, index: int) -> Frame: ...

    @overload
    def __getitem__(self, index: slice) -> list[Frame]: ...

    def __getitem__(self, index: int | slice) -> Frame | list[Frame]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        n = len(self)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"{self.name}: frame index {index} out of range (0..{n - 1})")
        try:
            return self._load(index)
        except DataError as exc:
            raise exc.with_context(source=f"sequence '{self.name}'", frame=index) from None

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def _check_timestamps(self) -> None:
        t = np.asarray(self.timestamps_s, dtype=np.float64)
        if t.ndim != 1:
            raise DataError(
                f"timestamps must be 1-D, got {t.shape}", source=f"sequence '{self.name}'"
            )
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise DataError(
                f"timestamp is not finite: {t[bad[0]]}",
                source=f"sequence '{self.name}'",
                frame=int(bad[0]),
                field="timestamp_s",
            )
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0)) + 1
            raise DataError(
                f"timestamps must increase strictly: {t[i]!r} after {t[i - 1]!r}",
                source=f"sequence '{self.name}'",
                frame=i,
                field="timestamp_s",
            )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, domain={self.domain!r}, frames={len(self)})"
        )


@dataclass
class FrameList(Sequence):
    """A sequence held in memory; every frame is validated at construction."""

    frames: list[Frame]
    name: str = "sequence"
    domain: str = "unknown"
    _timestamps: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for i, frame in enumerate(self.frames):
            if not isinstance(frame, Frame):
                raise DataError(
                    f"expected a Frame, got {type(frame).__name__}",
                    source=f"sequence '{self.name}'",
                    frame=i,
                )
        self._timestamps = np.array([f.timestamp_s for f in self.frames], dtype=np.float64)
        Sequence.__init__(self, self.name, self.domain)

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._timestamps

    def _load(self, index: int) -> Frame:
        return self.frames[index]
