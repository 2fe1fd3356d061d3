"""KITTI and TUM trajectory files: round trips, evo interoperability, errors naming the line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from covio.evaluation import (
    EvaluationError,
    Trajectory,
    load_pair,
    read_kitti,
    read_tum,
    write_kitti,
    write_tum,
)
from covio.evaluation.formats import matrix_to_quaternion, quaternion_to_matrix

from .conftest import wiggly

IDENTITY_ROW = "1 0 0 0 0 1 0 0 0 0 1 0"


def test_kitti_round_trip(tmp_path: Path) -> None:
    trajectory = wiggly(30)
    write_kitti(tmp_path / "t.txt", trajectory)
    back = read_kitti(tmp_path / "t.txt")
    np.testing.assert_allclose(back.poses, trajectory.poses, atol=1e-8)
    assert back.timestamps_s is None


def test_tum_round_trip(tmp_path: Path) -> None:
    trajectory = Trajectory(wiggly(30).poses, 1000.0 + 0.05 * np.arange(30))
    write_tum(tmp_path / "t.tum", trajectory)
    back = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(back.poses, trajectory.poses, atol=1e-8)
    np.testing.assert_allclose(back.timestamps_s, trajectory.timestamps_s)  # type: ignore[arg-type]
    with pytest.raises(EvaluationError, match="needs timestamps"):
        write_tum(tmp_path / "x.tum", wiggly(3))


def test_quaternion_conversions_are_inverse() -> None:
    for pose in wiggly(10).poses:
        quaternion = matrix_to_quaternion(pose[:3, :3])
        np.testing.assert_allclose(quaternion_to_matrix(quaternion), pose[:3, :3], atol=1e-12)
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin 45°, cos 45°)
    rz = quaternion_to_matrix(np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]))
    np.testing.assert_allclose(rz @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_files_written_by_covio_read_back_in_evo(tmp_path: Path) -> None:
    file_interface = pytest.importorskip("evo.tools.file_interface", reason="evo missing")
    trajectory = Trajectory(wiggly(20).poses, 5.0 + 0.1 * np.arange(20))
    write_kitti(tmp_path / "t.kitti", trajectory)
    write_tum(tmp_path / "t.tum", trajectory)
    kitti = file_interface.read_kitti_poses_file(str(tmp_path / "t.kitti"))
    tum = file_interface.read_tum_trajectory_file(str(tmp_path / "t.tum"))
    np.testing.assert_allclose(np.stack(kitti.poses_se3), trajectory.poses, atol=1e-8)
    np.testing.assert_allclose(np.stack(tum.poses_se3), trajectory.poses, atol=1e-8)
    np.testing.assert_allclose(tum.timestamps, trajectory.timestamps_s)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1 0 0 0 0 1 0 0 0 0 1", "expected 12 numbers .*got 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan", "non-finite"),
        ("1 0 0 0 0 1 0 0 0 0 1 inf", "non-finite"),
        ("1 0 0 0 0 1 0 0 0 0 1 x", "not a number"),
        ("2 0 0 0 0 1 0 0 0 0 1 0", "not a rotation matrix"),
        ("1 0 0 0 0 1 0 0 0 0 -1 0", "not a rotation matrix .*det"),
    ],
)
def test_bad_kitti_lines_name_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(f"{IDENTITY_ROW}\n{IDENTITY_ROW}\n{line}\n{IDENTITY_ROW}\n")
    with pytest.raises(EvaluationError, match=f"bad.txt, line 3: {message}") as info:
        read_kitti(path)
    assert info.value.line == 3
    assert info.value.source == str(path)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("0.2 0 0 0 0 0 0", "expected 8 numbers .*got 7"),
        ("0.2 0 0 0 0 0 0 2", "quaternion is not a rotation"),
        ("0.1 0 0 0 0 0 0 1", "timestamp 0.100000000 does not increase"),
        ("0.2 0 0 nan 0 0 0 1", "non-finite"),
    ],
)
def test_bad_tum_lines_name_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    path = tmp_path / "bad.tum"
    path.write_text(f"# header\n0.1 0 0 0 0 0 0 1\n{line}\n")
    with pytest.raises(EvaluationError, match=f"bad.tum, line 3: {message}"):
        read_tum(path)


def test_length_mismatch_names_the_file(tmp_path: Path) -> None:
    write_kitti(tmp_path / "gt.txt", wiggly(10))
    write_kitti(tmp_path / "est.txt", wiggly(8))
    with pytest.raises(EvaluationError, match=r"est.txt, line 9: has 8 poses but .*has 10"):
        load_pair(tmp_path / "gt.txt", tmp_path / "est.txt")


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(EvaluationError, match=r"nope\.txt: cannot read"):
        read_kitti(tmp_path / "nope.txt")
    (tmp_path / "empty.txt").write_text("\n")
    with pytest.raises(EvaluationError, match=r"empty\.txt: no poses"):
        read_kitti(tmp_path / "empty.txt")
