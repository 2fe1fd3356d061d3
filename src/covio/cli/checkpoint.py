"""``covio checkpoint convert|info``: convert between covio, CL-SLAM, Monodepth2 weights and
``.covz`` files (the shipped model's format)."""

from __future__ import annotations

import argparse
import lzma
from pathlib import Path

from covio.models.checkpoint import (
    FORMATS,
    detect_format,
    load_checkpoint,
    parameter_counts,
    save_as,
)

OUTPUT_FORMATS = (*FORMATS, "covz")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "checkpoint",
        help="convert or describe network checkpoints (covio, CL-SLAM, Monodepth2)",
        description="Convert or describe checkpoints; the source format is detected.",
    )
    sub = parser.add_subparsers(dest="checkpoint_command", metavar="ACTION", required=True)
    convert = sub.add_parser("convert", help="convert SRC to another format at OUT")
    convert.add_argument(
        "src",
        type=Path,
        help="checkpoint (any supported format: a directory, a .covz file or 'shipped')",
    )
    convert.add_argument("out", type=Path, help="output directory (a .covz file with --to covz)")
    convert.add_argument(
        "--to",
        choices=[*OUTPUT_FORMATS],
        required=True,
        help="output format (covz: one file, float16, LZMA-compressed, as the shipped model)",
    )
    convert.add_argument("--half", action="store_true", help="covio format: store float16")
    convert.add_argument(
        "--fast", action="store_true", help="covz: quick light compression (default: smallest)"
    )
    convert.set_defaults(func=run_convert)
    info = sub.add_parser("info", help="format, backbone, resolution and parameter counts")
    info.add_argument("path", type=Path)
    info.set_defaults(func=run_info)


def run_convert(args: argparse.Namespace) -> int:
    nets = load_checkpoint(args.src)
    if args.to == "covz":
        from covio.pretrained import save_covz

        preset = 1 if args.fast else 9 | lzma.PRESET_EXTREME
        save_covz(nets, args.out, {"converted_from": str(args.src)}, preset=preset)
        print(f"{args.src} ({detect_format(args.src)}) -> {args.out} (covz)")
        return 0
    kwargs = {"half": True} if args.half and args.to == "covio" else {}
    save_as(nets, args.out, args.to, **kwargs)
    print(f"{args.src} ({detect_format(args.src)}) -> {args.out} ({args.to})")
    return 0


def run_info(args: argparse.Namespace) -> int:
    fmt = detect_format(args.path)
    nets = load_checkpoint(args.path)
    cfg = nets.config
    counts = parameter_counts(nets)
    print(f"format:      {fmt}")
    print(f"backbone:    depth {cfg.backbone}, pose {cfg.pose_backbone_name}")
    print(f"resolution:  {cfg.width}x{cfg.height}")
    print(f"scales:      {list(cfg.scales)}")
    print(f"depth range: {cfg.min_depth_m} m .. {cfg.max_depth_m or 'open'}")
    for part, n in counts.items():
        print(f"{part + ':':<14}{n:>12,d} parameters")
    print(f"{'total:':<14}{sum(counts.values()):>12,d} parameters")
    return 0
