"""Cityscapes video sequences (``leftImg8bit_sequence``) with vehicle speed and timestamps.

Layout (under the dataset root)::

    leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png
    vehicle_sequence/<split>/<city>/<city>_<seq>_<frame>_vehicle.json   {"speed": m/s, ...}
    timestamp_sequence/<split>/<city>/<city>_<seq>_<frame>_timestamp.txt  one integer, ns
    camera/<split>/<city>/<city>_<seq>_<frame>_camera.json
        {"intrinsic": {"fx": ..., "fy": ..., "u0": ..., "v0": ...}, "extrinsic": {...}}

``<seq>`` and ``<frame>`` are six digits. A covio sequence is a run of consecutive frame numbers
of one ``<city>_<seq>`` (the trainvaltest snippets are 30 frames each). Camera files exist only
for some frames; the one of the same ``<city>_<seq>`` is used, else any of the city (the
calibration is per city). The speed of each frame is its vehicle JSON's ``speed``, in m/s.

``crop_bonnet=True`` removes the bottom ``bonnet_fraction`` of the rows (default 25 %), where
the ego car's bonnet and the Mercedes star are visible, before anything else sees the frames.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from covio.data._common import SkipLog, check_on_error, load_rgb, probe_image, sort_problems
from covio.data.frame import DataError, Frame, Imu, Sequence, validate_intrinsics
from covio.data.resize import crop_frame

__all__ = ["CityscapesSequence", "cityscapes_sequences", "read_camera_json"]

_NAME = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")


def read_camera_json(path: Path) -> np.ndarray:
    """The ``(3, 3)`` pinhole matrix of a Cityscapes ``*_camera.json``."""
    try:
        intrinsic = json.loads(path.read_text())["intrinsic"]
        fx, fy, u0, v0 = (float(intrinsic[k]) for k in ("fx", "fy", "u0", "v0"))
    except FileNotFoundError:
        raise DataError("camera file not found", source=str(path)) from None
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        raise DataError(f"bad camera file ({exc!r})", source=str(path), field="intrinsic") from None
    try:
        return validate_intrinsics([[fx, 0.0, u0], [0.0, fy, v0], [0.0, 0.0, 1.0]])
    except DataError as exc:
        raise exc.with_context(source=str(path)) from None


def _stem(city: str, seq: str, frame: int) -> str:
    return f"{city}_{seq}_{frame:06d}"


class CityscapesSequence(Sequence):
    """Consecutive frames of one Cityscapes ``<city>_<seq>`` (see the module docstring).

    Args:
        root: dataset root.
        split: ``"train"``, ``"val"``, ``"test"`` (or another folder under the sequence roots).
        city, sequence: e.g. ``"aachen"``, ``"000000"``.
        frames: frame numbers to use (default: all of ``city_sequence``); must be increasing.
        crop_bonnet: crop the bottom ``bonnet_fraction`` of every image.
        nominal_rate_hz: without timestamp files, assume this rate (Cityscapes: 17 Hz); without
            it, missing timestamp files are errors.
        domain: domain label (default ``"cityscapes"``).
        on_error: ``"raise"`` or ``"skip"`` (drop and count frames with missing or unreadable
            images, vehicle or timestamp files, or bad timestamps).
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        city: str,
        sequence: str,
        *,
        frames: list[int] | None = None,
        crop_bonnet: bool = False,
        bonnet_fraction: float = 0.25,
        nominal_rate_hz: float | None = None,
        domain: str = "cityscapes",
        on_error: str = "raise",
    ) -> None:
        self.on_error = check_on_error(on_error)
        self.skipped = SkipLog()
        self.root = Path(root)
        self.split, self.city, self.sequence_id = split, city, sequence
        image_dir = self.root / "leftImg8bit_sequence" / split / city
        if not image_dir.is_dir():
            raise DataError("image folder not found", source=str(image_dir))
        if frames is None:
            frames = sorted(
                int(m["frame"])
                for p in image_dir.glob(f"{city}_{sequence}_*_leftImg8bit.png")
                if (m := _NAME.match(p.name))
            )
        if not frames:
            raise DataError(f"no images of {city}_{sequence}", source=str(image_dir))
        if not 0 <= bonnet_fraction < 1:
            raise ValueError(f"bonnet_fraction must be in [0, 1), got {bonnet_fraction}")
        self.crop_bonnet, self.bonnet_fraction = crop_bonnet, float(bonnet_fraction)
        self.intrinsics = self._find_camera()
        vehicle_dir = self.root / "vehicle_sequence" / split / city
        time_dir = self.root / "timestamp_sequence" / split / city
        keep = np.ones(len(frames), dtype=bool)
        paths, times, speeds = [], [], []
        for i, number in enumerate(frames):
            stem = _stem(city, sequence, number)
            path = image_dir / f"{stem}_leftImg8bit.png"
            paths.append(path)
            t, v = np.nan, np.nan
            try:
                if self.on_error == "skip":
                    probe_image(path)
                elif not path.is_file():
                    raise DataError("image file not found", source=str(path), field="image")
                time_path = time_dir / f"{stem}_timestamp.txt"
                if time_path.is_file() or nominal_rate_hz is None:
                    t = _read_timestamp(time_path)
                else:
                    t = (number - frames[0]) / float(nominal_rate_hz)
                v = _read_speed(vehicle_dir / f"{stem}_vehicle.json")
            except DataError as exc:
                self.skipped.handle(exc.with_context(frame=i), "missing or bad file", self.on_error)
                keep[i] = False
            times.append(t)
            speeds.append(v)
        t_arr = np.array(times)
        valid = np.flatnonzero(keep)
        for j, message in sort_problems(t_arr[valid]):
            frame = int(valid[j])
            error = DataError(message, source=str(time_dir), frame=frame, field="timestamp")
            self.skipped.handle(error, "bad timestamp", self.on_error)
            keep[frame] = False
        self.frame_numbers = np.array(frames)[keep]
        self._paths = [p for p, k in zip(paths, keep, strict=True) if k]
        self._times = t_arr[keep]
        self._speeds = np.array(speeds)[keep]
        if not self._paths:
            raise DataError("no usable frames", source=f"{image_dir}/{city}_{sequence}")
        self.imu_source = "vehicle_sequence speed"
        self.skipped.warn_if_any(f"{image_dir}/{city}_{sequence}")
        first, last = int(self.frame_numbers[0]), int(self.frame_numbers[-1])
        super().__init__(f"cityscapes/{split}/{city}_{sequence}_{first:06d}-{last:06d}", domain)

    def _find_camera(self) -> np.ndarray:
        camera_dir = self.root / "camera" / self.split / self.city
        candidates = sorted(camera_dir.glob(f"{self.city}_{self.sequence_id}_*_camera.json"))
        candidates = candidates or sorted(camera_dir.glob(f"{self.city}_*_camera.json"))
        if not candidates:
            raise DataError(
                f"no camera file for {self.city}_{self.sequence_id} (camera/<split>/<city>/)",
                source=str(camera_dir),
                field="intrinsics",
            )
        return read_camera_json(candidates[0])

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    def _load(self, index: int) -> Frame:
        frame = Frame(
            image=load_rgb(self._paths[index]),
            timestamp_s=float(self._times[index]),
            intrinsics=self.intrinsics,
            imu=Imu.constant_speed(float(self._times[index]), float(self._speeds[index])),
        )
        if self.crop_bonnet:
            keep_rows = max(1, round(frame.height * (1 - self.bonnet_fraction)))
            frame = crop_frame(frame, 0, 0, keep_rows, frame.width)
        return frame


