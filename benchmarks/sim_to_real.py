"""Synthetic-to-real: the pretrained model on real images, only-source vs no-replay vs CoVIO.

Runs the three modes of the online learner (``OnlineConfig(adapt=False)``, ``batch_size=1``,
the defaults) from the same pretrained weights (the shipped model, or ``--checkpoint``) on

* the shared KITTI odometry excerpt (sequence 06, 51 grey frames, ~60 m; no IMU: the speed comes
  from the ground-truth poses at the nominal 10 Hz), t_err / r_err over 10, 20, 30, 40 m;
* the shared EuRoC V1_01 excerpt (20 grey frames before take-off: the drone moves about 1 cm,
  so no frame passes the 0.2 m gate after the first and t_err over 1..5 m segments is
  undefined; the file says so instead of a number); run again as ``euroc_every_frame`` with
  the gate at 0 m (every frame kept, so that the learner adapts at all),

and writes t_err, r_err, ATE and RPE per mode and dataset to
``benchmarks/results/sim_to_real.json`` (``--out``; printed too), plus, per dataset, the input
image and the colourised disparity (matplotlib ``magma``, near = bright) of 4 frames from the
pretrained model and after CoVIO's run, to the folder named like ``--out`` without its suffix
(``benchmarks/results/sim_to_real/``; ``--pictures`` chooses another)::

    .venv/bin/python benchmarks/sim_to_real.py [--checkpoint DIR] [--kitti DIR] [--euroc DIR] \
        [--out FILE.json] [--pictures DIR]
"""

from __future__ import annotations

import argparse
import copy
import json
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from covio.io import atomic_write_text

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "sim_to_real.json"
SHARED = HERE.parents[1] / "shared" / "data"
MODES: dict[str, dict[str, Any]] = {
    "only-source": {"adapt": False},
    "no-replay": {"batch_size": 1},
    "covio": {},
}
KEYS = (
    "path_length_m",
    "t_err_percent",
    "r_err_deg_per_100m",
    "segments",
    "ate_m",
    "rpe_trans_m",
    "rpe_rot_deg",
)


def _open(kind: str, path: Path, height: int, width: int) -> Any:
    from covio.data.frame import FrameList
    from covio.data.sources import open_source

    options: dict[str, Any] = {"height": height, "width": width}
    if kind == "kitti":
        options.update(nominal_rate_hz=10, speed_from_poses=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # speed from the ground-truth poses: said above
        opened = open_source(path, **options)
    (sequence,) = opened if isinstance(opened, list) else [opened]
    return FrameList([sequence[i] for i in range(len(sequence))], f"{kind}_excerpt")


def _depth_pictures(
    nets: Any, frames: Any, picks: list[int], tag: str, dataset: str, pictures: Path
) -> list[str]:
    import torch
    from PIL import Image

    from covio.viewer.convert import colourise_disparity

    pictures.mkdir(parents=True, exist_ok=True)
    written = []
    nets.eval()
    for index in picks:
        image = frames[index].image
        name = f"{dataset}_{index:03d}"
        image_path = pictures / f"{name}_image.png"
        if not image_path.exists() or tag == "pretrained":
            Image.fromarray(image).save(image_path)
        x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0
        with torch.no_grad():
            disparity = nets.disparities(x)[0][0, 0].numpy()
        path = pictures / f"{name}_disp_{tag}.png"
        Image.fromarray(colourise_disparity(disparity)).save(path)
        resolved = path.resolve()
        written.append(str(resolved.relative_to(HERE) if resolved.is_relative_to(HERE) else path))
    return written


def run_dataset(
    source: Any,
    kind: str,
    path: Path,
    lengths: tuple[float, ...],
    out: dict[str, Any],
    min_distance_m: float = 0.2,
    key: str | None = None,
    pictures: Path = HERE / "results" / "sim_to_real",
) -> None:
    from covio.online import Learner, OnlineConfig
    from covio.runs import run_learner_on, sequence_metrics

    cfg = source.config
    frames = _open(kind, path, cfg.height, cfg.width)
    picks = [int(k) for k in np.linspace(0, len(frames) - 1, 4).round()]
    entry: dict[str, Any] = {
        "source": str(path),
        "frames": len(frames),
        "lengths_m": list(lengths),
        "min_distance_m": min_distance_m,
        "pictures": {
            "pretrained": _depth_pictures(source, frames, picks, "pretrained", kind, pictures)
        },
        "modes": {},
    }
    gt = np.stack([f.pose for f in frames]) if all(f.pose is not None for f in frames) else None
    if gt is not None:
        steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
        entry["ground_truth_length_m"] = float(steps.sum())
    for mode, settings in MODES.items():
        config = OnlineConfig(min_distance_m=min_distance_m, **settings)
        learner = Learner(copy.deepcopy(source), config, device="cpu")
        start = time.perf_counter()
        record = run_learner_on(learner, frames, f"{kind}_excerpt")
        seconds = time.perf_counter() - start
        metrics = sequence_metrics(record, lengths)
        row = {k: metrics.get(k) for k in KEYS}
        row.update(
            kept_frames=metrics.get("kept_frames"),
            adapted_frames=metrics.get("adapted_frames"),
            seconds=round(seconds, 2),
        )
        for note in ("evaluation_note", "kitti_note"):
            if note in metrics:
                row[note] = metrics[note]
        entry["modes"][mode] = row
        print(key or kind, mode, json.dumps(row), flush=True)
        if mode == "covio":
            entry["pictures"]["covio"] = _depth_pictures(
                learner.nets, frames, picks, "covio", kind, pictures
            )
    out[key or kind] = entry


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--checkpoint", default=None, help="covio checkpoint (default: shipped)")
    parser.add_argument("--kitti", type=Path, default=SHARED / "kitti_odometry_excerpt")
    parser.add_argument("--euroc", type=Path, default=SHARED / "euroc_v1_01_excerpt")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--pictures",
        type=Path,
        default=None,
        help="folder for the depth pictures (default: --out without its suffix, i.e. "
        "results/sim_to_real/ beside results/sim_to_real.json)",
    )
    args = parser.parse_args()
    pictures = args.pictures or args.out.with_suffix("")
    import torch

    torch.manual_seed(0)
    if args.checkpoint:
        from covio.models.checkpoint import load_checkpoint

        source = load_checkpoint(args.checkpoint)
    else:
        from covio.pretrained import load_shipped

        source = load_shipped()
    results: dict[str, Any] = {
        "model": args.checkpoint or "shipped",
        "resolution": [source.config.height, source.config.width],
        "device": "cpu",
        "threads": torch.get_num_threads(),
        "units": {
            "t_err_percent": "%",
            "r_err_deg_per_100m": "deg/100 m",
            "ate_m": "m (RMSE after alignment)",
            "rpe_trans_m": "m",
            "rpe_rot_deg": "deg",
        },
    }
    datasets = (
        ("kitti", args.kitti, (10.0, 20.0, 30.0, 40.0)),
        ("euroc", args.euroc, (1.0, 2.0, 3.0, 4.0, 5.0)),
    )
    for kind, path, lengths in datasets:
        if not path.is_dir():
            results[kind] = {"skipped": f"not present: {path}"}
            continue
        run_dataset(source, kind, path, lengths, results, pictures=pictures)
        if kind == "euroc":  # the excerpt moves ~3 mm: keep every frame so that CoVIO learns
            run_dataset(source, kind, path, lengths, results, 0.0, "euroc_every_frame", pictures)
        atomic_write_text(
            args.out, json.dumps(results, indent=2) + "\n"
        )  # kept if a later part fails
    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
