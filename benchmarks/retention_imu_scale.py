"""Post hoc: would the IMU's distance as each pose's length undo the forgetting?

Reads a finished continual experiment (``covio experiment … --out OUT``; its jobs' trajectory
files and logs) and, for every sequence folder (online and after all), re-scales each kept
frame's relative motion to the IMU distance the distance gate measured for it (``log.csv``'s
``distance_m``), keeping PoseNet's rotation and direction, re-chains the poses and evaluates
the KITTI errors against the same ground truth. Nothing is re-run: the networks' outputs are
the recorded ones. Only-source gets the same treatment, so the comparison stays fair.

This is an analysis of runs already seen (for the retention experiments, the held-out seeds
too), not a selection: an output that used it would need its own rule and confirmation.

    .venv/bin/python benchmarks/retention_imu_scale.py benchmarks/results/retention/confirm_run \\
        --out benchmarks/results/retention/imu_scale_posthoc.json
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from covio.evaluation.formats import read_kitti
from covio.evaluation.kitti import kitti_errors
from covio.evaluation.trajectory import Trajectory
from covio.provenance import provenance

LENGTHS_M = (10.0, 20.0, 30.0, 40.0)


def imu_scaled(poses: np.ndarray, distances_m: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` ``T_world_cam`` with each kept frame's motion from the previous frame
    re-scaled to ``distances_m`` (frames not kept, and motions without a translation, stay)."""
    out = [poses[0]]
    for i in range(1, len(poses)):
        T = np.linalg.inv(poses[i - 1]) @ poses[i]  # T_prev_cur
        norm = float(np.linalg.norm(T[:3, 3]))
        if kept[i] and norm > 1e-12:
            T = T.copy()
            T[:3, 3] *= distances_m[i] / norm
        out.append(out[-1] @ T)
    return np.stack(out)


def _log(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    with (folder / "log.csv").open() as f:
        rows = list(csv.DictReader(f))
    distance = np.array([float(r["distance_m"]) for r in rows])
    kept = np.array([r["kept"] == "1" for r in rows])
    return distance, kept


def evaluate_folder(folder: Path) -> dict[str, Any]:
    """Recorded and IMU-scaled t_err / r_err of one sequence folder."""
    gt = read_kitti(folder / "gt_kitti.txt")
    est = read_kitti(folder / "trajectory_kitti.txt")
    distance, kept = _log(folder)
    if len(distance) != len(est.poses):
        raise ValueError(
            f"{folder}: log.csv has {len(distance)} frames, the trajectory {len(est.poses)}"
        )
    scaled = Trajectory(imu_scaled(est.poses, distance, kept), source=f"{folder} (IMU-scaled)")
    result: dict[str, Any] = {}
    for name, trajectory in (("recorded", est), ("imu_scaled", scaled)):
        overall = kitti_errors(gt, trajectory, LENGTHS_M).overall
        result[name] = {
            "t_err_percent": overall.t_err_percent,
            "r_err_deg_per_100m": overall.r_err_deg_per_100m,
        }
    # The recorded numbers must be the run's own (the same evaluation as its metrics.json).
    recorded = json.loads((folder / "metrics.json").read_text())["t_err_percent"]
    if not np.isclose(result["recorded"]["t_err_percent"], recorded, rtol=1e-6):
        raise ValueError(f"{folder}: t_err {result['recorded']['t_err_percent']} != {recorded}")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", type=Path, help="a continual experiment's --out folder")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    jobs: dict[str, Any] = {}
    for job in sorted((args.experiment / "jobs").iterdir()):
        if not (job / "done.json").is_file():
            continue
        folders = sorted(p.parent for p in job.glob("*/log.csv"))
        folders += sorted(p.parent for p in job.glob("after/*/log.csv"))
        jobs[job.name] = {
            str(folder.relative_to(job)): evaluate_folder(folder) for folder in folders
        }
    summary: dict[str, Any] = {}
    for name, folders in jobs.items():
        variant = name.rsplit("__s", 1)[0]
        for folder, values in folders.items():
            row = summary.setdefault(variant, {}).setdefault(folder.rsplit("_s", 1)[0], {})
            for kind, numbers in values.items():
                row.setdefault(kind, []).append(numbers["t_err_percent"])
    means = {
        v: {f: {k: float(np.mean(x)) for k, x in kinds.items()} for f, kinds in rows.items()}
        for v, rows in summary.items()
    }
    # The runs' own provenance: the model (sha256) and commit that made the trajectories.
    runs = [
        json.loads((job / "done.json").read_text()).get("provenance") or {}
        for job in sorted((args.experiment / "jobs").iterdir())
        if (job / "done.json").is_file()
    ]
    made_by = {
        "models": sorted({json.dumps(r.get("model"), sort_keys=True) for r in runs}),
        "commits": sorted({(r.get("code") or {}).get("commit") or "?" for r in runs}),
    }
    record = {
        "experiment": str(args.experiment),
        "runs_made_by": {
            "models": [json.loads(m) for m in made_by["models"]],
            "commits": made_by["commits"],
        },
        "lengths_m": LENGTHS_M,
        "note": "post hoc, on recorded trajectories: each kept frame's motion re-scaled to the "
        "gate's IMU distance (PoseNet's rotation and direction kept); folder names without "
        "their seed suffix ('00_night_city', 'after/00_night_city', ...)",
        "t_err_percent_per_seed": summary,
        "t_err_percent_mean": means,
        "jobs": jobs,
        "provenance": provenance(),  # this analysis's
    }
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(means, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
