"""Online learner benchmark: seconds per frame, speed-up over the straightforward path, replay
buffer update cost, peak memory.

For each resolution (640×192 and 320×96), b = 3, c = 5, ResNet-18: the optimised learner and
the straightforward one (everything recomputed every cycle; same numbers), each in its own
process so that its peak resident memory (ru_maxrss) is its own. The replay buffer is filled
first (θ > 1 admits every triplet), so every measured frame has b − 1 replay samples. Then the
cost of one diversity-buffer update (``DiversitySelector.offer``, d = 512, a full buffer that
evicts) at N = 100 and N = 1000.

Writes benchmarks/results/online.json and prints it:

    .venv/bin/python benchmarks/online.py [--frames 4] [--threads 1] [--quick]
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results" / "online.json"


def child(height: int, width: int, straightforward: bool, frames: int, threads: int) -> dict:
    import torch

    from covio.models.bundle import ModelConfig, Networks
    from covio.online import Learner, OnlineConfig
    from covio.synth import SyntheticSequence

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    nets = Networks(ModelConfig(height=height, width=width))
    config = OnlineConfig(
        batch_size=3, update_cycles=5, threshold=1.01, straightforward=straightforward
    )
    learner = Learner(nets, config)
    warmup = 4  # two frames without a triplet, then the first replay draws fill the buffer
    seq = SyntheticSequence("night_city", warmup + frames, height, width, seed=3)
    learner.begin_sequence("bench")
    phases: dict[str, list[float]] = {}
    totals = []
    for index in range(len(seq)):
        frame = seq[index]
        start = time.perf_counter()
        result = learner.step(frame, index)
        elapsed = time.perf_counter() - start
        if index >= warmup:
            assert result.adapted and result.replay_samples == 2
            totals.append(elapsed)
            for k, v in result.seconds.items():
                phases.setdefault(k, []).append(v)
    return {
        "seconds_per_frame": float(np.mean(totals)),
        "seconds_per_frame_min": float(np.min(totals)),
        "phases_mean_s": {k: float(np.mean(v)) for k, v in phases.items()},
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "frames_measured": len(totals),
    }


def buffer_update_cost(size: int, dims: int = 512, offers: int = 200) -> dict:
    from covio.replay import DiversitySelector

    rng = np.random.default_rng(0)
    selector = DiversitySelector(size, threshold=1.01)
    for i in range(size):
        selector.offer(rng.standard_normal(dims), i)
    features = rng.standard_normal((offers, dims))
    start = time.perf_counter()
    for i, f in enumerate(features):
        selector.offer(f, size + i)
    per_offer = (time.perf_counter() - start) / offers
    assert len(selector) == size
    return {"N": size, "d": dims, "seconds_per_update": per_offer}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=4, help="measured frames per setting")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--quick", action="store_true", help="320x96 only")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--child", nargs=3, metavar=("H", "W", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        h, w, mode = args.child
        print(
            json.dumps(child(int(h), int(w), mode == "straightforward", args.frames, args.threads))
        )
        return 0
    sizes = [(96, 320)] if args.quick else [(192, 640), (96, 320)]
    results: dict = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "threads": args.threads,
        },
        "settings": {"b": 3, "c": 5, "backbone": "resnet18", "frames_measured": args.frames},
        "learner": {},
    }
    for h, w in sizes:
        row = {}
        for mode in ("optimised", "straightforward"):
            output = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--child",
                    str(h),
                    str(w),
                    mode,
                    "--frames",
                    str(args.frames),
                    "--threads",
                    str(args.threads),
                ],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            row[mode] = json.loads(output.strip().splitlines()[-1])
            print(f"{w}x{h} {mode}: {row[mode]['seconds_per_frame']:.3f} s/frame", flush=True)
        row["speedup"] = (
            row["straightforward"]["seconds_per_frame"] / row["optimised"]["seconds_per_frame"]
        )
        results["learner"][f"{w}x{h}"] = row
    results["buffer_update"] = [buffer_update_cost(n) for n in (100, 1000)]
    from covio.io import atomic_write_text

    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
