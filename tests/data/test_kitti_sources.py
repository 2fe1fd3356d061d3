"""KITTI odometry: the real excerpt (sequence 06), OXTS fixtures, copy-oxts, P2 handling."""

from __future__ import annotations

import datetime as dt
import itertools
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from covio.data import DataError, Resized, open_source
from covio.data.gating import gate_sequence, imu_distance_m
from covio.data.kitti import KittiSequence
from covio.data.kitti_raw import ODOMETRY_TO_RAW, OXTS_COLUMNS, copy_oxts, read_oxts

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
EXCERPT = SHARED / "kitti_odometry_excerpt"
needs_excerpt = pytest.mark.skipif(
    not EXCERPT.is_dir(), reason=f"shared data not present ({EXCERPT})"
)


@pytest.mark.needs_shared
@needs_excerpt
def test_excerpt_needs_explicit_options() -> None:
    with pytest.raises(DataError, match=r"times\.txt.*nominal_rate_hz") as info:
        KittiSequence(EXCERPT, "06")
    assert "sequences/06" in str(info.value)
    with pytest.raises(DataError, match=r"no IMU data.*speed_from_poses"):
        KittiSequence(EXCERPT, "06", nominal_rate_hz=10)
    with pytest.raises(DataError, match="image_2: image folder not found"):
        KittiSequence(EXCERPT, "06", camera="image_2")


@pytest.mark.needs_shared
@needs_excerpt
def test_excerpt_loads_with_nominal_rate_and_pose_speed() -> None:
    with pytest.warns(UserWarning, match="ground-truth poses"):
        seq = KittiSequence(EXCERPT, "06", nominal_rate_hz=10, speed_from_poses=True)
    assert len(seq) == 51 and seq.camera == "image_0"
    np.testing.assert_allclose(seq.timestamps_s, np.arange(51) * 0.1)
    np.testing.assert_allclose(
        seq.intrinsics, [[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]]
    )
    frame = seq[0]
    assert frame.image.shape == (370, 1226, 3) and frame.image.dtype == np.uint8
    # Grayscale replicated to RGB, pixel for pixel.
    with Image.open(EXCERPT / "sequences/06/image_0/000000.png") as img:
        gray = np.asarray(img)
    np.testing.assert_array_equal(frame.image[..., 0], gray)
    np.testing.assert_array_equal(frame.image[..., 2], gray)
    # Poses: row 2 of poses/06.txt.
    last = seq[50]
    np.testing.assert_allclose(seq[1].pose[:3, 3], [-1.401751e-02, -2.820321e-02, 1.198998e00])
    np.testing.assert_allclose(seq[0].pose, np.eye(4), atol=1e-9)
    # Speed from poses integrates to the 59.9 m driven.
    frames = list(seq)
    total = sum(imu_distance_m(a, b) for a, b in itertools.pairwise(frames))
    path_length = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1).sum()
    assert path_length == pytest.approx(59.9, abs=0.1)
    assert total == pytest.approx(path_length, rel=0.01)
    kept = list(gate_sequence(frames, 0.2))
    assert len(kept) == 51  # ~1.2 m per frame: every frame passes the 0.2 m gate
    assert last.timestamp_s == pytest.approx(5.0)


@pytest.mark.needs_shared
@needs_excerpt
def test_excerpt_resized_to_network_resolution() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seqs = open_source(
            EXCERPT, height=192, width=640, nominal_rate_hz=10, speed_from_poses=True
        )
    assert isinstance(seqs, list) and len(seqs) == 1
    seq = seqs[0]
    assert isinstance(seq, Resized)
    frame = seq[3]
    assert frame.image.shape == (192, 640, 3)
    sx, sy = 640 / 1226, 192 / 370
    np.testing.assert_allclose(frame.intrinsics[0, 0], 707.0912 * sx)
    np.testing.assert_allclose(frame.intrinsics[1, 1], 707.0912 * sy)
    np.testing.assert_allclose(frame.intrinsics[0, 2], (601.8873 + 0.5) * sx - 0.5)
    np.testing.assert_allclose(frame.intrinsics[1, 2], (183.1104 + 0.5) * sy - 0.5)
    assert frame.pose is not None and len(seq) == 51


# --- fixtures in the official layout -------------------------------------------------------


def _write_odometry(root: Path, seq: str, n: int, *, colour: bool = True) -> None:
    seq_dir = root / "sequences" / seq
    cam = "image_2" if colour else "image_0"
    (seq_dir / cam).mkdir(parents=True)
    rng = np.random.default_rng(0)
    for k in range(n):
        shape = (8, 12, 3) if colour else (8, 12)
        Image.fromarray(rng.integers(0, 255, shape, dtype=np.uint8)).save(
            seq_dir / cam / f"{k:06d}.png"
        )
    K = "7.0e+02 0 6.0 0 0 7.0e+02 4.0 0 0 0 1 0"
    P2 = "7.0e+02 0 6.0 4.4e+01 0 7.0e+02 4.0 0 0 0 1 0"  # t = 44/700 m along x
    (seq_dir / "calib.txt").write_text(f"P0: {K}\nP1: {K}\nP2: {P2}\nP3: {P2}\nTr: {K}\n")
    (seq_dir / "times.txt").write_text("".join(f"{k * 0.1036:.6e}\n" for k in range(n)))
    (root / "poses").mkdir(exist_ok=True)
    rows = [f"1 0 0 0 0 1 0 0 0 0 1 {k * 1.0}\n" for k in range(n)]
    (root / "poses" / f"{seq}.txt").write_text("".join(rows))


