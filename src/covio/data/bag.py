"""ROS 1 (``.bag``) and ROS 2 (``.db3``, ``.mcap`` or a bag folder) recordings, without ROS.

Read through the ``rosbags`` library. Supported messages:

* images: ``sensor_msgs/Image`` (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``, ``mono8``, ``mono16``,
  ``8UC1``, ``8UC3``, ``16UC1``, ``bayer_*8``) and ``sensor_msgs/CompressedImage`` (JPEG, PNG);
* intrinsics: ``sensor_msgs/CameraInfo`` (the first message; ``plumb_bob`` / ``radtan`` and
  ``equidistant`` distortion are undistorted), or given by the caller;
* IMU: ``sensor_msgs/Imu`` (rates and accelerations, rotated into the camera frame when the
  caller gives ``R_cam_imu``, dropped otherwise: a bag alone does not say how they relate);
* speed: ``nav_msgs/Odometry`` (``twist.twist.linear``) or ``geometry_msgs/TwistStamped``
  (``twist.linear``); the speed is the norm of the linear velocity, in m/s.

Message times are the header stamps (``use_header_stamp=False``: the bag's receive times). An
image is covered when a speed sample lies within ``tolerance_s`` of it (and IMU samples too,
where an IMU topic is used); otherwise it is an error naming the bag, topic and frame, or it is
skipped with ``on_error="skip"``.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from covio.data._common import SkipLog, check_on_error, sort_problems
from covio.data.bayer import demosaic_bilinear
from covio.data.frame import DataError, Frame, Imu, Sequence, validate_intrinsics
from covio.data.imu import ImuStream, split_imu_by_frames
from covio.data.undistort import Distortion, Undistorter

__all__ = ["BAG_SUFFIXES", "BagSequence", "TopicSummary", "decode_image", "is_bag", "list_topics"]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
IMU_TYPE = "sensor_msgs/msg/Imu"
SPEED_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/TwistStamped")


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` is a ROS 1 bag file, a ROS 2 storage file or a ROS 2 bag folder."""
    path = Path(path)
    if path.is_file():
        return path.suffix in BAG_SUFFIXES
    return (path / "metadata.yaml").is_file()


def _open_reader(path: Path) -> Any:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not path.exists():
        raise DataError("bag not found", source=str(path))
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for unreadable bags
        raise DataError(
            f"cannot open bag ({type(exc).__name__}: {exc})", source=str(path)
        ) from None
    return reader


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: message type, count, rate (Hz) and time span (bag time, seconds)."""

    topic: str
    msgtype: str
    count: int
    start_s: float
    end_s: float

    @property
    def rate_hz(self) -> float:
        span = self.end_s - self.start_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def list_topics(path: str | Path) -> list[TopicSummary]:
    """Every topic of a bag with its type, message count, rate and time span."""
    path = Path(path)
    reader = _open_reader(path)
    try:
        spans: dict[str, list[int]] = {}
        for connection, timestamp, _ in reader.messages():
            span = spans.setdefault(connection.topic, [timestamp, timestamp, 0])
            span[0] = min(span[0], timestamp)
            span[1] = max(span[1], timestamp)
            span[2] += 1
        types = {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()
    return [
        TopicSummary(topic, types[topic], span[2], span[0] * 1e-9, span[1] * 1e-9)
        for topic, span in sorted(spans.items())
    ] + [TopicSummary(t, m, 0, 0.0, 0.0) for t, m in sorted(types.items()) if t not in spans]


def _stamp_ns(msg: Any, bag_time_ns: int, use_header: bool) -> int:
    header = getattr(msg, "header", None)
    if use_header and header is not None:
        stamp = header.stamp
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if ns > 0:
            return ns
    return int(bag_time_ns)


def decode_image(msg: Any, msgtype: str, bayer_pattern: str | None = None) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB from an ``Image`` or ``CompressedImage`` message."""
    if msgtype.endswith("CompressedImage"):
        try:
            with Image.open(io.BytesIO(bytes(msg.data))) as img:
                return np.asarray(img.convert("RGB"))
        except OSError as exc:
            raise DataError(f"undecodable compressed image ({exc})", field="image") from None
    encoding = str(msg.encoding).lower()
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < height * step:
        raise DataError(f"{data.size} bytes for {height} rows of {step}", field="image")
    rows = data[: height * step].reshape(height, step)
    channels = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1}
    if encoding in channels:
        c = channels[encoding]
        pixels = rows[:, : width * c].reshape(height, width, c)
        if encoding.startswith("bgr"):
            pixels = pixels[..., [2, 1, 0]]
        if c == 1:
            return np.repeat(pixels, 3, axis=2)
        return np.ascontiguousarray(pixels[..., :3])
    if encoding in ("mono16", "16uc1"):
        dtype = ">u2" if msg.is_bigendian else "<u2"
        values = rows[:, : width * 2].copy().view(dtype).reshape(height, width)
        return np.repeat((values >> 8).astype(np.uint8)[..., None], 3, axis=2)
    if encoding.startswith("bayer_") and encoding.endswith("8"):
        pattern = bayer_pattern or encoding[len("bayer_") : -1]
        return demosaic_bilinear(np.ascontiguousarray(rows[:, :width]), pattern)
    raise DataError(f"unsupported image encoding {msg.encoding!r}", field="image")


