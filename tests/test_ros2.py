"""covio.ros2: pairing and message conversion (no DDS), and the node with the player as
separate processes on this machine (skipped where rclpy cannot be imported)."""

from __future__ import annotations

import importlib.util
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from covio.data.frame import DataError
from covio.realtime.defaults import SPLIT_CPUS
from covio.ros2.convert import (
    DEFAULT_T_BASE_CAM,
    ImageError,
    body_pose,
    camera_pose,
    decode_compressed,
    decode_image,
    encode_image,
    extrinsic_matrix,
    fill_pose,
    intrinsics_from_camera_info,
    pose_matrix,
    speed_of_twist,
    stamp_ns,
    stamp_s,
)
from covio.ros2.dds import configure_dds
from covio.ros2.pairing import GyroHistory, ImagePairer, SpeedHistory

HAVE_RCLPY = importlib.util.find_spec("rclpy") is not None
needs_rclpy = pytest.mark.skipif(
    not HAVE_RCLPY, reason="rclpy not importable (pip install 'covio[ros2]')"
)


# ---------------------------------------------------------------------- pairing
def _pairer(**kwargs):  # type: ignore[no-untyped-def]
    drops: list[tuple[str, str]] = []
    pairer: ImagePairer[str] = ImagePairer(on_drop=lambda r, m: drops.append((r, m)), **kwargs)
    return pairer, drops


def test_image_waits_for_the_speed_that_covers_it_and_gets_the_samples_since_the_last() -> None:
    pairer, drops = _pairer()
    for t in (0.00, 0.05, 0.10):
        assert pairer.add_speed(t, 2.0 + t, now_s=0.0) == []
    first = pairer.add_image(0.10, "a", now_s=0.0)
    assert [p.payload for p in first] == ["a"]
    np.testing.assert_allclose(first[0].imu.timestamps_s, [0.0, 0.05, 0.1])
    # The next image arrives before its speed: it waits, then the covering sample frees it.
    assert pairer.add_image(0.20, "b", now_s=0.01) == []
    assert pairer.add_speed(0.15, 3.0, now_s=0.02) == []
    ready = pairer.add_speed(0.20, 4.0, now_s=0.03)
    assert [p.payload for p in ready] == ["b"] and not ready[0].held
    np.testing.assert_allclose(ready[0].imu.timestamps_s, [0.15, 0.20])
    np.testing.assert_allclose(ready[0].imu.speed_mps, [3.0, 4.0])
    assert drops == [] and pairer.paired == 2


def test_silent_speed_holds_within_the_tolerance_and_drops_beyond_it() -> None:
    pairer, drops = _pairer(tolerance_s=0.1, max_wait_s=0.2)
    pairer.add_speed(1.0, 5.0, now_s=0.0)
    assert pairer.add_image(1.05, "near", now_s=0.0) == []
    assert pairer.poll(now_s=0.1) == []  # still waiting
    held = pairer.poll(now_s=0.25)
    assert [p.payload for p in held] == ["near"] and held[0].held
    np.testing.assert_allclose(held[0].imu.timestamps_s, [1.0])  # the last sample, held
    assert pairer.add_image(1.5, "far", now_s=0.3) == []
    assert pairer.poll(now_s=0.6) == []
    assert [r for r, _ in drops] == ["speed_late"]
    assert "1.500000 s" in drops[0][1] and "0.500 s older" in drops[0][1]


def test_speed_that_is_only_behind_keeps_the_image_waiting() -> None:
    """A speed stream that lags (the executor busy) but keeps coming is waited for."""
    pairer, drops = _pairer(max_wait_s=0.1, max_pending=3)
    pairer.add_speed(0.0, 1.0, now_s=0.0)
    pairer.add_image(0.5, "x", now_s=0.0)
    pairer.add_speed(0.1, 1.0, now_s=0.5)  # arrives late, but arrives
    assert pairer.poll(now_s=0.55) == [] and drops == []
    ready = pairer.add_speed(0.5, 1.0, now_s=0.6)
    assert [p.payload for p in ready] == ["x"]


