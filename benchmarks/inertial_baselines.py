"""What vision adds over the inertial sensor: the six modes on real and synthetic drives.

Runs, from the same source model (the shipped one, or ``--checkpoint``), the three baselines
(``constant-velocity``, ``speed-only``, ``imu`` dead reckoning) and the three PoseNet modes
(only-source, no-replay, CoVIO), the PoseNet modes with ``gyro="off"`` (the paper's), with
``gyro="rotation"`` (the gyro's rotation and the IMU distance, PoseNet's direction), and the
adapting ones also with ``gyro="loss"`` (the gyro rotation term in the adaptation loss, weight
μ = 1 per radian, the CLI's default) and ``gyro="loss+rotation"``, these two CoVIO rows with the
equal shares of the loss they were first measured with, and ``covio + gyro loss, current 3/4``:
the CLI's ``--gyro loss`` (the current triplet 3/4 of the loss: gyro_weight/RULE.md round 2), on

* the shared KITTI 06 and KITTI 01 excerpts (51 grey frames each, 10 Hz; speed and gyro from
  the ground-truth poses, the gyro with the ADIS16448's noise: ``--gyro-from-poses``);
* synthetic drives of a domain the shipped model was not trained on (``forest_road``, seeds
  with sharp turns), with the synthetic IMU (its own gyro noise);
* the stress drives of the three domains it was not trained on (``night_city``,
  ``forest_road``, ``snowy_road``, seed 78) driven as the ``stop_and_go`` and ``intersection``
  presets (:mod:`covio.synth.drives`; ``--stress-frames``, default 300: about 45 m of creeping),
  named ``DOMAIN:DRIVE``;

and writes t_err % / r_err °/100 m over 10–50 m segments per drive and mode, with the
provenance record (model hash, commit, machine, date), to
``benchmarks/results/inertial_baselines.json`` (``--out``), and prints a table::

    .venv/bin/python benchmarks/inertial_baselines.py [--checkpoint CKPT] [--frames 80]

``--gyro-loss-weight MU`` sets μ of the gyro-loss modes (default 1, the CLI's); with another
value their rows are named ``"<mode> (mu=MU)"``, so that a weight study adds rows beside the
default's instead of replacing them.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
import warnings
from pathlib import Path
from typing import Any

from covio.io import atomic_write_text
from covio.provenance import provenance

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "inertial_baselines.json"
SHARED = HERE.parents[1] / "shared" / "data"
LENGTHS_M = (10.0, 20.0, 30.0, 40.0, 50.0)
MODES: dict[str, dict[str, Any]] = {
    "constant-velocity": {"adapt": False, "baseline": "constant-velocity"},
    "speed-only": {"adapt": False, "baseline": "speed-only"},
    "imu": {"adapt": False, "baseline": "imu"},
    "only-source": {"adapt": False},
    "no-replay": {"batch_size": 1},
    "covio": {},
    "only-source + gyro": {"adapt": False, "gyro": "rotation"},
    "no-replay + gyro": {"batch_size": 1, "gyro": "rotation"},
    "covio + gyro": {"gyro": "rotation"},
    "no-replay + gyro loss": {"batch_size": 1, "gyro": "loss"},
    # With the gyro loss the CLI's default gives the current triplet 3/4 of the loss
    # (gyro_weight/RULE.md round 2); these rows keep the equal shares they were measured with.
    "covio + gyro loss": {"gyro": "loss", "current_weight": "equal"},
    "no-replay + gyro loss+rotation": {"batch_size": 1, "gyro": "loss+rotation"},
    "covio + gyro loss+rotation": {"gyro": "loss+rotation", "current_weight": "equal"},
    # The CLI's --gyro loss: the current triplet 3/4, the replay samples 1/8 each.
    "covio + gyro loss, current 3/4": {"gyro": "loss", "current_weight": 0.75},
    # A diagnostic (not run by default): the same share without the gyro loss.
    "covio, current 3/4": {"current_weight": 0.75},
}
DIAGNOSTIC_MODES = ("covio, current 3/4",)
GYRO_LOSS_WEIGHT = 1.0  # μ per radian: covio's default (covio.cli.options), not tuned here


STRESS_DOMAINS = ("night_city", "forest_road", "snowy_road")
STRESS_DRIVES = ("stop_and_go", "intersection")
STRESS_SEED = 78


def _drives(height: int, width: int, frames: int, stress_frames: int) -> dict[str, Any]:
    from covio.data.frame import FrameList
    from covio.data.kitti import KittiSequence
    from covio.data.resize import resize_frame
    from covio.synth import SyntheticSequence

    drives: dict[str, Any] = {}
    for name, folder, seq in (
        ("kitti_06_excerpt", "kitti_odometry_excerpt", "06"),
        ("kitti_01_excerpt", "kitti_odometry_excerpt_01", "01"),
    ):
        root = SHARED / folder
        if not root.is_dir():
            print(f"skipped {name}: {root} is not there")
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # ground truth enters the inertial data: said above
            kitti = KittiSequence(root, seq, nominal_rate_hz=10.0, gyro_from_poses=True)
        drives[name] = FrameList(
            [resize_frame(kitti[i], height, width) for i in range(len(kitti))], name
        )
    for seed in (4, 0):  # forest_road seeds that turn 39 and 29 degrees in their first 4 s
        synth = SyntheticSequence("forest_road", frames, height, width, seed)
        name = f"forest_road_s{seed}"
        drives[name] = FrameList([synth[i] for i in range(len(synth))], name)
    for domain in STRESS_DOMAINS:
        for preset in STRESS_DRIVES:
            name = f"{domain}:{preset}"
            drives[name] = _Lazy(domain, preset, stress_frames, height, width)
    return drives


class _Lazy:
    """A stress drive, rendered only when a run reads it (``--drives`` may leave it out)."""

    def __init__(self, domain: str, drive: str, frames: int, height: int, width: int) -> None:
        from covio.synth import SyntheticSequence

        self.sequence = SyntheticSequence(
            domain, frames, height, width, STRESS_SEED, drive=drive, cache_size=0
        )
        self.frames: Any = None

    def materialise(self) -> Any:
        if self.frames is None:
            self.frames = self.sequence.materialize()
        return self.frames


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--checkpoint", default="shipped")
    parser.add_argument("--frames", type=int, default=80, help="frames per synthetic drive")
    parser.add_argument(
        "--stress-frames", type=int, default=300, help="frames per stress drive (default 300)"
    )
    default_modes = [m for m in MODES if m not in DIAGNOSTIC_MODES]
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=default_modes)
    parser.add_argument("--drives", nargs="+", default=None, help="only these drives (names)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--gyro-loss-weight",
        type=float,
        default=GYRO_LOSS_WEIGHT,
        metavar="MU",
        help="mu of the gyro-loss modes (module docstring)",
    )
    args = parser.parse_args()

    import torch

    from covio.losses import LossConfig
    from covio.models.checkpoint import load_checkpoint
    from covio.online import Learner, OnlineConfig
    from covio.runs import run_learner_on, sequence_metrics

    torch.manual_seed(0)
    source = load_checkpoint(args.checkpoint)
    drives = _drives(source.config.height, source.config.width, args.frames, args.stress_frames)
    if args.drives:
        drives = {name: frames for name, frames in drives.items() if name in args.drives}
    # An earlier run's drives and modes stay in the file (rows are written per drive).
    results: dict[str, dict[str, Any]] = {}
    if args.out.is_file():
        results = dict(json.loads(args.out.read_text())["results"])
    stamp = provenance(args.checkpoint)
    for drive, frames in drives.items():
        if isinstance(frames, _Lazy):
            frames = frames.materialise()
        results[drive] = {k: v for k, v in results.get(drive, {}).items() if k != "provenance"}
        for mode in args.modes:
            settings = dict(MODES[mode])
            row_name = mode
            if "loss" in settings.get("gyro", "off"):
                settings["loss"] = LossConfig(rotation_weight=args.gyro_loss_weight)
                if args.gyro_loss_weight != GYRO_LOSS_WEIGHT:
                    row_name = f"{mode} (mu={args.gyro_loss_weight:g})"
            config = OnlineConfig(**settings)
            learner = Learner(copy.deepcopy(source), config, device="cpu")
            start = time.perf_counter()
            record = run_learner_on(learner, frames, drive)
            metrics = sequence_metrics(record, LENGTHS_M)
            results[drive][row_name] = {
                "t_err_percent": metrics.get("t_err_percent"),
                "r_err_deg_per_100m": metrics.get("r_err_deg_per_100m"),
                "ate_m": metrics.get("ate_m"),
                "segments": metrics.get("segments"),
                "kept_frames": metrics.get("kept_frames"),
                "seconds": round(time.perf_counter() - start, 1),
                # rows of several runs share a drive: each names the commit and date that made it
                "commit": stamp["code"]["commit"],
                "date": stamp.get("date"),
            }
            row = results[drive][row_name]
            print(
                f"{drive:18s} {row_name:20s} t_err {row['t_err_percent']}  r_err "
                f"{row['r_err_deg_per_100m']}  ({row['seconds']} s)",
                flush=True,
            )
        results[drive]["provenance"] = stamp  # of the last run that added rows to this drive
        _write(args.out, results, stamp)
    print(_table(results))
    return 0


def _write(out: Path, results: dict[str, dict[str, Any]], stamp: dict[str, Any]) -> None:
    """The results so far (each drive names the run that made it), atomically."""
    output = {
        "what": "t_err % / r_err deg/100 m over 10-50 m segments, per drive and mode",
        "lengths_m": list(LENGTHS_M),
        "inertial": "KITTI: --gyro-from-poses (speed exact, gyro with ADIS16448 noise, seeded "
        "by the sequence id); synthetic: the domain's IMU",
        "results": results,
        "provenance": stamp,
    }
    atomic_write_text(out, json.dumps(output, indent=2) + "\n")


def _table(results: dict[str, dict[str, Any]]) -> str:
    drives = list(results)
    modes = [m for m in next(iter(results.values())) if m != "provenance"]
    lines = ["| mode | " + " | ".join(drives) + " |", "|---" * (len(drives) + 1) + "|"]
    for mode in modes:
        cells = []
        for drive in drives:
            row = results[drive].get(mode, {})
            t, r = row.get("t_err_percent"), row.get("r_err_deg_per_100m")
            cells.append("–" if t is None else f"{t:.2f} / {r:.2f}")
        lines.append(f"| {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
