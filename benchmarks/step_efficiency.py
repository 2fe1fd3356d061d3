"""How much of the CPU's matrix throughput one CoVIO update step uses.

Measures, in one run on this machine:

* the CPU's matrix throughput: a 2048 × 2048 × 2048 ``torch.mm`` (float32; bfloat16 too, where
  the CPU has AMX-BF16 units), best of 5, on 1 and on 2 torch threads, in GFLOP/s;
* one synchronous update step (the shipped model, 320×96, a KITTI-like synthetic drive) per
  setting — the paper's ``c = 5``, ``b = 3`` and the cheaper ones of
  ``benchmarks/realtime_frontier.py`` — its floating-point work counted by
  ``torch.utils.flop_counter.FlopCounterMode`` (convolutions and matrix products, forward and
  backward; a multiply-add counts 2), its wall time (median of the steps after the first) and
  so the achieved GFLOP/s and its fraction of the same thread count's ``torch.mm`` rate;
* the asynchronous learner's step (:meth:`covio.online.Learner.adapt_triplet`, ``c1 b1``) with
  the learner encoding its two pairs itself (``async c1 b1, own features``), with the
  predictor's PoseNet-encoder maps given (``async c1 b1, shared features``, the default since
  the pose-feature hand-over) and with the depth decoder's 2 or 4 lowest-resolution stages
  frozen (``frozen 2``, ``frozen 4``): work counted and timed the same way, so the before and
  after of each is in this run;
* the gradient check before each optimiser step (are all the decoders' gradients finite?):
  covio's one sum per tensor (:func:`covio.online.cycles._all_finite`) against the per-tensor
  ``isfinite().all()`` it replaced, on gradients of the decoders' shapes (median of 20), and the
  ``c1 b1`` step once more with the old check put back (``c1 b1, old gradient check``): the
  ratio of the two steps is taken in this run only.

Written to ``benchmarks/results/step_efficiency.json`` with the provenance record, and printed.

    .venv/bin/python benchmarks/step_efficiency.py [--checkpoint CKPT] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from covio.io import atomic_write_text
from covio.online import Learner, OnlineConfig
from covio.provenance import cpu_description, provenance

HERE = Path(__file__).resolve().parent
SETTINGS: dict[str, dict[str, Any]] = {
    "paper c5 b3": {"update_cycles": 5, "batch_size": 3},
    "c1 b3": {"update_cycles": 1, "batch_size": 3},
    "c1 b1": {"update_cycles": 1, "batch_size": 1},
    "c1 b3 @192x64": {"update_cycles": 1, "batch_size": 3, "train_height": 64, "train_width": 192},
}


def matmul_gflops(dtype: torch.dtype, size: int = 2048, repeats: int = 5) -> float:
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    torch.mm(a, b)  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        torch.mm(a, b)
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def step_cost(nets: Any, frames: list[Any], online: OnlineConfig, steps: int) -> dict[str, Any]:
    learner = Learner(copy.deepcopy(nets), online, device="cpu")
    learner.begin_sequence("drive")
    times, flops = [], None
    for i, frame in enumerate(frames):
        if i == 3:  # count one adapted step's work (the history is full from frame 2 on)
            with FlopCounterMode(display=False) as counter:
                result = learner.step(frame, i)
            flops = counter.get_total_flops()
        else:
            start = time.perf_counter()
            result = learner.step(frame, i)
            if result.adapted and i > 3:
                times.append(time.perf_counter() - start)
        if len(times) >= steps:
            break
    seconds = statistics.median(times)
    return {"gflop_per_step": round((flops or 0) / 1e9, 2), "seconds_per_step": round(seconds, 3)}


ASYNC: dict[str, tuple[dict[str, Any], bool]] = {
    "async c1 b1, own features": ({"update_cycles": 1, "batch_size": 1}, False),
    "async c1 b1, shared features": ({"update_cycles": 1, "batch_size": 1}, True),
    "async c1 b1 frozen 2, shared features": (
        {"update_cycles": 1, "batch_size": 1, "frozen_depth_stages": 2},
        True,
    ),
    "async c1 b1 frozen 4, shared features": (
        {"update_cycles": 1, "batch_size": 1, "frozen_depth_stages": 4},
        True,
    ),
}


def triplet_step_cost(
    nets: Any, frames: list[Any], online: OnlineConfig, steps: int, shared: bool
) -> dict[str, Any]:
    """:func:`step_cost` for the asynchronous learner's step on consecutive triplets, the pairs'
    PoseNet-encoder maps given where ``shared`` (computed here beforehand, as the predictor
    does, and not counted)."""
    import numpy as np

    from covio.batch import image_to_tensor

    learner = Learner(copy.deepcopy(nets), online, device="cpu")
    learner.begin_sequence("drive")
    images = [image_to_tensor(np.ascontiguousarray(f.image)) for f in frames]
    with torch.no_grad():
        maps = [None] + [
            nets.pose_encoder(torch.cat([images[i - 1], images[i]])[None])[-1][0]
            for i in range(1, len(frames))
        ]
    times, flops = [], None
    for t in range(2, len(frames)):
        triplet = frames[t - 2 : t + 1]
        args = (
            (t - 2, t - 1, t),
            np.stack([f.image for f in triplet]),
            np.stack([f.intrinsics for f in triplet]),
            (1.0, 1.0),
        )
        features = torch.stack([maps[t - 1], maps[t]]) if shared else None
        if t == 3:
            with FlopCounterMode(display=False) as counter:
                learner.adapt_triplet(*args, pose_features=features)
            flops = counter.get_total_flops()
        else:
            start = time.perf_counter()
            learner.adapt_triplet(*args, pose_features=features)
            if t > 3:
                times.append(time.perf_counter() - start)
        if len(times) >= steps:
            break
    seconds = statistics.median(times)
    return {"gflop_per_step": round((flops or 0) / 1e9, 2), "seconds_per_step": round(seconds, 3)}


def _old_check(tensors: list[torch.Tensor]) -> bool:
    """The gradient check before covio's one-sum-per-tensor (for the same-run comparison)."""
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def gradient_check_ms(nets: Any) -> dict[str, float]:
    from covio.online.cycles import _all_finite

    grads = [torch.randn_like(p) for n, p in nets.named_parameters() if "decoder" in n]
    out = {}
    for name, check in (
        ("one_sum_per_tensor", _all_finite),
        ("isfinite_all_per_tensor", _old_check),
    ):
        check(grads)
        times = []
        for _ in range(20):
            start = time.perf_counter()
            check(grads)
            times.append(time.perf_counter() - start)
        out[name] = round(1e3 * statistics.median(times), 3)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="shipped")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=4, help="timed steps per setting")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "step_efficiency.json")
    args = parser.parse_args()
    from covio.models.checkpoint import load_checkpoint
    from covio.synth import SyntheticSequence

    nets = load_checkpoint(args.checkpoint).eval()
    cfg = nets.config
    sequence = SyntheticSequence("sunny_city", 10 + args.steps, cfg.height, cfg.width, seed=3)
    frames = [sequence[i] for i in range(len(sequence))]
    amx = bool(cpu_description().get("amx_bf16"))
    out: dict[str, Any] = {"resolution": f"{cfg.width}x{cfg.height}", "threads": {}}
    for threads in args.threads:
        torch.set_num_threads(threads)
        peak = {"fp32": round(matmul_gflops(torch.float32), 1)}
        if amx:
            peak["bf16"] = round(matmul_gflops(torch.bfloat16), 1)
        rows: dict[str, Any] = {}
        for name, values in SETTINGS.items():
            precisions = ["fp32", "bf16"] if amx else ["fp32"]
            for precision in precisions:
                online = dataclasses.replace(OnlineConfig(), precision=precision, **values)
                row = step_cost(nets, frames, online, args.steps)
                achieved = row["gflop_per_step"] / row["seconds_per_step"]
                row["achieved_gflops"] = round(achieved, 1)
                row["fraction_of_matmul"] = round(achieved / peak[precision], 3)
                key = name if precision == "fp32" else f"{name} bf16"
                rows[key] = row
                mm = peak[precision]
                print(f"{threads} thread(s) {key}: {row} (mm {mm} GFLOP/s)", flush=True)
        for name, (values, shared) in ASYNC.items():
            online = dataclasses.replace(OnlineConfig(), **values)
            row = triplet_step_cost(nets, frames, online, args.steps, shared)
            achieved = row["gflop_per_step"] / row["seconds_per_step"]
            row["achieved_gflops"] = round(achieved, 1)
            row["fraction_of_matmul"] = round(achieved / peak["fp32"], 3)
            rows[name] = row
            print(f"{threads} thread(s) {name}: {row}", flush=True)
        import covio.online.cycles as cycles

        new_check = cycles._all_finite
        cycles._all_finite = _old_check  # type: ignore[assignment]
        try:
            online = dataclasses.replace(OnlineConfig(), **SETTINGS["c1 b1"])
            rows["c1 b1, old gradient check"] = step_cost(nets, frames, online, args.steps)
        finally:
            cycles._all_finite = new_check  # type: ignore[assignment]
        print(f"{threads} thread(s) old check: {rows['c1 b1, old gradient check']}", flush=True)
        out["threads"][str(threads)] = {
            "matmul_gflops": peak,
            "steps": rows,
            "gradient_check_ms": gradient_check_ms(nets),
        }
    out["provenance"] = provenance(args.checkpoint)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
