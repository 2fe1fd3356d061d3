"""Accuracy of asynchronous CoVIO against the synchronous learner, synthetic and real data.

Two target domains, three runs each from the same source model (default: the shipped one):

* only-source: PoseNet, no adaptation (replayed at the camera rate);
* synchronous CoVIO: every kept frame adapted (``covio.online.Learner``, no time limit);
* asynchronous CoVIO: frames replayed at the camera rate; the predictor gives every pose with
  the latest published weights, the learner (own process, one torch thread) adapts on the
  newest triplet of consecutive kept frames and skips the update steps it has no time for.
  Which steps it takes depends on timing: ``--repeats`` runs, their mean and range reported.

Domains: a synthetic drive (``--domain``, ``--seed``, ``--frames``) and the shared KITTI
odometry excerpt (sequence 06, 51 frames, grey ``image_0``, 10 Hz nominal, speed from the
ground-truth poses; skipped with a note when ``../shared/data`` is absent).

Per run: KITTI t_err (%) and r_err (deg/100 m) over 10–40 m segments (the drives are short),
pose latency p50/p95 (the predictor's for only-source and asynchronous; the learner's step for
synchronous, which gives the pose only after adapting), and for asynchronous the learner's
adapted fraction (adapted triplets / kept frames that completed a triplet). Written to
``benchmarks/results/realtime_accuracy.json`` and printed.

    .venv/bin/python benchmarks/realtime_accuracy.py [--checkpoint CKPT] [--domain night_city]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from covio.data.frame import Frame
from covio.evaluation.errors import EvaluationError
from covio.evaluation.kitti import kitti_errors
from covio.evaluation.trajectory import Trajectory
from covio.models.bundle import Networks
from covio.online import Learner, OnlineConfig
from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
from covio.realtime.playback import play
from covio.synth import SyntheticSequence

ROOT = Path(__file__).resolve().parents[1]
KITTI_EXCERPT = ROOT.parent / "shared" / "data" / "kitti_odometry_excerpt"
LENGTHS_M = (10.0, 20.0, 30.0, 40.0)


def errors(gt: np.ndarray, poses: np.ndarray, stamps: np.ndarray) -> dict[str, float | None]:
    try:
        summary = kitti_errors(
            Trajectory(gt, stamps), Trajectory(gt[0] @ poses, stamps), LENGTHS_M
        ).overall
    except EvaluationError:  # no segment of LENGTHS_M
        return {"t_err_percent": None, "r_err_deg_per_100m": None}
    d = summary.to_dict()
    return {k: round(float(d[k]), 3) for k in ("t_err_percent", "r_err_deg_per_100m")}


def ground_truth(frames: list[Frame]) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 4, 4)`` ground-truth poses and ``(N,)`` timestamps of ``frames``."""
    gt = np.stack([np.asarray(f.pose, dtype=np.float64) for f in frames])
    return gt, np.array([f.timestamp_s for f in frames])


def percentiles_ms(seconds: list[float]) -> dict[str, float]:
    values = 1e3 * np.asarray(seconds)
    return {
        "latency_p50_ms": round(float(np.percentile(values, 50)), 2),
        "latency_p95_ms": round(float(np.percentile(values, 95)), 2),
    }


def copy_of(nets: Networks) -> Networks:
    copy = Networks(nets.config)
    copy.load_state_dict(nets.state_dict())
    return copy.eval()


def load_model(checkpoint: Path | None) -> Networks:
    if checkpoint is None:
        from covio.pretrained import load_shipped

        return load_shipped()
    from covio.models.checkpoint import load_checkpoint

    return load_checkpoint(checkpoint)


def kitti_frames(height: int, width: int) -> list[Frame] | None:
    if not KITTI_EXCERPT.is_dir():
        return None
    from covio.data.sources import open_source

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # speed from the ground-truth poses: said above
        opened = open_source(
            KITTI_EXCERPT, height=height, width=width, nominal_rate_hz=10, speed_from_poses=True
        )
    (sequence,) = opened if isinstance(opened, list) else [opened]
    return [sequence[i] for i in range(len(sequence))]


def asynchronous_run(
    nets: Networks,
    frames: list[Frame],
    online: OnlineConfig,
    rate_hz: float,
    name: str,
    threads: int,
) -> dict[str, object]:
    gt, stamps = ground_truth(frames)
    settings = LearnerSettings(
        online=online, publish_every=1, num_threads=threads, sequence_name=name
    )
    odometry = RealtimeOdometry(copy_of(nets), RealtimeConfig(learner=settings)).start()
    try:
        result = play(odometry, frames, rate_hz=rate_hz)
    finally:
        odometry.stop()
    metrics = result.metrics()
    reports = odometry.learner_reports
    step_s = [r.seconds for r in reports if r.adapted]
    return {
        **errors(gt, result.poses, stamps),
        **percentiles_ms([e.latency_s for e in result.estimates[1:]]),
        "adapted_fraction": round(float(metrics["learner_adapted_fraction"] or 0), 3),
        "adapted_steps": metrics["learner_adapted_steps"],
        "triplets": metrics["learner_triplets"],
        "skipped_steps": odometry.skipped_steps,
        "learner_seconds_per_step": round(float(np.mean(step_s)), 3) if step_s else None,
        "final_weights_version": metrics["final_weights_version"],
        "late_frames": metrics["late_frames"],
        "triplets_trained_on": [list(r.triplet) for r in reports],
    }


