"""One entry point for every source: :func:`open_source` (format detection) and :func:`describe`.

Formats and how a path is recognised:

=============  ==============================================================================
``bag``        a ``.bag`` / ``.db3`` / ``.mcap`` file, or a folder with ``metadata.yaml``
``kitti``      a folder with ``sequences/`` (all sequences) or a ``sequences/NN`` folder
``euroc``      a folder with ``mav0/`` (EuRoC MAV, TUM-VI), or ``mav0`` itself
``cityscapes`` a folder with ``leftImg8bit_sequence/``
``robotcar``   a folder with ``gps/ins.csv`` and ``stereo/`` or ``mono_*`` images
``folder``     a folder with ``frames.csv`` and ``intrinsics.yaml`` (see :mod:`covio.data.folder`)
=============  ==============================================================================
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from covio.data.frame import DataError, Sequence
from covio.data.transforms import Resized, bottom_crop, crop_to_aspect

__all__ = ["FORMATS", "describe", "detect_format", "open_source"]

FORMATS = ("kitti", "euroc", "folder", "bag", "cityscapes", "robotcar")


def detect_format(path: str | Path) -> str:
    """The format of ``path`` (see the module docstring); :class:`DataError` when unknown."""
    from covio.data.bag import is_bag

    path = Path(path)
    if not path.exists():
        raise DataError("path not found", source=str(path))
    if is_bag(path):
        return "bag"
    if path.is_dir():
        if (path / "sequences").is_dir() or (
            path.parent.name == "sequences" and (path / "calib.txt").is_file()
        ):
            return "kitti"
        if (path / "mav0").is_dir() or (path.name == "mav0" and (path / "cam0").is_dir()):
            return "euroc"
        if (path / "leftImg8bit_sequence").is_dir():
            return "cityscapes"
        if (path / "gps" / "ins.csv").is_file():
            return "robotcar"
        if (path / "frames.csv").is_file() and (path / "intrinsics.yaml").is_file():
            return "folder"
    raise DataError(
        f"unrecognised dataset layout (formats: {', '.join(FORMATS)})", source=str(path)
    )


def _open_kitti(
    path: Path, sequence: str | None = None, **options: Any
) -> Sequence | list[Sequence]:
    from covio.data.kitti import KittiSequence

    if path.parent.name == "sequences":
        return KittiSequence(path.parent.parent, path.name, **options)
    if sequence is not None:
        return KittiSequence(path, sequence, **options)
    ids = sorted(p.name for p in (path / "sequences").iterdir() if p.is_dir())
    if not ids:
        raise DataError("no sequence folders", source=str(path / "sequences"))
    return [KittiSequence(path, s, **options) for s in ids]


def open_source(
    path: str | Path,
    format: str | None = None,
    *,
    height: int | None = None,
    width: int | None = None,
    crop: str | tuple[int, int, int, int] | None = None,
    **options: Any,
) -> Sequence | list[Sequence]:
    """Open a dataset or recording as covio sequences.

    Args:
        path: dataset root, sequence folder or bag.
        format: one of :data:`FORMATS`; detected when ``None``.
        height, width: when both are given, every sequence is wrapped in
            :class:`~covio.data.transforms.Resized` (network resolution, intrinsics scaled).
        crop: before resizing: ``(top, left, height, width)``, ``"aspect"`` (central crop to the
            output's aspect ratio) or ``"bottom:F"`` (drop the bottom fraction ``F`` of rows).
        options: passed to the source class (e.g. ``sequence="06"``, ``nominal_rate_hz=10``,
            ``speed_from_poses=True`` for KITTI; ``image_topic=...`` for bags; ``on_error``).

    Returns:
        One sequence, or a list where the path holds several (KITTI root, Cityscapes).
    """
    path = Path(path)
    fmt = format or detect_format(path)
    result: Sequence | list[Sequence]
    if fmt == "kitti":
        result = _open_kitti(path, **options)
    elif fmt == "euroc":
        from covio.data.euroc import EurocSequence

        result = EurocSequence(path, **options)
    elif fmt == "folder":
        from covio.data.folder import FolderSequence

        result = FolderSequence(path, **options)
    elif fmt == "bag":
        from covio.data.bag import BagSequence

        result = BagSequence(path, **options)
    elif fmt == "cityscapes":
        from covio.data.cityscapes import cityscapes_sequences

        result = list(cityscapes_sequences(path, **options))
    elif fmt == "robotcar":
        from covio.data.robotcar import RobotCarSequence

        result = RobotCarSequence(path, **options)
    else:
        raise ValueError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})")
    if height is None and width is None:
        if crop is not None:
            raise ValueError("crop needs height and width")
        return result
    if height is None or width is None:
        raise ValueError("give both height and width")
    crop_spec: Any = None
    if isinstance(crop, str):
        if crop == "aspect":
            crop_spec = crop_to_aspect(height, width)
        elif crop.startswith("bottom:"):
            crop_spec = bottom_crop(float(crop.split(":", 1)[1]))
        else:
            raise ValueError(f"crop must be 'aspect', 'bottom:F' or a window, got {crop!r}")
    elif crop is not None:
        crop_spec = tuple(int(v) for v in crop)
    if isinstance(result, list):
        return [Resized(s, height, width, crop=crop_spec) for s in result]
    return Resized(result, height, width, crop=crop_spec)


def describe(sequence: Sequence) -> dict[str, Any]:
    """What a sequence holds: frames, time span, frame rate, image size, IMU source and coverage."""
    t = np.asarray(sequence.timestamps_s)
    info: dict[str, Any] = {
        "name": sequence.name,
        "domain": sequence.domain,
        "source": type(getattr(sequence, "base", sequence)).__name__,
        "frames": len(sequence),
    }
    if t.size:
        info["start_s"] = float(t[0])
        info["end_s"] = float(t[-1])
        info["duration_s"] = float(t[-1] - t[0])
        if t.size > 1:
            info["rate_hz"] = float((t.size - 1) / (t[-1] - t[0]))
    info["imu"] = getattr(sequence, "imu_source", "unknown")
    stream = getattr(sequence, "imu_stream", None)
    if stream is not None and len(stream):
        ts = stream.timestamps_s
        info["imu_samples"] = len(stream)
        info["imu_span_s"] = [float(ts[0]), float(ts[-1])]
        if len(ts) > 1 and ts[-1] > ts[0]:
            info["imu_rate_hz"] = float((len(ts) - 1) / (ts[-1] - ts[0]))
        info["imu_has_gyro"] = stream.angular_velocity_radps is not None
        if t.size:
            covered = (t >= ts[0] - 1e-6) & (t <= ts[-1] + 1e-6)
            info["frames_in_imu_span"] = int(covered.sum())
    poses = getattr(sequence, "poses", None)
    if poses is not None:
        info["poses"] = int(sum(p is not None for p in poses))
    skipped = getattr(sequence, "skipped", None)
    if skipped is not None:
        info["skipped"] = dict(skipped.counts) or "none"
    for key in ("image_topic", "imu_topic", "speed_topic", "camera", "time_source"):
        value = getattr(sequence, key, None)
        if value is not None:
            info[key] = value
    K = getattr(sequence, "intrinsics", None)
    if isinstance(sequence, Resized):
        info["resized_to"] = [sequence.height, sequence.width]
        K = sequence[0].intrinsics if len(sequence) else None
    if K is not None:
        info["intrinsics"] = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    return info
