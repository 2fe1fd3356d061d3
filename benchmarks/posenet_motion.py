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

Per speed and yaw-rate bin (``motion_bins``): on the synthetic stress drives of the domains the
shipped model never saw (``night_city``, ``forest_road``, ``snowy_road``, each driven as every
drive preset of :mod:`covio.synth.drives`, 100 frames, seed 78) and on both shared KITTI
excerpts (06 and 01), PoseNet reads every consecutive pair; the pairs are binned by the true
motion (speed: metres per frame; yaw: degrees per frame about the camera's y axis) and each bin
gets its slope (least squares through the origin: predicted against true, ‖t‖ for speed and the
signed yaw for yaw rate), the Pearson correlation and the mean of both. The rule, fixed before
any model was measured with it (issue "Odometry on real drives"): **a model reads motion when
every bin with at least 10 pairs, pooled over the unseen domains' stress drives, has a slope
within 15 % of 1** (``reads_motion``).

``--source-domains D ...`` (a diagnostic outside the rule): the same stress drives of domains
the model was trained on (seed 78, a drive none of the training seeds drove), pooled into
``source_stress_pooled``. Slopes near 1 there and compressed on the unseen domains say that the
reading does not carry over to looks the model never saw; compressed on both, that it was never
learned.

    .venv/bin/python benchmarks/posenet_motion.py [--checkpoint CKPT ...] \
        [--source-domains sunny_city desert_road] [--out benchmarks/results/posenet_motion.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.geometry import matrix_to_axis_angle
from covio.io import atomic_write_text
from covio.models.checkpoint import load_checkpoint
from covio.provenance import provenance

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[1] / "shared" / "data" / "kitti_odometry_excerpt"
SHARED_01 = HERE.parents[1] / "shared" / "data" / "kitti_odometry_excerpt_01"
STRIDES = (1, 2, 3)
UNSEEN_DOMAINS = ("night_city", "forest_road", "snowy_road")
STRESS_FRAMES, STRESS_SEED = 100, 78
# Bin edges: true metres per frame, and true |yaw| in degrees per frame (10 Hz).
SPEED_BINS_M = (0.01, 0.3, 0.8, 1.5, 2.5, 3.6)
YAW_BINS_DEG = (0.3, 1.0, 2.5, 6.0)
MIN_PAIRS, SLOPE_TOLERANCE = 10, 0.15


def _frames(name: str, height: int, width: int) -> list[Any] | None:
    if name == "kitti_06_excerpt":
        return _kitti(SHARED, height, width)
    from covio.synth import SyntheticSequence

    sequence = SyntheticSequence(name, 30, height, width, seed=77)
    return [sequence[i] for i in range(len(sequence))]


def _kitti(path: Path, height: int, width: int) -> list[Any] | None:
    if not path.is_dir():
        return None
    from covio.data.sources import open_source

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # speed from the poses: not used here
        opened = open_source(
            path, height=height, width=width, nominal_rate_hz=10, speed_from_poses=True
        )
    (sequence,) = opened if isinstance(opened, list) else [opened]
    return [sequence[i] for i in range(len(sequence))]


@torch.no_grad()
def consecutive_readings(nets: Any, frames: list[Any]) -> dict[str, np.ndarray]:
    """PoseNet on every consecutive pair: predicted and true ‖t‖ (m) and yaw (degrees about
    the camera's y axis; PoseNet's ``T_b_a`` against the truth's ``T_{k+1} ^-1 T_k``)."""
    images = [
        torch.from_numpy(np.asarray(f.image)).permute(2, 0, 1)[None].float() / 255 for f in frames
    ]
    truth = [np.asarray(f.pose, dtype=np.float64) for f in frames]
    rows = []
    for k in range(len(frames) - 1):
        axis_angle, t = nets.pose(images[k], images[k + 1])
        relative = np.linalg.inv(truth[k + 1]) @ truth[k]
        true_yaw = float(matrix_to_axis_angle(torch.from_numpy(relative[:3, :3]))[1])
        rows.append(
            (
                float(t.norm()),
                float(np.linalg.norm(relative[:3, 3])),
                float(np.degrees(float(axis_angle[0, 1]))),
                float(np.degrees(true_yaw)),
            )
        )
    a = np.array(rows).reshape(-1, 4)
    return {"pred_m": a[:, 0], "true_m": a[:, 1], "pred_yaw": a[:, 2], "true_yaw": a[:, 3]}


def _bin_stats(predicted: np.ndarray, true: np.ndarray) -> dict[str, Any]:
    n = int(true.size)
    out: dict[str, Any] = {"pairs": n}
    if n == 0:
        return out
    out["slope"] = float(np.dot(predicted, true) / np.dot(true, true))
    enough = n >= 3 and predicted.std() > 0 and true.std() > 0
    out["corr"] = float(np.corrcoef(predicted, true)[0, 1]) if enough else None
    out["predicted_mean"] = float(predicted.mean())
    out["true_mean"] = float(true.mean())
    return out


def motion_bins(readings: dict[str, np.ndarray]) -> dict[str, Any]:
    """Slope, correlation and means per true-speed bin and per true-|yaw| bin."""
    speed: dict[str, Any] = {}
    for lo, hi in itertools.pairwise(SPEED_BINS_M):
        inside = (readings["true_m"] >= lo) & (readings["true_m"] < hi)
        speed[f"{lo}-{hi} m"] = _bin_stats(readings["pred_m"][inside], readings["true_m"][inside])
    yaw: dict[str, Any] = {}
    for lo, hi in itertools.pairwise(YAW_BINS_DEG):
        size = np.abs(readings["true_yaw"])
        inside = (size >= lo) & (size < hi)
        yaw[f"{lo}-{hi} deg"] = _bin_stats(
            readings["pred_yaw"][inside], readings["true_yaw"][inside]
        )
    standing = readings["true_m"] < SPEED_BINS_M[0]
    return {
        "pairs": int(readings["true_m"].size),
        "speed_bins": speed,
        "yaw_bins": yaw,
        "standing": {
            "pairs": int(standing.sum()),
            "predicted_mean_m": float(readings["pred_m"][standing].mean())
            if standing.any()
            else None,
        },
    }


def reads_motion(bins: dict[str, Any]) -> bool:
    """The rule: every bin with at least ``MIN_PAIRS`` pairs has a slope within 15 % of 1."""
    judged = [
        b
        for group in ("speed_bins", "yaw_bins")
        for b in bins[group].values()
        if b["pairs"] >= MIN_PAIRS
    ]
    return bool(judged) and all(abs(b["slope"] - 1.0) <= SLOPE_TOLERANCE for b in judged)


def pooled_stress_bins(
    nets: Any, domains: tuple[str, ...], height: int, width: int, per_set: dict[str, Any]
) -> dict[str, Any]:
    """``motion_bins`` of every drive preset of ``domains`` (``STRESS_FRAMES`` frames, seed
    ``STRESS_SEED``), each written into ``per_set``, and of all of them pooled (returned)."""
    from covio.synth import SyntheticSequence, list_drives

    pooled: dict[str, list[np.ndarray]] = {}
    for domain in domains:
        for drive in list_drives():
            sequence = SyntheticSequence(
                domain, STRESS_FRAMES, height, width, seed=STRESS_SEED, drive=drive
            )
            readings = consecutive_readings(nets, [sequence[i] for i in range(len(sequence))])
            for key, values in readings.items():
                pooled.setdefault(key, []).append(values)
            per_set[f"{domain}:{drive}"] = motion_bins(readings)
            print(f"  {domain}:{drive}: {_line(per_set[f'{domain}:{drive}'])}", flush=True)
    return motion_bins({k: np.concatenate(v) for k, v in pooled.items()})


def stress_and_real_bins(nets: Any, height: int, width: int) -> dict[str, Any]:
    """``motion_bins`` per stress drive and real excerpt, and pooled over the unseen domains'
    stress drives (the rule's input)."""
    per_set: dict[str, Any] = {}
    unseen = pooled_stress_bins(nets, UNSEEN_DOMAINS, height, width, per_set)
    for name, path in (("kitti_06_excerpt", SHARED), ("kitti_01_excerpt", SHARED_01)):
        frames = _kitti(path, height, width)
        if frames is None:
            per_set[name] = f"skipped: {path} absent"
            continue
        per_set[name] = motion_bins(consecutive_readings(nets, frames))
        print(f"  {name}: {_line(per_set[name])}", flush=True)
    return {
        "rule": (
            f"every bin with >= {MIN_PAIRS} pairs, pooled over the stress drives of "
            f"{', '.join(UNSEEN_DOMAINS)}, has |slope - 1| <= {SLOPE_TOLERANCE}"
        ),
        "stress_drives": {"frames": STRESS_FRAMES, "seed": STRESS_SEED},
        "unseen_stress_pooled": unseen,
        "reads_motion": reads_motion(unseen),
        "per_set": per_set,
    }


def _line(bins: dict[str, Any]) -> str:
    def fmt(group: str) -> str:
        return " ".join(
            f"{name}:{b['slope']:.2f}({b['pairs']})"
            for name, b in bins[group].items()
            if b["pairs"] > 0
        )

    return f"speed slopes {fmt('speed_bins')} | yaw slopes {fmt('yaw_bins')}"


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
    parser.add_argument(
        "--source-domains",
        nargs="+",
        default=[],
        metavar="DOMAIN",
        help="also pool the stress drives of these (trained-on) domains: a diagnostic",
    )
    parser.add_argument("--out", type=Path, default=HERE / "results" / "posenet_motion.json")
    args = parser.parse_args()
    overlap = set(args.source_domains) & set(UNSEEN_DOMAINS)
    if overlap:
        parser.error(f"--source-domains: {sorted(overlap)} are the rule's unseen domains")
    torch.set_num_threads(2)
    result: dict[str, Any] = {}
    for checkpoint in args.checkpoint or ["shipped"]:
        nets = load_checkpoint(checkpoint).eval()
        cfg = nets.config
        entry: dict[str, Any] = {
            "resolution": f"{cfg.width}x{cfg.height}",
            "provenance": provenance(checkpoint),
            "data": {},
        }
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
        print(f"{checkpoint}: per speed and yaw-rate bin", flush=True)
        entry["motion_bins"] = bins = stress_and_real_bins(nets, cfg.height, cfg.width)
        pooled = bins["unseen_stress_pooled"]
        print(
            f"{checkpoint} unseen stress drives pooled: {_line(pooled)}; reads motion: "
            f"{bins['reads_motion']}",
            flush=True,
        )
        if args.source_domains:
            source = tuple(args.source_domains)
            bins["source_domains"] = list(source)
            bins["source_stress_pooled"] = pooled_stress_bins(
                nets, source, cfg.height, cfg.width, bins["per_set"]
            )
            print(
                f"{checkpoint} source domains' stress drives pooled: "
                f"{_line(bins['source_stress_pooled'])}",
                flush=True,
            )
        result[checkpoint] = entry
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
