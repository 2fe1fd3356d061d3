"""``covio pretrain``: source-domain pretraining (also under ``torchrun --nproc_per_node N``)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import TYPE_CHECKING

from covio.cli.commands import add_command_parser
from covio.cli.options import (
    DEFAULT_GYRO_LOSS_WEIGHT,
    add_device_options,
    add_hidden_alias,
    add_output_folder_option,
    add_progress_option,
    add_seeds_option,
    add_source_format_option,
    add_source_options,
    add_trust_state_option,
    check_sequence_specs,
    option_values,
    resolve_device_option,
    source_options,
)

if TYPE_CHECKING:
    from covio.pretrain import PretrainConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    from covio.models.encoder import BACKBONES
    from covio.pretrain import PretrainConfig
    from covio.synth.randomise import PRESETS

    d = PretrainConfig()
    parser = add_command_parser(
        subparsers,
        "pretrain",
        description=(
            "Self-supervised pretraining (Adam, StepLR, colour jitter, optional flips) on "
            "synthetic source sequences. Writes OUT/config.json, log.csv, checkpoints/epoch_NNN "
            "(covio checkpoints) and training_state.pt; --resume continues exactly. Runs "
            "unchanged under torchrun --nproc_per_node N (DDP; gloo on CPU, nccl on GPU)."
        ),
    )
    add_output_folder_option(parser, help="the run directory (created)")
    parser.add_argument("--domains", nargs="+", default=list(d.domains))
    parser.add_argument("--frames", type=int, default=d.frames, help="frames per sequence")
    add_seeds_option(
        parser,
        default=d.seeds,
        help=f"one synthetic sequence per domain and seed (default {' '.join(map(str, d.seeds))})",
    )
    parser.add_argument(
        "--drives",
        nargs="+",
        default=list(d.drives),
        metavar="DRIVE",
        help="drive presets of the synthetic sequences (covio synth --list): the i-th seed of "
        "every domain is driven as the (i mod count)-th drive (default: each domain's own)",
    )
    parser.add_argument(
        "--balance",
        choices=["none", "motion"],
        default=d.balance,
        help="each epoch's order: none (a shuffle, the paper's) or motion (every speed × turn "
        "bin of the triplets equally likely; see PretrainConfig.balance)",
    )
    parser.add_argument(
        "--balance-strength",
        type=float,
        default=d.balance_strength,
        metavar="S",
        help="with --balance motion: a bin drawn with probability proportional to its triplets "
        "to the power 1 - S (1: every bin equally likely; 0.5: square-root balanced; 0: as a "
        f"shuffle would; default {d.balance_strength:g})",
    )
    parser.add_argument("--height", type=int, default=d.height)
    parser.add_argument("--width", type=int, default=d.width)
    parser.add_argument(
        "--backbone",
        default=d.backbone,
        choices=sorted(BACKBONES),
        help="the encoders (default %(default)s, the paper's; tiny: a narrow ResNet-10 for tests "
        "and quick experiments)",
    )
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--batch-size", type=int, default=d.batch_size, help="per process")
    renamed = parser.add_argument(
        "--learning-rate", dest="lr", type=float, default=d.learning_rate, help="Adam"
    )
    add_hidden_alias(parser, "--lr", renamed)
    renamed = parser.add_argument(
        "--lr-step-epochs",
        dest="lr_step",
        type=int,
        default=d.lr_step_epochs,
        help="epochs per ×0.1",
    )
    add_hidden_alias(parser, "--lr-step", renamed)
    parser.add_argument("--max-steps-per-epoch", type=int, default=None)
    renamed = parser.add_argument(
        "--flip-probability",
        dest="flip",
        type=float,
        default=d.flip_probability,
        metavar="P",
        help="probability of a horizontal flip",
    )
    add_hidden_alias(parser, "--flip", renamed)
    renamed = parser.add_argument(
        "--jitter-probability",
        dest="jitter",
        type=float,
        default=d.jitter_probability,
        metavar="P",
        help="probability of colour jitter",
    )
    add_hidden_alias(parser, "--jitter", renamed)
    parser.add_argument("--imagenet-weights", default=None, help="local torchvision weights")
    renamed = parser.add_argument(
        "--initial-depth-m",
        dest="initial_depth",
        type=_optional_float,
        default=d.initial_depth_m,
        metavar="M|none",
        help="start the disparity heads at this depth in metres (default %(default)s; 'none': "
        "PyTorch's default init, as the reference)",
    )
    add_hidden_alias(parser, "--initial-depth", renamed)
    renamed = parser.add_argument(
        "--initial-forward-m",
        dest="initial_forward",
        type=_optional_float,
        default=d.initial_forward_m,
        metavar="M|none",
        help="start PoseNet at this forward motion per frame pair in metres (default "
        "%(default)s; 'none': PyTorch's default init, as the reference)",
    )
    add_hidden_alias(parser, "--initial-forward", renamed)
    parser.add_argument(
        "--init-from",
        metavar="CKPT",
        help="start from this checkpoint's weights (a covio checkpoint, .covz or 'shipped'; "
        "same backbone and scales, any resolution): a fine-tuning stage",
    )
    parser.add_argument(
        "--min-distance-m",
        type=float,
        default=d.min_distance_m,
        metavar="M",
        help=f"the keyframe distance: frames closer than this by the IMU to the last kept one "
        f"are skipped when forming triplets (default {d.min_distance_m}, the paper's; lower "
        "shows PoseNet the creeping pairs between standing still and it)",
    )
    parser.add_argument(
        "--strides",
        type=int,
        nargs="+",
        default=list(d.strides),
        metavar="S",
        help="triplets of every S-th kept frame for each S (default: 1, the paper's; e.g. "
        "1 2 3 shows PoseNet larger motions, IMU distances summed)",
    )
    parser.add_argument(
        "--pose-warmup-steps",
        type=int,
        default=d.pose_warmup_steps,
        metavar="N",
        help="before the first epoch, N steps of PoseNet alone on the velocity loss (IMU "
        "distances; default %(default)s; 0: none, the paper's schedule): keeps PoseNet from "
        "outputting the mean speed whatever it sees (see covio.pretrain)",
    )
    parser.add_argument(
        "--still-pairs",
        action="store_true",
        help="in every joint step PoseNet also sees each centre frame with itself (a vehicle "
        "standing still) and pays the velocity loss against 0 (default off, the paper's loss)",
    )
    parser.add_argument(
        "--gyro",
        choices=["off", "loss"],
        default="off",
        help="off (the paper's loss); loss: a rotation term, PoseNet's rotation of each pair "
        "against the gyro integrated over the pair's interval, weight --gyro-loss-weight (the "
        "sources need a gyro: synthetic domains have one, KITTI with --gyro-from-poses)",
    )
    parser.add_argument(
        "--gyro-loss-weight",
        type=float,
        default=DEFAULT_GYRO_LOSS_WEIGHT,
        metavar="MU",
        help=f"μ, the rotation term's weight per radian with --gyro loss (default "
        f"{DEFAULT_GYRO_LOSS_WEIGHT})",
    )
    parser.add_argument(
        "--velocity-weight",
        type=float,
        default=d.loss.velocity_weight,
        metavar="LAMBDA",
        help=f"λ, the velocity term's weight per metre (default {d.loss.velocity_weight}, the "
        "paper's; also the weight of --still-pairs' term; the PoseNet warm-up is unweighted)",
    )
    parser.add_argument(
        "--relative-velocity-floor-m",
        type=float,
        default=d.loss.relative_velocity_floor_m,
        metavar="M",
        help="beyond the paper: the velocity term as the error per metre of each pair's IMU "
        "distance, |‖t‖ − d| / max(d, M), so that a slow pair's miss weighs as much as a fast "
        "one's (default off: the paper's error in metres; --still-pairs' term stays in metres)",
    )
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    add_trust_state_option(parser, "training")
    add_progress_option(parser)
    add_device_options(parser)
    parser.add_argument(
        "--compile-loss",
        action="store_true",
        help="fuse the loss's SSIM kernels with torch.compile (compiles a few seconds; on the "
        "CPU, where the loss is float32 in every precision, the native kernels take precedence)",
    )
    parser.add_argument(
        "--no-native-loss",
        action="store_true",
        help="the loss's torch kernels instead of covio's C kernel (default: the C kernel, "
        "compiled at first use, on the CPU; see covio.native)",
    )
    randomisation = parser.add_argument(
        "--randomisation",
        default="none",
        choices=list(PRESETS),
        metavar="PRESET",
        help="domain randomisation of the training triplets: none (default), photometric "
        "(exposure, gamma, white balance, blur, vignetting, greyscale per triplet, noise per "
        "frame), full (photometric + camera height, pitch, field of view per synthetic "
        "sequence), full-layout (full + the street's lateral scale: road width and setbacks, "
        "per sequence) or full-look (full-layout + the scene's look per sequence: material "
        "colours and textures, sun, sky, fog, added trees, boulders, walls); see "
        "covio.synth.randomise",
    )
    add_hidden_alias(parser, "--randomise", randomisation)
    parser.add_argument(
        "--source",
        type=str,
        action="append",
        metavar="SEQ",
        help="train on a dataset or recording instead of synthetic domains (repeatable; any "
        "format of `covio data info` or a synth:DOMAIN[:drive=D][:seed=S][:frames=N] spec, "
        "resized to "
        "--height x --width)",
    )
    add_source_format_option(
        parser, help="format of --source (default: detected)", old=["--format"]
    )
    add_source_options(parser)
    parser.set_defaults(func=run)


def _optional_float(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def pretrain_config(args: argparse.Namespace) -> PretrainConfig:
    """The run's :class:`covio.pretrain.PretrainConfig` from the parsed options (checked)."""
    from covio.losses import LossConfig
    from covio.pretrain import PretrainConfig

    with option_values():  # the configuration checks its values (and the model's)
        config = PretrainConfig(
            domains=tuple(args.domains),
            frames=args.frames,
            seeds=tuple(args.seeds),
            height=args.height,
            width=args.width,
            backbone=args.backbone,
            epochs=args.epochs,
            batch_size=args.batch_size,
            learning_rate=args.lr,
            lr_step_epochs=args.lr_step,
            max_steps_per_epoch=args.max_steps_per_epoch,
            min_distance_m=args.min_distance_m,
            flip_probability=args.flip,
            jitter_probability=args.jitter,
            imagenet_weights=args.imagenet_weights,
            seed=args.seed,
            initial_depth_m=args.initial_depth,
            initial_forward_m=args.initial_forward,
            precision=args.precision,
            compile_loss=args.compile_loss,
            native_loss=not args.no_native_loss,
            loss=LossConfig(
                velocity_weight=args.velocity_weight,
                relative_velocity_floor_m=args.relative_velocity_floor_m,
                rotation_weight=args.gyro_loss_weight if args.gyro == "loss" else 0.0,
            ),
            randomisation=None if args.randomisation == "none" else args.randomisation,
            init_from=args.init_from,
            strides=tuple(args.strides),
            pose_warmup_steps=args.pose_warmup_steps,
            still_pairs=args.still_pairs,
            drives=tuple(args.drives),
            balance=args.balance,
            balance_strength=args.balance_strength,
        )
        config.model_config()
    return config