def _write_oxts(folder: Path, n: int, t0: dt.datetime, speed: float = 10.0) -> None:
    (folder / "data").mkdir(parents=True)
    lines = []
    for k in range(n):
        t = t0 + dt.timedelta(seconds=0.1036 * k)
        lines.append(t.strftime("%Y-%m-%d %H:%M:%S.%f") + "000")
        values = dict.fromkeys(OXTS_COLUMNS, 0.0)
        values.update(vf=speed * 0.8, vl=speed * 0.6, vu=0.0, au=9.81, af=0.5, wu=0.2)
        (folder / "data" / f"{k:010d}.txt").write_text(
            " ".join(f"{values[c]:.6f}" for c in OXTS_COLUMNS) + "\n"
        )
    (folder / "timestamps.txt").write_text("\n".join(lines) + "\n")


def test_oxts_next_to_sequence(tmp_path: Path) -> None:
    _write_odometry(tmp_path, "04", 5)
    _write_oxts(tmp_path / "sequences/04/oxts", 5, dt.datetime(2011, 9, 30, 12, 0, 0))
    seq = KittiSequence(tmp_path, "04")
    assert seq.camera == "image_2" and seq.imu_source.startswith("OXTS")
    frame = seq[2]
    np.testing.assert_allclose(frame.imu.speed_mps, 10.0)
    np.testing.assert_allclose(frame.imu.timestamps_s, [0.2072], atol=1e-6)
    # forward/left/up -> camera x right, y down, z forward
    np.testing.assert_allclose(frame.imu.linear_acceleration_mps2[0], [0.0, -9.81, 0.5])
    np.testing.assert_allclose(frame.imu.angular_velocity_radps[0], [0.0, -0.2, 0.0])
    # P2 intrinsics and the pose moved to camera 2 (44/700 m to the right of camera 0).
    np.testing.assert_allclose(frame.intrinsics[0, 2], 6.0)
    np.testing.assert_allclose(frame.pose[:3, 3], [-44 / 700, 0.0, 2.0], atol=1e-12)
    assert imu_distance_m(seq[0], seq[1]) == pytest.approx(1.036)


def test_raw_root_mapping_and_copy(tmp_path: Path) -> None:
    odometry, raw = tmp_path / "odometry", tmp_path / "raw"
    drive = ODOMETRY_TO_RAW["04"]
    assert drive is not None and drive.name == "2011_09_30_drive_0016_sync"
    assert ODOMETRY_TO_RAW["03"] is None and ODOMETRY_TO_RAW["08"].start_frame == 1100
    n = drive.frames
    assert n == 271
    _write_odometry(odometry, "04", n, colour=False)
    _write_oxts(raw / drive.date / drive.name / "oxts", n, dt.datetime(2011, 9, 30, 12, 0, 0))
    seq = KittiSequence(odometry, "04", raw_root=raw)
    assert len(seq) == n and "2011_09_30_drive_0016_sync" in seq.imu_source
    with pytest.raises(DataError, match="no IMU data"):
        KittiSequence(odometry, "04")
    outcome = copy_oxts(raw, odometry, ["03", "04", "05"])
    assert outcome["03"].startswith("skipped: sequence 03 has no raw data")
    assert outcome["04"].startswith("copied 271")
    assert "not found" in outcome["05"]
    record = read_oxts(odometry / "sequences/04/oxts")
    assert len(record.timestamps_s) == n
    seq = KittiSequence(odometry, "04")
    assert seq.imu_source.startswith("OXTS") and len(seq) == n
    assert copy_oxts(raw, odometry, ["04"])["04"].startswith("skipped: ")


def test_kitti_errors_and_skips(tmp_path: Path) -> None:
    _write_odometry(tmp_path, "05", 6)
    _write_oxts(tmp_path / "sequences/05/oxts", 6, dt.datetime(2011, 9, 30, 12, 0, 0))
    (tmp_path / "sequences/05/image_2/000003.png").write_bytes(b"not a png")
    seq = KittiSequence(tmp_path, "05")
    with pytest.raises(DataError, match="unreadable image") as info:
        seq[3]
    assert info.value.frame == 3 and "000003.png" in str(info.value)
    with pytest.warns(UserWarning, match="skipped 1"):
        seq = KittiSequence(tmp_path, "05", on_error="skip")
    assert len(seq) == 5 and seq.skipped.counts == {"unreadable image": 1}
    assert list(seq.frame_numbers) == [0, 1, 2, 4, 5]
    times = tmp_path / "sequences/05/times.txt"
    times.write_text("0\n0.1\n0.1\n0.3\n0.4\n0.5\n")
    with pytest.raises(DataError, match="duplicate timestamp") as info:
        KittiSequence(tmp_path, "05")
    assert info.value.frame == 2
