"""ROS 1 / ROS 2 bags written with rosbags' own writers in the test, read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from covio.data import DataError
from covio.data.bag import BagSequence, decode_image, list_topics
from covio.data.gating import imu_distance_m

rosbags = pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

K = np.array([[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]])
H, W = 48, 64
T0_NS = 1_700_000_000_000_000_000
FRAME_NS = 100_000_000  # 10 Hz
SPEED = 2.5  # m/s


def _image_array(k: int) -> np.ndarray:
    rng = np.random.default_rng(k)
    return rng.integers(0, 256, (H, W, 3), dtype=np.uint8)


def _write_bag(
    path: Path,
    version: int,
    *,
    compressed: bool = False,
    n: int = 6,
    speed_gap_after: int | None = None,
) -> None:
    ts = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Vector3 = T["geometry_msgs/msg/Vector3"]

    def header(ns: int, frame: str) -> object:
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if version == 1:
            return Header(seq=0, stamp=stamp, frame_id=frame)
        return Header(stamp=stamp, frame_id=frame)

    ser = ts.serialize_ros1 if version == 1 else ts.serialize_cdr
    if version == 1:
        writer = Writer1(path)
    else:
        writer = Writer2(
            path,
            version=9,
            storage_plugin=StoragePlugin.MCAP
            if path.suffix == "" and "mcap" in path.name
            else StoragePlugin.SQLITE3,
        )
    with writer:
        image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        c_img = writer.add_connection("/cam/image", image_type, typestore=ts)
        c_info = writer.add_connection(
            "/cam/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts
        )
        c_imu = writer.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        c_odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        Info = T["sensor_msgs/msg/CameraInfo"]
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        kw = dict(
            header=header(T0_NS, "cam"),
            height=H,
            width=W,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        if version == 1:
            info = Info(
                D=np.zeros(5), K=K.reshape(-1), R=np.eye(3).reshape(-1), P=np.zeros(12), **kw
            )
        else:
            info = Info(
                d=np.zeros(5), k=K.reshape(-1), r=np.eye(3).reshape(-1), p=np.zeros(12), **kw
            )
        writer.write(c_info, T0_NS, ser(info, "sensor_msgs/msg/CameraInfo"))
        Imu, Quat = T["sensor_msgs/msg/Imu"], T["geometry_msgs/msg/Quaternion"]
        Odom = T["nav_msgs/msg/Odometry"]
        Pose, PoseC = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseWithCovariance"]
        Twist, TwistC = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/TwistWithCovariance"]
        Point = T["geometry_msgs/msg/Point"]
        end = T0_NS + (n - 1) * FRAME_NS
        for ns in range(T0_NS - 20_000_000, end + 30_000_000, 10_000_000):  # 100 Hz
            if (
                speed_gap_after is not None
                and T0_NS + speed_gap_after * FRAME_NS + 20_000_000 < ns < end
            ):
                continue
            imu = Imu(
                header=header(ns, "imu"),
                orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=np.zeros(9),
                angular_velocity=Vector3(x=0.0, y=0.0, z=0.1),
                angular_velocity_covariance=np.zeros(9),
                linear_acceleration=Vector3(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=np.zeros(9),
            )
            writer.write(c_imu, ns, ser(imu, "sensor_msgs/msg/Imu"))
            odom = Odom(
                header=header(ns, "odom"),
                child_frame_id="base",
                pose=PoseC(
                    pose=Pose(
                        position=Point(x=0.0, y=0.0, z=0.0),
                        orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                    covariance=np.zeros(36),
                ),
                twist=TwistC(
                    twist=Twist(
                        linear=Vector3(x=SPEED * 0.6, y=SPEED * 0.8, z=0.0),
                        angular=Vector3(x=0.0, y=0.0, z=0.1),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            writer.write(c_odom, ns, ser(odom, "nav_msgs/msg/Odometry"))
        for k in range(n):
            ns = T0_NS + k * FRAME_NS
            pixels = _image_array(k)
            if compressed:
                import io

                from PIL import Image as PILImage

                buf = io.BytesIO()
                PILImage.fromarray(pixels).save(buf, format="PNG")
                msg = T["sensor_msgs/msg/CompressedImage"](
                    header=header(ns, "cam"),
                    format="png",
                    data=np.frombuffer(buf.getvalue(), dtype=np.uint8),
                )
            else:
                bgr = np.ascontiguousarray(pixels[..., ::-1])
                msg = T["sensor_msgs/msg/Image"](
                    header=header(ns, "cam"),
                    height=H,
                    width=W,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=W * 3,
                    data=bgr.reshape(-1),
                )
            # Bag (receive) time lags the header stamp by 5 ms.
            writer.write(c_img, ns + 5_000_000, ser(msg, image_type))


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite", "ros2-mcap"])
def test_bag_round_trip(tmp_path: Path, kind: str) -> None:
    if kind == "ros1":
        path = tmp_path / "rec.bag"
        _write_bag(path, 1)
    else:
        path = tmp_path / ("rec_mcap" if kind.endswith("mcap") else "rec_db3")
        _write_bag(path, 2)
    seq = BagSequence(path)
    assert len(seq) == 6
    assert seq.image_topic == "/cam/image"
    np.testing.assert_allclose(
        seq.timestamps_s - seq.timestamps_s[0], np.arange(6) * 0.1, atol=1e-6
    )
    assert seq.timestamps_s[0] == pytest.approx(T0_NS * 1e-9)
    frames = list(seq)
    for k, frame in enumerate(frames):
        np.testing.assert_array_equal(frame.image, _image_array(k))  # bgr8 -> RGB
        np.testing.assert_allclose(frame.intrinsics, K)
        np.testing.assert_allclose(frame.imu.speed_mps, SPEED)
        assert frame.imu.angular_velocity_radps is None  # no R_cam_imu given
    # Random access after the sequential pass.
    np.testing.assert_array_equal(seq[3].image, _image_array(3))
    assert imu_distance_m(frames[1], frames[2]) == pytest.approx(SPEED * 0.1, rel=1e-6)
    seq.close()


def test_bag_compressed_and_rotation(tmp_path: Path) -> None:
    path = tmp_path / "rec.bag"
    _write_bag(path, 1, compressed=True)
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # IMU z up -> camera -y
    seq = BagSequence(path, R_cam_imu=R)
    frame = seq[2]
    np.testing.assert_array_equal(frame.image, _image_array(2))
    np.testing.assert_allclose(frame.imu.linear_acceleration_mps2[0], [0.0, -9.81, 0.0], atol=1e-9)
    assert len(frame.imu) == 10  # 100 Hz IMU, 10 Hz camera


def test_bag_topics_listing(tmp_path: Path) -> None:
    path = tmp_path / "rec.bag"
    _write_bag(path, 1)
    topics = {t.topic: t for t in list_topics(path)}
    assert topics["/imu"].msgtype == "sensor_msgs/msg/Imu"
    assert topics["/imu"].rate_hz == pytest.approx(100.0, rel=1e-6)
    assert topics["/cam/image"].count == 6


def test_bag_errors(tmp_path: Path) -> None:
    path = tmp_path / "gap.bag"
    _write_bag(path, 1, n=8, speed_gap_after=2)
    with pytest.raises(DataError, match="no IMU coverage") as info:
        BagSequence(path, tolerance_s=0.03)
    assert info.value.frame == 3 and "gap.bag" in str(info.value)
    with pytest.warns(UserWarning, match="skipped"):
        seq = BagSequence(path, tolerance_s=0.03, on_error="skip")
    assert len(seq) == 4 and seq.skipped.counts["no IMU coverage"] == 4
    with pytest.raises(DataError, match="no topic"):
        BagSequence(path, image_topic="/nope")
    with pytest.raises(DataError, match="bag not found"):
        BagSequence(tmp_path / "missing.bag")


def test_decode_mono16_and_bayer() -> None:
    class Msg:
        encoding = "mono16"
        height, width, step, is_bigendian = 2, 3, 6, 0
        data = np.array([0, 1, 0, 2, 0, 255] * 2, dtype=np.uint8)

    image = decode_image(Msg(), "sensor_msgs/msg/Image")
    assert image.shape == (2, 3, 3) and image[0, 2, 0] == 255

    class Bayer:
        encoding = "bayer_rggb8"
        height, width, step, is_bigendian = 4, 4, 4, 0
        data = np.array([[200, 100, 200, 100], [100, 50, 100, 50]] * 2, dtype=np.uint8).reshape(-1)

    rgb = decode_image(Bayer(), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(rgb[..., 0], 200)
    np.testing.assert_array_equal(rgb[..., 1], 100)
    np.testing.assert_array_equal(rgb[..., 2], 50)
