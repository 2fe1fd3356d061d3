"""Between ROS 2 messages and covio's records, without rclpy (the functions read and fill the
fields of message objects, so they are tested with plain stand-ins).

Frames (REP-105 names, REP-103 axes), as in :mod:`covio.export.ros2bag`: covio's poses are
``T_world_cam`` in camera (optical) axes (x right, y down, z forward; the first frame is the
world). The node publishes the body's odometry ``odom → base_link``::

    T_odom_base_link(t) = T_base_cam · T_world_cam(t) · T_base_cam⁻¹

with ``T_base_cam`` the camera-to-base extrinsic (maps points from ``camera_optical`` into
``base_link``; default :data:`DEFAULT_T_BASE_CAM`: the camera at the base's origin, looking
along its x axis). ``odom`` is thus ``base_link`` at the first frame.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np

from covio.data.frame import DataError, validate_intrinsics
from covio.evaluation.formats import matrix_to_quaternion, quaternion_to_matrix
from covio.export.ros2bag import R_BODY_OPTICAL

__all__ = [
    "DEFAULT_T_BASE_CAM",
    "ENCODINGS",
    "ImageError",
    "body_pose",
    "camera_pose",
    "decode_compressed",
    "decode_image",
    "encode_image",
    "extrinsic_matrix",
    "fill_pose",
    "imu_rotation_matrix",
    "intrinsics_from_camera_info",
    "pose_matrix",
    "speed_of_twist",
    "stamp_ns",
    "stamp_s",
]

#: Encodings :func:`decode_image` reads (``sensor_msgs/Image.encoding``): channels and order.
ENCODINGS = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}

DEFAULT_T_BASE_CAM = np.eye(4)
DEFAULT_T_BASE_CAM[:3, :3] = R_BODY_OPTICAL


class ImageError(DataError):
    """An image message covio cannot read (the message names the stamp and the field)."""


def stamp_s(stamp: Any) -> float:
    """``builtin_interfaces/Time`` → seconds."""
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


def stamp_ns(time_s: float) -> tuple[int, int]:
    """Seconds → ``(sec, nanosec)`` of a ``builtin_interfaces/Time`` (rounded to ns; >= 0)."""
    total = round(time_s * 1e9)
    if total < 0:
        raise ValueError(f"negative time {time_s} s (ROS time starts at 0)")
    sec, nanosec = divmod(total, 1_000_000_000)
    return int(sec), int(nanosec)


def decode_image(msg: Any) -> np.ndarray:
    """``sensor_msgs/Image`` (mono8, rgb8, bgr8, rgba8, bgra8; any ``step``) → ``(H, W, 3)``
    uint8 RGB (a copy). :class:`ImageError` naming the field otherwise."""
    encoding = str(msg.encoding).lower()
    where = f"image at {stamp_s(msg.header.stamp):.6f} s"
    if encoding not in ENCODINGS:
        raise ImageError(
            f"{where}: unknown encoding {msg.encoding!r} (covio reads {', '.join(ENCODINGS)})",
            field="encoding",
        )
    channels = ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height < 1 or width < 1:
        raise ImageError(f"{where}: empty image {width}x{height}", field="width/height")
    if step < width * channels:
        raise ImageError(
            f"{where}: step {step} < width {width} x {channels} bytes ({encoding})", field="step"
        )
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if data.size < step * height:
        raise ImageError(
            f"{where}: {data.size} bytes of data for {height} rows of {step} bytes", field="data"
        )
    rows = data[: step * height].reshape(height, step)[:, : width * channels]
    pixels = rows.reshape(height, width, channels)
    if channels == 1:
        return np.repeat(pixels, 3, axis=2)
    rgb = pixels[..., :3]
    if encoding.startswith("bgr"):
        rgb = rgb[..., ::-1]
    return np.ascontiguousarray(rgb)


def decode_compressed(msg: Any) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (JPEG, PNG: anything Pillow reads) → ``(H, W, 3)``
    uint8 RGB."""
    from PIL import Image, UnidentifiedImageError

    where = f"compressed image at {stamp_s(msg.header.stamp):.6f} s"
    try:
        with Image.open(io.BytesIO(bytes(msg.data))) as image:
            return np.asarray(image.convert("RGB")).copy()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ImageError(
            f"{where} (format {msg.format!r}): cannot decode: {exc}", field="data"
        ) from None


