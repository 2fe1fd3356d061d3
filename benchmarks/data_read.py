"""Frames per second read and prepared at 640x192 from KITTI-layout PNGs.

Writes a KITTI-layout sequence of textured 1241x376 colour PNGs (KITTI's image_2 size) to a
temporary folder, then times: reading frames (PNG decode + Frame validation) and reading plus
resizing to the network resolution (``Resized(seq, 192, 640)``). Where the shared KITTI excerpt
is present (``../shared/data``), its 1226x370 grayscale frames are timed too.

    .venv/bin/python benchmarks/data_read.py [--frames 60] [--repeats 3]

Results: printed and written to ``benchmarks/results/data_read.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from covio.data import ImuStream, KittiSequence, Resized, write_imu_csv

ROOT = Path(__file__).resolve().parent
EXCERPT = ROOT.parent.parent / "shared" / "data" / "kitti_odometry_excerpt"


def write_sequence(root: Path, frames: int, height: int = 376, width: int = 1241) -> None:
    """A KITTI-layout sequence of textured colour PNGs with times, calib and a speed-only IMU."""
    seq_dir = root / "sequences" / "00"
    (seq_dir / "image_2").mkdir(parents=True)
    rng = np.random.default_rng(0)
    v, u = np.mgrid[0:height, 0:width]
    for k in range(frames):
        # Smooth gradients plus noise: compresses like a real photo, not like a flat image.
        base = (u * 0.2 + v * 0.5 + 7 * k) % 256
        noise = rng.normal(0, 12, (height, width, 3))
        image = np.clip(base[..., None] + noise + [0, 40, 80], 0, 255).astype(np.uint8)
        Image.fromarray(image).save(seq_dir / "image_2" / f"{k:06d}.png")
    P = "718.856 0 607.1928 0 0 718.856 185.2157 0 0 0 1 0"
    (seq_dir / "calib.txt").write_text(f"P0: {P}\nP2: {P}\n")
    times = np.arange(frames) * 0.1
    (seq_dir / "times.txt").write_text("".join(f"{t:.6e}\n" for t in times))
    write_imu_csv(seq_dir / "imu.csv", ImuStream(times, np.full(frames, 10.0)))


def time_pass(sequence: KittiSequence | Resized, repeats: int) -> float:
    """Best frames/s over ``repeats`` full passes."""
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for frame in sequence:
            assert frame.image.size
        best = max(best, len(sequence) / (time.perf_counter() - start))
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "data_read.json")
    args = parser.parse_args()
    results: dict[str, object] = {
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "frames": args.frames,
        "repeats": args.repeats,
    }
    with tempfile.TemporaryDirectory() as tmp:
        write_sequence(Path(tmp), args.frames)
        seq = KittiSequence(tmp, "00")
        results["synthetic_1241x376_rgb"] = {
            "read_fps": round(time_pass(seq, args.repeats), 1),
            "read_and_resize_640x192_fps": round(
                time_pass(Resized(seq, 192, 640), args.repeats), 1
            ),
        }
    if EXCERPT.is_dir():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            real = KittiSequence(EXCERPT, "06", nominal_rate_hz=10, speed_from_poses=True)
        results["kitti06_excerpt_1226x370_gray"] = {
            "read_fps": round(time_pass(real, args.repeats), 1),
            "read_and_resize_640x192_fps": round(
                time_pass(Resized(real, 192, 640), args.repeats), 1
            ),
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
