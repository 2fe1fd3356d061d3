"""Trajectory files in the KITTI and TUM formats, read and written, so evo and others interoperate.

* KITTI odometry (``poses/XX.txt``): one pose per line, the 12 numbers of the top 3×4 of
  ``T_world_cam`` in row-major order, separated by whitespace; no timestamps. Blank lines are
  skipped.
* TUM RGB-D: one pose per line, ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, a unit
  quaternion in Hamilton convention, scalar last), separated by whitespace (commas are accepted
  too); lines starting with ``#`` are comments.

Every problem in a file is an :class:`~covio.evaluation.EvaluationError` naming the file and
the 1-based line: a wrong column count, a non-numeric or non-finite value, a matrix that is not
a rotation, a quaternion that is not of unit length, timestamps that do not increase.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from covio.evaluation.errors import EvaluationError
from covio.evaluation.trajectory import ROTATION_TOLERANCE, Trajectory, rotation_problem
from covio.io import atomic_write_text

__all__ = [
    "FORMATS",
    "TrajectoryFormat",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "read_kitti",
    "read_trajectory",
    "read_tum",
    "write_kitti",
    "write_trajectory",
    "write_tum",
]

TrajectoryFormat = Literal["kitti", "tum"]
FORMATS: tuple[TrajectoryFormat, ...] = ("kitti", "tum")


def quaternion_to_matrix(quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` (Hamilton) → 3×3 rotation matrix."""
    x, y, z, w = np.asarray(quaternion_xyzw, dtype=np.float64)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """3×3 rotation matrix → unit quaternion ``(x, y, z, w)`` with ``w ≥ 0``."""
    from scipy.spatial.transform import Rotation

    quaternion = Rotation.from_matrix(rotation).as_quat()
    return -quaternion if quaternion[3] < 0 else quaternion


def _numbers(line: str, path: Path, line_number: int, expected: int, what: str) -> np.ndarray:
    fields = line.replace(",", " ").split()
    if len(fields) != expected:
        raise EvaluationError(
            f"expected {expected} numbers ({what}), got {len(fields)}",
            source=path,
            line=line_number,
        )
    try:
        values = np.array([float(value) for value in fields])
    except ValueError as exc:
        raise EvaluationError(f"not a number ({exc})", source=path, line=line_number) from None
    if not np.all(np.isfinite(values)):
        raise EvaluationError("non-finite value (nan or inf)", source=path, line=line_number)
    return values


def _open_lines(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines()
    except OSError as exc:
        raise EvaluationError(
            f"cannot read trajectory file ({exc.strerror})", source=path
        ) from None
    except UnicodeDecodeError:
        raise EvaluationError("not a text file", source=path) from None


def read_kitti(path: str | Path, tolerance: float = ROTATION_TOLERANCE) -> Trajectory:
    """Read a KITTI odometry pose file → :class:`Trajectory` without timestamps."""
    path = Path(path)
    rows, line_numbers = [], []
    for line_number, line in enumerate(_open_lines(path), start=1):
        if not line.strip():
            continue
        rows.append(_numbers(line, path, line_number, 12, "a 3×4 row-major pose"))
        line_numbers.append(line_number)
    if not rows:
        raise EvaluationError("no poses in file", source=path)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :] = np.stack(rows).reshape(-1, 3, 4)
    _check_rotations(poses[:, :3, :3], path, line_numbers, tolerance)
    return Trajectory(poses, None, str(path))


def _check_rotations(
    rotations: np.ndarray, path: Path, line_numbers: list[int], tolerance: float
) -> None:
    """Raise for the first of ``rotations`` ``(N, 3, 3)`` that is not a rotation matrix."""
    gram = np.swapaxes(rotations, 1, 2) @ rotations
    bad = np.max(np.abs(gram - np.eye(3)), axis=(1, 2)) > tolerance
    bad |= np.abs(np.linalg.det(rotations) - 1.0) > tolerance
    if np.any(bad):
        index = int(np.argmax(bad))
        problem = rotation_problem(rotations[index], tolerance) or "not a rotation matrix"
        raise EvaluationError(problem, source=path, line=line_numbers[index])


def read_tum(path: str | Path, tolerance: float = ROTATION_TOLERANCE) -> Trajectory:
    """Read a TUM trajectory file → :class:`Trajectory` with timestamps (s)."""
    path = Path(path)
    poses: list[np.ndarray] = []
    times: list[float] = []
    for line_number, line in enumerate(_open_lines(path), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        values = _numbers(line, path, line_number, 8, "timestamp tx ty tz qx qy qz qw")
        norm = float(np.linalg.norm(values[4:]))
        if abs(norm - 1.0) > tolerance:
            raise EvaluationError(
                f"quaternion is not a rotation (norm {norm:.6g}, not 1)",
                source=path,
                line=line_number,
            )
        if times and values[0] <= times[-1]:
            raise EvaluationError(
                f"timestamp {values[0]:.9f} does not increase (previous {times[-1]:.9f})",
                source=path,
                line=line_number,
            )
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_matrix(values[4:] / norm)
        pose[:3, 3] = values[1:4]
        poses.append(pose)
        times.append(float(values[0]))
    if not poses:
        raise EvaluationError("no poses in file", source=path)
    return Trajectory(np.stack(poses), np.array(times), str(path))


def read_trajectory(path: str | Path, format: TrajectoryFormat = "kitti") -> Trajectory:
    """Read ``path`` in ``format`` (``kitti`` or ``tum``)."""
    if format == "kitti":
        return read_kitti(path)
    if format == "tum":
        return read_tum(path)
    raise EvaluationError(f"format must be one of {FORMATS}, got {format!r}", source=path)


def write_kitti(path: str | Path, trajectory: Trajectory) -> None:
    """Write ``trajectory`` as a KITTI pose file (atomically)."""
    rows = trajectory.poses[:, :3, :].reshape(-1, 12)
    text = "".join(" ".join(f"{value:.9e}" for value in row) + "\n" for row in rows)
    atomic_write_text(path, text)


def write_tum(path: str | Path, trajectory: Trajectory) -> None:
    """Write ``trajectory`` as a TUM file (atomically). It must carry timestamps: inventing
    times for a KITTI trajectory would let time-based association pair the wrong poses."""
    if trajectory.timestamps_s is None:
        raise EvaluationError(
            "the TUM format needs timestamps; this trajectory has none", source=path
        )
    lines = ["# timestamp tx ty tz qx qy qz qw\n"]
    for time, pose in zip(trajectory.timestamps_s, trajectory.poses, strict=True):
        values = [*pose[:3, 3], *matrix_to_quaternion(pose[:3, :3])]
        lines.append(f"{time:.9f} " + " ".join(f"{value:.9e}" for value in values) + "\n")
    atomic_write_text(path, "".join(lines))


def write_trajectory(
    path: str | Path, trajectory: Trajectory, format: TrajectoryFormat = "kitti"
) -> None:
    """Write ``trajectory`` to ``path`` in ``format`` (``kitti`` or ``tum``)."""
    if format == "kitti":
        write_kitti(path, trajectory)
    elif format == "tum":
        write_tum(path, trajectory)
    else:
        raise EvaluationError(f"format must be one of {FORMATS}, got {format!r}", source=path)