def test_only_poll_decides_by_waiting() -> None:
    """After a long callback the node's timer runs before the queued speed messages: images
    and speed samples that arrive do not decide waiting images by the clock, only poll does."""
    pairer, drops = _pairer(max_wait_s=0.1, max_pending=5)
    pairer.add_image(1.0, "a", now_s=0.0)
    assert pairer.add_image(1.1, "b", now_s=5.0) == [] and drops == []
    assert pairer.add_speed(0.5, 1.0, now_s=5.0) == [] and drops == []
    assert pairer.poll(now_s=5.05) == [] and drops == []  # a speed sample came just now
    assert pairer.poll(now_s=5.2) == [] and [r for r, _ in drops] == ["speed_late"] * 2


def test_no_speed_at_all_out_of_order_and_queue_overflow_are_named() -> None:
    pairer, drops = _pairer(max_wait_s=0.1, max_pending=2)
    pairer.add_image(1.0, "a", now_s=0.0)
    pairer.add_image(0.9, "older", now_s=0.0)
    pairer.add_image(1.0, "same", now_s=0.0)
    pairer.add_image(1.1, "b", now_s=0.0)
    pairer.add_image(1.2, "c", now_s=0.0)  # three waiting: the oldest is decided
    assert [r for r, _ in drops] == ["image_out_of_order"] * 2 + ["speed_missing"]
    assert "not after the previous image (1.000000 s)" in drops[0][1]
    assert "no speed message yet" in drops[2][1]
    pairer.add_speed(1.2, 1.0, now_s=0.0)
    pairer.add_speed(1.1, 1.0, now_s=0.0)
    assert drops[-1][0] == "speed_out_of_order" and pairer.dropped["speed_out_of_order"] == 1
    assert pairer.pending == 0 and pairer.paired == 2


def test_with_a_gyro_the_image_waits_for_both_and_keeps_distance_and_rotation() -> None:
    """Speed at 20 Hz (v = 2 + t, linear), gyro at 100 Hz (ω constant about the camera's y):
    the image waits until both streams reach it; its IMU holds the union of the stamps, so the
    gate's distance (linear between samples: exact for a linear speed) and the integrated
    rotation (exact for a constant rate) come out as by hand."""
    from covio.data.frame import Frame
    from covio.data.gating import imu_distance_m
    from covio.inertial import imu_rotation, so3_exp

    omega = np.array([0.0, 0.4, 0.0])
    pairer, drops = _pairer(gyro=GyroHistory())
    speeds = np.round(np.arange(0.0, 0.2001, 0.05), 6)
    gyros = np.round(np.arange(0.0, 0.2001, 0.01), 6)
    for t in speeds[speeds <= 0.1]:
        pairer.add_speed(float(t), 2.0 + t, now_s=0.0)
    for t in gyros[gyros <= 0.1]:
        pairer.add_gyro(float(t), omega, now_s=0.0)
    (first,) = pairer.add_image(0.1, "a", now_s=0.0)
    assert pairer.add_image(0.2, "b", now_s=0.0) == []
    for t in speeds[speeds > 0.1]:
        assert pairer.add_speed(float(t), 2.0 + t, now_s=0.0) == []  # the gyro is behind
    ready = []
    for t in gyros[gyros > 0.1]:
        ready += pairer.add_gyro(float(t), omega, now_s=0.0)
    (second,) = ready
    assert second.payload == "b" and not second.held and drops == []
    imu = second.imu
    np.testing.assert_allclose(imu.timestamps_s, np.round(np.arange(0.11, 0.2001, 0.01), 6))
    np.testing.assert_allclose(imu.speed_mps, 2.0 + imu.timestamps_s)
    np.testing.assert_allclose(imu.angular_velocity_radps, np.tile(omega, (10, 1)))
    K = np.eye(3)
    image = np.zeros((4, 4, 3), np.uint8)
    a, b = Frame(image, 0.1, K, first.imu), Frame(image, 0.2, K, second.imu)
    assert imu_distance_m(a, b) == pytest.approx(2.0 * 0.1 + (0.2**2 - 0.1**2) / 2, rel=1e-12)
    np.testing.assert_allclose(imu_rotation(a, b), so3_exp(omega * 0.1), atol=1e-12)


