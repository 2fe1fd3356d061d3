"""Pretraining benchmark: a fixed budget on a synthetic source domain at 320×96.

Writes benchmarks/results/pretrain.json and prints it: AbsRel / δ<1.25 (median-scaled) and
frame-to-frame pose error before (PyTorch's default initialisation, as the reference, and
covio's head initialisation) and after, seconds per iteration and peak memory.

    .venv/bin/python benchmarks/pretrain.py [--steps 200] [--batch-size 4] [--domain sunny_city]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

from covio.data.frame import FrameList
from covio.io import atomic_write_text
from covio.models import Networks
from covio.pretrain import PretrainConfig, TripletDataset, evaluate, pretrain
from covio.synth import SyntheticSequence


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--domain", default="sunny_city")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "pretrain.json"
    )
    args = parser.parse_args()

    height, width = 96, 320
    # Render the source sequence once, then run enough epochs over it for the step budget.
    rendered = SyntheticSequence(args.domain, frames=args.frames, height=height, width=width)
    source = FrameList(list(rendered), name=rendered.name, domain=args.domain)
    per_epoch = len(TripletDataset([source], height, width)) // args.batch_size
    epochs = math.ceil(args.steps / per_epoch)
    config = PretrainConfig(
        domains=(args.domain,),
        frames=args.frames,
        seeds=(0,),
        height=height,
        width=width,
        epochs=epochs,
        lr_step_epochs=10**6,  # a fixed budget: no decay
        pose_warmup_steps=0,  # the joint steps alone
        batch_size=args.batch_size,
        max_steps_per_epoch=math.ceil(args.steps / epochs),
        learning_rate=args.lr,
    )
    held_out = TripletDataset(
        [SyntheticSequence(args.domain, frames=40, height=height, width=width, seed=1000)],
        height,
        width,
    )
    torch.manual_seed(config.seed)
    untrained = Networks(config.model_config())
    before_default = evaluate(untrained, held_out)
    untrained.initialise_heads(config.initial_depth_m, config.initial_forward_m)
    before = evaluate(untrained, held_out)
    times: list[float] = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as run:
        nets = pretrain(
            config,
            run,
            sequences=[source],
            progress=True,
            on_step=lambda step, terms: times.append(time.perf_counter()),
        )
    total_s = time.perf_counter() - start
    after = evaluate(nets, held_out)
    steps = [b - a for a, b in itertools.pairwise(times)]
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = {
        "config": {
            "domain": args.domain,
            "resolution": f"{width}x{height}",
            "steps": len(times),
            "batch_size": args.batch_size,
            "learning_rate": args.lr,
            "train_frames": args.frames,
            "initial_depth_m": config.initial_depth_m,
            "initial_forward_m": config.initial_forward_m,
            "eval_triplets": len(held_out),
        },
        "machine": {
            "platform": platform.platform(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
        },
        "before_default_init": before_default,
        "before": before,
        "after": after,
        "seconds_per_iteration": sum(steps) / max(len(steps), 1),
        "seconds_per_iteration_median": sorted(steps)[len(steps) // 2] if steps else None,
        "total_seconds_incl_data": total_s,
        "peak_rss_mb": peak_rss_mb,
        "peak_cuda_mb": torch.cuda.max_memory_allocated() / 2**20
        if torch.cuda.is_available()
        else None,
    }
    text = json.dumps(result, indent=2)
    atomic_write_text(args.out, text + "\n")
    print(text)
    print(f"written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
