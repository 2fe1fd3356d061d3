"""``covio adapt``: online continual learning over sequences in order (resumable), and
``covio transfer``: the transfer matrix of the paper's Table 1."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING

from covio.cli.data import add_source_options, source_options
from covio.cli.options import (
    add_checkpoint_option,
    add_device_options,
    add_hidden_alias,
    add_output_folder_option,
    add_progress_option,
    add_source_format_option,
    resolve_device_option,
)
from covio.evaluation.kitti import parse_lengths
from covio.online import OnlineConfig
from covio.replay import POLICIES, SIMILARITY_RULES, ReplayConfig

if TYPE_CHECKING:
    from covio.runs import AdaptRun
    from covio.viewer import LiveView

SPEC_HELP = (
    "sequences in order: synth:DOMAIN[:seed=S][:frames=N] (built-in synthetic world, default "
    "seed 0 and 200 frames) or any path covio data info reads"
)


def _micro_batch_size(text: str) -> int | str | None:
    if text in ("auto", "all"):
        return None if text == "all" else text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, auto or all, got {text!r}")
    return value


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
    cycles = g.add_argument(
        "--update-cycles", type=int, default=d.update_cycles, help="c: updates per frame"
    )
    lr = g.add_argument("--learning-rate", type=float, default=d.learning_rate, help="Adam")
    distance = g.add_argument(
        "--min-distance-m", type=float, default=d.min_distance_m, help="IMU distance gate"
    )
    for old, action in (("--cycles", cycles), ("--lr", lr), ("--min-distance", distance)):
        add_hidden_alias(g, old, action)
    g.add_argument(
        "--buffer-size", type=int, default=r.max_size, help="N, replay.max_size (0: unlimited)"
    )
    g.add_argument("--threshold", type=float, default=r.threshold, help="diversity θ (replay)")
    g.add_argument("--policy", choices=list(POLICIES), default=r.policy)
    g.add_argument("--no-diversity-test", action="store_true")
    g.add_argument(
        "--similarity-rule",
        choices=list(SIMILARITY_RULES),
        default=r.similarity_rule,
        help="paper: cosine of the encoder features (default); centred: around the running "
        "mean of all offered features (admits more on a narrow source domain)",
    )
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
        help="fuse the loss's SSIM kernels with torch.compile (compiles a few seconds; on the "
        "CPU, where the loss is float32 in every precision, the native kernels take precedence)",
    )
    g.add_argument(
        "--no-native-loss",
        action="store_true",
        help="the loss's torch kernels instead of covio's C kernel (default: the C kernel, "
        "compiled at first use, on the CPU; see covio.native)",
    )
    g.add_argument(
        "--micro-batch-size",
        type=_micro_batch_size,
        default="auto",
        metavar="M|auto|all",
        help="samples per forward/backward pass, gradients accumulated (default auto: 1 on the "
        "CPU from 640x192 pixels up, the least memory; else all: the whole batch, faster)",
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
        update_cycles=args.update_cycles,
        learning_rate=args.learning_rate,
        min_distance_m=args.min_distance_m,
        replay=ReplayConfig(
            max_size=None if args.buffer_size == 0 else args.buffer_size,
            threshold=args.threshold,
            policy=args.policy,
            use_diversity_test=not args.no_diversity_test,
            similarity_rule=args.similarity_rule,
        ),
        pose_from=args.pose_from,
        straightforward=args.straightforward,
        precision=args.precision,
        channels_last=not args.no_channels_last,
        compile_loss=args.compile_loss,
        native_loss=not args.no_native_loss,
        micro_batch_size=args.micro_batch_size,
        seed=args.seed,
    )


def _lengths(args: argparse.Namespace) -> tuple[float, ...]:
    from covio.evaluation.kitti import DEFAULT_LENGTHS_M

    return DEFAULT_LENGTHS_M if args.lengths is None else parse_lengths(args.lengths)


def add_run_options(
    parser: argparse.ArgumentParser, *, out_help: str, sequences_metavar: str = "SEQ"
) -> None:
    """What every command that runs the learner over sequences takes (adapt, transfer, run):
    the sequence specs, ``--checkpoint``, ``--out`` (old spelling ``--run``),
    ``--source-format`` (old ``--format``), ``--no-progress``, the learner's settings
    (:func:`add_learner_options`) and the source options (``--skip-bad-frames`` among them)."""
    parser.add_argument("sequences", nargs="+", metavar=sequences_metavar, help=SPEC_HELP)
    add_checkpoint_option(parser)
    add_output_folder_option(parser, help=out_help, old=["--run"])
    add_source_format_option(parser, help="of the path specs (default: detected)", old=["--format"])
    add_progress_option(parser)
    add_learner_options(parser)
    add_source_options(parser)


def add_viewer_options(parser: argparse.ArgumentParser) -> None:
    """``--viewer [PORT]`` (a Foxglove WebSocket server on localhost, default port 8765) and
    ``--mcap FILE`` (the same stream recorded), :class:`covio.viewer.LiveView`."""
    from pathlib import Path

    from covio.viewer.live import DEFAULT_PORT

    g = parser.add_argument_group("live view (Foxglove; needs covio[robot])")
    g.add_argument(
        "--viewer",
        type=int,
        nargs="?",
        const=DEFAULT_PORT,
        default=None,
        metavar="PORT",
        help=f"stream the run to Foxglove at ws://localhost:PORT (default {DEFAULT_PORT}; "
        "0: any free port)",
    )
    g.add_argument(
        "--mcap", type=Path, default=None, metavar="FILE", help="record the stream to FILE"
    )


@contextlib.contextmanager
def live_view(args: argparse.Namespace) -> Iterator[LiveView | None]:
    """The :class:`covio.viewer.LiveView` of ``--viewer`` / ``--mcap`` (``None`` without
    them), closed at the end (the queued frames published, the MCAP file finished)."""
    if args.viewer is None and args.mcap is None:
        yield None
        return
    from covio.errors import OptionError
    from covio.viewer import LiveView

    if args.viewer is not None and not 0 <= args.viewer < 65536:
        raise OptionError(f"--viewer: not a port: {args.viewer}")
    view = LiveView(port=args.viewer, mcap_path=args.mcap)
    if view.port is not None:
        print(f"live view: ws://127.0.0.1:{view.port} (Foxglove: Open connection)", flush=True)
    try:
        yield view
    finally:
        view.close()


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "adapt",
        help="adapt a model online over sequences in order (resumable)",
        description=(
            "Run the CoVIO online learner over the sequences in order, carrying weights, "
            "optimizer and replay buffer from one to the next. OUT/NN_name/ gets the trajectory "
            "(KITTI, TUM), ground truth, per-frame log.csv, metrics.json (errors over --lengths, "
            "ATE, RPE, counts), the learner's state (learner.pt, buffer/) and weights/. "
            "State is saved atomically every --save-every frames and after each sequence: "
            "re-running the same command after a kill resumes."
        ),
    )
    add_run_options(p, out_help="run directory (created; an existing one resumes)")
    p.add_argument("--save-every", type=int, default=25, metavar="K", help="frames per commit")
    p.add_argument("--no-weights", action="store_true", help="do not write weights/ per sequence")
    add_viewer_options(p)
    p.set_defaults(func=run_adapt)

    t = subparsers.add_parser(
        "transfer",
        help="the transfer matrix (paper's Table 1): adapt in order, evaluate all after each",
        description=(
            "Evaluate the source model on every sequence, then adapt online on each in order and "
            "after each adaptation evaluate the others without adapting. Writes OUT/transfer.md, "
            "transfer.json, transfer.png and the online runs under OUT/NN_adapt_name/."
        ),
    )
    add_run_options(t, out_help="output folder")
    t.set_defaults(func=run_transfer)


def _source_options(args: argparse.Namespace) -> dict[str, object]:
    """Source options for the path specs (format detected from the first path)."""
    paths = [s for s in args.sequences if not s.startswith("synth:")]
    if not paths:
        return {}
    from covio.data.sources import detect_format

    return source_options(args, args.source_format or detect_format(paths[0]))


def print_sequence_summary(folder: str, metrics: dict[str, object]) -> None:
    """One line per finished sequence (frames, speed or latency, errors)."""

    def number(key: str) -> float:
        value = metrics.get(key)
        return float(value) if isinstance(value, (int, float)) else float("nan")

    t = metrics.get("t_err_percent")
    errors = (
        ""
        if t is None
        else (
            f"  t_err {number('t_err_percent'):.2f} %  r_err {number('r_err_deg_per_100m'):.2f} "
            "deg/100m"
        )
    )
    bad = f", {metrics['bad_frames']} unreadable skipped" if metrics.get("bad_frames") else ""
    if metrics.get("mode") == "async":
        print(
            f"{folder}: {metrics['frames']} frames{bad}, latency p50 "
            f"{1e3 * number('latency_p50_s'):.1f} ms p95 {1e3 * number('latency_p95_s'):.1f} ms, "
            f"learner adapted on {metrics['learner_adapted_steps']} of "
            f"{metrics['learner_triplets']} triplets (skipped {metrics['learner_skipped']}), "
            f"weights v{metrics['final_weights_version']}{errors}"
        )
    else:
        print(
            f"{folder}: {metrics['frames']} frames{bad}, "
            f"{number('seconds_per_frame'):.2f} s/frame, buffer {metrics['buffer_size']}{errors}"
        )


def adapt_run(
    args: argparse.Namespace, observer: LiveView | None = None, **description: object
) -> AdaptRun:
    """The :class:`covio.runs.AdaptRun` that the options describe (``observer``: the live
    view, not part of the run's description)."""
    from covio.runs import AdaptRun

    return AdaptRun(
        args.out,
        args.checkpoint,
        list(args.sequences),
        learner_config(args),
        device=resolve_device_option(args),
        save_every=args.save_every,
        lengths_m=_lengths(args),
        save_weights=not args.no_weights,
        format=args.source_format,
        source_options=_source_options(args),
        skip_bad_frames=args.skip_bad_frames,
        description=description,
        observer=observer,
    )


def run_adapt(args: argparse.Namespace) -> int:
    with live_view(args) as view:
        run = adapt_run(args, view)
        run.run(progress=not args.no_progress, on_sequence=print_sequence_summary)
    print(f"run: {args.out}")
    return 0


def run_transfer(args: argparse.Namespace) -> int:
    from covio.runs import transfer_matrix

    matrix = transfer_matrix(
        args.checkpoint,
        list(args.sequences),
        learner_config(args),
        args.out,
        device=resolve_device_option(args),
        lengths_m=_lengths(args),
        format=args.source_format,
        source_options=_source_options(args),
        skip_bad_frames=args.skip_bad_frames,
        progress=not args.no_progress,
    )
    print(matrix.to_markdown())
    print(f"written: {args.out}")
    return 0
