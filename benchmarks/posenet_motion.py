"""Does PoseNet measure motion? Its translation against the true one on frame pairs 1, 2, 3 apart.

For each checkpoint (default: the shipped model) and each data set — the synthetic source
domain ``sunny_city``, the targets ``night_city`` and ``forest_road`` (30 frames each, seed 77),
and the shared KITTI 06 excerpt where ``../shared`` has it — PoseNet runs on the pairs
``(k, k + s)`` for ``s`` = 1, 2, 3 (every third ``k``) and on each frame with itself. Written per
data set: the mean predicted and true ‖t‖ per ``s``, the Pearson correlation of predicted with
true ‖t‖ over all pairs, and the mean ‖t‖ of a frame with itself (0 for a network that measures
motion; the speed it always outputs for one that does not), the scale at ``s`` = 1 (mean
predicted over mean true ‖t‖: on a nearly straight drive such as the KITTI excerpt the KITTI
t_err is mostly this ratio's distance from 1) and, for ``s`` = 1, the mean predicted and true
rotation (axis-angle, degrees, about the camera's x / y / z axes: a non-zero mean yaw on a
straight drive is a turning bias). A PoseNet that measures motion gives predicted ‖t‖ that
grows with ``s`` and a correlation near 1.

    .venv/bin/python benchmarks/posenet_motion.py [--checkpoint CKPT ...] \
        [--out benchmarks/results/posenet_motion.json]
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.geometry import matrix_to_axis_angle
from covio.io import atomic_write_text
from covio.models.checkpoint import load_checkpoint

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / "shared" / "data" / "kitti_odometry_excerpt"
STRIDES = (1, 2, 3)


def _frames(name: str, height: int, width: int) -> list[Any] | None:
    if name == "kitti_06_excerpt":
        if not SHARED.is_dir():
            return None
        from covio.data.sources import open_source

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # speed from the poses: not used here
            opened = open_source(
                SHARED, height=height, width=width, nominal_rate_hz=10, speed_from_poses=True
            )
        (sequence,) = opened if isinstance(opened, list) else [opened]
    else:
        from covio.synth import SyntheticSequence

        sequence = SyntheticSequence(name, 30, height, width, seed=77)
    return [sequence[i] for i in range(len(sequence))]


@torch.no_grad()
def measure(nets: Any, frames: list[Any]) -> dict[str, Any]:
    images = [
        torch.from_numpy(np.asarray(f.image)).permute(2, 0, 1)[None].float() / 255 for f in frames
    ]
    truth = np.stack([np.asarray(f.pose, dtype=np.float64) for f in frames])
    predicted, actual, per_stride = [], [], {}
    rotations: list[tuple[np.ndarray, np.ndarray]] = []
    for s in STRIDES:
        pairs = []
        for k in range(0, len(frames) - s, 3):
            axis_angle, t = nets.pose(images[k], images[k + s])
            moved = float(np.linalg.norm(truth[k + s][:3, 3] - truth[k][:3, 3]))
            pairs.append((float(t.norm()), moved))
            if s == 1:
                # PoseNet gives T_b_a (frame k's points in frame k+1's camera)
                relative = np.linalg.inv(truth[k + 1]) @ truth[k]
                true_aa = matrix_to_axis_angle(torch.from_numpy(relative[:3, :3]))
                rotations.append((axis_angle[0].double().numpy(), true_aa.numpy()))
        p = np.array(pairs)
        predicted += list(p[:, 0])
        actual += list(p[:, 1])
        per_stride[str(s)] = {
            "pairs": len(p),
            "predicted_m": float(p[:, 0].mean()),
            "true_m": float(p[:, 1].mean()),
        }
    still = [float(nets.pose(x, x)[1].norm()) for x in images[::3]]
    pred, true = np.array(predicted), np.array(actual)
    corr = float(np.corrcoef(pred, true)[0, 1]) if pred.std() > 0 and true.std() > 0 else None
    rot_pred = np.degrees(np.stack([r[0] for r in rotations]))
    rot_true = np.degrees(np.stack([r[1] for r in rotations]))
    return {
        "frames": len(frames),
        "scale_s1": per_stride["1"]["predicted_m"] / per_stride["1"]["true_m"],
        "rotation_s1_deg": {
            "axes": "camera x (pitch), y (yaw), z (roll)",
            "predicted_mean": rot_pred.mean(0).tolist(),
            "true_mean": rot_true.mean(0).tolist(),
            "mean_abs_error": np.abs(rot_pred - rot_true).mean(0).tolist(),
        },
        "per_stride": per_stride,
        "translation_norm_corr": corr,
        "predicted_std_m": float(pred.std()),
        "true_std_m": float(true.std()),
        "still_translation_m": float(np.mean(still)),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", action="append", help="default: shipped (repeatable)")
    parser.add_argument("--out", type=Path, default=HERE / "results" / "posenet_motion.json")
    args = parser.parse_args()
    torch.set_num_threads(2)
    result: dict[str, Any] = {}
    for checkpoint in args.checkpoint or ["shipped"]:
        nets = load_checkpoint(checkpoint).eval()
        cfg = nets.config
        entry: dict[str, Any] = {"resolution": f"{cfg.width}x{cfg.height}", "data": {}}
        for name in ("sunny_city", "night_city", "forest_road", "kitti_06_excerpt"):
            frames = _frames(name, cfg.height, cfg.width)
            if frames is None:
                entry["data"][name] = "skipped: ../shared/data/kitti_odometry_excerpt absent"
                continue
            entry["data"][name] = row = measure(nets, frames)
            strides = ", ".join(
                f"s={s}: {v['predicted_m']:.2f} vs {v['true_m']:.2f} m"
                for s, v in row["per_stride"].items()
            )
            corr = row["translation_norm_corr"]
            print(
                f"{checkpoint} {name}: {strides}; corr "
                f"{'n/a' if corr is None else f'{corr:.2f}'}; a frame with itself "
                f"{row['still_translation_m']:.2f} m; scale at s=1 {row['scale_s1']:.2f}; "
                f"mean yaw at s=1 {row['rotation_s1_deg']['predicted_mean'][1]:+.3f} deg "
                f"(true {row['rotation_s1_deg']['true_mean'][1]:+.3f})",
                flush=True,
            )
        result[checkpoint] = entry
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
