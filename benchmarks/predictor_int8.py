"""The int8 predictor (``--predictor-backend onnxruntime-int8``) against PyTorch's float32 one:
its accuracy on every drive, and its latency beside the learner (issues 28 and 26: p95 ≤ 50 ms
beside the learner at 10 Hz, 320×96).

Accuracy (deterministic, no learner): the shipped model's :class:`covio.realtime.Predictor`
(only-source: no weights published) over the shared KITTI 06 and 01 excerpts (10 Hz, speed from
the poses) and the six synthetic stress drives the motion-model rule judges by (night_city,
forest_road, snowy_road × stop_and_go, intersection; seed 78, ``--stress-frames``), once with
each backend: t_err % / r_err °/100 m over 10–50 m segments of each trajectory, and per network
pass the int8 pose's difference from PyTorch's (translation relative to PyTorch's length,
rotation in degrees).

Latency: :func:`predictor_backend.predictor_run` beside the real-time default learner with
the default CPU split, ``--repeats`` interleaved runs of each of ``torch``, ``onnxruntime``
and ``onnxruntime-int8`` (so a change of the machine's load falls on all three), the pooled
p50 / p95 of the kept frames after ``--warmup``, and the adapted fraction.

The rule, fixed here (2026-12-24) before the first measurement: the CLI's default predictor
backend becomes int8 (where ONNX Runtime can run it) iff (1) on every drive int8's t_err and
r_err are within 10 % or 0.5 points (whichever is larger) of PyTorch's, and (2) its pooled p95
beside the learner is below PyTorch's in the same run, with the mean adapted fraction not
lower by more than 0.05. Issue 28's target (p95 ≤ 50 ms) is reported, not part of the rule.

Writes benchmarks/results/predictor_int8.json (with :func:`covio.provenance.provenance`) and
prints it:

    .venv/bin/python benchmarks/predictor_int8.py [--repeats 3] [--frames 150]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import write_json
from covio.provenance import provenance
from predictor_backend import (  # this folder's script
    add_latency_arguments,
    latency_settings,
    latency_summary,
    predictor_run,
    shipped_drive,
)

RESULTS = Path(__file__).parent / "results" / "predictor_int8.json"
SHARED = Path(os.environ.get("COVIO_SHARED_DATA", Path(__file__).parents[2] / "shared" / "data"))
BACKENDS = ("torch", "onnxruntime", "onnxruntime-int8")
LENGTHS_M = (10.0, 20.0, 30.0, 40.0, 50.0)
STRESS = [
    (d, p)
    for d in ("night_city", "forest_road", "snowy_road")
    for p in ("stop_and_go", "intersection")
]
STRESS_SEED = 78


def accuracy_drives(height: int, width: int, stress_frames: int) -> dict[str, list]:
    """The drives of the accuracy part, at the network resolution."""
    from covio.data.kitti import KittiSequence
    from covio.data.resize import resize_frame
    from covio.synth import SyntheticSequence

    drives: dict[str, list] = {}
    for name, folder, seq in (
        ("kitti_06_excerpt", "kitti_odometry_excerpt", "06"),
        ("kitti_01_excerpt", "kitti_odometry_excerpt_01", "01"),
    ):
        root = SHARED / folder
        if not root.is_dir():
            print(f"skipped {name}: {root} is not there", file=sys.stderr)
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the speed from the poses: said in the docstring
            kitti = KittiSequence(root, seq, nominal_rate_hz=10.0, speed_from_poses=True)
        drives[name] = [resize_frame(kitti[i], height, width) for i in range(len(kitti))]
    for domain, preset in STRESS:
        synth = SyntheticSequence(
            domain, stress_frames, height, width, STRESS_SEED, drive=preset, cache_size=0
        )
        drives[f"{domain}:{preset}"] = [synth[i] for i in range(len(synth))]
    return drives


def accuracy(networks: Any, frames: list, name: str) -> dict[str, Any]:
    """Both backends' only-source trajectories of ``frames``: their KITTI errors and the
    per-pass pose differences of int8 from PyTorch."""
    from covio.evaluation.kitti import kitti_errors
    from covio.evaluation.trajectory import Trajectory
    from covio.models.bundle import Networks
    from covio.realtime import Predictor

    poses: dict[str, list[np.ndarray]] = {}
    worlds: dict[str, list[np.ndarray]] = {}
    kept: list[bool] = []
    for backend in ("torch", "onnxruntime-int8"):
        copy = Networks(networks.config)
        copy.load_state_dict(networks.state_dict())
        predictor = Predictor(copy.eval(), backend=backend, threads=1)  # type: ignore[arg-type]
        estimates = [predictor.predict(frame) for frame in frames]
        poses[backend] = [e.pose for e in estimates]
        worlds[backend] = [e.T_world_cam for e in estimates]
        kept = [e.kept for e in estimates]
    gt = Trajectory(np.stack([f.pose for f in frames]), source=name)
    row: dict[str, Any] = {"frames": len(frames), "kept": int(sum(kept))}
    for backend in ("torch", "onnxruntime-int8"):
        est = Trajectory(np.stack(worlds[backend]))
        overall = kitti_errors(gt, est, LENGTHS_M, sequence=name).overall
        row[backend] = {
            "t_err_percent": round(overall.t_err_percent, 3),
            "r_err_deg_per_100m": round(overall.r_err_deg_per_100m, 3),
        }
    translation, rotation = [], []
    for a, b in zip(poses["onnxruntime-int8"], poses["torch"], strict=True):
        length = float(np.linalg.norm(b[:3, 3]))
        if length > 0:  # a network pass (a gated frame has the identity in both)
            translation.append(float(np.linalg.norm(a[:3, 3] - b[:3, 3])) / length)
            cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
            rotation.append(float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))))
    row["int8_minus_torch_per_pass"] = {
        "passes": len(translation),
        "translation_relative_p50": round(float(np.percentile(translation, 50)), 5),
        "translation_relative_p95": round(float(np.percentile(translation, 95)), 5),
        "rotation_deg_p50": round(float(np.percentile(rotation, 50)), 5),
        "rotation_deg_p95": round(float(np.percentile(rotation, 95)), 5),
    }
    return row


def within(int8: float, reference: float) -> bool:
    """The rule's accuracy band: within 10 % or 0.5 points of PyTorch's, whichever is larger."""
    return abs(int8 - reference) <= max(0.1 * abs(reference), 0.5)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_latency_arguments(parser, repeats=3, out=RESULTS)
    parser.add_argument("--stress-frames", type=int, default=300)
    parser.add_argument("--skip-latency", action="store_true", help="the accuracy part only")
    args = parser.parse_args()
    torch.set_num_threads(1)
    networks, frames = shipped_drive(args)
    height, width = networks.config.height, networks.config.width
    from covio.evaluation.errors import EvaluationError
    from covio.export.pose_encoder import OnnxPoseEncoder

    int8 = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=1, int8=True)
    print(f"int8 graph: {int8.path} (made now: {int8.exported})", file=sys.stderr)

    drives = accuracy_drives(height, width, args.stress_frames)
    rows = {}
    for name, drive in drives.items():
        try:
            rows[name] = accuracy(networks, drive, name)
        except EvaluationError as exc:  # a drive too short for 10 m segments (--stress-frames)
            raise SystemExit(f"{name}: {exc.message}") from None
        print(name, json.dumps(rows[name]), file=sys.stderr)
    accuracy_holds = all(
        within(row["onnxruntime-int8"][key], row["torch"][key])
        for row in rows.values()
        for key in ("t_err_percent", "r_err_deg_per_100m")
    )

    table: dict[str, Any] = {}
    if not args.skip_latency:
        found: dict[str, list[dict]] = {b: [] for b in BACKENDS}
        from covio.realtime.defaults import SPLIT_CPUS

        for repeat in range(args.repeats):
            for backend in BACKENDS:
                print(f"repeat {repeat + 1}: {backend} beside the learner", file=sys.stderr)
                found[backend].append(
                    predictor_run(networks, frames, backend, True, args.rate_hz, SPLIT_CPUS)
                )
        table = {b: latency_summary(runs, args.warmup) for b, runs in found.items()}
    faster = bool(table) and (
        table["onnxruntime-int8"]["p95_ms"] < table["torch"]["p95_ms"]
        and table["onnxruntime-int8"]["adapted_fraction_mean"]
        >= table["torch"]["adapted_fraction_mean"] - 0.05
    )
    results = {
        "provenance": provenance("shipped"),
        "settings": {
            **latency_settings(args, networks),
            "order": "interleaved per repeat: torch, onnxruntime, onnxruntime-int8",
            "accuracy_drives": list(drives),
            "accuracy": "only-source predictor, no learner; KITTI with the speed from the poses",
            "lengths_m": list(LENGTHS_M),
            "int8_graph": int8.path.name,
            "int8_check_relative_error": round(int8.relative_error, 5),
        },
        "accuracy": rows,
        "latency_beside_learner": table,
        "rule": {
            "accuracy_holds": accuracy_holds,
            "int8_p95_below_torch_adapted_kept": faster,
            "int8_becomes_default": bool(accuracy_holds and faster),
        },
        "target_p95_le_50_ms": (
            None if not table else bool(table["onnxruntime-int8"]["p95_ms"] <= 50.0)
        ),
    }
    print(write_json(args.out, results))  # creates the folder
    return 0


if __name__ == "__main__":
    sys.exit(main())
