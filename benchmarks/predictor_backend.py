"""The real-time predictor's latency with each backend of its PoseNet encoder, alone and beside
the learner (issues 26 and 28: p95 ≤ 50 ms beside the learner at 10 Hz, 320×96).

For each backend (``torch``: PyTorch float32, channels-last; ``onnxruntime``: the encoder as an
ONNX graph in ONNX Runtime, the decoder in PyTorch, :mod:`covio.export.pose_encoder`) this
script runs :class:`covio.realtime.RealtimeOdometry` on a synthetic drive (the shipped model at
its 320×96) replayed at ``--rate-hz``, one torch thread for the predictor: once with the
learner off (the predictor alone) and once beside the learner with ``covio run --async``'s
defaults (the real-time settings of :mod:`covio.realtime.defaults`, one thread; the CPU split
as ``covio run --async``'s default, :data:`covio.realtime.defaults.SPLIT_CPUS`, since the split
became the default on 2026-12-24; earlier runs had none). The latency of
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
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import write_json
from covio.provenance import provenance
from covio.realtime.defaults import REALTIME_LEARNER, SPLIT_CPUS

RESULTS = Path(__file__).parent / "results" / "predictor_backend.json"
BACKENDS = ("torch", "onnxruntime")


def predictor_run(
    networks: Any,
    frames: list,
    backend: str,
    learner: bool,
    rate_hz: float,
    split_cpus: bool = False,
) -> dict:
    """One replay of ``frames`` through :class:`covio.realtime.RealtimeOdometry` with the
    predictor on ``backend`` (one thread), beside the real-time default learner where
    ``learner``: each kept frame's latency, the adapted fraction and what was pinned (also
    used by ``benchmarks/realtime_affinity.py``)."""
    from covio.models.bundle import Networks
    from covio.online import OnlineConfig
    from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
    from covio.realtime.playback import play

    copy = Networks(networks.config)
    copy.load_state_dict(networks.state_dict())
    settings = LearnerSettings(online=OnlineConfig(**REALTIME_LEARNER), num_threads=1)
    config = RealtimeConfig(
        learner=settings,
        adapt=learner,
        predictor_backend=backend,  # type: ignore[arg-type]
        split_cpus=split_cpus,
    )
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
        "cpu_split": odometry.cpu_split,
    }


def latency_summary(runs: list[dict], warmup: int) -> dict[str, Any]:
    """Runs of :func:`predictor_run` pooled: percentiles over every run's frames after the
    first ``warmup``, each run's p95, adapted fraction and late frames."""
    values = np.concatenate([np.asarray(r["latencies_s"][warmup:]) for r in runs]) * 1e3
    adapted = [r["adapted_fraction"] for r in runs]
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
        "adapted_fraction": adapted,
        "adapted_fraction_mean": (None if None in adapted else round(float(np.mean(adapted)), 4)),
        "late_frames": [r["late_frames"] for r in runs],
        "cpu_split": runs[0]["cpu_split"],
    }


def add_latency_arguments(parser: argparse.ArgumentParser, repeats: int, out: Path) -> None:
    """The drive, rate, repeats, warm-up and output options of the latency benchmarks."""
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=repeats)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--domain", default="sunny_city")
    parser.add_argument("--out", type=Path, default=out)


def shipped_drive(args: argparse.Namespace) -> tuple[Any, list]:
    """The shipped model and ``--domain``'s synthetic drive at its resolution, with PoseNet's
    encoder exported for ONNX Runtime beforehand (so no run pays for the export)."""
    from covio.export.pose_encoder import OnnxPoseEncoder
    from covio.models.checkpoint import load_checkpoint
    from covio.synth import SyntheticSequence

    networks = load_checkpoint("shipped")
    height, width = networks.config.height, networks.config.width
    sequence = SyntheticSequence(args.domain, frames=args.frames, height=height, width=width)
    frames = [sequence[i] for i in range(len(sequence))]
    encoder = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=1)
    print(f"ONNX graph: {encoder.path} (exported now: {encoder.exported})", file=sys.stderr)
    return networks, frames


def latency_settings(args: argparse.Namespace, networks: Any) -> dict[str, Any]:
    """The settings every latency benchmark's results record."""
    return {
        "sequence": f"synth:{args.domain}:frames={args.frames}",
        "resolution": [networks.config.height, networks.config.width],
        "rate_hz": args.rate_hz,
        "predictor_threads": 1,
        "learner": f"the real-time defaults {REALTIME_LEARNER}, 1 thread",
        "warmup_frames_left_out": args.warmup,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_latency_arguments(parser, repeats=2, out=RESULTS)
    args = parser.parse_args()
    networks, frames = shipped_drive(args)
    found: dict[str, dict[str, list[dict]]] = {
        b: {"alone": [], "beside_learner": []} for b in BACKENDS
    }
    for repeat in range(args.repeats):
        for case, learner in (("alone", False), ("beside_learner", True)):
            for backend in BACKENDS:
                print(f"repeat {repeat + 1}: {backend} {case}", file=sys.stderr)
                found[backend][case].append(
                    predictor_run(networks, frames, backend, learner, args.rate_hz, SPLIT_CPUS)
                )
    table = {
        b: {case: latency_summary(runs, args.warmup) for case, runs in cases.items()}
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
            **latency_settings(args, networks),
            "order": "interleaved per repeat: alone, then beside the learner; torch, onnxruntime",
            "split_cpus": SPLIT_CPUS,
        },
        "backends": table,
        "onnxruntime_over_torch": ratios,
        "auto_stays_default": bool(
            table["onnxruntime"]["beside_learner"]["p95_ms"]
            <= table["torch"]["beside_learner"]["p95_ms"]
        ),
    }
    print(write_json(args.out, results))  # creates the folder
    return 0


if __name__ == "__main__":
    sys.exit(main())
