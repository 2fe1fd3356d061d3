"""GPU benchmark: the online learner's s/frame, the predictor's latency and pretraining's
s/iteration on CUDA, in each precision (fp32, bf16, fp16), at 640×192 and 320×96.

For use where a GPU is lent (the ``device`` tool of the development machines; its ``status``
says whether one is). Synchronises the device around every timed call. Without CUDA it says so
and exits 2. Writes benchmarks/results/gpu.json and prints it:

    .venv/bin/python benchmarks/gpu.py [--device cuda:0] [--frames 4] [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

RESULTS = Path(__file__).parent / "results" / "gpu.json"
PRECISIONS = ("fp32", "bf16", "fp16")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def learner_seconds(h: int, w: int, precision: str, device: torch.device, frames: int) -> dict:
    from covio.models.bundle import ModelConfig, Networks
    from covio.online import Learner, OnlineConfig
    from covio.replay import ReplayConfig
    from covio.synth import SyntheticSequence

    torch.manual_seed(0)
    nets = Networks(ModelConfig(height=h, width=w))
    config = OnlineConfig(
        replay=ReplayConfig(threshold=1.01),
        precision=precision,  # type: ignore[arg-type]
    )
    learner = Learner(nets, config, device=device)
    warmup = 4
    seq = SyntheticSequence("night_city", warmup + frames, h, w, seed=3)
    learner.begin_sequence("bench")
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for index in range(len(seq)):
        frame = seq[index]
        _sync(device)
        start = time.perf_counter()
        result = learner.step(frame, index)
        _sync(device)
        if index >= warmup:
            assert result.adapted and result.replay_samples == 2
            times.append(time.perf_counter() - start)
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None
    return {
        "seconds_per_frame": float(np.mean(times)),
        "seconds_per_frame_min": float(np.min(times)),
        "peak_cuda_mb": peak,
    }


def predictor_latency(h: int, w: int, precision: str, device: torch.device, n: int = 50) -> dict:
    from covio.models.bundle import ModelConfig, Networks
    from covio.realtime.predictor import Predictor

    nets = Networks(ModelConfig(height=h, width=w)).eval()
    predictor = Predictor(nets, device=device, precision=precision)  # type: ignore[arg-type]
    a, b = torch.rand(3, h, w), torch.rand(3, h, w)
    for _ in range(5):
        predictor.relative_pose(a, b)
    times = []
    for _ in range(n):
        _sync(device)
        start = time.perf_counter()
        predictor.relative_pose(a, b)
        _sync(device)
        times.append(time.perf_counter() - start)
    return {
        "p50_ms": float(np.percentile(times, 50) * 1e3),
        "p95_ms": float(np.percentile(times, 95) * 1e3),
    }


def pretrain_seconds(h: int, w: int, precision: str, device: torch.device, tmp: Path) -> dict:
    from covio.pretrain import PretrainConfig, pretrain

    config = PretrainConfig(
        frames=40,
        height=h,
        width=w,
        epochs=1,
        batch_size=8,
        max_steps_per_epoch=6,
        pose_warmup_steps=0,  # s/iteration of the joint steps
        precision=precision,  # type: ignore[arg-type]
    )
    stamps: list[float] = []

    def on_step(step: int, terms: object) -> None:
        _sync(device)
        stamps.append(time.perf_counter())

    pretrain(config, tmp / f"{w}x{h}_{precision}", progress=False, device=device, on_step=on_step)
    steps = np.diff(stamps[1:])  # the first step warms up
    return {"seconds_per_iteration": float(np.mean(steps)), "batch_size": config.batch_size}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--quick", action="store_true", help="320x96 only")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if not torch.cuda.is_available():
        print("benchmarks/gpu.py: no CUDA device on this machine", file=sys.stderr)
        return 2
    import tempfile

    from covio.accel import resolve_device
    from covio.io import atomic_write_text

    device = resolve_device(args.device)
    results: dict = {
        "device": torch.cuda.get_device_name(device),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "settings": {"b": 3, "c": 5, "backbone": "resnet18", "frames_measured": args.frames},
        "learner": {},
        "predictor": {},
        "pretrain": {},
    }
    sizes = [(96, 320)] if args.quick else [(192, 640), (96, 320)]
    with tempfile.TemporaryDirectory() as tmp:
        for h, w in sizes:
            key = f"{w}x{h}"
            for part in ("learner", "predictor", "pretrain"):
                results[part][key] = {}
            for precision in PRECISIONS:
                results["learner"][key][precision] = learner_seconds(
                    h, w, precision, device, args.frames
                )
                results["predictor"][key][precision] = predictor_latency(h, w, precision, device)
                results["pretrain"][key][precision] = pretrain_seconds(
                    h, w, precision, device, Path(tmp)
                )
                print(key, precision, results["learner"][key][precision], flush=True)
    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