def run(args: argparse.Namespace) -> int:
    from covio.pretrain import PretrainConfig, pretrain

    device = resolve_device_option(args)
    config = pretrain_config(args)
    if args.resume and (args.out / "config.json").exists():
        stored = PretrainConfig.from_dict(json.loads((args.out / "config.json").read_text()))
        # the stored run's settings, with this command's epochs and loss kernels
        config = dataclasses.replace(
            stored,
            epochs=args.epochs,
            compile_loss=args.compile_loss,
            native_loss=not args.no_native_loss,
        )
    sequences = None
    if args.source:
        from covio.data.sources import detect_format
        from covio.specs import open_sequences

        check_sequence_specs(args.source)
        sequences = []
        for spec in args.source:  # a path (its format detected) or a synth: spec
            fmt = None if spec.startswith("synth:") else args.source_format or detect_format(spec)
            options = {} if fmt is None else source_options(args, fmt)
            opened = open_sequences(spec, args.height, args.width, fmt, options)
            sequences += [sequence for _, sequence in opened]
    pretrain(
        config,
        args.out,
        sequences=sequences,
        resume=args.resume,
        progress=not args.no_progress,
        device=None if args.device == "auto" else device,
        skip_bad_frames=args.skip_bad_frames,
        trust_state=args.trust_state,
    )
    print(f"pretrained: {args.out / 'checkpoints'}")
    return 0
