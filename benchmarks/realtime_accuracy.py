"""Accuracy of asynchronous CoVIO against the synchronous learner on a synthetic target domain.

One drive of a synthetic target domain, three runs from the same source checkpoint:

* only-source: PoseNet, no adaptation;
* synchronous CoVIO: every kept frame adapted (``covio.online.Learner``, no time limit);
* asynchronous CoVIO: frames replayed at ``--rate`` Hz; the predictor gives every pose with the
  latest published weights, the learner (own process, 1 thread) adapts on the newest frame.

KITTI t_err (%) and r_err (deg/100 m) over short segments (the drives are short), written to
``benchmarks/results/realtime_accuracy.json`` and printed.

    .venv/bin/python benchmarks/realtime_accuracy.py --checkpoint CKPT [--domain night_city]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from covio.evaluation.trajectory import Trajectory
from covio.models.checkpoint import load_checkpoint
from covio.online import Learner, OnlineConfig
from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
from covio.realtime.playback import play
from covio.runs import errors_of
from covio.synth import SyntheticSequence

LENGTHS_M = (10.0, 20.0, 30.0, 40.0, 50.0)


def errors(gt: np.ndarray, poses: np.ndarray, stamps: np.ndarray) -> dict[str, float | None]:
    summary = errors_of(Trajectory(gt, stamps), Trajectory(gt[0] @ poses, stamps), LENGTHS_M)
    if summary is None:
        return {"t_err_percent": None, "r_err_deg_per_100m": None}
    d = dataclasses.asdict(summary)
    return {k: round(float(d[k]), 3) for k in ("t_err_percent", "r_err_deg_per_100m")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--domain", default="night_city")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=3)
    parser.add_argument("--sync-threads", type=int, default=2)
    parser.add_argument(
        "--out", type=Path, default=Path("benchmarks/results/realtime_accuracy.json")
    )
    args = parser.parse_args()
    nets = load_checkpoint(args.checkpoint)
    cfg = nets.config
    sequence = SyntheticSequence(args.domain, args.frames, cfg.height, cfg.width, args.seed)
    frames = [sequence[i] for i in range(len(sequence))]
    gt = np.stack([np.asarray(f.pose, dtype=np.float64) for f in frames])
    stamps = np.array([f.timestamp_s for f in frames])
    online = OnlineConfig(
        batch_size=args.batch_size, update_cycles=args.cycles, loss=OnlineConfig().loss
    )
    online = dataclasses.replace(
        online, loss=dataclasses.replace(online.loss, scales=tuple(cfg.scales))
    )
    results: dict[str, object] = {
        "checkpoint": str(args.checkpoint),
        "domain": args.domain,
        "frames": args.frames,
        "seed": args.seed,
        "resolution": f"{cfg.width}x{cfg.height}",
        "lengths_m": list(LENGTHS_M),
        "batch_size": args.batch_size,
        "update_cycles": args.cycles,
        "load_average_before": [round(v, 2) for v in os.getloadavg()],
    }

    # Only-source: the predictor alone, no learner.
    torch.set_num_threads(1)
    source = RealtimeOdometry(load_checkpoint(args.checkpoint), RealtimeConfig(adapt=False))
    source.start()
    only = play(source, frames, rate_hz=1e6)
    source.stop()
    results["only_source"] = errors(gt, only.poses, stamps)
    print("only-source", results["only_source"], flush=True)

    # Synchronous CoVIO (no time limit).
    torch.set_num_threads(args.sync_threads)
    learner = Learner(load_checkpoint(args.checkpoint), online)
    learner.begin_sequence(args.domain)
    start = time.perf_counter()
    poses = np.stack([learner.step(f, i).T_world_cam for i, f in enumerate(frames)])
    sync_s = time.perf_counter() - start
    results["synchronous"] = {
        **errors(gt, poses, stamps),
        "seconds_per_frame": round(sync_s / len(frames), 3),
        "threads": args.sync_threads,
    }
    print("synchronous", results["synchronous"], flush=True)

    # Asynchronous CoVIO at the camera rate.
    torch.set_num_threads(1)
    settings = LearnerSettings(online=online, publish_every=1, num_threads=1)
    odometry = RealtimeOdometry(load_checkpoint(args.checkpoint), RealtimeConfig(learner=settings))
    odometry.start()
    try:
        result = play(odometry, frames, rate_hz=args.rate)
    finally:
        odometry.stop()
    metrics = result.metrics()
    results["asynchronous"] = {
        **errors(gt, result.poses, stamps),
        "rate_hz": args.rate,
        "learner_adapted_steps": metrics["learner_adapted_steps"],
        "learner_skipped": odometry.skipped_frames,
        "final_weights_version": metrics["final_weights_version"],
        "predictor_latency_p50_ms": round(1e3 * float(metrics["latency_p50_s"] or 0), 2),
        "predictor_latency_p95_ms": round(1e3 * float(metrics["latency_p95_s"] or 0), 2),
    }
    print("asynchronous", results["asynchronous"], flush=True)
    results["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
