"""``covio data``: inspect datasets and recordings, and prepare KITTI's OXTS.

covio data info PATH [--source-format F] [--json] [source options]
covio data check PATH [--source-format F] [source options]   (decode every frame)
covio data copy-oxts --raw KITTI_RAW --odometry KITTI_ODOMETRY [--sequences 00 04 ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from covio.cli.options import add_source_format_option
from covio.data.frame import DataError
from covio.data.iterate import iter_frames
from covio.data.sources import describe, detect_format, open_source


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("data", help="inspect datasets and recordings")
    commands = parser.add_subparsers(dest="data_command", metavar="DATA_COMMAND")

    info = commands.add_parser(
        "info", help="sequences, frames, topics, rates, time span and IMU coverage of a dataset"
    )
    info.add_argument("path", help="dataset root, sequence folder or bag")
    add_source_format_option(info, old=["--format"])
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_source_options(info)
    info.set_defaults(func=run_info)

    check = commands.add_parser(
        "check",
        help="decode every frame of a dataset (finds truncated or unreadable images)",
        description=(
            "Load every frame of every sequence, as a run would. Without --skip-bad-frames the "
            "first bad frame is an error naming the file and the frame (exit 1); with it, bad "
            "frames are listed on stderr and counted (exit 0)."
        ),
    )
    check.add_argument("path", help="dataset root, sequence folder or bag")
    add_source_format_option(check)
    add_source_options(check)
    check.set_defaults(func=run_check)

    copy = commands.add_parser(
        "copy-oxts", help="copy KITTI raw OXTS next to the odometry sequences (sequences/NN/oxts)"
    )
    copy.add_argument("--raw", required=True, help="KITTI raw root (holding 2011_09_30/ ...)")
    copy.add_argument("--odometry", required=True, help="KITTI odometry root (holding sequences/)")
    copy.add_argument("--sequences", nargs="*", help="default: 00-10 (03 has no raw data)")
    copy.add_argument("--overwrite", action="store_true")
    copy.set_defaults(func=run_copy_oxts)
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])


def add_source_options(parser: argparse.ArgumentParser) -> None:
    """Options that make sources usable where their data are incomplete (shared by commands)."""
    group = parser.add_argument_group("source options")
    group.add_argument("--sequence", help="KITTI: one sequence id (default: all)")
    group.add_argument("--camera", help="KITTI: image_2 / image_0; EuRoC: cam0 / cam1")
    group.add_argument(
        "--nominal-rate-hz", type=float, help="KITTI/Cityscapes: assume this rate without times"
    )
    group.add_argument(
        "--speed-from-poses", action="store_true", help="KITTI/EuRoC: speed from ground-truth poses"
    )
    group.add_argument(
        "--speed-from-imu", action="store_true", help="EuRoC: speed from IMU integration"
    )
    group.add_argument("--raw-root", help="KITTI: raw root to read OXTS from")
    group.add_argument("--image-topic", help="bags: image topic")
    group.add_argument("--imu-topic", help="bags: sensor_msgs/Imu topic")
    group.add_argument("--speed-topic", help="bags: Odometry / TwistStamped topic")
    group.add_argument("--tolerance-s", type=float, help="bags: image/IMU matching tolerance")
    group.add_argument("--skip-bad-frames", action="store_true", help="skip and count bad frames")


def source_options(args: argparse.Namespace, fmt: str) -> dict[str, Any]:
    """Keyword options for :func:`covio.data.open_source` from :func:`add_source_options`."""
    options: dict[str, Any] = {}
    if args.skip_bad_frames:
        options["on_error"] = "skip"
    if fmt == "kitti":
        for key in ("sequence", "camera", "nominal_rate_hz", "raw_root"):
            if getattr(args, key) is not None:
                options[key] = getattr(args, key)
        if args.speed_from_poses:
            options["speed_from_poses"] = True
    elif fmt == "euroc":
        if args.camera:
            options["camera"] = args.camera
        if args.speed_from_poses:
            options["speed_from_poses"] = True
        if args.speed_from_imu:
            options["speed_from_imu"] = True
    elif fmt == "cityscapes":
        if args.nominal_rate_hz is not None:
            options["nominal_rate_hz"] = args.nominal_rate_hz
    elif fmt == "bag":
        for key in ("image_topic", "imu_topic", "speed_topic", "tolerance_s"):
            if getattr(args, key) is not None:
                options[key] = getattr(args, key)
    return options


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6f}" if abs(value) < 1e6 else f"{value:.3f}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_text(v)}" for k, v in value.items())
    if isinstance(value, list):
        return " .. ".join(_text(v) for v in value)
    return str(value)


def run_info(args: argparse.Namespace) -> int:
    fmt = args.source_format or detect_format(args.path)
    report: dict[str, Any] = {"path": args.path, "format": fmt}
    if fmt == "bag":
        from covio.data.bag import list_topics

        report["topics"] = [
            {
                "topic": t.topic,
                "type": t.msgtype,
                "messages": t.count,
                "rate_hz": round(t.rate_hz, 3),
                "start_s": t.start_s,
                "end_s": t.end_s,
            }
            for t in list_topics(args.path)
        ]
    status = 0
    try:
        opened = open_source(args.path, fmt, **source_options(args, fmt))
        sequences = opened if isinstance(opened, list) else [opened]
        report["sequences"] = [describe(s) for s in sequences]
    except DataError as exc:
        report["error"] = str(exc)
        status = 1
    if args.json:
        print(json.dumps(report, indent=2, default=float))
        return status
    print(f"{args.path}: format {fmt}")
    for topic in report.get("topics", []):
        print(
            f"  topic {topic['topic']:<32} {topic['type']:<34} {topic['messages']:>7} msgs "
            f"{topic['rate_hz']:>9.3f} Hz"
        )
    for info in report.get("sequences", []):
        print(f"  sequence {info['name']} ({info['source']}, domain {info['domain']})")
        for key, value in info.items():
            if key not in ("name", "source", "domain"):
                print(f"    {key}: {_text(value)}")
    if "error" in report:
        print(f"  cannot be read as it is: {report['error']}")
    return status


def run_check(args: argparse.Namespace) -> int:
    fmt = args.source_format or detect_format(args.path)
    opened = open_source(args.path, fmt, **source_options(args, fmt))
    for sequence in opened if isinstance(opened, list) else [opened]:
        skipped: list[tuple[int, str]] = []
        decoded = sum(
            1 for _ in iter_frames(sequence, skip_bad_frames=args.skip_bad_frames, skipped=skipped)
        )
        for _, message in skipped:
            print(f"covio data check: skipped {message}", file=sys.stderr)
        print(f"{sequence.name}: {decoded} frames decoded, {len(skipped)} skipped")
    return 0


def run_copy_oxts(args: argparse.Namespace) -> int:
    from covio.data.kitti_raw import copy_oxts

    outcome = copy_oxts(args.raw, args.odometry, args.sequences, overwrite=args.overwrite)
    for sequence, text in outcome.items():
        print(f"{sequence}: {text}")
    return 0 if any(text.startswith("copied") for text in outcome.values()) else 1
