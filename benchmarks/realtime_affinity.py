"""The real-time predictor's latency beside the learner with and without CPUs of their own
(issue 28: p95 ≤ 50 ms beside the learner at 10 Hz, 320×96).

With ``split_cpus`` (:attr:`covio.realtime.RealtimeConfig.split_cpus`, ``--split-cpus on``)
the learner process runs on the last CPU of this process's set and the predictor's thread on
the others; without it the operating system places both, and on a 2-core machine the
learner's step then lands on the predictor's core now and then. This script runs
:class:`covio.realtime.RealtimeOdometry` on a synthetic drive (the shipped model at its 320×96)
replayed at ``--rate-hz`` beside the learner with ``covio run --async``'s defaults (the
real-time settings of :mod:`covio.realtime.defaults`, one thread each), for each predictor
backend (``torch``, ``onnxruntime``) with the split off and on, interleaved per repeat (off
torch, off onnxruntime, on torch, on onnxruntime, …), so that a change of the machine's load
falls on all four; ratios are taken within this run only. The latency of a frame is
:attr:`covio.realtime.PoseEstimate.latency_s`; frames the gate skips and the first
``--warmup`` are left out.

The rule for the default, fixed here before the first run of this script (an exploratory run
of the same comparison, 2 × 140 frames, PyTorch predictor, gave p95 58.3 → 50.5 ms; it is not
counted): :data:`covio.realtime.defaults.SPLIT_CPUS` becomes ``True`` only if, with the
default predictor backend (PyTorch), the pooled p95 beside the learner with the split is below
the one without it **and** the pooled fraction of kept triplets the learner adapted is not
lower by more than 0.05; otherwise it stays ``False``. ONNX Runtime's rows are reported, not
judged.

Writes benchmarks/results/realtime_affinity.json (with :func:`covio.provenance.provenance`) and
prints it:

    .venv/bin/python benchmarks/realtime_affinity.py [--frames 150] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import atomic_write_text
from covio.provenance import provenance
from covio.realtime.defaults import REALTIME_LEARNER

RESULTS = Path(__file__).parent / "results" / "realtime_affinity.json"
BACKENDS = ("torch", "onnxruntime")
SPLITS = (False, True)
MAX_ADAPTED_DROP = 0.05


def _run(networks: Any, frames: list, backend: str, split: bool, rate_hz: float) -> dict:
    from covio.models.bundle import Networks
    from covio.online import OnlineConfig
    from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
    from covio.realtime.playback import play

    copy = Networks(networks.config)
    copy.load_state_dict(networks.state_dict())
    settings = LearnerSettings(online=OnlineConfig(**REALTIME_LEARNER), num_threads=1)
    config = RealtimeConfig(
        learner=settings,
        predictor_backend=backend,  # type: ignore[arg-type]
        split_cpus=split,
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
        "adapted_fraction": metrics.get("learner_adapted_fraction"),
        "late_frames": metrics.get("late_frames"),
        "cpu_split": odometry.cpu_split,
    }


def _summary(runs: list[dict], warmup: int) -> dict[str, Any]:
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
        "adapted_fraction_mean": round(float(np.mean(adapted)), 4),
        "late_frames": [r["late_frames"] for r in runs],
        "cpu_split": runs[0]["cpu_split"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--domain", default="sunny_city")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()

    from covio.export.pose_encoder import OnnxPoseEncoder
    from covio.models.checkpoint import load_checkpoint
    from covio.synth import SyntheticSequence

    if len(os.sched_getaffinity(0)) < 2:
        print("realtime_affinity: needs at least two CPUs to split", file=sys.stderr)
        return 2
    networks = load_checkpoint("shipped")
    height, width = networks.config.height, networks.config.width
    sequence = SyntheticSequence(args.domain, frames=args.frames, height=height, width=width)
    frames = [sequence[i] for i in range(len(sequence))]
    encoder = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=1)
    print(f"ONNX graph: {encoder.path} (exported now: {encoder.exported})", file=sys.stderr)
    found: dict[str, dict[str, list[dict]]] = {b: {"off": [], "on": []} for b in BACKENDS}
    for repeat in range(args.repeats):
        for split in SPLITS:
            for backend in BACKENDS:
                case = "on" if split else "off"
                print(f"repeat {repeat + 1}: {backend} split {case}", file=sys.stderr)
                found[backend][case].append(_run(networks, frames, backend, split, args.rate_hz))
    table = {
        b: {case: _summary(runs, args.warmup) for case, runs in cases.items()}
        for b, cases in found.items()
    }
    ratios = {
        b: {
            key: round(table[b]["on"][key] / table[b]["off"][key], 3)
            for key in ("p50_ms", "p95_ms")
        }
        for b in BACKENDS
    }
    judged = table["torch"]
    adapted_drop = judged["off"]["adapted_fraction_mean"] - judged["on"]["adapted_fraction_mean"]
    split_default = bool(
        judged["on"]["p95_ms"] < judged["off"]["p95_ms"] and adapted_drop <= MAX_ADAPTED_DROP
    )
    results = {
        "provenance": provenance("shipped"),
        "settings": {
            "sequence": f"synth:{args.domain}:frames={args.frames}",
            "resolution": [height, width],
            "rate_hz": args.rate_hz,
            "predictor_threads": 1,
            "learner": f"the real-time defaults {REALTIME_LEARNER}, 1 thread",
            "warmup_frames_left_out": args.warmup,
            "order": "interleaved per repeat: split off, then on; torch, onnxruntime",
            "rule": "split_cpus becomes the default iff, with the PyTorch predictor, the pooled "
            "p95 beside the learner is lower with the split and the mean adapted fraction is "
            f"not lower by more than {MAX_ADAPTED_DROP}",
        },
        "backends": table,
        "on_over_off": ratios,
        "torch_adapted_fraction_drop": round(adapted_drop, 4),
        "split_cpus_default": split_default,
    }
    text = json.dumps(results, indent=1) + "\n"
    atomic_write_text(args.out, text)  # creates the folder
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
