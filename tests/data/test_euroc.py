"""EuRoC / ASL layout: the real V1_01 excerpt, and a small written fixture."""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from covio.data import DataError, open_source
from covio.data.euroc import EurocSequence
from covio.data.gating import gate_sequence, imu_distance_m

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
EXCERPT = SHARED / "euroc_v1_01_excerpt"
needs_excerpt = pytest.mark.skipif(
    not EXCERPT.is_dir(), reason=f"shared data not present ({EXCERPT})"
)


@pytest.mark.needs_shared
@needs_excerpt
def test_euroc_excerpt() -> None:
    seq = open_source(EXCERPT)
    assert isinstance(seq, EurocSequence) and len(seq) == 20
    t = seq.timestamps_s
    assert t[0] == pytest.approx(1403715273.262142976, abs=1e-6)
    np.testing.assert_allclose(np.diff(t), 0.05, atol=1e-6)  # 20 Hz
    np.testing.assert_allclose(
        seq.intrinsics, [[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1]]
    )
    assert seq.distortion is not None and seq.distortion.model == "radtan"
    frame = seq[10]
    assert frame.image.shape == (480, 752, 3) and frame.mask is not None
    # 200 Hz IMU: 10 samples per 20 Hz frame, in the camera frame (gravity along -y: camera
    # looks forward, y down).
    assert len(frame.imu) == 10
    accel = frame.imu.linear_acceleration_mps2.mean(axis=0)
    assert np.linalg.norm(accel) == pytest.approx(9.8, abs=0.15)
    assert accel[1] < -8.5
    # Speed from the ground-truth velocity: the drone barely moves before take-off.
    assert np.all(frame.imu.speed_mps < 0.02)
    frames = list(seq)
    total = sum(imu_distance_m(a, b) for a, b in itertools.pairwise(frames))
    assert 0 < total < 0.02
    assert len(list(gate_sequence(frames, 0.2))) == 1  # only the first frame passes
    # Poses: T_world_cam from ground truth and T_BS; camera z is roughly horizontal.
    assert frame.pose is not None and abs(frame.pose[2, 2]) < 0.5


def _write_asl(root: Path, n: int = 8, *, with_gt: bool = True) -> Path:
    mav0 = root / "mav0"
    (mav0 / "cam0" / "data").mkdir(parents=True)
    (mav0 / "imu0").mkdir()
    t0 = 1_000_000_000_000_000_000
    cam_ns = [t0 + k * 50_000_000 for k in range(n)]
    rows = ["#timestamp [ns],filename"]
    for k, ns in enumerate(cam_ns):
        Image.fromarray(np.full((16, 20), 10 * k, np.uint8)).save(mav0 / "cam0/data" / f"{ns}.png")
        rows.append(f"{ns},{ns}.png")
    (mav0 / "cam0/data.csv").write_text("\n".join(rows) + "\n")
    (mav0 / "cam0/sensor.yaml").write_text(
        "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n"
        "  data: [0, 0, 1, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0, 1]\n"
        "rate_hz: 20\nresolution: [20, 16]\ncamera_model: pinhole\n"
        "intrinsics: [15.0, 15.0, 9.5, 7.5]\ndistortion_model: radial-tangential\n"
        "distortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
    )
    imu_rows = ["#timestamp [ns],w_RS_S_x,w_RS_S_y,w_RS_S_z,a_RS_S_x,a_RS_S_y,a_RS_S_z"]
    for ns in range(cam_ns[0] - 10_000_000, cam_ns[-1] + 10_000_001, 5_000_000):
        imu_rows.append(f"{ns},0.1,0.0,0.0,0.0,0.0,9.81")
    (mav0 / "imu0/data.csv").write_text("\n".join(imu_rows) + "\n")
    (mav0 / "imu0/sensor.yaml").write_text(
        "%YAML:1.0\nT_BS:\n  data: [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n"
    )
    if with_gt:
        gt = mav0 / "state_groundtruth_estimate0"
        gt.mkdir()
        lines = ["#timestamp, p_RS_R_x [m], ..."]
        for ns in range(cam_ns[0] - 20_000_000, cam_ns[-1] + 20_000_001, 10_000_000):
            x = 2.0 * (ns - t0) * 1e-9
            lines.append(f"{ns},{x},0,1,1,0,0,0,2.0,0,0,0,0,0,0,0,0")
        (gt / "data.csv").write_text("\n".join(lines) + "\n")
    return mav0


def test_asl_fixture_values_units_and_frames(tmp_path: Path) -> None:
    _write_asl(tmp_path)
    seq = EurocSequence(tmp_path)
    assert len(seq) == 8 and seq.undistorter is None  # zero distortion: no remap
    frame = seq[3]
    assert frame.image[0, 0, 0] == 30
    np.testing.assert_allclose(frame.imu.speed_mps, 2.0)
    # Body x forward, z up; camera z = body x, camera y = -body z.
    np.testing.assert_allclose(frame.imu.linear_acceleration_mps2[0], [0.0, -9.81, 0.0], atol=1e-12)
    np.testing.assert_allclose(frame.imu.angular_velocity_radps[0], [0.0, 0.0, 0.1], atol=1e-12)
    assert imu_distance_m(seq[2], seq[3]) == pytest.approx(0.1, rel=1e-5)  # float64 epoch s
    np.testing.assert_allclose(frame.pose[:3, 3], [2.0 * 0.15, 0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(frame.pose[:3, 2], [1.0, 0.0, 0.0], atol=1e-9)  # looks along x
    assert [i for i, _, _ in gate_sequence(seq, 0.19)] == [0, 2, 4, 6]  # 0.1 m per frame


def test_asl_errors_and_options(tmp_path: Path) -> None:
    mav0 = _write_asl(tmp_path, with_gt=False)
    with pytest.raises(DataError, match="speed_from_imu"):
        EurocSequence(tmp_path)
    with pytest.warns(UserWarning, match="IMU integration"):
        seq = EurocSequence(tmp_path, speed_from_imu=True)
    # The fixture's gyro turns while its accelerometer does not: integration drifts slowly.
    assert np.all(seq[5].imu.speed_mps < 0.05)
    # A missing image names the file and frame.
    name = sorted((mav0 / "cam0/data").iterdir())[4]
    moved = tmp_path / "moved.png"
    shutil.move(name, moved)
    with pytest.raises(DataError, match="image file not found") as info:
        EurocSequence(tmp_path, speed_from_imu=True)
    assert info.value.frame == 4 and name.name in str(info.value)
    with pytest.warns(UserWarning):
        seq = EurocSequence(tmp_path, speed_from_imu=True, on_error="skip")
    assert len(seq) == 7 and seq.skipped.counts["unreadable image"] == 1
    shutil.move(moved, name)
    # Frames beyond the IMU: no coverage.
    imu = mav0 / "imu0/data.csv"
    lines = imu.read_text().splitlines()
    imu.write_text("\n".join(lines[:-12]) + "\n")
    with pytest.raises(DataError, match="no IMU coverage") as info:
        EurocSequence(tmp_path, speed_from_imu=True)
    assert info.value.frame == 7
