"""Folder, Cityscapes and Oxford RobotCar fixtures in their official layouts; format detection."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from covio.data import DataError, detect_format, open_source
from covio.data.cityscapes import CityscapesSequence, cityscapes_sequences
from covio.data.folder import FolderSequence
from covio.data.gating import gate_sequence, imu_distance_m
from covio.data.robotcar import RobotCarSequence

K_TEXT = "fx: 20.0\nfy: 22.0\ncx: 15.5\ncy: 11.5\nwidth: 32\nheight: 24\n"


def _image(k: int, shape: tuple[int, ...] = (24, 32, 3)) -> np.ndarray:
    return np.random.default_rng(k).integers(0, 256, shape, dtype=np.uint8)


def _write_folder(root: Path, n: int = 5) -> None:
    (root / "images").mkdir(parents=True)
    rows = ["filename,timestamp_s,speed_mps"]
    for k in range(n):
        Image.fromarray(_image(k)).save(
            root / "images" / f"{k:04d}.jpg" if k == 0 else root / "images" / f"{k:04d}.png"
        )
        name = f"images/{k:04d}.jpg" if k == 0 else f"images/{k:04d}.png"
        rows.append(f"{name},{100 + 0.25 * k},{1.0 + k}")
    (root / "frames.csv").write_text("\n".join(rows) + "\n")
    (root / "intrinsics.yaml").write_text(K_TEXT)


def test_folder(tmp_path: Path) -> None:
    _write_folder(tmp_path)
    assert detect_format(tmp_path) == "folder"
    seq = open_source(tmp_path)
    assert isinstance(seq, FolderSequence) and len(seq) == 5
    np.testing.assert_array_equal(seq[2].image, _image(2))
    np.testing.assert_allclose(seq.intrinsics, [[20, 0, 15.5], [0, 22, 11.5], [0, 0, 1]])
    np.testing.assert_allclose(seq.timestamps_s, 100 + 0.25 * np.arange(5))
    # Speeds 2 and 3 m/s over 0.25 s: trapezoid = 0.625 m.
    assert imu_distance_m(seq[1], seq[2]) == pytest.approx(0.625)
    small = open_source(tmp_path, height=12, width=16)
    frame = small[1]
    assert frame.image.shape == (12, 16, 3)
    np.testing.assert_allclose(frame.intrinsics[0, 0], 10.0)
    np.testing.assert_allclose(frame.intrinsics[0, 2], 7.5)


def test_folder_errors(tmp_path: Path) -> None:
    _write_folder(tmp_path)
    csv_path = tmp_path / "frames.csv"
    lines = csv_path.read_text().splitlines()
    lines[3] = lines[3].replace("100.5", "100.25")  # duplicate of row 2's time
    csv_path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="duplicate timestamp") as info:
        FolderSequence(tmp_path)
    assert info.value.frame == 2 and "frames.csv" in str(info.value)
    with pytest.warns(UserWarning, match="skipped 1"):
        seq = FolderSequence(tmp_path, on_error="skip")
    assert len(seq) == 4 and seq.skipped.counts == {"bad timestamp": 1}
    (tmp_path / "intrinsics.yaml").write_text("fx: 20\nfy: 22\ncx: 15.5\n")
    with pytest.raises(DataError, match="field 'cy'"):
        FolderSequence(tmp_path)


def test_folder_with_distortion_is_undistorted(tmp_path: Path) -> None:
    _write_folder(tmp_path, n=2)
    (tmp_path / "intrinsics.yaml").write_text(
        K_TEXT + "distortion_model: radtan\ndistortion_coefficients: [-0.2, 0.05, 0.0, 0.0]\n"
    )
    seq = FolderSequence(tmp_path)
    frame = seq[1]
    assert frame.mask is not None and frame.mask.shape == (24, 32)
    assert not np.array_equal(frame.image, _image(1))


# --- Cityscapes ------------------------------------------------------------------------------


def _write_cityscapes(
    root: Path, frames: list[int], city: str = "aachen", seq: str = "000042"
) -> None:
    split = "train"
    dirs = {
        name: root / name / split / city
        for name in ("leftImg8bit_sequence", "vehicle_sequence", "timestamp_sequence", "camera")
    }
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    for f in frames:
        stem = f"{city}_{seq}_{f:06d}"
        Image.fromarray(_image(f, (32, 64, 3))).save(
            dirs["leftImg8bit_sequence"] / f"{stem}_leftImg8bit.png"
        )
        vehicle = {
            "gpsHeading": 0.0,
            "gpsLatitude": 50.0,
            "gpsLongitude": 6.0,
            "outsideTemperature": 10.0,
            "speed": 5.0 + 0.1 * f,
            "yawRate": 0.0,
        }
        (dirs["vehicle_sequence"] / f"{stem}_vehicle.json").write_text(json.dumps(vehicle))
        (dirs["timestamp_sequence"] / f"{stem}_timestamp.txt").write_text(
            f"{3_000_000_000 + f * 58_823_529}\n"
        )
    stem = f"{city}_{seq}_{frames[len(frames) // 2]:06d}"
    camera = {
        "extrinsic": {
            "baseline": 0.22,
            "pitch": 0.04,
            "roll": 0.0,
            "x": 1.7,
            "y": 0.0,
            "yaw": -0.01,
            "z": 1.2,
        },
        "intrinsic": {"fx": 70.0, "fy": 71.0, "u0": 31.0, "v0": 15.0},
    }
    (dirs["camera"] / f"{stem}_camera.json").write_text(json.dumps(camera))


def test_cityscapes(tmp_path: Path) -> None:
    _write_cityscapes(tmp_path, list(range(10, 16)) + list(range(30, 33)))
    assert detect_format(tmp_path) == "cityscapes"
    seqs = cityscapes_sequences(tmp_path)
    assert [len(s) for s in seqs] == [6, 3]  # runs of consecutive frames
    seq = seqs[0]
    assert seq.name == "cityscapes/train/aachen_000042_000010-000015"
    np.testing.assert_allclose(seq.timestamps_s[1] - seq.timestamps_s[0], 0.058823529)
    frame = seq[2]
    np.testing.assert_array_equal(frame.image, _image(12, (32, 64, 3)))
    np.testing.assert_allclose(frame.intrinsics, [[70, 0, 31], [0, 71, 15], [0, 0, 1]])
    np.testing.assert_allclose(frame.imu.speed_mps, 6.2)
    assert imu_distance_m(seq[0], seq[1]) == pytest.approx(0.5 * (6.0 + 6.1) * 0.058823529)
    cropped = CityscapesSequence(tmp_path, "train", "aachen", "000042", crop_bonnet=True)
    assert cropped[0].image.shape == (24, 64, 3) and cropped[0].intrinsics[1, 2] == 15.0
    assert len(list(gate_sequence(seq, 0.6))) == 3


def test_cityscapes_missing_vehicle(tmp_path: Path) -> None:
    _write_cityscapes(tmp_path, list(range(5)))
    (tmp_path / "vehicle_sequence/train/aachen/aachen_000042_000003_vehicle.json").unlink()
    with pytest.raises(DataError, match="vehicle file not found") as info:
        CityscapesSequence(tmp_path, "train", "aachen", "000042")
    assert info.value.frame == 3 and "000003_vehicle.json" in str(info.value)
    with pytest.warns(UserWarning):
        seq = CityscapesSequence(tmp_path, "train", "aachen", "000042", on_error="skip")
    assert list(seq.frame_numbers) == [0, 1, 2, 4]


# --- Oxford RobotCar -----------------------------------------------------------------------


def _write_robotcar(root: Path, n: int = 5) -> tuple[Path, np.ndarray]:
    (root / "stereo/centre").mkdir(parents=True)
    (root / "gps").mkdir()
    t0 = 1_418_132_416_000_000
    stamps = [t0 + k * 62_500 for k in range(n)]  # 16 Hz, microseconds
    H, W = 8, 10
    raws = []
    for k, s in enumerate(stamps):
        raw = _image(k, (H, W))
        raws.append(raw)
        Image.fromarray(raw).save(root / "stereo/centre" / f"{s}.png")
    (root / "stereo.timestamps").write_text("".join(f"{s} 1\n" for s in stamps))
    header = (
        "timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
        "velocity_north,velocity_east,velocity_down,roll,pitch,yaw"
    )
    rows = [header]
    rtk = [header.replace("ins_status,", "")]
    for s in range(stamps[0] - 40_000, stamps[-1] + 40_001, 20_000):  # 50 Hz
        tt = (s - t0) * 1e-6
        tail = f"51.7,-1.2,100.0,{3 * tt},{4 * tt},0.0,30U,3.0,4.0,0.0,0.0,0.0,0.9273"
        rows.append(f"{s},INS_SOLUTION_GOOD,{tail}")
        rtk.append(f"{s},{tail}")
    (root / "gps/ins.csv").write_text("\n".join(rows) + "\n")
    (root / "rtk.csv").write_text("\n".join(rtk) + "\n")
    models = root.parent / "models"
    models.mkdir()
    (models / "stereo_narrow_left.txt").write_text(
        "6.0 6.0 4.5 3.5\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"
    )
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    np.concatenate([(u + 1.0).ravel(), v.ravel()]).tofile(
        models / "stereo_narrow_left_distortion_lut.bin"
    )
    return models, np.array(raws)


def test_robotcar(tmp_path: Path) -> None:
    root = tmp_path / "2014-12-09-13-21-02"
    models, raws = _write_robotcar(root)
    assert detect_format(root) == "robotcar"
    seq = RobotCarSequence(root, models_dir=models)
    assert len(seq) == 5
    np.testing.assert_allclose(np.diff(seq.timestamps_s), 0.0625, atol=1e-6)
    frame = seq[1]
    np.testing.assert_allclose(frame.imu.speed_mps, 5.0)  # |(3, 4, 0)| m/s NED
    assert imu_distance_m(seq[0], seq[1]) == pytest.approx(5.0 * 0.0625, rel=1e-6)
    # Demosaiced GBRG: green sites (0, 2k) keep the raw value; the LUT shifts by one column.
    assert frame.image[0, 1, 1] == raws[1][0, 2]
    assert frame.mask is not None and not frame.mask[:, -1].any() and frame.mask[:, :-1].all()
    # RTK pose: heading atan2(4, 3) in NED, the camera looks along the driving direction.
    np.testing.assert_allclose(frame.pose[:3, 2], [0.6, 0.8, 0.0], atol=1e-3)
    # World origin: the first RTK sample, 40 ms before the first image.
    np.testing.assert_allclose(frame.pose[:3, 3], [3 * 0.1025, 4 * 0.1025, 0.0], atol=1e-5)
    (root / "gps/ins.csv").write_text((root / "gps/ins.csv").read_text().splitlines()[0] + "\n")
    with pytest.raises(DataError, match="no rows"):
        RobotCarSequence(root, models_dir=models)
