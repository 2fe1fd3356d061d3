"""A run directory as ROS 2 bags (``covio export ros2bag RUN_DIR OUT``), one bag per sequence.

Each sequence folder ``RUN_DIR/NN_name/`` (see :mod:`covio.evaluation.rundir`) becomes the bag
``OUT/NN_name/`` (a rosbag2 folder: ``metadata.yaml`` and ``NN_name.mcap``, or ``NN_name.db3``
with ``storage="sqlite3"``), written with rosbags, rosbag2 format version 9. The topics have the
same names in every bag, so ``evo_traj bag2 OUT/NN_name /covio/odometry`` and ``ros2 bag play``
work on each as on a recording.

Frames (REP-105 names, REP-103 axes). The trajectory's poses are ``T_world_cam`` in camera
(optical) axes: x right, y down, z forward. They are published unchanged, so the odometry topic
reads back to exactly the poses of ``trajectory_tum.txt``; the ROS body axes (x forward, y left,
z up) enter through ``/tf`` only::

    odom ──(/tf, per frame)──► base_link ──(/tf_static)──► camera_optical
      └──(/tf_static)──► odom_optical

* ``odom_optical``: the trajectory's world frame (its origin and camera axes);
* ``odom``: the same origin in body axes (``T_odom_odom_optical`` = the optical rotation);
* ``camera_optical``: the camera, per frame; ``base_link``: the body at the camera's position,
  in body axes (``T_base_link_camera_optical`` = the same rotation). Hence
  ``T_odom_base_link = R · T_world_cam · Rᵀ`` on ``/tf``, and the tree is consistent with the
  odometry topic: ``T_odom_optical_camera_optical = T_world_cam``.

Topics:

* ``/covio/odometry`` (``nav_msgs/msg/Odometry``): ``header.frame_id = odom_optical``,
  ``child_frame_id = camera_optical``, the pose ``T_world_cam`` of ``trajectory_tum.txt``. Its
  pose and twist covariances are unset (all zero: covio estimates none) and its twist is zero.
* ``/tf`` (``tf2_msgs/msg/TFMessage``): ``odom → base_link`` per frame.
* ``/tf_static`` (``tf2_msgs/msg/TFMessage``): the two static transforms, once, at the first
  stamp.
* ``/covio/ground_truth`` (``geometry_msgs/msg/PoseStamped``, frame ``odom_optical``): the
  poses of ``gt_tum.txt``, where the folder has one.
* ``/covio/depth`` (``sensor_msgs/msg/Image``, ``32FC1``, metres, frame ``camera_optical``):
  where the folder has ``depth/`` with one ``.npy`` per frame (``(H, W)`` float, metres), named
  by the frame's 0-based row in ``trajectory_tum.txt`` (``000000.npy``, ...). covio's runs keep
  no depth today, so this topic appears only for folders that someone filled.

Stamps: each message's header stamp and bag time is its TUM timestamp rounded to nanoseconds.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from covio.errors import CovioError
from covio.evaluation.formats import matrix_to_quaternion, read_tum
from covio.evaluation.rundir import find_run_sequences, ground_truth_file

__all__ = [
    "BASE_FRAME",
    "CAMERA_FRAME",
    "DEPTH_TOPIC",
    "GROUND_TRUTH_TOPIC",
    "ODOMETRY_TOPIC",
    "ODOM_FRAME",
    "ODOM_OPTICAL_FRAME",
    "R_BODY_OPTICAL",
    "STORAGES",
    "BagSummary",
    "ExportError",
    "export_ros2bag",
    "read_odometry",
    "write_sequence_bag",
]

ODOMETRY_TOPIC = "/covio/odometry"
GROUND_TRUTH_TOPIC = "/covio/ground_truth"
DEPTH_TOPIC = "/covio/depth"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"

ODOM_FRAME = "odom"
ODOM_OPTICAL_FRAME = "odom_optical"
BASE_FRAME = "base_link"
CAMERA_FRAME = "camera_optical"

Storage = Literal["mcap", "sqlite3"]
STORAGES: tuple[Storage, ...] = ("mcap", "sqlite3")
BAG_VERSION: Literal[9] = 9

# Columns: the optical axes (x right, y down, z forward) in body axes (x forward, y left, z up).
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class ExportError(CovioError, ValueError):
    """Input that cannot be exported (the message names the file or folder)."""


@dataclass(frozen=True)
class BagSummary:
    """One written bag: its folder and the number of messages per topic."""

    sequence: str
    path: Path
    counts: dict[str, int] = field(default_factory=dict)


def _stamp_ns(time_s: float, source: Path) -> int:
    if time_s < 0:
        raise ExportError(f"{source}: negative timestamp {time_s} (ROS time starts at 0)")
    return round(time_s * 1e9)


def _depth_files(folder: Path, frames: int) -> list[Path | None]:
    """Per frame row its depth file, ``None`` where absent; ``[]`` without ``depth/``."""
    directory = folder / "depth"
    if not directory.is_dir():
        return []
    files: list[Path | None] = [None] * frames
    for path in sorted(directory.glob("*.npy")):
        try:
            row = int(path.stem)
        except ValueError:
            raise ExportError(f"{path}: expected a frame row as name (000000.npy)") from None
        if not 0 <= row < frames:
            raise ExportError(f"{path}: frame row {row} outside 0..{frames - 1}")
        files[row] = path
    return files


def _read_depth(path: Path) -> np.ndarray:
    try:
        depth = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ExportError(f"{path}: unreadable depth ({exc})") from None
    depth = np.squeeze(depth)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ExportError(
            f"{path}: expected an (H, W) float array, got {depth.dtype} {depth.shape}"
        )
    return np.ascontiguousarray(depth, dtype="<f4")


class _Messages:
    """Builds the rosbags message objects of one typestore."""

    def __init__(self, typestore: Any) -> None:
        self.store = typestore
        t = typestore.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self.PoseWithCovariance = t["geometry_msgs/msg/PoseWithCovariance"]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.TwistWithCovariance = t["geometry_msgs/msg/TwistWithCovariance"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.Odometry = t["nav_msgs/msg/Odometry"]
        self.TFMessage = t["tf2_msgs/msg/TFMessage"]
        self.Image = t["sensor_msgs/msg/Image"]

    def header(self, stamp_ns: int, frame: str) -> Any:
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        return self.Header(stamp=self.Time(sec=sec, nanosec=nanosec), frame_id=frame)

    def pose(self, T: np.ndarray) -> Any:
        x, y, z = (float(v) for v in T[:3, 3])
        qx, qy, qz, qw = (float(v) for v in matrix_to_quaternion(T[:3, :3]))
        return self.Pose(
            position=self.Point(x=x, y=y, z=z),
            orientation=self.Quaternion(x=qx, y=qy, z=qz, w=qw),
        )

    def transform(self, stamp_ns: int, parent: str, child: str, T: np.ndarray) -> Any:
        x, y, z = (float(v) for v in T[:3, 3])
        qx, qy, qz, qw = (float(v) for v in matrix_to_quaternion(T[:3, :3]))
        return self.TransformStamped(
            header=self.header(stamp_ns, parent),
            child_frame_id=child,
            transform=self.Transform(
                translation=self.Vector3(x=x, y=y, z=z),
                rotation=self.Quaternion(x=qx, y=qy, z=qz, w=qw),
            ),
        )

    def odometry(self, stamp_ns: int, T_world_cam: np.ndarray) -> Any:
        zero = self.Vector3(x=0.0, y=0.0, z=0.0)
        return self.Odometry(
            header=self.header(stamp_ns, ODOM_OPTICAL_FRAME),
            child_frame_id=CAMERA_FRAME,
            pose=self.PoseWithCovariance(
                pose=self.pose(T_world_cam), covariance=np.zeros(36, dtype=np.float64)
            ),
            twist=self.TwistWithCovariance(
                twist=self.Twist(linear=zero, angular=zero),
                covariance=np.zeros(36, dtype=np.float64),
            ),
        )

    def depth_image(self, stamp_ns: int, depth_m: np.ndarray) -> Any:
        height, width = depth_m.shape
        return self.Image(
            header=self.header(stamp_ns, CAMERA_FRAME),
            height=height,
            width=width,
            encoding="32FC1",
            is_bigendian=0,
            step=4 * width,
            data=np.frombuffer(depth_m.tobytes(), dtype=np.uint8),
        )

    def serialize(self, message: Any) -> bytes:
        return bytes(self.store.serialize_cdr(message, message.__msgtype__))


def _homogeneous(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def write_sequence_bag(
    folder: str | Path, bag: str | Path, storage: Storage = "mcap"
) -> BagSummary:
    """Write the sequence folder ``folder`` (``trajectory_tum.txt``, optional ``gt_tum.txt``
    and ``depth/``) as the ROS 2 bag ``bag`` (a new folder; see the module docstring)."""
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import StoragePlugin
    from rosbags.typesys import Stores, get_typestore

    folder, bag = Path(folder), Path(bag)
    if storage not in STORAGES:
        raise ExportError(f"storage must be one of {STORAGES}, got {storage!r}")
    estimate_path = folder / "trajectory_tum.txt"
    if not estimate_path.is_file():
        raise ExportError(f"{folder}: no trajectory_tum.txt (the exporter reads the TUM files)")
    estimate = read_tum(estimate_path)
    assert estimate.timestamps_s is not None
    stamps = [_stamp_ns(float(t), estimate_path) for t in estimate.timestamps_s]
    gt_path = folder / ground_truth_file("tum")
    gt = read_tum(gt_path) if gt_path.is_file() else None
    depth_files = _depth_files(folder, len(stamps))

    msgs = _Messages(get_typestore(Stores.ROS2_JAZZY))
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(bag, version=BAG_VERSION, storage_plugin=plugin)
    writer.open()
    counts: dict[str, int] = {}

    def connection(topic: str, msgtype: str) -> Any:
        counts[topic] = 0
        return writer.add_connection(topic, msgtype, typestore=msgs.store)

    def write(conn: Any, stamp_ns: int, message: Any) -> None:
        writer.write(conn, stamp_ns, msgs.serialize(message))
        counts[conn.topic] += 1

    try:
        odometry = connection(ODOMETRY_TOPIC, "nav_msgs/msg/Odometry")
        tf = connection(TF_TOPIC, "tf2_msgs/msg/TFMessage")
        tf_static = connection(TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage")
        ground_truth = (
            None if gt is None else connection(GROUND_TRUTH_TOPIC, "geometry_msgs/msg/PoseStamped")
        )
        depth = (
            connection(DEPTH_TOPIC, "sensor_msgs/msg/Image")
            if any(f is not None for f in depth_files)
            else None
        )
        R = _homogeneous(R_BODY_OPTICAL)
        static = msgs.TFMessage(
            transforms=[
                msgs.transform(stamps[0], ODOM_FRAME, ODOM_OPTICAL_FRAME, R),
                msgs.transform(stamps[0], BASE_FRAME, CAMERA_FRAME, R),
            ]
        )
        write(tf_static, stamps[0], static)
        for row, (stamp, T_world_cam) in enumerate(zip(stamps, estimate.poses, strict=True)):
            write(odometry, stamp, msgs.odometry(stamp, T_world_cam))
            T_odom_base = R @ T_world_cam @ R.T
            body = msgs.transform(stamp, ODOM_FRAME, BASE_FRAME, T_odom_base)
            write(tf, stamp, msgs.TFMessage(transforms=[body]))
            if depth is not None and depth_files[row] is not None:
                image = msgs.depth_image(stamp, _read_depth(depth_files[row]))  # type: ignore[arg-type]
                write(depth, stamp, image)
        if ground_truth is not None and gt is not None:
            assert gt.timestamps_s is not None
            for time_s, T in zip(gt.timestamps_s, gt.poses, strict=True):
                stamp = _stamp_ns(float(time_s), gt_path)
                pose = msgs.PoseStamped(
                    header=msgs.header(stamp, ODOM_OPTICAL_FRAME), pose=msgs.pose(T)
                )
                write(ground_truth, stamp, pose)
    finally:
        writer.close()
    return BagSummary(folder.name, bag, counts)


def export_ros2bag(
    run_dir: str | Path, out: str | Path, storage: Storage = "mcap"
) -> list[BagSummary]:
    """Every sequence of ``run_dir`` as the bag ``out/<sequence folder name>/``.

    ``out`` is created; a bag that exists already is an error (nothing is overwritten). Each bag
    is written in a temporary folder inside ``out`` and renamed into place when complete, so an
    interrupted export leaves no half-written bag under a sequence's name.
    """
    from rosbags.rosbag2 import WriterError

    run_dir, out = Path(run_dir), Path(out)
    sequences = find_run_sequences(run_dir)
    for sequence in sequences:
        if not (sequence.directory / "trajectory_tum.txt").is_file():
            raise ExportError(
                f"{sequence.directory}: no trajectory_tum.txt (a bag needs the TUM file's "
                "timestamps; KITTI files have none)"
            )
    tum = sequences
    existing = [out / s.name for s in tum if (out / s.name).exists()]
    if existing:
        raise ExportError(f"{existing[0]} exists already; not overwriting")
    out.mkdir(parents=True, exist_ok=True)
    summaries = []
    for sequence in tum:
        with tempfile.TemporaryDirectory(prefix=".covio-bag-", dir=out) as tmp:
            staged = Path(tmp) / sequence.name
            try:
                summary = write_sequence_bag(sequence.directory, staged, storage)
            except WriterError as exc:
                raise ExportError(f"{out / sequence.name}: {exc}") from None
            staged.rename(out / sequence.name)
        summaries.append(BagSummary(summary.sequence, out / sequence.name, summary.counts))
    return summaries


def read_odometry(bag: str | Path, topic: str = ODOMETRY_TOPIC) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps_s (N,), T (N, 4, 4))`` of the Odometry or PoseStamped messages on ``topic`` of
    ``bag``, in bag order (a reader for checks; evo's reader gives the same)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from covio.evaluation.formats import quaternion_to_matrix

    store = get_typestore(Stores.ROS2_JAZZY)
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    with Reader(Path(bag)) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            raise ExportError(f"{bag}: no topic {topic}")
        for conn, _, raw in reader.messages(connections=connections):
            msg: Any = store.deserialize_cdr(raw, conn.msgtype)
            pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
            T = np.eye(4)
            q = pose.orientation
            T[:3, :3] = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))
            T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            poses.append(T)
    return np.array(stamps), np.stack(poses)
