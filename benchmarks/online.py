"""Online learner benchmark: seconds per frame, speed-ups over the straightforward path, replay
buffer update cost, peak memory.

For each resolution (640×192 and 320×96), b = 3, c = 5, ResNet-18, these modes, each in its own
process so that its peak resident memory (ru_maxrss) is its own:

* ``straightforward-fp32``: the reference implementation's workload (everything recomputed
  every cycle, the loss in its reference formulation, contiguous NCHW tensors, float32);
* ``optimised-fp32``, ``optimised-bf16``: the optimised learner with its defaults (channels-last,
  the native C loss kernels of :mod:`covio.native`, ``micro_batch_size="auto"``: one sample at a
  time at 640×192, the whole batch at 320×96) in float32 and with bfloat16 autocast;
* ``optimised-fp32-nchw``: the same without channels-last (shows that gain);
* ``optimised-fp32-micro1``, ``optimised-bf16-micro1``: one sample per forward/backward pass;
* ``optimised-fp32-whole-batch``, ``optimised-bf16-whole-batch``: the whole batch in one
  forward/backward pass (``micro_batch_size=None``);
* ``optimised-fp32-torch-loss``: whole batch, the loss's torch kernels (``native_loss=False``:
  the previous default);
* ``optimised-fp32-compiled``, ``optimised-bf16-compiled``: whole batch, the torch kernels
  through ``torch.compile`` (the previous fastest; the first frames, which compile, are not
  measured).

Speed-ups are ratios of two modes measured in the same run. The replay buffer is filled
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


MODES = {
    "straightforward-fp32": {"straightforward": True, "channels_last": False},
    "optimised-fp32": {},
    "optimised-bf16": {"precision": "bf16"},
    "optimised-fp32-nchw": {"channels_last": False},
    "optimised-fp32-micro1": {"micro_batch_size": 1},
    "optimised-bf16-micro1": {"precision": "bf16", "micro_batch_size": 1},
    "optimised-fp32-whole-batch": {"micro_batch_size": None},
    "optimised-bf16-whole-batch": {"precision": "bf16", "micro_batch_size": None},
    "optimised-fp32-torch-loss": {"native_loss": False, "micro_batch_size": None},
    "optimised-fp32-compiled": {
        "native_loss": False,
        "compile_loss": True,
        "micro_batch_size": None,
    },
    "optimised-bf16-compiled": {
        "precision": "bf16",
        "native_loss": False,
        "compile_loss": True,
        "micro_batch_size": None,
    },
}


def child(height: int, width: int, mode: str, frames: int, threads: int, allocator: bool) -> dict:
    import torch

    from covio.models.bundle import ModelConfig, Networks
    from covio.online import Learner, OnlineConfig
    from covio.replay import ReplayConfig
    from covio.synth import SyntheticSequence

    torch.set_num_threads(threads)
    if allocator:
        from covio.accel import tune_allocator

        tune_allocator()
    torch.manual_seed(0)
    nets = Networks(ModelConfig(height=height, width=width))
    config = OnlineConfig(
        batch_size=3, update_cycles=5, replay=ReplayConfig(threshold=1.01), **MODES[mode]
    )
    learner = Learner(nets, config)
    # Two frames without a triplet, then the first replay draws fill the buffer (and compile
    # the kernels for b = 2 and b = 3).
    warmup = 5 if config.compile_loss else 4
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


def cpu_times() -> list[int]:
    """The aggregate ``cpu`` line of /proc/stat (user, nice, system, idle, iowait, irq,
    softirq, steal, ...), in clock ticks; empty where there is none."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return []
    return [int(v) for v in fields]


def steal_percent(before: list[int], after: list[int]) -> float | None:
    """CPU time stolen by the host between two :func:`cpu_times` readings (``top``'s ``st``)."""
    if len(before) < 8 or len(after) < 8:
        return None
    delta = [b - a for a, b in zip(before, after, strict=False)]
    return 100.0 * delta[7] / max(sum(delta[:8]), 1)


def buffer_update_cost(size: int, dims: int = 512, offers: int = 200) -> dict:
    from covio.replay import DiversitySelector, ReplayConfig

    rng = np.random.default_rng(0)
    selector = DiversitySelector(ReplayConfig(size, threshold=1.01))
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
    parser.add_argument("--only-640", action="store_true", help="640x192 only")
    parser.add_argument(
        "--default-allocator",
        action="store_true",
        help="leave glibc's malloc as it is (default: covio.accel.tune_allocator, as covio does)",
    )
    parser.add_argument(
        "--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}"
    )
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--child", nargs=3, metavar=("H", "W", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        h, w, mode = args.child
        allocator = not args.default_allocator
        print(json.dumps(child(int(h), int(w), mode, args.frames, args.threads, allocator)))
        return 0
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        parser.error(f"--modes: unknown {', '.join(unknown)} (choose from {', '.join(MODES)})")
    sizes = [(192, 640), (96, 320)]
    if args.quick or args.only_640:
        sizes = [(96, 320)] if args.quick else [(192, 640)]
    results: dict = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "threads": args.threads,
        },
        "settings": {
            "b": 3,
            "c": 5,
            "backbone": "resnet18",
            "frames_measured": args.frames,
            "modes": {m: MODES[m] for m in modes},
            "tuned_allocator": not args.default_allocator,
        },
        "learner": {},
    }
    ticks_before = cpu_times()
    for h, w in sizes:
        row = {}
        for mode in modes:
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
                    *(["--default-allocator"] if args.default_allocator else []),
                ],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            row[mode] = json.loads(output.strip().splitlines()[-1])
            print(f"{w}x{h} {mode}: {row[mode]['seconds_per_frame']:.3f} s/frame", flush=True)
        base = row.get("straightforward-fp32")
        if base is not None:
            row["speedup_over_straightforward_fp32"] = {
                m: base["seconds_per_frame"] / row[m]["seconds_per_frame"]
                for m in modes
                if m != "straightforward-fp32"
            }
            row["peak_rss_ratio_to_straightforward_fp32"] = {
                m: row[m]["peak_rss_mb"] / base["peak_rss_mb"]
                for m in modes
                if m != "straightforward-fp32"
            }
        results["learner"][f"{w}x{h}"] = row
    results["machine"]["cpu_steal_percent"] = steal_percent(ticks_before, cpu_times())
    results["buffer_update"] = [buffer_update_cost(n) for n in (100, 1000)]
    from covio.io import atomic_write_text

    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
