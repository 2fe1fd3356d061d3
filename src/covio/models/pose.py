"""PoseNet: a two-frame ResNet encoder + the Monodepth2 pose decoder.

Conventions (shared with :mod:`covio.geometry` and :mod:`covio.losses`): frames are always fed in
temporal order ``(a, b)``; the output ``(axis_angle, translation)`` parameterises the transform
``T_b_a = [R | t]`` that maps points from camera ``a``'s frame into camera ``b``'s (so the camera
pose of ``b`` in ``a``'s frame, ``T_world_cam`` style, is its inverse).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from covio.models.encoder import ResnetEncoder

__all__ = ["POSE_SCALE", "PoseDecoder", "PoseNet"]

POSE_SCALE = 0.01  # the decoder's output is scaled down so initial motions are small


class PoseDecoder(nn.Module):
    """1×1 ``squeeze`` C→256 + ReLU, ``pose_0``/``pose_1`` 3×3 256→256 + ReLU, ``pose_2`` 1×1
    256→6·n, spatial mean, × 0.01.

    Args:
        num_ch_enc: encoder channels (the last one is used).
        num_frames_to_predict_for: n; the published weights use 2 (only the first is used).
    """

    def __init__(self, num_ch_enc: Sequence[int], num_frames_to_predict_for: int = 2) -> None:
        super().__init__()
        self.num_frames_to_predict_for = int(num_frames_to_predict_for)
        self.squeeze = nn.Conv2d(int(num_ch_enc[-1]), 256, 1)
        self.pose_0 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose_1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose_2 = nn.Conv2d(256, 6 * self.num_frames_to_predict_for, 1)
        self.relu = nn.ReLU()

    def forward(self, last_feature: Tensor) -> tuple[Tensor, Tensor]:
        """``last_feature``: ``(B, C, h, w)`` → ``(axis_angle, translation)``, each
        ``(B, n, 3)`` (radians, metres up to the network's scale)."""
        x = self.relu(self.squeeze(last_feature))
        x = self.relu(self.pose_0(x))
        x = self.relu(self.pose_1(x))
        x = self.pose_2(x).mean(dim=(2, 3))
        x = POSE_SCALE * x.view(-1, self.num_frames_to_predict_for, 6)
        return x[..., :3], x[..., 3:]


class PoseNet(nn.Module):
    """Two-frame encoder + pose decoder; ``forward(a, b)`` gives ``T_b_a`` parameters."""

    def __init__(self, encoder: ResnetEncoder, decoder: PoseDecoder) -> None:
        super().__init__()
        if encoder.num_input_images != 2:
            raise ValueError("PoseNet needs a two-image encoder")
        self.encoder = encoder
        self.decoder = decoder

    def forward(self, image_a: Tensor, image_b: Tensor) -> tuple[Tensor, Tensor]:
        """``image_a``, ``image_b``: ``(B, 3, H, W)`` in ``[0, 1]``, ``a`` earlier than ``b``.

        Returns ``(axis_angle, translation)``, each ``(B, 3)``: the first predicted pair.
        """
        features = self.encoder(torch.cat([image_a, image_b], 1))
        axis_angle, translation = self.decoder(features[-1])
        return axis_angle[:, 0], translation[:, 0]
