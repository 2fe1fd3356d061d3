"""``covio ros2 play SOURCE``: any covio source as the topics the node reads, at its own rate.

For every frame, in order: its speed samples (``geometry_msgs/TwistStamped`` on
``twist_topic``, frame ``base_frame``: ``linear.x`` the IMU speed, ``angular`` the gyro turned
into body axes where the source has one; where it has one, each sample also as
``sensor_msgs/Imu`` on ``imu_topic``, frame ``base_frame``: ``angular_velocity`` and, where the
source has it, ``linear_acceleration`` in body axes, no orientation), then
``sensor_msgs/CameraInfo`` and the image
(``sensor_msgs/Image`` ``rgb8`` / ``bgr8`` / ``mono8``, or ``CompressedImage`` PNG / JPEG on
``image_topic/compressed``), all stamped with the source's timestamps (``stamp="now"``: shifted
so that each frame is stamped with the wall time at which it is sent; its speed samples by the
same shift). Frame ``i`` is sent at ``start + (t_i − t_0)`` or, with ``rate_hz``, ``start +
i / rate_hz`` (:func:`covio.realtime.playback.play`'s schedule). Sending starts once the image
topic has a subscriber (or after ``wait_s``).
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from covio.data.frame import Frame
from covio.export.ros2bag import R_BODY_OPTICAL
from covio.ros2.convert import encode_image, stamp_ns

__all__ = ["PlaySettings", "PlaySummary", "open_play_sequence", "publish_frames", "run_play"]


@dataclass(frozen=True)
class PlaySettings:
    """How ``covio ros2 play`` publishes (see the module docstring).

    Attributes:
        rate_hz: frames per second (``None``: the recorded timestamps).
        stamp: ``"recorded"`` or ``"now"``.
        encoding: ``rgb8``, ``bgr8`` or ``mono8`` (raw images).
        compressed: ``""`` (raw ``Image``), ``"png"`` or ``"jpeg"`` (``CompressedImage``).
        wait_s: how long to wait for a subscriber of the image topic before sending anyway.
        linger_s: how long to stay after the last frame (so that reliable messages arrive).
        frames: send at most this many frames (``None``: all).
        imu_topic: where the gyro goes as ``sensor_msgs/Imu`` (``""``: not sent).
    """

    image_topic: str = "/camera/image_raw"
    camera_info_topic: str = "/camera/camera_info"
    twist_topic: str = "/vehicle/twist"
    camera_frame: str = "camera_optical"
    base_frame: str = "base_link"
    rate_hz: float | None = None
    stamp: str = "recorded"
    encoding: str = "rgb8"
    compressed: str = ""
    wait_s: float = 30.0
    linger_s: float = 1.0
    frames: int | None = None
    imu_topic: str = "/imu/data"

    def __post_init__(self) -> None:
        if self.stamp not in ("recorded", "now"):
            raise ValueError(f"stamp: recorded or now, got {self.stamp!r}")
        if self.compressed not in ("", "png", "jpeg"):
            raise ValueError(f"compressed: png or jpeg, got {self.compressed!r}")
        if self.encoding not in ("rgb8", "bgr8", "mono8"):
            raise ValueError(f"encoding: rgb8, bgr8 or mono8, got {self.encoding!r}")
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")


@dataclass
class PlaySummary:
    """What was sent: frames, speed samples, and the image stamps (s) in order."""

    frames: int = 0
    speeds: int = 0
    image_stamps_s: list[float] | None = None
    late_frames: int = 0


def open_play_sequence(
    spec: str,
    height: int | None = None,
    width: int | None = None,
    format: str | None = None,
    options: dict[str, Any] | None = None,
) -> Any:
    """The one sequence ``spec`` names: ``synth:…`` (at ``height × width``, default 96 × 320,
    the shipped model's) or a path (:func:`covio.data.open_source`; resized only where
    ``height`` and ``width`` are given). :class:`ValueError` where it holds several."""
    from covio.data.sources import open_source
    from covio.specs import open_sequences

    if spec.startswith("synth:"):
        sequences = open_sequences(spec, height or 96, width or 320)
        found = [sequence for _, sequence in sequences]
    else:
        opened = open_source(spec, format, height=height, width=width, **dict(options or {}))
        found = opened if isinstance(opened, list) else [opened]
    if len(found) != 1:
        names = ", ".join(s.name for s in found)
        raise ValueError(f"{spec}: holds {len(found)} sequences ({names}); pick one (--sequence)")
    return found[0]


class _Messages:
    def __init__(self, node: Any, settings: PlaySettings) -> None:
        from geometry_msgs.msg import TwistStamped
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu

        self.s = settings
        self.Imu = Imu
        self.imu = (
            node.create_publisher(Imu, settings.imu_topic, QoSProfile(depth=1000))
            if settings.imu_topic
            else None
        )
        self.TwistStamped, self.CameraInfo = TwistStamped, CameraInfo
        self.Image, self.CompressedImage = Image, CompressedImage
        qos = QoSProfile(depth=100)
        self.twist = node.create_publisher(TwistStamped, settings.twist_topic, qos)
        self.info = node.create_publisher(CameraInfo, settings.camera_info_topic, qos)
        if settings.compressed:
            self.image = node.create_publisher(
                CompressedImage, f"{settings.image_topic}/compressed", qos
            )
        else:
            self.image = node.create_publisher(Image, settings.image_topic, qos)

    def stamp(self, msg: Any, time_s: float) -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_ns(time_s)

    def send_camera_info(self, frame: Frame, time_s: float) -> None:
        info = self.CameraInfo()
        self.stamp(info, time_s)
        info.header.frame_id = self.s.camera_frame
        info.height, info.width = frame.height, frame.width
        info.distortion_model = "plumb_bob"
        info.d = [0.0] * 5
        K = np.asarray(frame.intrinsics, dtype=np.float64)
        info.k = [float(v) for v in K.reshape(-1)]
        info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        info.p = [float(v) for v in np.hstack([K, np.zeros((3, 1))]).reshape(-1)]
        self.info.publish(info)

    def send_frame(self, frame: Frame, time_s: float) -> None:
        self.send_camera_info(frame, time_s)
        image: Any
        if self.s.compressed:
            from PIL import Image as PILImage

            image = self.CompressedImage()
            buffer = io.BytesIO()
            PILImage.fromarray(frame.image).save(buffer, format=self.s.compressed.upper())
            image.format = self.s.compressed
            image.data = buffer.getvalue()
        else:
            image = encode_image(self.Image(), np.asarray(frame.image), self.s.encoding)
        self.stamp(image, time_s)
        image.header.frame_id = self.s.camera_frame
        self.image.publish(image)

    def send_speed(self, time_s: float, speed_mps: float, gyro: np.ndarray | None) -> None:
        twist = self.TwistStamped()
        self.stamp(twist, time_s)
        twist.header.frame_id = self.s.base_frame
        twist.twist.linear.x = float(speed_mps)
        if gyro is not None:
            w = R_BODY_OPTICAL @ np.asarray(gyro, dtype=np.float64)
            twist.twist.angular.x, twist.twist.angular.y, twist.twist.angular.z = map(float, w)
        self.twist.publish(twist)

    def send_imu(self, time_s: float, gyro: np.ndarray, accel: np.ndarray | None) -> None:
        if self.imu is None:
            return
        msg = self.Imu()
        self.stamp(msg, time_s)
        msg.header.frame_id = self.s.base_frame
        msg.orientation_covariance[0] = -1.0  # no orientation (REP-145)
        w = R_BODY_OPTICAL @ np.asarray(gyro, dtype=np.float64)
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, w)
        if accel is None:
            msg.linear_acceleration_covariance[0] = -1.0
        else:
            a = R_BODY_OPTICAL @ np.asarray(accel, dtype=np.float64)
            acc = msg.linear_acceleration
            acc.x, acc.y, acc.z = map(float, a)
        self.imu.publish(msg)


def publish_frames(node: Any, frames: Any, settings: PlaySettings) -> PlaySummary:
    """Send ``frames`` (a covio sequence or a list of frames) on ``node``'s publishers."""
    import rclpy

    messages = _Messages(node, settings)
    deadline = time.monotonic() + settings.wait_s
    while messages.image.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if messages.image.get_subscription_count() == 0:
        node.get_logger().warning(f"no subscriber of {settings.image_topic}: sending anyway")
    total = len(frames) if settings.frames is None else min(len(frames), settings.frames)
    if total and messages.info.get_subscription_count() > 0:
        # The intrinsics once ahead of the first image (topics are not ordered among each other).
        messages.send_camera_info(frames[0], float(frames[0].timestamp_s))
        time.sleep(0.2)
    summary = PlaySummary(image_stamps_s=[])
    assert summary.image_stamps_s is not None
    last_speed_s = -np.inf
    start = time.perf_counter()
    t0: float | None = None
    for i in range(total):
        frame = frames[i]
        t = float(frame.timestamp_s)
        if t0 is None:
            t0 = t
        due = start + (t - t0 if settings.rate_hz is None else i / settings.rate_hz)
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
        elif now - due > 1e-3:
            summary.late_frames += 1
        shift = time.time() - t if settings.stamp == "now" else 0.0
        imu = frame.imu
        gyro = imu.angular_velocity_radps
        accel = imu.linear_acceleration_mps2
        for k, sample_s in enumerate(imu.timestamps_s):
            if last_speed_s < sample_s <= t:
                if gyro is not None:
                    messages.send_imu(
                        float(sample_s) + shift, gyro[k], None if accel is None else accel[k]
                    )
                messages.send_speed(
                    float(sample_s) + shift,
                    float(imu.speed_mps[k]),
                    None if gyro is None else gyro[k],
                )
                last_speed_s = float(sample_s)
                summary.speeds += 1
        messages.send_frame(frame, t + shift)
        summary.frames += 1
        summary.image_stamps_s.append(t + shift)
    end = time.monotonic() + settings.linger_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    return summary


def run_play(
    frames: Any,
    settings: PlaySettings,
    ros_args: list[str] | None = None,
    *,
    network: bool = False,
    domain_id: int | None = None,
) -> PlaySummary:
    """Start rclpy (DDS on this machine unless ``network``), send ``frames``, shut down."""
    from covio.ros2.dds import configure_dds

    configure_dds(network=network, domain_id=domain_id)
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=["covio", "--ros-args", *ros_args] if ros_args else ["covio"])
    node = rclpy.create_node("covio_play")
    try:
        summary = publish_frames(node, frames, settings)
        node.get_logger().info(
            f"sent {summary.frames} frames and {summary.speeds} speed samples "
            f"({summary.late_frames} late)"
        )
        return summary
    except (KeyboardInterrupt, ExternalShutdownException):
        return PlaySummary()
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
