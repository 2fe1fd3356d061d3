"""``covio synth``: render a synthetic sequence into the KITTI odometry layout."""

from __future__ import annotations

import argparse

from covio.cli.commands import add_command_parser
from covio.cli.options import (
    add_hidden_alias,
    add_output_folder_option,
    add_progress_option,
    option_values,
    positive_int,
)
from covio.errors import CovioError, OptionError


def register(subparsers: argparse._SubParsersAction) -> None:
    from covio.synth.randomise import PRESETS

    p = add_command_parser(
        subparsers,
        "synth",
        description=(
            "Render a drive through a synthetic domain and write it in the KITTI odometry layout: "
            "OUT/sequences/ID/image_2/*.png, calib.txt (P0-P3), times.txt, OUT/poses/ID.txt, plus "
            "depth_2/*.png (uint16, metres*256, 0 = sky), imu.csv (speed, gyro, accelerometer at "
            "the IMU rate) and covio.yaml (domain config and seed, enough to reproduce it)."
        ),
    )
    p.add_argument(
        "--list", action="store_true", help="list the built-in domains and drive presets and exit"
    )
    p.add_argument(
        "--domain", default="sunny_city", help="built-in domain name or a domain YAML file"
    )
    p.add_argument(
        "--drive",
        help="drive preset (covio.synth.drives; a built-in name of --list or a YAML file): how "
        "the vehicle moves, replacing the domain's own drive (default: the domain's own)",
    )
    p.add_argument(
        "--frames", type=positive_int, default=100, help="number of frames (default 100)"
    )
    p.add_argument("--height", type=int, default=192, help="image height in pixels (default 192)")
    p.add_argument("--width", type=int, default=640, help="image width in pixels (default 640)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    randomisation = p.add_argument(
        "--randomisation",
        nargs="?",
        const="full",
        default="none",
        choices=sorted(PRESETS),
        metavar="PRESET",
        help="domain randomisation (covio.synth.randomise): none (default), photometric "
        "(exposure, gamma, white balance, noise, blur, vignetting, grey in half the frames; per "
        "frame), full (photometric + camera height, pitch and field of view drawn from the "
        "seed), full-layout (full + the street's width and setbacks scaled by a factor drawn "
        "from the seed) or full-look (full-layout + material colours and textures, sun, sky, "
        "fog and added roadside objects drawn from the seed); without a value: full",
    )
    add_hidden_alias(p, "--randomise", randomisation)
    p.add_argument("--sequence-id", default="00", help="KITTI sequence id to write (default 00)")
    add_output_folder_option(p, required=False, help="dataset root to write into (required)")
    add_progress_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from covio.synth import list_domains, list_drives, load_domain, load_drive

    if args.list:
        print("domains (--domain, synth:DOMAIN):")
        for name in list_domains():
            print(f"  {name:14s} {load_domain(name).description}")
        print("drives (--drive, synth:DOMAIN:drive=NAME):")
        for name in list_drives():
            print(f"  {name:14s} {load_drive(name).description}")
        return 0
    if args.out is None:
        raise OptionError("--out is required (or use --list)")
    try:
        load_domain(args.domain)
        if args.drive is not None:
            load_drive(args.drive)
    except ValueError as exc:  # covio.synth's error for an unknown name or a bad YAML file
        raise CovioError(str(exc)) from None
    from covio.synth import SyntheticSequence
    from covio.synth.export import write_synthetic
    from covio.synth.randomise import preset

    randomisation = preset(args.randomisation)
    with option_values():  # the image size is checked here
        seq = SyntheticSequence(
            args.domain,
            args.frames,
            args.height,
            args.width,
            args.seed,
            randomisation=randomisation if randomisation.enabled else None,
            drive=args.drive,
        )
    seq_dir = write_synthetic(seq, args.out, args.sequence_id, progress=not args.no_progress)
    print(
        f"wrote {len(seq)} frames of {seq.name} ({args.width}x{args.height}, "
        f"seed {args.seed}, randomisation {args.randomisation}) to {seq_dir}"
    )
    return 0
