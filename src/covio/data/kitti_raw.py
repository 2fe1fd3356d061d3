"""KITTI raw OXTS (GPS/IMU) data, and the mapping from odometry sequences to raw drives.

An OXTS folder (``<date>/<date>_drive_<NNNN>_sync/oxts/`` in KITTI raw) holds
``timestamps.txt`` (one ``YYYY-MM-DD HH:MM:SS.fffffffff`` per line) and ``data/0000000000.txt``
... with 30 space-separated values per file, among them (0-based column):

====  =========  ===========================================================
8     vf         forward velocity, m/s (parallel to the earth's surface)
9     vl         leftward velocity, m/s
10    vu         upward velocity, m/s
14    af         forward acceleration, m/s²
15    al         leftward acceleration, m/s²
16    au         upward acceleration, m/s² (about +9.81 at rest: specific force)
20    wf         angular rate around the forward axis, rad/s
21    wl         angular rate around the leftward axis, rad/s
22    wu         angular rate around the upward axis, rad/s
====  =========  ===========================================================

covio turns them into its camera axes (x right, y down, z forward) by the axis permutation
``(x, y, z)_cam = (-left, -up, forward)``; the true camera–IMU rotation of KITTI differs from it
by about a degree, which is irrelevant for the speed and small for the rates. Speed is the norm
of ``(vf, vl, vu)``.

:func:`copy_oxts` copies, for every odometry sequence with raw data (all of 00–10 but 03), the
frame range of its raw drive to ``sequences/NN/oxts/`` renumbered from 0, so that OXTS sample
``k`` belongs to odometry frame ``k``.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from covio.data.frame import DataError
from covio.data.imu import ImuStream
from covio.io import atomic_write_text

__all__ = [
    "ODOMETRY_TO_RAW",
    "OXTS_COLUMNS",
    "OxtsRecord",
    "RawDrive",
    "copy_oxts",
    "find_raw_oxts",
    "oxts_to_imu_stream",
    "read_oxts",
]

OXTS_COLUMNS = (
    "lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
    "posacc velacc navstat numsats posmode velmode orimode"
).split()


@dataclass(frozen=True)
class RawDrive:
    """The raw drive and frame range (inclusive) behind one odometry sequence."""

    date: str
    drive: int
    start_frame: int
    end_frame: int

    @property
    def name(self) -> str:
        return f"{self.date}_drive_{self.drive:04d}_sync"

    @property
    def frames(self) -> int:
        return self.end_frame - self.start_frame + 1


# The mapping published with the KITTI odometry development kit. Sequence 03
# (2011_09_26_drive_0067) is not part of the raw release, so it has no OXTS.
ODOMETRY_TO_RAW: dict[str, RawDrive | None] = {
    "00": RawDrive("2011_10_03", 27, 0, 4540),
    "01": RawDrive("2011_10_03", 42, 0, 1100),
    "02": RawDrive("2011_10_03", 34, 0, 4660),
    "03": None,
    "04": RawDrive("2011_09_30", 16, 0, 270),
    "05": RawDrive("2011_09_30", 18, 0, 2760),
    "06": RawDrive("2011_09_30", 20, 0, 1100),
    "07": RawDrive("2011_09_30", 27, 0, 1100),
    "08": RawDrive("2011_09_30", 28, 1100, 5170),
    "09": RawDrive("2011_09_30", 33, 0, 1590),
    "10": RawDrive("2011_09_30", 34, 0, 1200),
}


@dataclass(frozen=True)
class OxtsRecord:
    """OXTS samples: ``timestamps_s`` ``(N,)`` POSIX seconds (UTC), ``values`` ``(N, 30)``."""

    timestamps_s: np.ndarray
    values: np.ndarray
    files: tuple[Path, ...]


def _parse_timestamp(text: str) -> float:
    date_part, _, frac = text.strip().partition(".")
    base = dt.datetime.strptime(date_part, "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.UTC)
    return base.timestamp() + (float("0." + frac) if frac else 0.0)


def read_oxts(folder: str | Path, start: int = 0, end: int | None = None) -> OxtsRecord:
    """Read an OXTS folder (``timestamps.txt`` + ``data/*.txt``), samples ``start..end`` inclusive.

    Errors name the file and line; timestamps must increase strictly.
    """
    folder = Path(folder)
    times_path = folder / "timestamps.txt"
    data_dir = folder / "data"
    if not times_path.is_file():
        raise DataError("OXTS timestamps file not found", source=str(times_path))
    if not data_dir.is_dir():
        raise DataError("OXTS data folder not found", source=str(data_dir))
    lines = [line for line in times_path.read_text().splitlines() if line.strip()]
    files = sorted(data_dir.glob("*.txt"))
    if len(lines) != len(files):
        raise DataError(
            f"{len(lines)} timestamps for {len(files)} OXTS files in {data_dir}",
            source=str(times_path),
        )
    end = len(files) - 1 if end is None else end
    if not 0 <= start <= end < len(files):
        raise DataError(
            f"frame range {start}..{end} outside the {len(files)} OXTS samples", source=str(folder)
        )
    times = []
    for line_number in range(start, end + 1):
        try:
            times.append(_parse_timestamp(lines[line_number]))
        except ValueError:
            raise DataError(
                f"line {line_number + 1}: not a timestamp: {lines[line_number]!r}",
                source=str(times_path),
            ) from None
    values = np.empty((end - start + 1, len(OXTS_COLUMNS)), dtype=np.float64)
    for row, path in enumerate(files[start : end + 1]):
        try:
            numbers = [float(v) for v in path.read_text().split()]
        except ValueError:
            raise DataError("non-numeric value", source=str(path)) from None
        if len(numbers) != len(OXTS_COLUMNS):
            raise DataError(
                f"expected {len(OXTS_COLUMNS)} values, got {len(numbers)}", source=str(path)
            )
        values[row] = numbers
    t = np.array(times)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(
            f"line {start + i + 1}: timestamps must increase strictly ({lines[start + i]!r} after "
            f"{lines[start + i - 1]!r})",
            source=str(times_path),
            frame=i,
        )
    return OxtsRecord(t, values, tuple(files[start : end + 1]))


def _forward_left_up_to_camera(v: np.ndarray) -> np.ndarray:
    return np.stack([-v[:, 1], -v[:, 2], v[:, 0]], axis=1)


def oxts_to_imu_stream(record: OxtsRecord, time_offset_s: float = 0.0) -> ImuStream:
    """Speed, angular rates and accelerations in covio's camera axes (see the module docstring).

    ``time_offset_s`` is added to the timestamps (to bring them onto a sequence's clock).
    """
    col = {name: i for i, name in enumerate(OXTS_COLUMNS)}
    v = record.values
    velocity = v[:, [col["vf"], col["vl"], col["vu"]]]
    return ImuStream(
        record.timestamps_s + time_offset_s,
        np.linalg.norm(velocity, axis=1),
        _forward_left_up_to_camera(v[:, [col["wf"], col["wl"], col["wu"]]]),
        _forward_left_up_to_camera(v[:, [col["af"], col["al"], col["au"]]]),
    )


def find_raw_oxts(raw_root: str | Path, drive: RawDrive) -> Path:
    """The OXTS folder of ``drive``: ``<raw_root>/<date>/<drive>/oxts`` or ``<drive>/oxts``."""
    raw_root = Path(raw_root)
    for candidate in (raw_root / drive.date / drive.name / "oxts", raw_root / drive.name / "oxts"):
        if candidate.is_dir():
            return candidate
    raise DataError(
        f"raw drive {drive.name} not found (looked for {drive.date}/{drive.name}/oxts)",
        source=str(raw_root),
    )


def copy_oxts(
    raw_root: str | Path,
    odometry_root: str | Path,
    sequences: list[str] | None = None,
    *,
    overwrite: bool = False,
) -> dict[str, str]:
    """Copy the OXTS of the raw drives next to the odometry sequences (``sequences/NN/oxts``).

    Returns ``{sequence: outcome}``, the outcome being ``"copied N samples"`` or why it was not
    (no raw data for 03, sequence folder or raw drive missing, already present).
    """
    odometry_root = Path(odometry_root)
    wanted = sequences if sequences is not None else sorted(ODOMETRY_TO_RAW)
    outcome: dict[str, str] = {}
    for seq in wanted:
        seq = f"{int(seq):02d}" if seq.isdigit() else seq
        if seq not in ODOMETRY_TO_RAW:
            outcome[seq] = "skipped: no published raw mapping (only 00-10 have ground truth)"
            continue
        drive = ODOMETRY_TO_RAW[seq]
        if drive is None:
            outcome[seq] = "skipped: sequence 03 has no raw data (no OXTS)"
            continue
        seq_dir = odometry_root / "sequences" / seq
        if not seq_dir.is_dir():
            outcome[seq] = f"skipped: {seq_dir} not found"
            continue
        target = seq_dir / "oxts"
        if (target / "timestamps.txt").is_file() and not overwrite:
            outcome[seq] = f"skipped: {target} exists (use overwrite)"
            continue
        try:
            source = find_raw_oxts(raw_root, drive)
            record = read_oxts(source, drive.start_frame, drive.end_frame)
        except DataError as exc:
            outcome[seq] = f"skipped: {exc}"
            continue
        lines = (source / "timestamps.txt").read_text().splitlines()
        lines = [line for line in lines if line.strip()][drive.start_frame : drive.end_frame + 1]
        for k, path in enumerate(record.files):
            atomic_write_text(target / "data" / f"{k:010d}.txt", path.read_text())
        atomic_write_text(target / "timestamps.txt", "\n".join(lines) + "\n")
        if (source / "dataformat.txt").is_file():
            atomic_write_text(target / "dataformat.txt", (source / "dataformat.txt").read_text())
        meta = {"drive": drive.name, "start_frame": drive.start_frame, "end_frame": drive.end_frame}
        atomic_write_text(target / "covio_source.yaml", yaml.safe_dump(meta, sort_keys=False))
        outcome[seq] = f"copied {len(record.files)} samples from {source}"
    return outcome
