"""Asynchronous CoVIO speed: predictor latency alone and beside the learner, learner updates/s,
and the synchronous learner as the comparison.

For each resolution (320x96, 640x192), ResNet-18, b = 3, c = 5:

* predictor alone: PoseNet latency per frame (resize + weight check + forward), p50 / p95;
* predictor with the learner running in its process, frames pushed at 10 Hz: latency p50 / p95,
  late frames, learner updates (adapted frames) per second, skipped frames;
* synchronous learner: seconds per adapted frame (``covio.online.Learner.step``).

Frames are random images with a constant 10 m/s IMU speed (every frame passes the distance
gate): speed depends on the resolution, not on the content. Random-init weights (speed only).
Threads: predictor 1 (main process), learner 1 (its process), synchronous learner 1 and 2.

    .venv/bin/python benchmarks/realtime.py [--frames 80] [--out benchmarks/results/realtime.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from covio.data.frame import Frame, Imu
from covio.models.bundle import ModelConfig, Networks
from covio.online import Learner, OnlineConfig
from covio.realtime import LearnerSettings, Predictor, RealtimeConfig, RealtimeOdometry
from covio.realtime.playback import play


def frames(n: int, height: int, width: int, rate_hz: float = 10.0) -> list[Frame]:
    rng = np.random.default_rng(0)
    K = np.array([[0.58 * width, 0, width / 2], [0, 1.92 * height, height / 2], [0, 0, 1]])
    out = []
    for i in range(n):
        t = i / rate_hz
        ts = t - np.arange(10)[::-1] / 100.0 if i else np.array([0.0])
        image = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
        out.append(Frame(image, t, K, Imu(ts, np.full(ts.size, 10.0))))
    return out


def percentiles_ms(values: list[float] | np.ndarray) -> dict[str, float]:
    a = 1e3 * np.asarray(values, dtype=np.float64)
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p95_ms": round(float(np.percentile(a, 95)), 2),
    }


def predictor_alone(nets: Networks, stream: list[Frame]) -> dict[str, float]:
    predictor = Predictor(nets, None, min_distance_m=0.0)
    for f in stream[:3]:
        predictor.predict(f)
    predictor.reset()
    return percentiles_ms([predictor.predict(f).latency_s for f in stream])


def with_learner(nets: Networks, stream: list[Frame], online: OnlineConfig) -> dict[str, object]:
    settings = LearnerSettings(online=online, publish_every=1, num_threads=1)
    odometry = RealtimeOdometry(nets, RealtimeConfig(learner=settings)).start()
    try:
        # Let the learner warm up on the first frames (its first step allocates everything).
        play(odometry, stream[:5], rate_hz=10.0, drain_s=60.0)
        odometry.predictor.reset()  # type: ignore[union-attr]
        before = len([r for r in odometry.learner_reports if r.adapted])
        result = play(odometry, stream[5:], rate_hz=10.0)
    finally:
        odometry.stop()
    reports = [r for r in result.reports if r.adapted][before:]
    seconds = [r.seconds for r in reports]
    return {
        "predictor": percentiles_ms([e.latency_s for e in result.estimates]),
        "frames_pushed": len(result.estimates),
        "late_frames": int(np.sum(result.late_s > 1e-3)),
        "replay_s": round(result.wall_s, 2),
        "learner_adapted_steps": len(reports),
        "learner_updates_per_s": round(len(reports) / result.wall_s, 3),
        "learner_seconds_per_step_mean": round(float(np.mean(seconds)), 3) if seconds else None,
        "learner_skipped": result.skipped,
        "weights_versions_used": len({e.weights_version for e in result.estimates}),
    }


def synchronous(nets: Networks, stream: list[Frame], online: OnlineConfig, threads: int) -> dict:
    torch.set_num_threads(threads)
    copy = Networks(nets.config)
    copy.load_state_dict(nets.state_dict())
    learner = Learner(copy, online)
    learner.begin_sequence("bench")
    seconds = []
    for i, f in enumerate(stream):
        result = learner.step(f, i)
        if result.adapted and i >= 4:
            seconds.append(result.seconds["total"])
    torch.set_num_threads(1)
    return {
        "threads": threads,
        "seconds_per_frame": round(float(np.median(seconds)), 3),
        "frames_per_s": round(1.0 / float(np.median(seconds)), 3),
        "frames": len(seconds),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=80, help="frames pushed with the learner")
    parser.add_argument("--sync-frames", type=int, default=4)
    parser.add_argument("--resolutions", default="320x96,640x192", help="WxH,WxH")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/realtime.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    online = OnlineConfig(batch_size=3, update_cycles=5)
    results: dict[str, object] = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "torch": torch.__version__,
        "load_average_before": [round(v, 2) for v in os.getloadavg()],
        "config": {
            "batch_size": 3,
            "update_cycles": 5,
            "backbone": "resnet18",
            "predictor_threads": 1,
            "learner_threads": 1,
            "push_rate_hz": 10.0,
        },
    }
    resolutions = [tuple(int(v) for v in r.split("x")) for r in args.resolutions.split(",")]
    for width, height in resolutions:
        key = f"{width}x{height}"
        nets = Networks(ModelConfig(height=height, width=width)).eval()
        stream = frames(args.frames + 5, height, width)
        entry: dict[str, object] = {}
        entry["predictor_alone"] = predictor_alone(nets, stream[:40])
        print(key, "predictor alone", entry["predictor_alone"], flush=True)
        entry["with_learner"] = with_learner(nets, stream, online)
        print(key, "with learner", entry["with_learner"], flush=True)
        for threads in (1, 2):
            entry[f"sync_{threads}_threads"] = synchronous(
                nets, stream[: args.sync_frames + 4], online, threads
            )
            print(key, "synchronous", entry[f"sync_{threads}_threads"], flush=True)
            results[key] = entry
            write(args.out, results)  # partial results survive an interrupted run
    results["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    results["measured_at"] = time.strftime("%Y-%m-%d %H:%M:%S")
    write(args.out, results)
    print(json.dumps(results, indent=2))


def write(path: Path, results: dict[str, object]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
