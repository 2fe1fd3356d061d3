"""Rendering speed of the synthetic world: frames per second per domain and resolution, and
the time of a full 300-frame sequence at 320x96 (target: under a minute on 2 cores).

Writes benchmarks/results/synth_render.json and prints a table.
    python benchmarks/synth_render.py [--frames 20]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from covio.synth import SyntheticSequence, list_domains

RESULTS = Path(__file__).resolve().parent / "results" / "synth_render.json"


def frames_per_second(domain: str, height: int, width: int, frames: int) -> float:
    seq = SyntheticSequence(domain, frames, height, width, seed=0, cache_size=0)
    start = time.perf_counter()
    for frame in seq:
        assert frame.image.shape == (height, width, 3)
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=20, help="frames per domain and size")
    args = parser.parse_args()
    results: dict[str, object] = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "fps": {},
    }
    fps: dict[str, dict[str, float]] = {}
    for height, width in ((96, 320), (192, 640)):
        key = f"{width}x{height}"
        fps[key] = {
            d: round(frames_per_second(d, height, width, args.frames), 2) for d in list_domains()
        }
    results["fps"] = fps
    start = time.perf_counter()
    seq = SyntheticSequence("sunny_city", 300, 96, 320, seed=0, cache_size=0)
    for _ in seq:
        pass
    results["sunny_city_300_frames_320x96_s"] = round(time.perf_counter() - start, 1)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"{'domain':14s} " + " ".join(f"{k:>12s}" for k in fps))
    for d in list_domains():
        print(f"{d:14s} " + " ".join(f"{fps[k][d]:9.2f} fps" for k in fps))
    print(f"300 frames of sunny_city at 320x96: {results['sunny_city_300_frames_320x96_s']} s")
    print(f"written to {RESULTS}")


if __name__ == "__main__":
    main()