def _read_timestamp(path: Path) -> float:
    if not path.is_file():
        raise DataError(
            "timestamp file not found (pass nominal_rate_hz=17 to assume Cityscapes' rate)",
            source=str(path),
        )
    try:
        return int(path.read_text().strip()) * 1e-9
    except ValueError:
        raise DataError("expected one integer (ns)", source=str(path), field="timestamp") from None


def _read_speed(path: Path) -> float:
    if not path.is_file():
        raise DataError("vehicle file not found", source=str(path), field="speed")
    try:
        speed = float(json.loads(path.read_text())["speed"])
    except KeyError:
        raise DataError("missing field", source=str(path), field="speed") from None
    except (TypeError, ValueError, json.JSONDecodeError) as exc:
        raise DataError(f"bad vehicle file ({exc!r})", source=str(path), field="speed") from None
    if not np.isfinite(speed):
        raise DataError("speed is not finite", source=str(path), field="speed")
    return speed


def cityscapes_sequences(
    root: str | Path,
    split: str | None = None,
    city: str | None = None,
    **options: object,
) -> list[CityscapesSequence]:
    """Every run of consecutive frames under ``root`` (optionally one split / city)."""
    root = Path(root)
    base = root / "leftImg8bit_sequence"
    if not base.is_dir():
        raise DataError("no leftImg8bit_sequence folder", source=str(root))
    groups: dict[tuple[str, str, str], list[int]] = {}
    for split_dir in sorted(p for p in base.iterdir() if p.is_dir()):
        if split is not None and split_dir.name != split:
            continue
        for city_dir in sorted(p for p in split_dir.iterdir() if p.is_dir()):
            if city is not None and city_dir.name != city:
                continue
            for path in city_dir.glob("*_leftImg8bit.png"):
                if m := _NAME.match(path.name):
                    key = (split_dir.name, m["city"], m["seq"])
                    groups.setdefault(key, []).append(int(m["frame"]))
    sequences = []
    for (split_name, city_name, seq), numbers in sorted(groups.items()):
        numbers.sort()
        runs: list[list[int]] = [[numbers[0]]]
        for n in numbers[1:]:
            if n == runs[-1][-1] + 1:
                runs[-1].append(n)
            else:
                runs.append([n])
        for run in runs:
            sequences.append(
                CityscapesSequence(root, split_name, city_name, seq, frames=run, **options)  # type: ignore[arg-type]
            )
    if not sequences:
        raise DataError("no Cityscapes sequence images found", source=str(base))
    return sequences