def test_a_gyro_that_stops_or_never_came_drops_by_name() -> None:
    pairer, drops = _pairer(gyro=GyroHistory(), tolerance_s=0.1, max_wait_s=0.2)
    pairer.add_speed(1.0, 5.0, now_s=0.0)
    pairer.add_image(0.9, "no gyro", now_s=0.0)
    assert pairer.poll(now_s=0.3) == []
    assert [r for r, _ in drops] == ["gyro_missing"] and "no gyro message yet" in drops[0][1]
    pairer.add_gyro(0.95, np.zeros(3), now_s=0.3)
    pairer.add_image(1.0, "near", now_s=0.3)  # the gyro 0.05 s short: held
    (held,) = pairer.poll(now_s=0.6)
    assert held.payload == "near" and held.held
    pairer.add_speed(1.5, 5.0, now_s=0.6)
    pairer.add_image(1.5, "far", now_s=0.6)  # the speed covers it, the gyro is 0.55 s short
    assert pairer.poll(now_s=0.9) == []
    assert drops[-1][0] == "gyro_late" and "0.550 s older" in drops[-1][1]
    pairer.add_gyro(0.5, np.zeros(3), now_s=1.0)
    pairer.add_gyro(2.0, np.array([np.nan, 0.0, 0.0]), now_s=1.0)
    assert pairer.dropped["gyro_out_of_order"] == 2
    with pytest.raises(RuntimeError, match="no gyro stream"):
        _pairer()[0].add_gyro(0.0, np.zeros(3), now_s=0.0)


def test_speed_history_forgets_old_samples_but_keeps_one_to_hold() -> None:
    history = SpeedHistory(keep_s=1.0)
    for t in np.arange(0.0, 5.0, 0.5):
        history.add(float(t), 1.0)
    assert history.stamps_s[0] == 3.0 and history.newest_s == 4.5
    assert not history.add(4.5, 1.0) and not history.add(5.0, float("nan"))
    imu = history.samples(after_s=4.5, until_s=4.7)
    assert imu is not None
    np.testing.assert_allclose(imu.timestamps_s, [4.5])
    with pytest.raises(ValueError, match="max_pending"):
        ImagePairer(max_pending=0)


# ---------------------------------------------------------------------- conversion
def _header(t: float = 1.5) -> SimpleNamespace:
    sec, nanosec = stamp_ns(t)
    return SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id="cam")


def _raw(pixels: np.ndarray, encoding: str, pad: int = 0) -> SimpleNamespace:
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1)
    padded = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1)
    return SimpleNamespace(
        header=_header(), encoding=encoding, height=h, width=w, step=padded.shape[1],
        data=padded.tobytes(),
    )  # fmt: skip


def test_decode_image_reads_mono_rgb_bgr_alpha_with_padded_rows() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(_raw(rgb, "rgb8", pad=3)), rgb)
    np.testing.assert_array_equal(decode_image(_raw(rgb[..., ::-1].copy(), "bgr8")), rgb)
    rgba = np.concatenate([rgb, np.zeros((4, 5, 1), np.uint8)], axis=2)
    np.testing.assert_array_equal(decode_image(_raw(rgba, "rgba8", pad=1)), rgb)
    mono = rgb[..., 0].copy()
    out = decode_image(_raw(mono, "mono8", pad=2))
    assert out.shape == (4, 5, 3) and np.all(out == mono[..., None])
    for encoding in ("rgb8", "bgr8", "mono8"):
        msg = encode_image(SimpleNamespace(header=_header()), rgb, encoding)
        back = decode_image(msg)
        expected = rgb if encoding != "mono8" else np.round(rgb.mean(2)).astype(np.uint8)[..., None]
        np.testing.assert_array_equal(back, np.broadcast_to(expected, rgb.shape))


