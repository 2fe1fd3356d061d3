"""Helpers shared by the dataset sources: image loading, error policy, coverage and interpolation.

Not public API: sources re-export what users need.
"""

from __future__ import annotations

import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from PIL import Image

from covio.data.frame import DataError

__all__ = [
    "OnError",
    "SkipLog",
    "check_on_error",
    "coverage_problems",
    "interpolate_rows",
    "load_rgb",
    "read_opencv_yaml",
    "rotation_from_quaternion_wxyz",
    "sort_problems",
]

OnError = Literal["raise", "skip"]


def check_on_error(on_error: str) -> OnError:
    """Validate an ``on_error`` option (``"raise"`` or ``"skip"``)."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    return on_error  # type: ignore[return-value]


@dataclass
class SkipLog:
    """Frames a source dropped under ``on_error="skip"``: counts per reason and the messages.

    Attributes:
        counts: reason -> number of frames skipped for it.
        messages: one line per skipped frame (file, frame and reason).
    """

    counts: Counter[str] = field(default_factory=Counter)
    messages: list[str] = field(default_factory=list)

    def add(self, reason: str, message: str) -> None:
        self.counts[reason] += 1
        self.messages.append(message)

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))

    def handle(self, error: DataError, reason: str, on_error: OnError) -> None:
        """Raise ``error`` under ``"raise"``, else record it."""
        if on_error == "raise":
            raise error
        self.add(reason, str(error))

    def warn_if_any(self, source: str) -> None:
        if self.total:
            summary = ", ".join(f"{n} {reason}" for reason, n in sorted(self.counts.items()))
            warnings.warn(f"{source}: skipped {self.total} frame(s): {summary}", stacklevel=3)


def load_rgb(path: Path) -> np.ndarray:
    """Read an image file as ``(H, W, 3)`` uint8 RGB (grayscale replicated, 16-bit scaled down).

    Raises :class:`DataError` naming the file when it is missing or unreadable.
    """
    if not path.is_file():
        raise DataError("image file not found", source=str(path), field="image")
    try:
        with Image.open(path) as img:
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                array = np.asarray(img, dtype=np.uint32)
                return np.repeat((array >> 8).astype(np.uint8)[..., None], 3, axis=2)
            return np.asarray(img.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise DataError(f"unreadable image ({exc})", source=str(path), field="image") from None


def probe_image(path: Path) -> tuple[int, int]:
    """``(H, W)`` of an image from its header only; :class:`DataError` when unreadable."""
    if not path.is_file():
        raise DataError("image file not found", source=str(path), field="image")
    try:
        with Image.open(path) as img:
            width, height = img.size
    except (OSError, ValueError) as exc:
        raise DataError(f"unreadable image ({exc})", source=str(path), field="image") from None
    return int(height), int(width)


def read_opencv_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML file that may start with OpenCV's ``%YAML:1.0`` directive (EuRoC, Kalibr)."""
    if not path.is_file():
        raise DataError("YAML file not found", source=str(path))
    text = path.read_text()
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        text = "\n".join(lines[1:])
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise DataError(f"invalid YAML ({exc})", source=str(path)) from None
    if not isinstance(data, dict):
        raise DataError("expected a mapping at the top level", source=str(path))
    return data


def sort_problems(times: np.ndarray) -> list[tuple[int, str]]:
    """``(index, message)`` for every timestamp that is not strictly after its predecessor."""
    problems = []
    for i in np.flatnonzero(np.diff(times) <= 0) + 1:
        kind = "duplicate" if times[i] == times[i - 1] else "unsorted"
        problems.append((int(i), f"{kind} timestamp {times[i]!r} after {times[i - 1]!r}"))
    return problems


def coverage_problems(
    frame_times_s: np.ndarray, sample_times_s: np.ndarray, max_gap_s: float
) -> list[tuple[int, str]]:
    """``(frame, message)`` for frames not covered by a sample stream.

    A frame is covered when it lies within ``[first - max_gap_s/2, last + max_gap_s/2]`` of the
    samples and the samples bracketing it are at most ``max_gap_s`` apart.
    """
    samples = np.asarray(sample_times_s, dtype=np.float64)
    problems: list[tuple[int, str]] = []
    if samples.size == 0:
        return [(i, "no samples at all") for i in range(len(frame_times_s))]
    half = 0.5 * max_gap_s
    right = np.searchsorted(samples, frame_times_s, side="left")
    for i, t in enumerate(np.asarray(frame_times_s, dtype=np.float64)):
        if t < samples[0] - half or t > samples[-1] + half:
            problems.append(
                (i, f"t={t:.6f} s outside the samples' span {samples[0]:.6f}..{samples[-1]:.6f} s")
            )
            continue
        j = int(right[i])
        if 0 < j < samples.size and samples[j] - samples[j - 1] > max_gap_s:
            problems.append(
                (
                    i,
                    f"t={t:.6f} s falls in a {samples[j] - samples[j - 1]:.3f} s gap "
                    f"(max {max_gap_s:.3f} s)",
                )
            )
    return problems


def interpolate_rows(
    times_s: np.ndarray, sample_times_s: np.ndarray, values: np.ndarray
) -> np.ndarray:
    """Linear interpolation of ``values`` ``(N,)`` or ``(N, D)`` at ``times_s`` (held at ends)."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        return np.interp(times_s, sample_times_s, values)
    return np.stack(
        [np.interp(times_s, sample_times_s, values[:, d]) for d in range(values.shape[1])], axis=1
    )


def rotation_from_quaternion_wxyz(q: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices from ``(..., 4)`` quaternions ``(w, x, y, z)``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def interpolate_poses(
    times_s: np.ndarray, sample_times_s: np.ndarray, positions: np.ndarray, rotations: np.ndarray
) -> np.ndarray:
    """``(N, 4, 4)`` poses at ``times_s``: positions linear, rotations by slerp (scipy)."""
    from scipy.spatial.transform import Rotation, Slerp

    t = np.clip(times_s, sample_times_s[0], sample_times_s[-1])
    slerp = Slerp(sample_times_s, Rotation.from_matrix(rotations))
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = slerp(t).as_matrix()
    T[:, :3, 3] = interpolate_rows(t, sample_times_s, positions)
    return T
