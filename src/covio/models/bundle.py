"""The four networks of CoVIO and the configuration that builds them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from covio.models.depth import DepthDecoder, depth_to_disp, disp_to_depth
from covio.models.encoder import BACKBONES, ResnetEncoder
from covio.models.pose import POSE_SCALE, PoseDecoder

__all__ = ["DepthOutputs", "ModelConfig", "Networks"]


@dataclass(frozen=True)
class DepthOutputs:
    """What the depth decoder outputs and how it maps to metres: the part of
    :class:`ModelConfig` the losses need (:attr:`ModelConfig.depth_outputs`).

    Not a second place to configure the architecture: the loss functions take it from the
    networks' configuration; constructing one directly is for tests of the loss alone.

    Attributes:
        scales: the decoder's output scales ``s`` (disparity at ``1/2^s`` of the input size),
            in the order the decoder returns them (ascending).
        min_depth_m, max_depth_m: range of :func:`~covio.models.depth.disp_to_depth`
            (``max_depth_m=None``: open-ended).
    """

    scales: tuple[int, ...] = (0, 1, 2, 3)
    min_depth_m: float = 0.1
    max_depth_m: float | None = None

    def __post_init__(self) -> None:
        scales = tuple(int(s) for s in self.scales)
        if not scales or list(scales) != sorted(set(scales)) or scales[0] < 0:
            raise ValueError(f"scales: expected distinct ascending s >= 0, got {self.scales}")
        object.__setattr__(self, "scales", scales)


@dataclass(frozen=True)
class ModelConfig:
    """What is needed to rebuild the networks and use them.

    Attributes:
        backbone: DepthNet encoder (``resnet18`` default; ``resnet34``, ``resnet50``; ``tiny``, a
            narrow ResNet-10 for tests and quick experiments: :func:`~covio.models.encoder.
            resnet_tiny`).
        pose_backbone: PoseNet encoder (default: same as ``backbone``).
        height, width: network input resolution in pixels (multiples of 32, at least 64).
        scales: decoder output scales.
        min_depth_m, max_depth_m: depth range of :func:`~covio.models.depth.disp_to_depth`
            (``max_depth_m=None``: open-ended).
    """

    backbone: str = "resnet18"
    pose_backbone: str | None = None
    height: int = 192
    width: int = 640
    scales: tuple[int, ...] = (0, 1, 2, 3)
    min_depth_m: float = 0.1
    max_depth_m: float | None = None
    num_pose_frames_to_predict: int = 2
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("backbone", "pose_backbone"):
            value = getattr(self, name)
            if value is not None and value not in BACKBONES:
                raise ValueError(f"{name}: unknown {value!r}; choose one of {sorted(BACKBONES)}")
        if self.height % 32 or self.width % 32 or self.height < 64 or self.width < 64:
            raise ValueError(
                f"height and width must be multiples of 32 and at least 64 (the 1/32 feature map "
                f"needs two pixels for reflection padding), got {self.width}x{self.height}"
            )
        object.__setattr__(self, "scales", tuple(sorted(int(s) for s in self.scales)))

    @property
    def pose_backbone_name(self) -> str:
        return self.pose_backbone or self.backbone

    @property
    def depth_outputs(self) -> DepthOutputs:
        """The decoder's scales and depth range, as the losses take them."""
        return DepthOutputs(self.scales, self.min_depth_m, self.max_depth_m)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["scales"] = list(self.scales)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"model config: unknown keys {unknown}")
        data = dict(data)
        if "scales" in data:
            data["scales"] = tuple(data["scales"])
        return cls(**data)


class Networks(nn.Module):
    """DepthNet and PoseNet as four named submodules (the four state dicts of a checkpoint).

    ``depth_encoder`` (1 image), ``depth_decoder``, ``pose_encoder`` (2 images), ``pose_decoder``.

    Args:
        config: architecture and resolution.
        imagenet_weights: optional local torchvision weights file for the encoders' backbone.
    """

    PARTS = ("depth_encoder", "depth_decoder", "pose_encoder", "pose_decoder")

    def __init__(self, config: ModelConfig, imagenet_weights: str | Path | None = None) -> None:
        super().__init__()
        self.config = config
        self.depth_encoder = ResnetEncoder(config.backbone, 1, imagenet_weights)
        self.depth_decoder = DepthDecoder(self.depth_encoder.num_ch_enc, config.scales)
        pose_weights = imagenet_weights if config.pose_backbone_name == config.backbone else None
        self.pose_encoder = ResnetEncoder(config.pose_backbone_name, 2, pose_weights)
        self.pose_decoder = PoseDecoder(
            self.pose_encoder.num_ch_enc, config.num_pose_frames_to_predict
        )

    @torch.no_grad()
    def initialise_heads(
        self,
        initial_depth_m: float | None = 10.0,
        initial_forward_m: float | None = 0.5,
        pose_head_gain: float = 1e-3,
    ) -> None:
        """Start the output heads at a plausible scene and motion (for training from scratch).

        PyTorch's default initialisation starts the disparity sigmoids near 0.5 (depth ≈ 0.2 m
        with ``min_depth_m = 0.1``) and the pose at a random motion of a few centimetres. That is
        harmless without metric supervision (Monodepth2), but with the velocity loss the
        translation must grow to metres: Adam's per-parameter steps then amplify whatever
        direction the random start had, the photometric signal cannot turn it, and the depth
        collapses to far or wrong (measured on the synthetic domains, see ``covio.pretrain``).

        Args:
            initial_depth_m: every disparity head's bias is set so that a zero input gives this
                depth (``None``: leave the heads as initialised).
            initial_forward_m: the pose head starts at the identity rotation and a translation of
                this many metres along the optical axis (``t = (0, 0, −d)`` in ``T_b_a``, the
                camera moving forward); its weights are scaled by ``pose_head_gain`` so the
                start is that motion for every input. ``None``: leave the pose head as is.
            pose_head_gain: factor on the pose head's initial weights.
        """
        if initial_depth_m is not None:
            cfg = self.config
            try:
                disp = depth_to_disp(initial_depth_m, cfg.min_depth_m, cfg.max_depth_m)
            except ValueError as error:
                raise ValueError(f"initial_depth_m: {error}") from None
            bias = math.log(disp / (1 - disp))
            for s in self.depth_decoder.scales:
                getattr(self.depth_decoder, f"dispconv_{s}").conv.bias.fill_(bias)
        if initial_forward_m is not None:
            head = self.pose_decoder.pose_2
            assert head.bias is not None  # built with a bias (the published weights have one)
            head.weight.mul_(pose_head_gain)
            head.bias.zero_()
            head.bias.view(-1, 6)[:, 5] = -float(initial_forward_m) / POSE_SCALE

    def disparities(self, images: Tensor) -> list[Tensor]:
        """``(B, 3, H, W)`` in ``[0, 1]`` → per-scale disparities ``(B, 1, H/2^s, W/2^s)``."""
        return self.depth_decoder(self.depth_encoder(images))

    def pose(self, image_a: Tensor, image_b: Tensor) -> tuple[Tensor, Tensor]:
        """``(axis_angle, translation)``, each ``(B, 3)``, of ``T_b_a`` (``a`` before ``b``)."""
        features = self.pose_encoder(torch.cat([image_a, image_b], 1))
        axis_angle, translation = self.pose_decoder(features[-1])
        return axis_angle[:, 0], translation[:, 0]

    def depth(self, disp: Tensor) -> Tensor:
        """Depth in metres from a disparity with this configuration's range."""
        return disp_to_depth(disp, self.config.min_depth_m, self.config.max_depth_m)
