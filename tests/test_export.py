"""covio.export: ONNX networks against PyTorch, ROS 2 bags read back by rosbags and evo."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from covio.cli import main
from covio.evaluation.formats import read_tum
from covio.export.onnx import (
    OPSET,
    SIDECAR_FILE,
    TOLERANCE,
    OnnxNetworks,
    check_onnx,
    worst_error,
)
from covio.export.ros2bag import (
    DEPTH_TOPIC,
    GROUND_TRUTH_TOPIC,
    ODOMETRY_TOPIC,
    R_BODY_OPTICAL,
    export_ros2bag,
    read_odometry,
)
from covio.models import ModelConfig, Networks, load_checkpoint, save_checkpoint
from covio.runs import SequenceRecord, write_sequence_folder

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
KITTI_IMAGES = SHARED / "kitti_odometry_excerpt" / "sequences" / "06" / "image_0"


# ------------------------------------------------------------------------------------ ONNX
@pytest.fixture(scope="module")
def shipped() -> Networks:
    return load_checkpoint("shipped").eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory, one_torch_thread: None) -> Path:
    """The shipped model (real weights, at its resolution) exported by ``covio
    export onnx`` (the export is the expensive part: the tests share this one)."""
    out = tmp_path_factory.mktemp("onnx") / "shipped"
    assert main(["export", "onnx", "--checkpoint", "shipped", "--out", str(out)]) == 0
    # the export checked itself against PyTorch on random inputs (recorded in the sidecar)
    errors = json.loads((out / SIDECAR_FILE).read_text())["check"]["max_abs_error"]
    assert errors and worst_error(errors)[1] <= TOLERANCE, errors
    return out


@pytest.mark.heavy
def test_onnx_matches_torch_on_random_inputs_at_another_batch_size(
    shipped: Networks, exported: Path
) -> None:
    # exported with batch 1, run with batch 3: the batch dimension is dynamic
    errors = check_onnx(shipped, exported, batch=3, seed=7)
    outputs = {"disparity", "depth_m", "axis_angle", "translation", "T_b_a", "depth_m_abs_m"}
    assert set(errors) == outputs
    assert worst_error(errors)[1] <= TOLERANCE, errors


@pytest.mark.heavy
def test_onnx_records_opset_names_config_and_dynamic_batch(
    shipped: Networks, exported: Path
) -> None:
    import onnx

    sidecar = json.loads((exported / SIDECAR_FILE).read_text())
    assert sidecar["opset"] == OPSET
    assert ModelConfig.from_dict(sidecar["model_config"]) == shipped.config
    for name, inputs, outputs in (
        ("depthnet.onnx", ["image"], ["disparity", "depth_m"]),
        ("posenet.onnx", ["image_a", "image_b"], ["axis_angle", "translation", "T_b_a"]),
    ):
        model = onnx.load(str(exported / name))
        assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [OPSET]
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["opset"] == str(OPSET) and meta["covio_version"]
        assert json.loads(meta["model_config"]) == shipped.config.to_dict()
        assert [i.name for i in model.graph.input] == inputs
        assert [o.name for o in model.graph.output] == outputs
        for tensor in model.graph.input:
            dims = tensor.type.tensor_type.shape.dim
            assert dims[0].dim_param == "batch"
            assert [d.dim_value for d in dims[1:]] == [
                3,
                shipped.config.height,
                shipped.config.width,
            ]
        assert list(sidecar["files"][name]["outputs"]) == outputs


@pytest.mark.heavy
def test_onnx_pose_matrix_is_the_pose_vector(exported: Path) -> None:
    from covio.geometry import pose_vector_to_matrix

    nets = OnnxNetworks(exported)
    h, w = nets.config.height, nets.config.width
    a, b = np.random.default_rng(1).random((2, 2, 3, h, w), dtype=np.float32)
    axis_angle, translation, T_b_a = nets.pose(a, b)
    expected = pose_vector_to_matrix(torch.from_numpy(axis_angle), torch.from_numpy(translation))
    np.testing.assert_allclose(T_b_a, expected.numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="image_a: expected"):
        nets.pose(a[:, :, :32], b)


def _kitti_frames(count: int, width: int, height: int) -> torch.Tensor:
    from PIL import Image

    from covio.batch import image_to_tensor

    images = []
    for index in range(count):
        grey = Image.open(KITTI_IMAGES / f"{index:06d}.png").convert("RGB")
        rgb = grey.resize((width, height), Image.Resampling.BILINEAR)
        images.append(image_to_tensor(np.asarray(rgb)))
    return torch.stack(images)


@pytest.mark.needs_shared
@pytest.mark.skipif(not KITTI_IMAGES.is_dir(), reason=f"shared data not present ({KITTI_IMAGES})")
@pytest.mark.heavy
def test_onnx_matches_torch_on_real_kitti_frames(shipped: Networks, exported: Path) -> None:
    images = _kitti_frames(4, shipped.config.width, shipped.config.height)
    errors = check_onnx(shipped, exported, images=images)
    assert worst_error(errors)[1] <= TOLERANCE, errors


def _write_png(path: Path, seed: int) -> Path:
    from PIL import Image

    rng = np.random.default_rng(seed)
    base = np.linspace(0, 255, 96 * 320).reshape(96, 320)
    noise = rng.integers(0, 40, (96, 320))
    grey = np.clip(base + noise, 0, 255).astype(np.uint8)
    Image.fromarray(np.stack([grey, np.roll(grey, seed, 1), grey], -1)).save(path)
    return path


@pytest.mark.heavy
def test_infer_backends_give_the_same_outputs(
    shipped: Networks, exported: Path, tmp_path: Path
) -> None:
    """The shipped model's export folder, and a (tiny) checkpoint that the backend exports on
    the fly, each against PyTorch on the same images."""
    torch.manual_seed(3)
    tiny = Networks(ModelConfig(height=64, width=64, backbone="tiny")).eval()
    shipped_ckpt, tiny_ckpt = save_checkpoint(shipped, tmp_path / "s"), tmp_path / "tiny"
    save_checkpoint(tiny, tiny_ckpt)
    first, second = _write_png(tmp_path / "a.png", 1), _write_png(tmp_path / "b.png", 5)
    common = [str(first), str(second), "--device", "cpu"]
    for name, source, torch_source, nets in (
        ("o", exported, shipped_ckpt, shipped),
        ("c", tiny_ckpt, tiny_ckpt, tiny),
    ):
        reference = tmp_path / f"torch_{name}"
        assert (
            main(["infer", "--checkpoint", str(torch_source), *common, "--out", str(reference)])
            == 0
        )
        argv = ["infer", "--checkpoint", str(source), *common, "--out", str(tmp_path / name)]
        assert main([*argv, "--backend", "onnxruntime"]) == 0
        for file in ("disparity.npy", "depth.npy"):
            torch_out = np.load(reference / file)
            onnx_out = np.load(tmp_path / name / file)
            assert onnx_out.shape == (nets.config.height, nets.config.width)
            # depth relative to itself (see check_onnx); the torch path runs channels-last
            rtol, atol = (TOLERANCE, 0.0) if file == "depth.npy" else (0.0, TOLERANCE)
            np.testing.assert_allclose(onnx_out, torch_out, rtol=rtol, atol=atol)
        torch_pose = np.loadtxt(reference / "pose.txt")
        onnx_pose = np.loadtxt(tmp_path / name / "pose.txt")
        np.testing.assert_allclose(onnx_pose, torch_pose, atol=TOLERANCE)


@pytest.mark.heavy
def test_infer_onnxruntime_rejects_reduced_precision(
    exported: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    image = _write_png(tmp_path / "a.png", 1)
    argv = ["infer", "--checkpoint", str(exported), str(image), "--out", str(tmp_path / "o")]
    assert main([*argv, "--backend", "onnxruntime", "--precision", "bf16"]) == 2
    assert "float32 export only" in capsys.readouterr().err


def test_export_onnx_cli_errors_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        main(
            [
                "export",
                "onnx",
                "--checkpoint",
                str(tmp_path / "missing"),
                "--out",
                str(tmp_path / "out"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert err.startswith("covio export onnx: error:") and err.count("\n") == 1, err
    assert "missing" in err
    assert (
        main(
            [
                "export",
                "onnx",
                "--checkpoint",
                "shipped",
                "--out",
                str(tmp_path / "out"),
                "--opset",
                "7",
            ]
        )
        == 1
    )
    assert "opset must be in 18.." in capsys.readouterr().err


@pytest.mark.heavy
def test_export_onnx_cli_writes_a_folder_that_infer_reads(
    shipped: Networks, exported: Path
) -> None:
    loaded = OnnxNetworks(exported, threads=1)
    assert loaded.config == shipped.config
    h, w = shipped.config.height, shipped.config.width
    disparity, depth_m = loaded.depth(np.full((2, 3, h, w), 0.5, np.float32))
    assert disparity.shape == depth_m.shape == (2, 1, h, w)
    np.testing.assert_allclose(depth_m, shipped.config.min_depth_m / disparity, rtol=1e-5)


# ----------------------------------------------------------------------------- ROS 2 bags
def _pose(angle: float, position: tuple[float, float, float]) -> np.ndarray:
    """A camera turning about its y (down) axis, at ``position``."""
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = position
    return T


def _run_dir(root: Path, frames: int = 8) -> Path:
    """Two sequences: ``00_turn`` with ground truth and two depth maps, ``01_plain`` with
    neither."""
    run = root / "run"
    turn = SequenceRecord("turn")
    plain = SequenceRecord("plain")
    for i in range(frames):
        estimate = _pose(0.05 * i, (0.1 * i, 0.01 * i, 1.2 * i))
        gt = _pose(0.06 * i, (0.12 * i, 0.0, 1.1 * i))
        row = {"frame": float(i)}
        turn.add(i, estimate, 1.5 + 0.1 * i, row, gt)
        plain.add(i, _pose(-0.02 * i, (0.0, 0.0, 0.5 * i)), 0.05 * i, row)
    write_sequence_folder(run, "00_turn", turn, {})
    write_sequence_folder(run, "01_plain", plain, {})
    depth_dir = run / "00_turn" / "depth"
    depth_dir.mkdir()
    for frame_row in (0, min(3, frames - 1)):
        depth_m = np.full((4, 6), 2.0 + frame_row, np.float32)
        np.save(depth_dir / f"{frame_row:06d}.npy", depth_m)
    return run


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("bags")
    run = _run_dir(root)
    summaries = export_ros2bag(run, root / "out")
    assert [s.sequence for s in summaries] == ["00_turn", "01_plain"]
    return run, root / "out"


def _assert_same_poses(got: np.ndarray, expected: np.ndarray) -> None:
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=1e-9, rtol=0)


def test_bag_reads_back_with_rosbags_to_the_tum_poses(bags: tuple[Path, Path]) -> None:
    run, out = bags
    for name in ("00_turn", "01_plain"):
        tum = read_tum(run / name / "trajectory_tum.txt")
        stamps, poses = read_odometry(out / name)
        _assert_same_poses(poses, tum.poses)
        assert tum.timestamps_s is not None
        np.testing.assert_allclose(stamps, tum.timestamps_s, atol=1e-9, rtol=0)
    gt = read_tum(run / "00_turn" / "gt_tum.txt")
    _, gt_poses = read_odometry(out / "00_turn", GROUND_TRUTH_TOPIC)
    _assert_same_poses(gt_poses, gt.poses)


def test_bag_topics_counts_frames_and_depth(bags: tuple[Path, Path]) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from covio.evaluation.formats import quaternion_to_matrix

    run, out = bags
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out / "00_turn") as reader:
        topics = {topic: info.msgcount for topic, info in reader.topics.items()}
        assert topics == {
            ODOMETRY_TOPIC: 8,
            "/tf": 8,
            "/tf_static": 1,
            GROUND_TRUTH_TOPIC: 8,
            DEPTH_TOPIC: 2,
        }
        assert {c.topic: c.msgtype for c in reader.connections}[DEPTH_TOPIC] == (
            "sensor_msgs/msg/Image"
        )
        tum = read_tum(run / "00_turn" / "trajectory_tum.txt")
        R = np.eye(4)
        R[:3, :3] = R_BODY_OPTICAL
        depth_rows, tf_row = [], 0
        for conn, stamp, raw in reader.messages():
            msg: Any = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/tf_static":
                frames = {(t.header.frame_id, t.child_frame_id) for t in msg.transforms}
                assert frames == {("odom", "odom_optical"), ("base_link", "camera_optical")}
            elif conn.topic == "/tf":
                (t,) = msg.transforms
                assert (t.header.frame_id, t.child_frame_id) == ("odom", "base_link")
                q, p = t.transform.rotation, t.transform.translation
                T = np.eye(4)
                T[:3, :3] = quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))
                T[:3, 3] = [p.x, p.y, p.z]
                # base_link in odom (body axes) is the camera pose seen through the axis change
                np.testing.assert_allclose(T, R @ tum.poses[tf_row] @ R.T, atol=1e-9)
                tf_row += 1
            elif conn.topic == ODOMETRY_TOPIC:
                assert (msg.header.frame_id, msg.child_frame_id) == (
                    "odom_optical",
                    "camera_optical",
                )
                assert not np.any(msg.pose.covariance) and not np.any(msg.twist.covariance)
            elif conn.topic == DEPTH_TOPIC:
                assert (msg.encoding, msg.height, msg.width, msg.step) == ("32FC1", 4, 6, 24)
                depth = np.frombuffer(msg.data.tobytes(), dtype="<f4").reshape(4, 6)
                depth_rows.append(float(depth[0, 0]))
                assert stamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert depth_rows == [2.0, 5.0]
    with Reader(out / "01_plain") as reader:
        assert set(reader.topics) == {ODOMETRY_TOPIC, "/tf", "/tf_static"}
        assert (out / "01_plain" / "01_plain.mcap").is_file()


def test_bag_reads_back_with_evo_to_the_tum_poses(bags: tuple[Path, Path]) -> None:
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    run, out = bags
    for name, topic, tum_file in (
        ("00_turn", ODOMETRY_TOPIC, "trajectory_tum.txt"),
        ("00_turn", GROUND_TRUTH_TOPIC, "gt_tum.txt"),
        ("01_plain", ODOMETRY_TOPIC, "trajectory_tum.txt"),
    ):
        expected = file_interface.read_tum_trajectory_file(str(run / name / tum_file))
        with Reader(out / name) as reader:
            got = file_interface.read_bag_trajectory(reader, topic)
        _assert_same_poses(np.stack(got.poses_se3), np.stack(expected.poses_se3))
        _assert_same_poses(np.stack(got.poses_se3), read_tum(run / name / tum_file).poses)
        np.testing.assert_allclose(got.timestamps, expected.timestamps, atol=1e-9, rtol=0)


def test_evo_traj_command_reads_the_bag(bags: tuple[Path, Path], tmp_path: Path) -> None:
    evo_traj = Path(sys.executable).with_name("evo_traj")
    if not evo_traj.is_file():
        pytest.skip(f"evo_traj not installed beside {sys.executable}")
    _, out = bags
    result = subprocess.run(
        [str(evo_traj), "bag2", str(out / "00_turn"), ODOMETRY_TOPIC, "--save_as_tum"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={"HOME": str(tmp_path), "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"},
    )
    assert result.returncode == 0, result.stderr
    (saved,) = tmp_path.glob("*.tum")
    _assert_same_poses(
        read_tum(saved).poses, read_tum(bags[0] / "00_turn" / "trajectory_tum.txt").poses
    )


def test_bag_sqlite3_storage_and_no_overwrite(tmp_path: Path) -> None:
    run = _run_dir(tmp_path, frames=3)
    export_ros2bag(run, tmp_path / "out", storage="sqlite3")
    assert (tmp_path / "out" / "01_plain" / "01_plain.db3").is_file()
    _, poses = read_odometry(tmp_path / "out" / "01_plain")
    _assert_same_poses(poses, read_tum(run / "01_plain" / "trajectory_tum.txt").poses)
    with pytest.raises(ValueError, match="exists already"):
        export_ros2bag(run, tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["00_turn", "01_plain"]


def test_export_ros2bag_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = _run_dir(tmp_path, frames=3)
    assert main(["export", "ros2bag", str(run), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "00_turn" in printed and "/covio/odometry 3" in printed
    assert (
        main(["export", "ros2bag", str(tmp_path / "nothing"), "--out", str(tmp_path / "o2")]) == 1
    )
    err = capsys.readouterr().err
    assert err.startswith("covio export ros2bag: error:") and err.count("\n") == 1, err
    (tmp_path / "kitti_only" / "00_a").mkdir(parents=True)
    (run / "00_turn" / "trajectory_kitti.txt").rename(
        tmp_path / "kitti_only/00_a/trajectory_kitti.txt"
    )
    assert (
        main(["export", "ros2bag", str(tmp_path / "kitti_only"), "--out", str(tmp_path / "o4")])
        == 1
    )
    assert "no trajectory_tum.txt" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["export", "ros2bag", str(tmp_path / "empty"), "--out", str(tmp_path / "o3")]) == 1
    assert "no sequence folder" in capsys.readouterr().err
