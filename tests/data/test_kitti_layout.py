"""Writing a sequence into the KITTI odometry layout and reading it back."""

from __future__ import annotations

import numpy as np
import pytest

from covio.data import DataError, KittiSequence, read_imu_csv, write_kitti_sequence
from covio.data.imu import ImuStream, split_imu_by_frames, write_imu_csv
from covio.synth import SyntheticSequence


@pytest.fixture(scope="module")
def synthetic() -> SyntheticSequence:
    return SyntheticSequence("night_city", frames=12, height=48, width=160, seed=11)


def test_round_trip_through_the_kitti_layout(tmp_path, synthetic) -> None:
    seq_dir = write_kitti_sequence(
        synthetic, tmp_path, "04", metadata=synthetic.metadata(), imu=synthetic.imu_stream
    )
    for rel in (
        "image_2/000000.png",
        "image_2/000011.png",
        "depth_2/000005.png",
        "calib.txt",
        "times.txt",
        "imu.csv",
        "covio.yaml",
    ):
        assert (seq_dir / rel).is_file(), rel
    assert (tmp_path / "poses" / "04.txt").is_file()

    back = KittiSequence(tmp_path, "04")
    assert len(back) == len(synthetic)
    assert back.name == synthetic.name and back.domain == "night_city"
    assert back.metadata["seed"] == 11
    np.testing.assert_allclose(back.timestamps_s, synthetic.timestamps_s, atol=1e-9)
    for k in (0, 5, 11):
        a, b = synthetic[k], back[k]
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_allclose(b.intrinsics, a.intrinsics, rtol=1e-11)
        np.testing.assert_allclose(b.pose, a.pose, atol=1e-8)
        # Depth is stored as metres * 256 in 16 bits: exact to 1/512 m within 255 m.
        near = (a.depth > 0) & (a.depth < 255)
        np.testing.assert_allclose(b.depth[near], a.depth[near], atol=1 / 512 + 1e-6)
        assert np.all(b.depth[a.depth == 0] == 0)
        np.testing.assert_allclose(b.imu.timestamps_s, a.imu.timestamps_s, atol=1e-9)
        np.testing.assert_allclose(b.imu.speed_mps, a.imu.speed_mps, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(
            b.imu.angular_velocity_radps, a.imu.angular_velocity_radps, rtol=1e-6, atol=1e-9
        )


def test_missing_and_broken_files_are_named(tmp_path, synthetic) -> None:
    seq_dir = write_kitti_sequence(synthetic, tmp_path, "00")
    with pytest.raises(DataError, match="sequence folder not found"):
        KittiSequence(tmp_path, "01")
    times = (seq_dir / "times.txt").read_text().splitlines()
    (seq_dir / "times.txt").write_text("\n".join(times[:-1]) + "\n")
    with pytest.raises(DataError, match="11 timestamps for 12 images") as info:
        KittiSequence(tmp_path, "00")
    assert "times.txt" in str(info.value)
    times[3] = times[2]
    (seq_dir / "times.txt").write_text("\n".join(times) + "\n")
    with pytest.raises(DataError, match=r"duplicate|increase strictly") as info:
        KittiSequence(tmp_path, "00")
    assert info.value.frame == 3
    times[3] = "abc"
    (seq_dir / "times.txt").write_text("\n".join(times) + "\n")
    with pytest.raises(DataError, match="line 4: not a number"):
        KittiSequence(tmp_path, "00")


def test_bad_pose_line_and_unreadable_image(tmp_path, synthetic) -> None:
    seq_dir = write_kitti_sequence(synthetic, tmp_path, "00")
    poses = tmp_path / "poses" / "00.txt"
    lines = poses.read_text().splitlines()
    lines[6] = " ".join(lines[6].split()[:11])
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="line 7: expected 12 values") as info:
        KittiSequence(tmp_path, "00")
    assert "00.txt" in str(info.value)
    poses.unlink()
    (seq_dir / "image_2" / "000004.png").write_bytes(b"not a png")
    seq = KittiSequence(tmp_path, "00")
    assert seq[3].pose is None
    with pytest.raises(DataError, match="unreadable image") as info:
        seq[4]
    assert "000004.png" in str(info.value) and "frame 4" in str(info.value)


def test_missing_imu_is_a_clear_error(tmp_path, synthetic) -> None:
    seq_dir = write_kitti_sequence(synthetic, tmp_path, "00")
    (seq_dir / "imu.csv").unlink()
    with pytest.raises(DataError, match="no IMU data"):
        KittiSequence(tmp_path, "00")


def test_imu_csv_round_trip_and_errors(tmp_path) -> None:
    stream = ImuStream(
        np.array([0.0, 0.01, 0.02]), np.array([1.0, 1.5, 2.0]), np.zeros((3, 3)), np.ones((3, 3))
    )
    path = tmp_path / "imu.csv"
    write_imu_csv(path, stream)
    back = read_imu_csv(path)
    np.testing.assert_allclose(back.speed_mps, stream.speed_mps)
    np.testing.assert_allclose(back.linear_acceleration_mps2, 1.0)
    path.write_text("timestamp_s,speed_mps\n0.0,1.0\n0.1,x\n")
    with pytest.raises(DataError, match="line 3: not a number") as info:
        read_imu_csv(path)
    assert info.value.field == "speed_mps"
    path.write_text("timestamp_s,speed_mps\n0.1,1.0\n0.1,1.0\n")
    with pytest.raises(DataError, match="line 3: timestamps must increase"):
        read_imu_csv(path)
    path.write_text("timestamp_s,speed_mps,gyro_x_radps\n0.1,1.0,0.0\n")
    with pytest.raises(DataError, match="must come together"):
        read_imu_csv(path)


def test_split_imu_by_frames_rule_and_coverage() -> None:
    stream = ImuStream(np.arange(0.0, 1.001, 0.05), np.arange(21, dtype=float))
    parts = split_imu_by_frames(stream, np.array([0.0, 0.1, 0.5, 1.0]))
    np.testing.assert_allclose(parts[0].timestamps_s, [0.0])
    np.testing.assert_allclose(parts[1].timestamps_s, [0.05, 0.1])
    np.testing.assert_allclose(parts[2].timestamps_s[[0, -1]], [0.15, 0.5])
    with pytest.raises(DataError, match="no IMU coverage") as info:
        split_imu_by_frames(stream, np.array([0.0, 5.0]))
    assert info.value.frame == 1
