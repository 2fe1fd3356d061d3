"""``covio infer``: depth (and relative pose) from one or two images with a checkpoint."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from covio.accel import autocast, set_memory_format
from covio.batch import image_to_tensor
from covio.cli.options import (
    add_checkpoint_option,
    add_device_options,
    add_output_folder_option,
    resolve_device_option,
)
from covio.data._common import load_rgb
from covio.geometry import pose_vector_to_matrix
from covio.io import atomic_write, atomic_write_text
from covio.models.checkpoint import load_checkpoint


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "infer",
        help="run DepthNet (and PoseNet for two images) on image files",
        description=(
            "Writes the scale-0 disparity and depth (metres) as .npy and a colourised PNG; with "
            "NEXT_IMAGE also pose.txt, the 4x4 pose of the second camera in the first camera's "
            "frame (T_first_second, KITTI axes, metres up to the network's scale). Images are "
            "resized to the checkpoint's resolution. The networks use no intrinsics."
        ),
    )
    add_checkpoint_option(parser, help="the networks")
    parser.add_argument("image", type=Path)
    parser.add_argument("next_image", type=Path, nargs="?", metavar="NEXT_IMAGE")
    add_output_folder_option(parser, help="folder for the outputs")
    add_device_options(parser)
    parser.set_defaults(func=run)


def _load_image(path: Path, width: int, height: int) -> torch.Tensor:
    """``(1, 3, height, width)`` in [0, 1]; :class:`DataError` naming the file when it is
    missing or cannot be decoded (a truncated PNG)."""
    rgb = Image.fromarray(load_rgb(path)).resize((width, height), Image.Resampling.BILINEAR)
    return image_to_tensor(np.asarray(rgb))[None]


def _write_npy(path: Path, array: np.ndarray) -> None:
    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.save(handle, array)

    atomic_write(path, write)


def _colourise(disp: np.ndarray) -> np.ndarray:
    from matplotlib import colormaps

    vmax = float(np.percentile(disp, 95)) or 1.0
    return (colormaps["magma"](np.clip(disp / vmax, 0, 1))[..., :3] * 255).astype(np.uint8)


def run(args: argparse.Namespace) -> int:
    device = resolve_device_option(args)
    nets = load_checkpoint(args.checkpoint)
    nets = set_memory_format(nets.to(device).eval(), True)
    cfg = nets.config
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    image = _load_image(args.image, cfg.width, cfg.height).to(device)
    with torch.no_grad():
        with autocast(args.precision, device):
            disp = nets.disparities(image)[0]
        disp = disp.float().cpu()
        depth = nets.depth(disp)
        disp_np = disp[0, 0].numpy().astype(np.float32)
        depth_np = depth[0, 0].numpy().astype(np.float32)
        _write_npy(out / "disparity.npy", disp_np)
        _write_npy(out / "depth.npy", depth_np)
        png = Image.fromarray(_colourise(disp_np))
        atomic_write(out / "disparity.png", lambda p: png.save(p, format="PNG"))
        written = ["disparity.npy", "depth.npy", "disparity.png"]
        if args.next_image is not None:
            second = _load_image(args.next_image, cfg.width, cfg.height).to(device)
            with autocast(args.precision, device):
                axis_angle, translation = nets.pose(image, second)
            axis_angle, translation = axis_angle.double().cpu(), translation.double().cpu()
            # PoseNet gives T_second_first; the camera pose of the second frame is its inverse.
            pose = pose_vector_to_matrix(axis_angle, translation, invert=True)[0].double().numpy()
            text = "\n".join(" ".join(f"{v:.9f}" for v in row) for row in pose) + "\n"
            atomic_write_text(out / "pose.txt", text)
            written.append("pose.txt")
    print(f"wrote {', '.join(written)} to {out} (median depth {np.median(depth_np):.2f} m)")
    return 0