def _pick_topic(
    topics: dict[str, str], wanted: str | None, types: tuple[str, ...], role: str, path: Path
) -> str | None:
    if wanted is not None:
        if wanted not in topics:
            raise DataError(f"no topic {wanted!r} (topics: {sorted(topics)})", source=str(path))
        if topics[wanted] not in types:
            raise DataError(
                f"topic {wanted!r} has type {topics[wanted]}, expected one of {types}",
                source=str(path),
                field=role,
            )
        return wanted
    matches = sorted(t for t, m in topics.items() if m in types)
    if len(matches) > 1:
        raise DataError(
            f"several {role} topics {matches}: choose one (covio data info lists them)",
            source=str(path),
            field=role,
        )
    return matches[0] if matches else None


class BagSequence(Sequence):
    """Frames from one image topic of a ROS 1/2 bag, loaded lazily.

    Args:
        path: ``.bag`` file, ``.db3`` / ``.mcap`` file or ROS 2 bag folder.
        image_topic, camera_info_topic, imu_topic, speed_topic: topics; each defaults to the only
            topic of its type (an error when there are several).
        intrinsics: ``(3, 3)`` pinhole matrix, overriding / replacing ``CameraInfo``.
        R_cam_imu: ``(3, 3)`` rotation from the IMU frame to the camera frame; without it the
            IMU's rates and accelerations are not attached to the frames.
        tolerance_s: largest time between an image and its nearest speed (and IMU) sample.
        undistort: undistort where ``CameraInfo`` carries distortion.
        use_header_stamp: time messages by their header stamps (else by bag time).
        bayer_pattern: override the pattern of ``bayer_*`` images.
        domain: domain label (default ``"bag"``).
        on_error: ``"raise"`` or ``"skip"`` (drop and count uncovered or duplicate frames).
    """

    def __init__(
        self,
        path: str | Path,
        image_topic: str | None = None,
        *,
        camera_info_topic: str | None = None,
        imu_topic: str | None = None,
        speed_topic: str | None = None,
        intrinsics: np.ndarray | None = None,
        R_cam_imu: np.ndarray | None = None,
        tolerance_s: float = 0.05,
        undistort: bool = True,
        use_header_stamp: bool = True,
        bayer_pattern: str | None = None,
        domain: str = "bag",
        on_error: str = "raise",
    ) -> None:
        self.on_error = check_on_error(on_error)
        self.skipped = SkipLog()
        self.path = Path(path)
        self.tolerance_s = float(tolerance_s)
        self.bayer_pattern = bayer_pattern
        self.use_header_stamp = use_header_stamp
        self._reader = _open_reader(self.path)
        try:
            self._scan(
                image_topic,
                camera_info_topic,
                imu_topic,
                speed_topic,
                intrinsics,
                R_cam_imu,
                undistort,
            )
        except BaseException:
            self.close()
            raise
        self.skipped.warn_if_any(str(self.path))
        super().__init__(f"{self.path.stem}{self.image_topic}", domain)

    def _scan(
        self,
        image_topic: str | None,
        camera_info_topic: str | None,
        imu_topic: str | None,
        speed_topic: str | None,
        intrinsics: np.ndarray | None,
        R_cam_imu: np.ndarray | None,
        undistort: bool,
    ) -> None:
        reader, path = self._reader, self.path
        topics = {c.topic: c.msgtype for c in reader.connections}
        chosen_image = _pick_topic(topics, image_topic, IMAGE_TYPES, "image", path)
        if chosen_image is None:
            raise DataError(
                f"no image topic (topics: {sorted(topics)})", source=str(path), field="image"
            )
        self.image_topic = chosen_image
        self.image_type = topics[chosen_image]
        info_topic = _pick_topic(
            topics, camera_info_topic, (CAMERA_INFO_TYPE,), "camera_info", path
        )
        self.imu_topic = _pick_topic(topics, imu_topic, (IMU_TYPE,), "imu", path)
        self.speed_topic = _pick_topic(topics, speed_topic, SPEED_TYPES, "speed", path)
        if self.speed_topic is None:
            raise DataError(
                "no speed topic (nav_msgs/Odometry or geometry_msgs/TwistStamped): covio needs the "
                f"speed for gating (topics: {sorted(topics)})",
                source=str(path),
                field="speed",
            )
        self._image_connections = [c for c in reader.connections if c.topic == chosen_image]
        wanted = {t for t in (info_topic, self.imu_topic, self.speed_topic) if t}
        others = [c for c in reader.connections if c.topic in wanted]
        info_msg = None
        imu_t, gyro, accel, speed_t, speeds = [], [], [], [], []
        for connection, bag_ns, raw in reader.messages(connections=others):
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == info_topic:
                info_msg = info_msg or msg
            elif connection.topic == self.imu_topic:
                imu_t.append(_stamp_ns(msg, bag_ns, self.use_header_stamp))
                w, a = msg.angular_velocity, msg.linear_acceleration
                gyro.append((w.x, w.y, w.z))
                accel.append((a.x, a.y, a.z))
            else:
                speed_t.append(_stamp_ns(msg, bag_ns, self.use_header_stamp))
                twist = msg.twist.twist if connection.msgtype.startswith("nav_msgs") else msg.twist
                v = twist.linear
                speeds.append(float(np.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)))
        # Intrinsics.
        self.distortion: Distortion | None = None
        self.image_hw: tuple[int, int] | None = None
        if intrinsics is not None:
            self.intrinsics = validate_intrinsics(intrinsics)
        elif info_msg is not None:
            K = np.asarray(getattr(info_msg, "k", getattr(info_msg, "K", None)), dtype=np.float64)
            D = np.asarray(getattr(info_msg, "d", getattr(info_msg, "D", ())), dtype=np.float64)
            self.image_hw = (int(info_msg.height), int(info_msg.width))
            try:
                self.intrinsics = validate_intrinsics(
                    K.reshape(3, 3), self.image_hw, name="CameraInfo.K"
                )
                if D.size and np.any(D != 0):
                    model = str(info_msg.distortion_model)
                    coeffs = tuple(D[:5]) if model in ("plumb_bob", "radtan") else tuple(D[:4])
                    self.distortion = Distortion(model, coeffs)
            except DataError as exc:
                raise exc.with_context(source=f"{path} {info_topic}") from None
        else:
            raise DataError(
                "no CameraInfo topic: pass intrinsics (3x3) or record sensor_msgs/CameraInfo",
                source=str(path),
                field="intrinsics",
            )
        # Image times (header stamps need the messages deserialised once).
        stamps, bag_times = [], []
        for connection, bag_ns, raw in reader.messages(connections=self._image_connections):
            if self.use_header_stamp:
                msg = reader.deserialize(raw, connection.msgtype)
                stamps.append(_stamp_ns(msg, bag_ns, True))
            else:
                stamps.append(int(bag_ns))
            bag_times.append(int(bag_ns))
        if not stamps:
            raise DataError("image topic has no messages", source=f"{path} {chosen_image}")
        order = np.argsort(np.array(stamps), kind="stable")
        stamps_arr = np.array(stamps, dtype=np.int64)[order]
        bag_arr = np.array(bag_times, dtype=np.int64)[order]
        keep = np.ones(len(stamps_arr), dtype=bool)
        for frame, message in sort_problems(stamps_arr):
            error = DataError(
                message, source=f"{path} {chosen_image}", frame=frame, field="timestamp"
            )
            self.skipped.handle(error, "duplicate timestamp", self.on_error)
            keep[frame] = False
        times = stamps_arr * 1e-9
        # Speed (and IMU) streams, sorted, duplicates dropped.
        s_t, s_v = _sorted_unique(
            np.array(speed_t, dtype=np.int64), np.array(speeds).reshape(-1, 1)
        )
        if s_t.size == 0:
            raise DataError("speed topic has no messages", source=f"{path} {self.speed_topic}")
        self._check_matches(times, s_t * 1e-9, keep, self.speed_topic)
        if self.imu_topic is not None and imu_t:
            i_t, i_v = _sorted_unique(np.array(imu_t, dtype=np.int64), np.hstack([gyro, accel]))
            self._check_matches(times, i_t * 1e-9, keep, self.imu_topic)
            t_s = i_t * 1e-9
            speed_at_imu = np.interp(t_s, s_t * 1e-9, s_v[:, 0])
            if R_cam_imu is not None:
                R = np.asarray(R_cam_imu, dtype=np.float64).reshape(3, 3)
                stream = ImuStream(t_s, speed_at_imu, i_v[:, :3] @ R.T, i_v[:, 3:] @ R.T)
            else:
                stream = ImuStream(t_s, speed_at_imu)
            self.imu_source = f"{self.imu_topic} + speed {self.speed_topic}"
        else:
            stream = ImuStream(s_t * 1e-9, s_v[:, 0])
            self.imu_source = f"speed {self.speed_topic}"
        self.imu_stream = stream
        self.frame_numbers = np.flatnonzero(keep)
        self._times = times[keep]
        self._bag_ns = bag_arr[keep]
        self._stamps_ns = stamps_arr[keep]
        if not self._times.size:
            raise DataError("no usable frames", source=f"{path} {chosen_image}")
        self._imu: list[Imu] = split_imu_by_frames(stream, self._times)
        self._undistort = undistort
        self.undistorter: Undistorter | None = None
        self._iterator: Iterator[tuple[Any, int, bytes]] | None = None
        self._next_index = -1

    def _check_matches(
        self, times: np.ndarray, samples: np.ndarray, keep: np.ndarray, topic: str
    ) -> None:
        nearest = np.searchsorted(samples, times)
        for frame, t in enumerate(times):
            if not keep[frame]:
                continue
            j = int(nearest[frame])
            candidates = [samples[k] for k in (j - 1, j) if 0 <= k < samples.size]
            gap = min(abs(c - t) for c in candidates)
            if gap > self.tolerance_s:
                error = DataError(
                    f"no IMU coverage: nearest {topic} message is {gap:.3f} s away "
                    f"(tolerance {self.tolerance_s} s)",
                    source=f"{self.path} {self.image_topic}",
                    frame=frame,
                    field="imu",
                )
                self.skipped.handle(error, "no IMU coverage", self.on_error)
                keep[frame] = False

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    def close(self) -> None:
        """Close the bag (frames can no longer be loaded)."""
        reader = getattr(self, "_reader", None)
        if reader is not None:
            reader.close()
            self._reader = None

    def __del__(self) -> None:
        self.close()

    def _message(self, index: int) -> tuple[Any, str]:
        if self._reader is None:
            raise DataError("bag is closed", source=str(self.path))
        bag_ns, stamp = int(self._bag_ns[index]), int(self._stamps_ns[index])
        # Sequential reads continue one message stream; random access seeks by bag time.
        if self._iterator is None or index != self._next_index:
            self._iterator = self._reader.messages(
                connections=self._image_connections, start=bag_ns
            )
        for connection, t, raw in self._iterator:
            if t > bag_ns:
                break
            if t == bag_ns:
                msg = self._reader.deserialize(raw, connection.msgtype)
                if _stamp_ns(msg, t, self.use_header_stamp) == stamp:
                    self._next_index = index + 1
                    return msg, connection.msgtype
        # Not found on the stream (several images at one bag time, out of order): search.
        for connection, t, raw in self._reader.messages(
            connections=self._image_connections, start=bag_ns, stop=bag_ns + 1
        ):
            msg = self._reader.deserialize(raw, connection.msgtype)
            if _stamp_ns(msg, t, self.use_header_stamp) == stamp:
                self._iterator = None
                return msg, connection.msgtype
        raise DataError("image message not found again", source=f"{self.path} {self.image_topic}")

    def _load(self, index: int) -> Frame:
        msg, msgtype = self._message(index)
        try:
            image = decode_image(msg, msgtype, self.bayer_pattern)
        except DataError as exc:
            raise exc.with_context(source=f"{self.path} {self.image_topic}") from None
        mask = None
        if self._undistort and self.distortion is not None:
            if self.undistorter is None:
                self.undistorter = Undistorter.from_distortion(
                    self.intrinsics, self.distortion, (image.shape[0], image.shape[1])
                )
            image = self.undistorter(image)
            mask = self.undistorter.valid
        return Frame(
            image=image,
            timestamp_s=float(self._times[index]),
            intrinsics=self.intrinsics,
            imu=self._imu[index],
            mask=mask,
        )


def _sorted_unique(stamps_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if stamps_ns.size == 0:
        return stamps_ns, values
    order = np.argsort(stamps_ns, kind="stable")
    stamps_ns, values = stamps_ns[order], np.asarray(values, dtype=np.float64)[order]
    keep = np.concatenate([[True], np.diff(stamps_ns) > 0])
    return stamps_ns[keep], values[keep]