def encode_image(msg: Any, rgb: np.ndarray, encoding: str = "rgb8") -> Any:
    """Fill ``sensor_msgs/Image`` ``msg`` from ``(H, W, 3)`` uint8 RGB as ``rgb8``, ``bgr8`` or
    ``mono8`` (the mean of the channels); returns ``msg``."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
    if encoding == "rgb8":
        pixels = rgb
    elif encoding == "bgr8":
        pixels = rgb[..., ::-1]
    elif encoding == "mono8":
        pixels = np.round(rgb.mean(axis=2)).astype(np.uint8)[..., None]
    else:
        raise ValueError(f"encoding: rgb8, bgr8 or mono8, got {encoding!r}")
    pixels = np.ascontiguousarray(pixels)
    msg.height, msg.width = int(rgb.shape[0]), int(rgb.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(msg.width * pixels.shape[2])
    msg.data = pixels.tobytes()
    return msg


def intrinsics_from_camera_info(msg: Any) -> tuple[np.ndarray, tuple[int, int]]:
    """``sensor_msgs/CameraInfo`` → ``(K (3, 3) pixels, (H, W))``; :class:`DataError` when its
    ``k`` is no pinhole matrix for its size."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    hw = (int(msg.height), int(msg.width))
    try:
        return validate_intrinsics(K, hw if min(hw) > 0 else None, name="camera_info.k"), hw
    except DataError as exc:
        raise exc.with_context(source=f"camera_info at {stamp_s(msg.header.stamp):.6f} s") from None


def speed_of_twist(twist: Any) -> float:
    """Speed (m/s) of a ``geometry_msgs/Twist``: the length of its linear velocity (the frame
    it is given in does not matter)."""
    v = twist.linear
    return float(np.sqrt(v.x * v.x + v.y * v.y + v.z * v.z))


def extrinsic_matrix(values: Sequence[float] | None) -> np.ndarray:
    """``T_base_cam`` ``(4, 4)`` from ``[x, y, z, qx, qy, qz, qw]`` (metres, unit quaternion
    of the camera's optical axes in ``base_link``); ``None`` or empty: the default."""
    if values is None or len(values) == 0:
        return DEFAULT_T_BASE_CAM.copy()
    if len(values) != 7:
        raise ValueError(f"camera_to_base: expected 7 numbers x y z qx qy qz qw, got {len(values)}")
    q = np.asarray(values[3:], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(values)) or abs(norm - 1.0) > 1e-3:
        raise ValueError(f"camera_to_base: the quaternion must have unit length, got {norm:.6f}")
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q / norm)
    T[:3, 3] = np.asarray(values[:3], dtype=np.float64)
    return T


def imu_rotation_matrix(values: Sequence[float]) -> np.ndarray:
    """``R_base_imu`` ``(3, 3)`` from ``[qx, qy, qz, qw]`` (a unit quaternion of the IMU's axes
    in ``base_link``; ``imu_to_base``)."""
    if len(values) != 4:
        raise ValueError(f"imu_to_base: expected 4 numbers qx qy qz qw, got {len(values)}")
    q = np.asarray(values, dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or abs(norm - 1.0) > 1e-3:
        raise ValueError(f"imu_to_base: the quaternion must have unit length, got {norm:.6f}")
    return quaternion_to_matrix(q / norm)


def body_pose(T_world_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """``T_odom_base_link = T_base_cam · T_world_cam · T_base_cam⁻¹`` (module docstring)."""
    return T_base_cam @ T_world_cam @ np.linalg.inv(T_base_cam)


def camera_pose(T_odom_base: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """The inverse of :func:`body_pose`: ``T_world_cam`` from the published odometry."""
    return np.linalg.inv(T_base_cam) @ T_odom_base @ T_base_cam


def fill_pose(pose: Any, T: np.ndarray) -> Any:
    """Fill ``geometry_msgs/Pose`` ``pose`` from ``(4, 4)`` ``T``; returns it."""
    x, y, z = (float(v) for v in T[:3, 3])
    qx, qy, qz, qw = (float(v) for v in matrix_to_quaternion(T[:3, :3]))
    pose.position.x, pose.position.y, pose.position.z = x, y, z
    pose.orientation.x, pose.orientation.y = qx, qy
    pose.orientation.z, pose.orientation.w = qz, qw
    return pose


def pose_matrix(pose: Any) -> np.ndarray:
    """``geometry_msgs/Pose`` → ``(4, 4)``."""
    q = pose.orientation
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w], dtype=np.float64))
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return T
