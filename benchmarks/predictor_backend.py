"""The real-time predictor's latency with each backend of its PoseNet encoder, alone and beside
the learner (issues 26 and 28: p95 ≤ 50 ms beside the learner at 10 Hz, 320×96).

For each backend (``torch``: PyTorch float32, channels-last; ``onnxruntime``: the encoder as an
ONNX graph in ONNX Runtime, the decoder in PyTorch, :mod:`covio.export.pose_encoder`) this
script runs :class:`covio.realtime.RealtimeOdometry` on a synthetic drive (the shipped model at
its 320×96) replayed at ``--rate-hz``, one torch thread for the predictor: once with the
learner off (the predictor alone) and once beside the learner with ``covio run --async``'s
defaults (the real-time settings of :mod:`covio.realtime.defaults`, one thread). The latency of
a frame is :attr:`covio.realtime.PoseEstimate.latency_s` (resize, weight swap, PoseNet, pose);
frames the gate skips (no network pass) and the first ``--warmup`` are left out. The runs are
interleaved (torch, onnxruntime, torch, …; ``--repeats`` each), so a change of the machine's
load falls on both; the ratio of the two backends is taken within this run only.

The rule for the default, fixed here before the first measurement: ``--predictor-backend auto``
(ONNX Runtime where installed) stays the CLI's default only while ONNX Runtime's p95 beside the
learner is not above PyTorch's in this benchmark on the machine class the project targets.

Writes benchmarks/results/predictor_backend.json (with :func:`covio.provenance.provenance`) and
prints it:

    .venv/bin/python benchmarks/predictor_backend.py [--frames 150] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import atomic_write_text
from covio.provenance import provenance
from covio.realtime.defaults import REALTIME_LEARNER

RESULTS = Path(__file__).parent / "results" / "predictor_backend.json"
BACKENDS = ("torch", "onnxruntime")


def _run(networks: Any, frames: list, backend: str, learner: bool, rate_hz: float) -> dict:
    from covio.models.bundle import Networks
    from covio.online import OnlineConfig
    from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
    from covio.realtime.playback import play

    copy = Networks(networks.config)
    copy.load_state_dict(networks.state_dict())
    settings = LearnerSettings(online=OnlineConfig(**REALTIME_LEARNER), num_threads=1)
    config = RealtimeConfig(learner=settings, adapt=learner, predictor_backend=backend)  # type: ignore[arg-type]
    torch.set_num_threads(1)
    odometry = RealtimeOdometry(copy.eval(), config).start()
    try:
        assert odometry.predictor is not None and odometry.predictor.backend == backend
        result = play(odometry, frames, rate_hz=rate_hz)
    finally:
        odometry.stop()
    metrics = result.metrics()
    return {
        "latencies_s": [e.latency_s for e in result.estimates if e.kept],
        "adapted_fraction": metrics.get("learner_adapted_fraction") if learner else None,
        "late_frames": metrics.get("late_frames"),
    }


def _summary(runs: list[dict], warmup: int) -> dict[str, Any]:
    values = np.concatenate([np.asarray(r["latencies_s"][warmup:]) for r in runs]) * 1e3
    return {
        "runs": len(runs),
        "frames_timed": int(values.size),
        "p50_ms": round(float(np.percentile(values, 50)), 2),
        "p95_ms": round(float(np.percentile(values, 95)), 2),
        "max_ms": round(float(values.max()), 2),
        "per_run_p95_ms": [
            round(float(np.percentile(np.asarray(r["latencies_s"][warmup:]) * 1e3, 95)), 2)
            for r in runs
        ],
        "adapted_fraction": [r["adapted_fraction"] for r in runs],
        "late_frames": [r["late_frames"] for r in runs],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--domain", default="sunny_city")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()

    from covio.export.pose_encoder import OnnxPoseEncoder
    from covio.models.checkpoint import load_checkpoint
    from covio.synth import SyntheticSequence

    networks = load_checkpoint("shipped")
    height, width = networks.config.height, networks.config.width
    sequence = SyntheticSequence(args.domain, frames=args.frames, height=height, width=width)
    frames = [sequence[i] for i in range(len(sequence))]
    encoder = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=1)
    print(f"ONNX graph: {encoder.path} (exported now: {encoder.exported})", file=sys.stderr)
    found: dict[str, dict[str, list[dict]]] = {
        b: {"alone": [], "beside_learner": []} for b in BACKENDS
    }
    for repeat in range(args.repeats):
        for case, learner in (("alone", False), ("beside_learner", True)):
            for backend in BACKENDS:
                print(f"repeat {repeat + 1}: {backend} {case}", file=sys.stderr)
                found[backend][case].append(_run(networks, frames, backend, learner, args.rate_hz))
    table = {
        b: {case: _summary(runs, args.warmup) for case, runs in cases.items()}
        for b, cases in found.items()
    }
    ratios = {
        case: {
            key: round(table["onnxruntime"][case][key] / table["torch"][case][key], 3)
            for key in ("p50_ms", "p95_ms")
        }
        for case in ("alone", "beside_learner")
    }
    results = {
        "provenance": provenance("shipped"),
        "settings": {
            "sequence": f"synth:{args.domain}:frames={args.frames}",
            "resolution": [height, width],
            "rate_hz": args.rate_hz,
            "predictor_threads": 1,
            "learner": f"the real-time defaults {REALTIME_LEARNER}, 1 thread",
            "warmup_frames_left_out": args.warmup,
            "order": "interleaved per repeat: alone, then beside the learner; torch, onnxruntime",
        },
        "backends": table,
        "onnxruntime_over_torch": ratios,
        "auto_stays_default": bool(
            table["onnxruntime"]["beside_learner"]["p95_ms"]
            <= table["torch"]["beside_learner"]["p95_ms"]
        ),
    }
    text = json.dumps(results, indent=1) + "\n"
    atomic_write_text(args.out, text)  # creates the folder
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