def test_decode_image_names_what_is_wrong() -> None:
    rgb = np.zeros((2, 3, 3), np.uint8)
    with pytest.raises(ImageError, match=r"1\.500000 s: unknown encoding '16UC1'") as info:
        decode_image(_raw(rgb, "16UC1"))
    assert info.value.field == "encoding"
    short = _raw(rgb, "rgb8")
    short.data = short.data[:-1]
    with pytest.raises(ImageError, match="17 bytes of data for 2 rows of 9 bytes"):
        decode_image(short)
    narrow = _raw(rgb, "rgb8")
    narrow.step = 8
    with pytest.raises(ImageError, match="step 8 < width 3"):
        decode_image(narrow)
    with pytest.raises(ImageError, match="cannot decode"):
        decode_compressed(SimpleNamespace(header=_header(), format="jpeg", data=b"not a jpeg"))


def test_decode_compressed_png_is_lossless() -> None:
    import io

    from PIL import Image

    rgb = np.random.default_rng(1).integers(0, 256, (6, 7, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG")
    msg = SimpleNamespace(header=_header(), format="png", data=buffer.getvalue())
    np.testing.assert_array_equal(decode_compressed(msg), rgb)


def test_camera_info_twist_stamps() -> None:
    K = [100.0, 0, 160, 0, 100.0, 48, 0, 0, 1]
    info = SimpleNamespace(header=_header(), k=K, height=96, width=320)
    intrinsics, hw = intrinsics_from_camera_info(info)
    assert hw == (96, 320) and intrinsics[0, 2] == 160
    info.k = [0.0] * 9
    with pytest.raises(DataError, match="camera_info"):
        intrinsics_from_camera_info(info)
    twist = SimpleNamespace(linear=SimpleNamespace(x=3.0, y=-4.0, z=0.0))
    assert speed_of_twist(twist) == 5.0
    assert stamp_s(SimpleNamespace(sec=3, nanosec=250_000_000)) == 3.25
    assert stamp_ns(0.07) == (0, 70_000_000)
    with pytest.raises(ValueError, match="negative"):
        stamp_ns(-1.0)


def _pose_msg() -> SimpleNamespace:
    return SimpleNamespace(
        position=SimpleNamespace(x=0.0, y=0.0, z=0.0),
        orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0),
    )


def test_body_pose_is_the_camera_motion_in_base_link_axes() -> None:
    from scipy.spatial.transform import Rotation

    # The camera moves 2 m forward (optical z): the base moves 2 m along its x.
    T = np.eye(4)
    T[2, 3] = 2.0
    np.testing.assert_allclose(body_pose(T, DEFAULT_T_BASE_CAM)[:3, 3], [2.0, 0.0, 0.0])
    rng = np.random.default_rng(2)
    for _ in range(3):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        q = Rotation.random(random_state=rng).as_quat()
        extrinsic = extrinsic_matrix([0.3, -0.1, 1.2, *q])
        odom = body_pose(T, extrinsic)
        np.testing.assert_allclose(camera_pose(odom, extrinsic), T, atol=1e-12)
        np.testing.assert_allclose(pose_matrix(fill_pose(_pose_msg(), odom)), odom, atol=1e-12)
    np.testing.assert_allclose(extrinsic_matrix(None), DEFAULT_T_BASE_CAM)
    with pytest.raises(ValueError, match="7 numbers"):
        extrinsic_matrix([0.0] * 6)
    with pytest.raises(ValueError, match="unit length"):
        extrinsic_matrix([0, 0, 0, 0, 0, 0, 2.0])


def test_configure_dds_keeps_dds_on_loopback_unless_network(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    for name in (
        "ROS_DOMAIN_ID",
        "RMW_IMPLEMENTATION",
        "ROS_AUTOMATIC_DISCOVERY_RANGE",
        "FASTDDS_DEFAULT_PROFILES_FILE",
    ):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.168.1.2")
    settings = configure_dds(domain_id=17)
    assert os.environ["ROS_DOMAIN_ID"] == "17" and "ROS_STATIC_PEERS" not in os.environ
    profile = Path(settings["FASTDDS_DEFAULT_PROFILES_FILE"]).read_text()
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in profile
    addresses = {line.split("<address>")[1].split("<")[0] for line in profile.splitlines()
                 if "<address>" in line}  # fmt: skip
    assert addresses == {"127.0.0.1"}
    monkeypatch.delenv("FASTDDS_DEFAULT_PROFILES_FILE")
    assert configure_dds(network=True) == {}
    assert "FASTDDS_DEFAULT_PROFILES_FILE" not in os.environ
    with pytest.raises(ValueError, match="domain_id"):
        configure_dds(domain_id=300)


# ---------------------------------------------------------------------- processes
FRAMES = 14
SPEC = f"synth:sunny_city:frames={FRAMES}"

LISTENER = textwrap.dedent(
    """
    import json, sys, time
    from covio.ros2.dds import configure_dds
    configure_dds(domain_id=int(sys.argv[1]))
    import rclpy
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String
    rclpy.init(args=["listener"])
    node = rclpy.create_node("listener")
    odometry, status = [], []
    def on_odometry(m):
        p, q = m.pose.pose.position, m.pose.pose.orientation
        odometry.append([m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                         m.child_frame_id, p.x, p.y, p.z, q.x, q.y, q.z, q.w])
    node.create_subscription(Odometry, "/covio/odometry", on_odometry, 100)
    node.create_subscription(String, "/covio/status", lambda m: status.append(m.data), 100)
    end = time.monotonic() + float(sys.argv[2])
    announced = False
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        if not announced and node.count_publishers("/covio/odometry") > 0:
            print("matched", flush=True)
            announced = True
        last = json.loads(status[-1]) if status else None
        if last and last["odometry_published"] + sum(last["dropped"].values()) >= int(
                sys.argv[3]) and len(odometry) >= last["odometry_published"]:
            break
    json.dump({"odometry": odometry, "status": status[-1] if status else None},
              open(sys.argv[4], "w"))
    """
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped networks as a plain checkpoint folder (loads in a fraction of the time)."""
    from covio.models.checkpoint import load_checkpoint, save_checkpoint

    return save_checkpoint(load_checkpoint("shipped"), tmp_path_factory.mktemp("ckpt") / "nets")


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def _covio(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "covio.ros2", "ros2", *args],
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
        env=_env(),
        # A pytest-xdist worker ignores SIGINT, and an ignored signal stays ignored across exec.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _session(tmp: Path, name: str, domain: int, node_args: list[str], frames: int) -> dict:  # type: ignore[type-arg]
    """Node + listener, then the player once the listener sees the node; returns what the
    listener received and the node's log."""
    node_log, out = tmp / f"{name}-node.log", tmp / f"{name}-listener.json"
    # fp32 pinned: the poses are compared with fp32 references (on a CPU with AMX-BF16 the
    # real-time default would be bf16, covio.realtime.defaults.realtime_precision); the CPU
    # pinned: --device auto would take CUDA where there is one.
    argv = ["node", "--domain-id", str(domain), "--status-hz", "4", "--precision", "fp32"]
    argv += ["--device", "cpu"]
    node = _covio([*argv, *node_args], node_log)
    listener = subprocess.Popen(
        [sys.executable, "-c", LISTENER, str(domain), "240", str(frames), str(out)],
        stdout=subprocess.PIPE,
        env=_env(),
    )
    try:
        assert listener.stdout is not None
        assert listener.stdout.readline().strip() == b"matched", node_log.read_text()
        # 4 Hz: the machine that runs the tests is shared (the node keeps up with 10 Hz alone).
        play_args = ["play", SPEC, "--domain-id", str(domain), "--rate-hz", "4"]
        play = _covio(play_args, tmp / f"{name}-play.log")
        assert play.wait(240) == 0, (tmp / f"{name}-play.log").read_text()
        assert listener.wait(240) == 0
        node.send_signal(signal.SIGINT if name.endswith("int") else signal.SIGTERM)
        assert node.wait(120) == 0, node_log.read_text()
    finally:
        for process in (node, listener):
            if process.poll() is None:
                process.kill()
                process.wait()
    return {**json.loads(out.read_text()), "log": node_log.read_text()}


def _domain() -> int:
    return random.Random(os.getpid() + time.time_ns()).randint(100, 199)


@needs_rclpy
@pytest.mark.slow
def test_every_socket_of_a_participant_is_on_loopback() -> None:
    script = textwrap.dedent(
        """
        import os, socket, struct, sys
        from covio.ros2.dds import configure_dds
        configure_dds(domain_id=int(sys.argv[1]))
        import rclpy
        from std_msgs.msg import String
        rclpy.init(args=["probe"])
        node = rclpy.create_node("probe")
        node.create_publisher(String, "/probe", 10)
        node.create_subscription(String, "/probe", lambda m: None, 10)
        rclpy.spin_once(node, timeout_sec=0.5)
        inodes = {os.readlink(f"/proc/self/fd/{fd}")[8:-1] for fd in os.listdir("/proc/self/fd")
                  if os.path.exists(f"/proc/self/fd/{fd}")
                  and os.readlink(f"/proc/self/fd/{fd}").startswith("socket:")}
        bound = []
        for table in ("udp", "tcp", "udp6", "tcp6"):
            for line in open(f"/proc/net/{table}").read().splitlines()[1:]:
                f = line.split()
                if f[9] in inodes:
                    address = f[1].split(":")[0]
                    if len(address) == 8:
                        address = socket.inet_ntoa(struct.pack("<I", int(address, 16)))
                    bound.append(f"{table} {address}")
        print("\\n".join(bound))
        """
    )
    result = subprocess.run(
        [sys.executable, "-c", script, str(_domain())],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    bound = result.stdout.split("\n")
    bound = [b for b in bound if b]
    assert bound and all(b.split()[1].startswith("127.") for b in bound), bound


@needs_rclpy
@pytest.mark.slow
def test_node_without_learner_publishes_the_only_source_poses_per_image(
    checkpoint: Path, tmp_path: Path
) -> None:
    from covio.export.pose_encoder import unavailable_reason
    from covio.models.checkpoint import load_checkpoint
    from covio.online import Learner, OnlineConfig
    from covio.ros2.play import open_play_sequence

    # The predictor's ONNX Runtime encoder where it is installed: its poses are PyTorch's too.
    backend = ["--predictor-backend", "onnxruntime"] if unavailable_reason() is None else []
    got = _session(
        tmp_path,
        "only-source-int",
        _domain(),
        ["--checkpoint", str(checkpoint), "--no-learner", "--depth-hz", "0", *backend],
        FRAMES,
    )
    sequence = open_play_sequence(SPEC)
    frames = [sequence[i] for i in range(len(sequence))]
    learner = Learner(load_checkpoint(checkpoint), OnlineConfig(adapt=False))
    expected = [learner.step(frame).T_world_cam for frame in frames]
    odometry = got["odometry"]
    assert len(odometry) == FRAMES, got["log"]
    status = json.loads(got["status"])
    assert status["images_in"] == FRAMES and status["dropped"] == {}, status
    assert status["learner_status"] == "disabled"
    assert status["predictor_backend"] == ("onnxruntime" if backend else "torch")
    assert (status["device"], status["predictor_device"]) == ("cpu", "cpu")
    for row, frame, T in zip(odometry, frames, expected, strict=True):
        assert (row[0], row[1]) == stamp_ns(frame.timestamp_s)
        assert row[2:4] == ["odom", "base_link"]
        pose = SimpleNamespace(
            position=SimpleNamespace(x=row[4], y=row[5], z=row[6]),
            orientation=SimpleNamespace(x=row[7], y=row[8], z=row[9], w=row[10]),
        )
        np.testing.assert_allclose(camera_pose(pose_matrix(pose), DEFAULT_T_BASE_CAM), T, atol=1e-5)
    assert np.linalg.norm(expected[-1][:3, 3]) > 1.0  # it moved: the comparison means something


@needs_rclpy
@pytest.mark.slow
@pytest.mark.parametrize("source", ["imu", "twist"])
def test_node_with_the_gyro_publishes_the_gyro_rotation_poses(
    checkpoint: Path, tmp_path: Path, source: str
) -> None:
    """--gyro rotation with the gyro from sensor_msgs/Imu (the player's --imu-out) or from the
    twist's angular part: the poses of the synchronous learner with gyro='rotation' (adapt
    off), which differ from PoseNet's own."""
    from covio.models.checkpoint import load_checkpoint
    from covio.online import Learner, OnlineConfig
    from covio.ros2.play import open_play_sequence

    args = ["--checkpoint", str(checkpoint), "--no-learner", "--depth-hz", "0"]
    args += ["--gyro", "rotation", "--gyro-source", source]
    got = _session(tmp_path, f"gyro-{source}-int", _domain(), args, FRAMES)
    assert {"imu": "+ gyro /imu/data", "twist": "+ gyro (twist)"}[source] in got["log"], got["log"]
    sequence = open_play_sequence(SPEC)
    frames = [sequence[i] for i in range(len(sequence))]
    nets = load_checkpoint(checkpoint)
    gyro = Learner(nets, OnlineConfig(adapt=False, gyro="rotation"))
    expected = [gyro.step(frame).T_world_cam for frame in frames]
    plain = Learner(load_checkpoint(checkpoint), OnlineConfig(adapt=False))
    posenet = [plain.step(frame).T_world_cam for frame in frames]
    status = json.loads(got["status"])
    assert status["dropped"] == {} and len(got["odometry"]) == FRAMES, got["log"]
    for row, T in zip(got["odometry"], expected, strict=True):
        pose = SimpleNamespace(
            position=SimpleNamespace(x=row[4], y=row[5], z=row[6]),
            orientation=SimpleNamespace(x=row[7], y=row[8], z=row[9], w=row[10]),
        )
        np.testing.assert_allclose(camera_pose(pose_matrix(pose), DEFAULT_T_BASE_CAM), T, atol=1e-5)
    assert np.abs(expected[-1] - posenet[-1]).max() > 1e-3  # the gyro changed the poses


@needs_rclpy
@pytest.mark.slow
def test_a_restarted_node_continues_the_learner(checkpoint: Path, tmp_path: Path) -> None:
    import torch

    state = tmp_path / "state"
    args = ["--checkpoint", str(checkpoint), "--state", str(state), "--update-cycles", "1"]
    args += ["--batch-size", "2", "--depth-hz", "0"]
    # A ROS parameter: on the shared test machine the predictor beside the learner falls
    # behind for a while; a longer queue keeps every image (the default drops after 5).
    args += ["--ros-args", "-p", "max_queued_frames:=30"]
    first = _session(tmp_path, "first-term", _domain(), args, FRAMES)
    saved = state / "current" / "learner.pt"
    assert saved.is_file(), first["log"]
    updates_first = torch.load(saved, weights_only=False)["updates"]
    assert updates_first >= 1, first["log"]
    assert (state / "current" / "weights" / "covio.json").is_file()
    assert len(first["odometry"]) == FRAMES

    second = _session(tmp_path, "second-int", _domain(), args, FRAMES)
    assert f"({updates_first} updates so far)" in second["log"]
    updates_second = torch.load(saved, weights_only=False)["updates"]
    assert updates_second > updates_first, second["log"]
    status = json.loads(second["status"])
    assert status["updates"] >= updates_first and status["deployment"] == 2
    # The default CPU split (covio.realtime.defaults.SPLIT_CPUS) with the learner on.
    own = sorted(os.sched_getaffinity(0))
    if SPLIT_CPUS and len(own) > 1:
        assert status["cpu_split"] == {
            "split": True,
            "predictor_cpus": own[:-1],
            "learner_cpus": own[-1:],
        }
    else:
        assert status["cpu_split"]["split"] is False
    assert json.loads((state / "current" / "node.json").read_text())["deployment"] == 2
    assert len(second["odometry"]) == FRAMES
