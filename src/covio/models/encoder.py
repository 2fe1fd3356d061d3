"""ResNet encoders shared by DepthNet and PoseNet.

The ResNet (:mod:`covio.models.resnet`, torchvision's layout) is held as ``self.resnet`` so that
state-dict keys read ``resnet.layer1.0.conv1.weight`` and map 1:1 onto the published CL-SLAM
files (Monodepth2 uses the prefix ``encoder.`` instead; :mod:`covio.models.checkpoint` renames).
The classification head ``resnet.fc`` is kept (frozen, unused) only so that those files load
without missing keys.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor, nn

from covio.models.resnet import TINY_WIDTHS, ResNet, resnet18, resnet34, resnet50, resnet_tiny

__all__ = ["BACKBONES", "ResnetEncoder", "encoder_channels"]

# name -> (constructor, channels of the five feature maps at 1/2, 1/4, 1/8, 1/16, 1/32)
BACKBONES: dict[str, tuple[Callable[..., ResNet], tuple[int, ...]]] = {
    "resnet18": (resnet18, (64, 64, 128, 256, 512)),
    "resnet34": (resnet34, (64, 64, 128, 256, 512)),
    "resnet50": (resnet50, (64, 256, 512, 1024, 2048)),
    "tiny": (resnet_tiny, TINY_WIDTHS),
}

IMAGE_MEAN = 0.45
IMAGE_STD = 0.225


def encoder_channels(backbone: str) -> tuple[int, ...]:
    """Channels of the five feature maps of ``backbone`` (e.g. ``(64, 64, 128, 256, 512)``)."""
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; choose one of {sorted(BACKBONES)}")
    return BACKBONES[backbone][1]


class ResnetEncoder(nn.Module):
    """ResNet feature pyramid for ``num_input_images`` stacked RGB images.

    Args:
        backbone: one of :data:`BACKBONES` (``"resnet18"`` is the paper's).
        num_input_images: 1 for DepthNet, 2 for PoseNet (frames stacked on the channel axis).
        weights_path: optional local file with torchvision ImageNet weights (a ResNet state dict,
            e.g. ``resnet18-f37072fd.pth``). For several input images the first convolution's
            weights are repeated for each image and divided by their number, so that the
            response to identical frames equals the single-image one.
    """

    def __init__(
        self,
        backbone: str = "resnet18",
        num_input_images: int = 1,
        weights_path: str | Path | None = None,
    ) -> None:
        super().__init__()
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be >= 1, got {num_input_images}")
        self.backbone = backbone
        self.num_input_images = num_input_images
        self.num_ch_enc = encoder_channels(backbone)
        self.resnet = BACKBONES[backbone][0]()
        if num_input_images > 1:
            self.resnet.conv1 = nn.Conv2d(
                3 * num_input_images,
                self.num_ch_enc[0],
                kernel_size=7,
                stride=2,
                padding=3,
                bias=False,
            )
            nn.init.kaiming_normal_(self.resnet.conv1.weight, mode="fan_out", nonlinearity="relu")
        if weights_path is not None:
            if backbone == "tiny":
                raise ValueError(f"{weights_path}: the tiny backbone has no pretrained weights")
            self.load_imagenet(weights_path)
        # The classifier is never used; frozen so optimisers and DDP ignore it.
        self.resnet.fc.requires_grad_(False)

    def load_imagenet(self, weights_path: str | Path) -> None:
        """Load torchvision ImageNet weights from a local file (strict: every key must fit)."""
        state = torch.load(Path(weights_path), map_location="cpu", weights_only=True)
        if not isinstance(state, dict):
            raise ValueError(f"{weights_path}: expected a state dict, got {type(state).__name__}")
        state = dict(state)
        conv1 = state.get("conv1.weight")
        if conv1 is not None and self.num_input_images > 1:
            state["conv1.weight"] = torch.cat([conv1] * self.num_input_images, 1) / float(
                self.num_input_images
            )
        result = self.resnet.load_state_dict(state, strict=False)
        if result.missing_keys or result.unexpected_keys:
            raise ValueError(
                f"{weights_path}: not {self.backbone} weights (missing {result.missing_keys}, "
                f"unexpected {result.unexpected_keys})"
            )

    def forward(self, images: Tensor) -> list[Tensor]:
        """Feature pyramid of ``images``.

        Args:
            images: ``(B, 3·n, H, W)`` RGB in ``[0, 1]`` (n = ``num_input_images``); normalised
                here as ``(x − 0.45) / 0.225``.

        Returns:
            Five maps ``(B, C_i, H/2^(i+1), W/2^(i+1))`` with ``C_i = num_ch_enc[i]``.
        """
        want = 3 * self.num_input_images
        if images.ndim != 4 or images.shape[1] != want:
            raise ValueError(f"images: expected (B, {want}, H, W), got {tuple(images.shape)}")
        net = self.resnet
        x = (images - IMAGE_MEAN) / IMAGE_STD
        if net.conv1.weight.is_contiguous(memory_format=torch.channels_last):
            # A network moved to channels-last (covio.accel) gets its input in the same order,
            # so oneDNN runs the whole pyramid without reorders.
            x = x.contiguous(memory_format=torch.channels_last)
        f0 = net.relu(net.bn1(net.conv1(x)))
        f1 = net.layer1(net.maxpool(f0))
        f2 = net.layer2(f1)
        f3 = net.layer3(f2)
        f4 = net.layer4(f3)
        return [f0, f1, f2, f3, f4]