def run_domain(
    nets: Networks,
    frames: list[Frame],
    online: OnlineConfig,
    rate_hz: float,
    name: str,
    repeats: int,
    threads: int,
) -> dict[str, object]:
    gt, stamps = ground_truth(frames)
    out: dict[str, object] = {"frames": len(frames), "rate_hz": rate_hz}

    # Only-source: the predictor alone at the camera rate.
    torch.set_num_threads(1)
    source = RealtimeOdometry(copy_of(nets), RealtimeConfig(adapt=False)).start()
    try:
        only = play(source, frames, rate_hz=rate_hz)
    finally:
        source.stop()
    out["only_source"] = {
        **errors(gt, only.poses, stamps),
        **percentiles_ms([e.latency_s for e in only.estimates[1:]]),
    }
    print(name, "only-source", out["only_source"], flush=True)

    # Synchronous CoVIO (no time limit): the pose of a frame comes after its update step.
    learner = Learner(copy_of(nets), online)
    learner.begin_sequence(name)
    start = time.perf_counter()
    steps = [learner.step(f, i) for i, f in enumerate(frames)]
    sync_s = time.perf_counter() - start
    adapted = sum(r.adapted for r in steps)
    out["synchronous"] = {
        **errors(gt, np.stack([r.T_world_cam for r in steps]), stamps),
        **percentiles_ms([r.seconds["total"] for r in steps if r.adapted]),
        "adapted_fraction": round(adapted / max(sum(r.kept for r in steps) - 2, 1), 3),
        "seconds_per_frame": round(sync_s / len(frames), 3),
    }
    print(name, "synchronous", out["synchronous"], flush=True)

    # Asynchronous CoVIO at the camera rate; repeated, as which steps it takes depends on timing.
    runs = [asynchronous_run(nets, frames, online, rate_hz, name, threads) for _ in range(repeats)]
    for run in runs:
        shown = {k: v for k, v in run.items() if k != "triplets_trained_on"}
        print(name, "asynchronous", shown, flush=True)
    summary: dict[str, object] = {}
    for key in ("t_err_percent", "r_err_deg_per_100m", "adapted_fraction"):
        values = [float(r[key]) for r in runs if r[key] is not None]  # type: ignore[arg-type]
        summary[key] = round(float(np.mean(values)), 3) if values else None
        summary[f"{key}_range"] = [round(min(values), 3), round(max(values), 3)] if values else None
    for key in ("latency_p50_ms", "latency_p95_ms", "learner_seconds_per_step"):
        values = [float(r[key]) for r in runs if r[key] is not None]  # type: ignore[arg-type]
        summary[key] = round(float(np.median(values)), 3) if values else None
    out["asynchronous"] = {"mean_of": repeats, "learner_threads": threads, **summary, "runs": runs}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=None, help="default: shipped model")
    parser.add_argument("--domain", default="night_city")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--rate", type=float, default=10.0, help="synthetic replay rate (Hz)")
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3, help="asynchronous runs per domain")
    parser.add_argument("--learner-threads", type=int, default=1)
    parser.add_argument(
        "--precision", default=None, help="OnlineConfig.precision (fp32, bf16); default: its own"
    )
    parser.add_argument("--skip-kitti", action="store_true")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "realtime_accuracy.json"
    )
    args = parser.parse_args()
    nets = load_model(args.checkpoint).eval()
    cfg = nets.config
    online = OnlineConfig(batch_size=args.batch_size, update_cycles=args.cycles)
    if args.precision is not None:
        if "precision" not in {f.name for f in dataclasses.fields(OnlineConfig)}:
            parser.error("--precision: this covio's OnlineConfig has no precision setting")
        online = dataclasses.replace(online, precision=args.precision)
    results: dict[str, object] = {
        "checkpoint": "shipped" if args.checkpoint is None else str(args.checkpoint),
        "resolution": f"{cfg.width}x{cfg.height}",
        "lengths_m": list(LENGTHS_M),
        "online": {
            k: v for k, v in online.to_dict().items() if k not in ("loss",)
        },  # the loss settings are the paper's
        "predictor_threads": 1,
        "cpu_count": os.cpu_count(),
        "load_average_before": [round(v, 2) for v in os.getloadavg()],
    }
    sequence = SyntheticSequence(args.domain, args.frames, cfg.height, cfg.width, args.seed)
    synthetic = [sequence[i] for i in range(len(sequence))]
    results["synthetic"] = {
        "domain": args.domain,
        "seed": args.seed,
        **run_domain(
            nets, synthetic, online, args.rate, args.domain, args.repeats, args.learner_threads
        ),
    }
    frames = None if args.skip_kitti else kitti_frames(cfg.height, cfg.width)
    if frames is None:
        results["kitti"] = {"skipped": f"not run ({KITTI_EXCERPT} absent or --skip-kitti)"}
    else:
        results["kitti"] = {
            "source": "KITTI odometry 06, frames 0-50, image_0, 10 Hz nominal, speed from poses",
            **run_domain(
                nets, frames, online, 10.0, "kitti_06", args.repeats, args.learner_threads
            ),
        }
    results["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
