"""DepthNet: ResNet encoder + the Monodepth2 depth decoder, and disparity → depth.

Module names give the CL-SLAM state-dict keys (``upconv_4_0.conv.conv.weight``,
``dispconv_0.conv.weight``); see :mod:`covio.models.checkpoint` for the Monodepth2 mapping.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from covio.models.encoder import ResnetEncoder

__all__ = [
    "DECODER_CHANNELS",
    "Conv3x3",
    "ConvBlock",
    "DepthDecoder",
    "DepthNet",
    "depth_to_disp",
    "disp_to_depth",
]

DECODER_CHANNELS = (16, 32, 64, 128, 256)


class Conv3x3(nn.Module):
    """Reflection-padded 3×3 convolution (keys ``conv.weight``, ``conv.bias``)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_channels, out_channels, 3)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """:class:`Conv3x3` followed by ELU (keys ``conv.conv.weight``, ``conv.conv.bias``)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """The Monodepth2 depth decoder.

    Five stages ``i = 4 … 0``: ``upconv_i_0`` (ConvBlock), nearest ×2 upsampling, concatenation
    with encoder feature ``i − 1`` (skip, for ``i > 0``), ``upconv_i_1`` (ConvBlock). A sigmoid
    disparity head ``dispconv_s`` follows stage ``s`` for each requested scale.

    Args:
        num_ch_enc: channels of the five encoder maps.
        scales: output scales (0 = input resolution, s = 1/2^s), default ``(0, 1, 2, 3)``.
    """

    def __init__(self, num_ch_enc: Sequence[int], scales: Sequence[int] = (0, 1, 2, 3)) -> None:
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc: expected 5 channel counts, got {list(num_ch_enc)}")
        if not scales or any(s not in range(4) for s in scales) or len(set(scales)) != len(scales):
            raise ValueError(f"scales: expected distinct values in 0..3, got {list(scales)}")
        self.num_ch_enc = tuple(int(c) for c in num_ch_enc)
        self.scales = tuple(sorted(int(s) for s in scales))
        for i in range(4, -1, -1):
            in_0 = self.num_ch_enc[-1] if i == 4 else DECODER_CHANNELS[i + 1]
            self.add_module(f"upconv_{i}_0", ConvBlock(in_0, DECODER_CHANNELS[i]))
            in_1 = DECODER_CHANNELS[i] + (self.num_ch_enc[i - 1] if i > 0 else 0)
            self.add_module(f"upconv_{i}_1", ConvBlock(in_1, DECODER_CHANNELS[i]))
        for s in self.scales:
            self.add_module(f"dispconv_{s}", Conv3x3(DECODER_CHANNELS[s], 1))

    def forward(self, features: Sequence[Tensor]) -> list[Tensor]:
        """Disparities from the encoder pyramid.

        Args:
            features: the five encoder maps of :class:`~covio.models.encoder.ResnetEncoder`.

        Returns:
            One sigmoid disparity ``(B, 1, H/2^s, W/2^s)`` in ``(0, 1)`` per scale, ordered as
            :attr:`scales` (ascending).
        """
        if len(features) != 5:
            raise ValueError(f"features: expected 5 maps, got {len(features)}")
        outputs: dict[int, Tensor] = {}
        x = features[4]
        for i in range(4, -1, -1):
            x = getattr(self, f"upconv_{i}_0")(x)
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], 1)
            x = getattr(self, f"upconv_{i}_1")(x)
            if i in self.scales:
                outputs[i] = torch.sigmoid(getattr(self, f"dispconv_{i}")(x))
        return [outputs[s] for s in self.scales]


class DepthNet(nn.Module):
    """Encoder + decoder. ``forward(images)`` returns the per-scale disparities."""

    def __init__(self, encoder: ResnetEncoder, decoder: DepthDecoder) -> None:
        super().__init__()
        if encoder.num_input_images != 1:
            raise ValueError("DepthNet needs a single-image encoder")
        self.encoder = encoder
        self.decoder = decoder

    def forward(self, images: Tensor) -> list[Tensor]:
        """``images``: ``(B, 3, H, W)`` in ``[0, 1]`` → disparities (see :class:`DepthDecoder`)."""
        return self.decoder(self.encoder(images))


def disp_to_depth(disp: Tensor, min_depth: float = 0.1, max_depth: float | None = None) -> Tensor:
    """Depth in metres from a sigmoid disparity in ``(0, 1)``.

    With ``max_depth`` the disparity is mapped linearly onto ``[1/max_depth, 1/min_depth]`` and
    inverted (Monodepth2); without it ``depth = min_depth / disp``, so depth ranges over
    ``[min_depth, ∞)`` (CL-SLAM's setting when no maximum is configured).
    """
    if min_depth <= 0:
        raise ValueError(f"min_depth must be > 0, got {min_depth}")
    if max_depth is None:
        return min_depth / disp
    if max_depth <= min_depth:
        raise ValueError(f"max_depth ({max_depth}) must exceed min_depth ({min_depth})")
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (min_disp + (max_disp - min_disp) * disp)


def depth_to_disp(depth: float, min_depth: float = 0.1, max_depth: float | None = None) -> float:
    """The sigmoid disparity in ``(0, 1)`` that :func:`disp_to_depth` maps to ``depth``."""
    if not depth > min_depth or (max_depth is not None and not depth < max_depth):
        raise ValueError(f"depth {depth} is outside the depth range ({min_depth}, {max_depth})")
    if max_depth is None:
        return min_depth / depth
    return (1 / depth - 1 / max_depth) / (1 / min_depth - 1 / max_depth)
