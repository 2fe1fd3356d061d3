"""``covio run``: replay sources at their real (or a given) rate through asynchronous CoVIO."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from covio.data.frame import Frame
    from covio.models.bundle import Networks
    from covio.online import Learner, OnlineConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    from covio.cli.adapt import SPEC_HELP, add_learner_options
    from covio.cli.data import add_source_options

    p = subparsers.add_parser(
        "run",
        help="replay sources in real time through the predictor and a background learner",
        description=(
            "With --async: frames are pushed at their recorded rate (or --rate) to the real-time "
            "predictor (PoseNet, latest published weights) while the learner adapts in a "
            "separate process on the newest triplet of consecutive kept frames (gated here, on "
            "every frame), skipping the update steps that arrive while it is busy. Without "
            "--async: the synchronous learner, frame by frame (no schedule). "
            "RUN/NN_name/ gets what `covio adapt` writes (trajectories KITTI/TUM, ground truth, "
            "log.csv, metrics.json, weights/, buffer/) plus, per frame, the predictor's latency, "
            "the weights version used and the triplet the learner trained on "
            "(learner_triplet_0/1/2); metrics.json has the adapted fraction. Sequences run in "
            "order, the learner's state carried from one to the next; a run is not resumable."
        ),
    )
    p.add_argument("sequences", nargs="+", metavar="SOURCE", help=SPEC_HELP)
    p.add_argument("--checkpoint", type=Path, required=True, metavar="CKPT", help="source model")
    p.add_argument("--run", type=Path, required=True, metavar="DIR", help="run directory")
    p.add_argument("--async", dest="asynchronous", action="store_true", help="asynchronous CoVIO")
    p.add_argument("--rate", type=float, default=None, metavar="HZ", help="replay rate")
    p.add_argument("--publish-every", type=int, default=1, metavar="K", help="adapted steps")
    p.add_argument("--learner-threads", type=int, default=1, help="torch threads of the learner")
    p.add_argument("--predictor-threads", type=int, default=1, help="torch threads here")
    p.add_argument(
        "--predictor-device",
        default=None,
        help="where the predictor runs with --async (default: --device)",
    )
    p.add_argument(
        "--drain",
        type=float,
        default=0.0,
        metavar="S",
        help="after the last frame, wait up to S seconds for the learner's step",
    )
    p.add_argument(
        "--learner-delay", type=float, default=0.0, metavar="S", help=argparse.SUPPRESS
    )  # slows the learner down (tests)
    p.add_argument("--no-weights", action="store_true", help="do not write weights/")
    p.add_argument("--format", default=None, help="format of path specs (default: detected)")
    add_learner_options(p)
    add_source_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from covio.cli.adapt import _lengths, learner_config
    from covio.cli.options import resolve_device_option
    from covio.models.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from covio.runs import open_sequences

    torch.set_num_threads(args.predictor_threads)
    try:
        args.device = resolve_device_option(args)
        if args.predictor_device is None:
            args.predictor_device = args.device
        args.predictor_device = resolve_device_option(args, "predictor_device")
    except ValueError as exc:
        print(f"covio run: error: {exc}", file=sys.stderr)
        return 2
    try:
        networks = load_checkpoint(args.checkpoint)
    except CheckpointError as exc:
        print(f"covio run: error: {exc}", file=sys.stderr)
        return 1
    cfg = networks.config
    online = learner_config(args, cfg.scales)
    options = {}
    paths = [s for s in args.sequences if not s.startswith("synth:")]
    if paths:
        from covio.cli.data import source_options
        from covio.data.sources import detect_format

        options = source_options(args, args.format or detect_format(paths[0]))
    specs = []
    for spec in args.sequences:
        specs.extend(open_sequences(spec, cfg.height, cfg.width, args.format, options))
    run_dir: Path = args.run
    run_dir.mkdir(parents=True, exist_ok=True)
    description = {
        "command": "run",
        "asynchronous": args.asynchronous,
        "checkpoint": str(args.checkpoint),
        "sequences": list(args.sequences),
        "rate_hz": args.rate,
        "publish_every": args.publish_every,
        "learner_threads": args.learner_threads,
        "predictor_threads": args.predictor_threads,
        "device": args.device,
        "predictor_device": args.predictor_device,
        "online": online.to_dict(),
    }
    (run_dir / "run.json").write_text(json.dumps(description, indent=2) + "\n")
    lengths = _lengths(args)
    state: Path | None = None
    learner = None
    if not args.asynchronous:
        from covio.online import Learner

        learner = Learner(networks, online, device=args.device)
    for position, (name, sequence) in enumerate(specs):
        folder = f"{position:02d}_{name}"
        start = time.perf_counter()
        frames = [sequence[i] for i in range(len(sequence))]
        load_s = time.perf_counter() - start
        if learner is None:
            state = _run_async(
                args, networks, online, name, frames, run_dir, folder, state, lengths, load_s
            )
        else:
            _run_sync(learner, name, frames, run_dir, folder, lengths)
        metrics = json.loads((run_dir / folder / "metrics.json").read_text())
        if not args.no_weights:
            save_checkpoint(
                networks,
                run_dir / folder / "weights",
                metadata={"run": str(run_dir), "after_sequence": folder},
            )
        _print_summary(folder, metrics)
    print(f"run: {run_dir}")
    return 0


def _run_async(
    args: argparse.Namespace,
    networks: Networks,
    online: OnlineConfig,
    name: str,
    frames: list[Frame],
    run_dir: Path,
    folder: str,
    state: Path | None,
    lengths: tuple[float, ...],
    load_s: float,
) -> Path | None:
    """One sequence through predictor + learner; returns the learner state to continue from."""
    import numpy as np

    from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
    from covio.realtime.playback import play, write_playback

    settings = LearnerSettings(
        online=online,
        publish_every=args.publish_every,
        num_threads=args.learner_threads,
        sequence_name=name,
        extra_delay_s=args.learner_delay,
        device=args.device,
    )
    odometry = RealtimeOdometry(
        networks,
        RealtimeConfig(
            learner=settings, adapt=online.adapt, predictor_device=args.predictor_device
        ),
    )
    odometry.start(state_path=state)
    try:
        result = play(odometry, frames, rate_hz=args.rate, drain_s=args.drain)
    finally:
        odometry.stop(save_to=run_dir / folder if online.adapt else None)
    # The step in flight at the end reports during stop(); the triplet left waiting is skipped.
    result.reports, result.skipped = odometry.learner_reports, odometry.skipped_steps
    gt = None
    if all(f.pose is not None for f in frames):
        gt = np.stack([np.asarray(f.pose, dtype=np.float64) for f in frames])
    write_playback(
        run_dir,
        folder,
        result,
        gt,
        lengths_m=lengths,
        extra_metrics={"sequence": name, "load_s": load_s, "mode": "async"},
    )
    if result.learner_status == "dead":
        print(f"covio run: warning: the learner died: {result.learner_error}", file=sys.stderr)
    saved = run_dir / folder / "learner.pt"
    return run_dir / folder if saved.is_file() else state


def _run_sync(
    learner: Learner,
    name: str,
    frames: list[Frame],
    run_dir: Path,
    folder: str,
    lengths: tuple[float, ...],
) -> None:
    """One sequence through the synchronous learner (carried over between sequences)."""
    import dataclasses

    import numpy as np

    from covio.data.frame import FrameList
    from covio.runs import run_learner_on

    outcome = run_learner_on(learner, FrameList(frames, name), name)
    seconds = np.array([r["seconds"] for r in outcome.rows])
    metrics = {
        "sequence": name,
        "mode": "sync",
        "frames": len(outcome.rows),
        "seconds": outcome.seconds,
        "seconds_per_frame": outcome.seconds / max(len(outcome.rows), 1),
        "latency_p50_s": float(np.percentile(seconds, 50)),
        "latency_p95_s": float(np.percentile(seconds, 95)),
        "buffer_size": len(learner.buffer),
        "optimizer_updates": learner.updates,
        "lengths_m": list(lengths),
    }
    summary = outcome.errors(lengths)
    if summary is not None:
        metrics.update(dataclasses.asdict(summary))
    outcome.write(run_dir, folder, metrics)
    learner.buffer.save(run_dir / folder / "buffer")


def _print_summary(folder: str, metrics: dict[str, Any]) -> None:
    t, r = metrics.get("t_err_percent"), metrics.get("r_err_deg_per_100m")
    errors = "" if t is None else f"  t_err {t:.2f} %  r_err {r:.2f} deg/100m"
    if metrics.get("mode") == "async":
        print(
            f"{folder}: {metrics['frames']} frames, latency p50 "
            f"{1e3 * metrics['latency_p50_s']:.1f} ms p95 {1e3 * metrics['latency_p95_s']:.1f} ms, "
            f"learner adapted on {metrics['learner_adapted_steps']} of "
            f"{metrics['learner_triplets']} triplets (skipped {metrics['learner_skipped']}), "
            f"weights v{metrics['final_weights_version']}{errors}"
        )
    else:
        print(
            f"{folder}: {metrics['frames']} frames, {metrics['seconds_per_frame']:.2f} s/frame"
            f"{errors}"
        )
