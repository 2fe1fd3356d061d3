"""``covio adapt``: online continual learning over sequences in order (resumable), and
``covio transfer``: the transfer matrix of the paper's Table 1."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from covio.cli.data import add_source_options, source_options
from covio.cli.options import add_device_options, resolve_device_option
from covio.evaluation.kitti import parse_lengths
from covio.online import OnlineConfig
from covio.replay import POLICIES, ReplayConfig

SPEC_HELP = (
    "sequences in order: synth:DOMAIN[:seed=S][:frames=N] (built-in synthetic world, default "
    "seed 0 and 200 frames) or any path covio data info reads"
)


def add_learner_options(parser: argparse.ArgumentParser) -> None:
    """The learner's settings (:class:`covio.online.OnlineConfig`) as options, with
    ``--device`` and ``--precision``."""
    d = OnlineConfig()
    r = d.replay
    add_device_options(parser, "the learner's networks")
    g = parser.add_argument_group("learner")
    g.add_argument(
        "--mode",
        choices=["covio", "no-replay", "only-source"],
        default="covio",
        help="covio (replay, b=--batch-size), no-replay (b=1), only-source (no adaptation)",
    )
    g.add_argument("--batch-size", type=int, default=d.batch_size, help="b: current + b-1 replay")
    g.add_argument("--cycles", type=int, default=d.update_cycles, help="c: updates per frame")
    g.add_argument("--lr", type=float, default=d.learning_rate)
    g.add_argument("--min-distance", type=float, default=d.min_distance_m, help="metres")
    g.add_argument("--buffer-size", type=int, default=r.max_size, help="N (0: unlimited)")
    g.add_argument("--threshold", type=float, default=r.threshold, help="diversity θ")
    g.add_argument("--policy", choices=list(POLICIES), default=r.policy)
    g.add_argument("--no-diversity-test", action="store_true")
    g.add_argument(
        "--pose-from",
        choices=["last_cycle", "after_update"],
        default=d.pose_from,
        help="output pose from the last cycle's forward (reference) or a fresh one after it",
    )
    g.add_argument(
        "--straightforward",
        action="store_true",
        help="the reference workload: recompute all every cycle, reference loss formulation",
    )
    g.add_argument(
        "--no-channels-last",
        action="store_true",
        help="keep networks in contiguous NCHW order (default: channels-last, faster)",
    )
    g.add_argument(
        "--compile-loss",
        action="store_true",
        help="fuse the loss's SSIM kernels with torch.compile (faster; compiles a few seconds)",
    )
    g.add_argument(
        "--micro-batch-size",
        type=int,
        default=None,
        metavar="M",
        help="samples per forward/backward pass, gradients accumulated (1: least memory)",
    )
    g.add_argument("--seed", type=int, default=d.seed)
    g.add_argument(
        "--lengths",
        default=None,
        help="KITTI segment lengths in metres, e.g. 10,20,30,40,50 (default: 100..800)",
    )


def learner_config(args: argparse.Namespace) -> OnlineConfig:
    """The :class:`~covio.online.OnlineConfig` of :func:`add_learner_options`' options (the loss
    takes its scales and depth range from the networks, so no model is needed here)."""
    return OnlineConfig(
        adapt=args.mode != "only-source",
        batch_size=1 if args.mode == "no-replay" else args.batch_size,
        update_cycles=args.cycles,
        learning_rate=args.lr,
        min_distance_m=args.min_distance,
        replay=ReplayConfig(
            max_size=None if args.buffer_size == 0 else args.buffer_size,
            threshold=args.threshold,
            policy=args.policy,
            use_diversity_test=not args.no_diversity_test,
        ),
        pose_from=args.pose_from,
        straightforward=args.straightforward,
        precision=args.precision,
        channels_last=not args.no_channels_last,
        compile_loss=args.compile_loss,
        micro_batch_size=args.micro_batch_size,
        seed=args.seed,
    )


def _lengths(args: argparse.Namespace) -> tuple[float, ...]:
    from covio.evaluation.kitti import DEFAULT_LENGTHS_M

    return DEFAULT_LENGTHS_M if args.lengths is None else parse_lengths(args.lengths)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "adapt",
        help="adapt a model online over sequences in order (resumable)",
        description=(
            "Run the CoVIO online learner over the sequences in order, carrying weights, "
            "optimizer and replay buffer from one to the next. RUN/NN_name/ gets the trajectory "
            "(KITTI, TUM), ground truth, per-frame log.csv, metrics.json, weights/ and buffer/. "
            "State is saved atomically every --save-every frames and after each sequence: "
            "re-running the same command after a kill resumes."
        ),
    )
    p.add_argument("sequences", nargs="+", metavar="SEQ", help=SPEC_HELP)
    p.add_argument("--checkpoint", type=Path, required=True, help="source model")
    p.add_argument("--run", type=Path, required=True, metavar="DIR", help="run directory")
    p.add_argument("--save-every", type=int, default=25, metavar="K", help="frames per commit")
    p.add_argument("--no-weights", action="store_true", help="do not write weights/ per sequence")
    p.add_argument("--format", default=None, help="format of path specs (default: detected)")
    p.add_argument("--no-progress", action="store_true")
    add_learner_options(p)
    add_source_options(p)
    p.set_defaults(func=run_adapt)

    t = subparsers.add_parser(
        "transfer",
        help="the transfer matrix (paper's Table 1): adapt in order, evaluate all after each",
        description=(
            "Evaluate the source model on every sequence, then adapt online on each in order and "
            "after each adaptation evaluate the others without adapting. Writes OUT/transfer.md, "
            "transfer.json, transfer.png and the online runs under OUT/."
        ),
    )
    t.add_argument("sequences", nargs="+", metavar="SEQ", help=SPEC_HELP)
    t.add_argument("--checkpoint", type=Path, required=True)
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--format", default=None)
    t.add_argument("--no-progress", action="store_true")
    add_learner_options(t)
    add_source_options(t)
    t.set_defaults(func=run_transfer)


def _source_options(args: argparse.Namespace) -> dict[str, object]:
    if any(not s.startswith("synth:") for s in args.sequences):
        from covio.data.sources import detect_format

        path = next(s for s in args.sequences if not s.startswith("synth:"))
        return source_options(args, args.format or detect_format(path))
    return {}


def run_adapt(args: argparse.Namespace) -> int:
    from covio.runs import AdaptRun

    try:
        device = resolve_device_option(args)
    except ValueError as exc:
        print(f"covio adapt: error: {exc}", file=sys.stderr)
        return 2
    run = AdaptRun(
        args.run,
        args.checkpoint,
        list(args.sequences),
        learner_config(args),
        device=device,
        save_every=args.save_every,
        lengths_m=_lengths(args),
        save_weights=not args.no_weights,
        format=args.format,
        source_options=_source_options(args),
    )

    def report(folder: str, outcome: object) -> None:
        metrics = json.loads((args.run / folder / "metrics.json").read_text())
        t = metrics.get("t_err_percent")
        r = metrics.get("r_err_deg_per_100m")
        errors = "" if t is None else f"  t_err {t:.2f} %  r_err {r:.2f} deg/100m"
        print(
            f"{folder}: {metrics['frames']} frames, {metrics['seconds_per_frame']:.2f} s/frame, "
            f"buffer {metrics['buffer_size']}{errors}"
        )

    try:
        run.run(progress=not args.no_progress, on_sequence=report)
    except ValueError as exc:
        print(f"covio adapt: error: {exc}", file=sys.stderr)
        return 2
    print(f"run: {args.run}")
    return 0


def run_transfer(args: argparse.Namespace) -> int:
    from covio.runs import transfer_matrix

    try:
        device = resolve_device_option(args)
    except ValueError as exc:
        print(f"covio transfer: error: {exc}", file=sys.stderr)
        return 2
    matrix = transfer_matrix(
        args.checkpoint,
        list(args.sequences),
        learner_config(args),
        args.out,
        device=device,
        lengths_m=_lengths(args),
        format=args.format,
        source_options=_source_options(args),
        progress=not args.no_progress,
    )
    print(matrix.to_markdown())
    print(f"written: {args.out}")
    return 0
