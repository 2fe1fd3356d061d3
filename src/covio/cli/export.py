"""``covio export onnx|ros2bag``: networks as ONNX files, a run directory as ROS 2 bags."""

from __future__ import annotations

import argparse
from pathlib import Path

from covio.cli.options import CHECKPOINT_HELP


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="export networks as ONNX or a run directory as ROS 2 bags",
        description="Give covio's outputs to the robotics tools: ONNX networks, ROS 2 bags.",
    )
    sub = parser.add_subparsers(dest="export_command", metavar="WHAT", required=True)

    onnx = sub.add_parser(
        "onnx",
        help="DepthNet and PoseNet as ONNX files (dynamic batch), checked against PyTorch",
        description=(
            "Writes depthnet.onnx (image -> disparity, depth_m), posenet.onnx (image_a, image_b "
            "-> axis_angle, translation, T_b_a) and covio_onnx.json (opset, inputs and outputs, "
            "model configuration, covio version) to OUT_DIR, then runs both with ONNX Runtime on "
            "random inputs and fails if an output differs from PyTorch's by more than 1e-4."
        ),
    )
    onnx.add_argument(
        "checkpoint", type=Path, metavar="CKPT", help=f"the networks: {CHECKPOINT_HELP}"
    )
    onnx.add_argument("out_dir", type=Path, metavar="OUT_DIR", help="output folder (created)")
    onnx.add_argument("--opset", type=int, default=None, help="ONNX opset (default 18)")
    onnx.add_argument("--no-check", action="store_true", help="skip the comparison with PyTorch")
    onnx.set_defaults(func=run_onnx)

    bag = sub.add_parser(
        "ros2bag",
        help="each sequence of a run directory as a ROS 2 bag (odometry, tf, ground truth)",
        description=(
            "Writes OUT/<sequence>/, one ROS 2 bag per sequence folder of RUN_DIR: "
            "/covio/odometry (nav_msgs/Odometry, the poses of trajectory_tum.txt in frame "
            "odom_optical, child camera_optical), /tf (odom -> base_link), /tf_static, "
            "/covio/ground_truth (geometry_msgs/PoseStamped) where gt_tum.txt exists, "
            "/covio/depth (sensor_msgs/Image 32FC1, metres) where the folder has depth/*.npy. "
            "Read one with: evo_traj bag2 OUT/<sequence> /covio/odometry"
        ),
    )
    bag.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory")
    bag.add_argument("out", type=Path, metavar="OUT", help="output folder (created)")
    bag.add_argument(
        "--storage",
        choices=("mcap", "sqlite3"),
        default="mcap",
        help="rosbag2 storage plugin (default mcap)",
    )
    bag.set_defaults(func=run_ros2bag)


def run_onnx(args: argparse.Namespace) -> int:
    from covio.export.onnx import OPSET, export_onnx, worst_error
    from covio.models.checkpoint import load_checkpoint

    nets = load_checkpoint(args.checkpoint)
    opset = OPSET if args.opset is None else int(args.opset)
    export = export_onnx(nets, args.out_dir, opset=opset, check=not args.no_check)
    cfg = export.config
    line = f"wrote depthnet.onnx, posenet.onnx, covio_onnx.json to {export.directory}"
    line += f" (opset {export.opset}, {cfg.width}x{cfg.height}, dynamic batch"
    if export.max_abs_error:
        worst, error = worst_error(export.max_abs_error)
        line += f", largest difference to PyTorch {error:.2g} in {worst}"
    print(line + ")")
    return 0


def run_ros2bag(args: argparse.Namespace) -> int:
    from covio.export.ros2bag import export_ros2bag

    for summary in export_ros2bag(args.run_dir, args.out, storage=args.storage):
        counts = ", ".join(f"{topic} {n}" for topic, n in summary.counts.items())
        print(f"{summary.sequence}: {summary.path} ({counts})")
    return 0
