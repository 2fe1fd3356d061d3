"""Bayer demosaicing (bilinear) for raw colour cameras (Oxford RobotCar, ROS ``bayer_*`` images)."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import convolve

__all__ = ["BAYER_PATTERNS", "demosaic_bilinear"]

BAYER_PATTERNS = ("rggb", "bggr", "grbg", "gbrg")

_KERNEL_RB = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], dtype=np.float32) / 4
_KERNEL_G = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], dtype=np.float32) / 4


def demosaic_bilinear(raw: np.ndarray, pattern: str) -> np.ndarray:
    """Demosaic a single-channel Bayer image ``(H, W)`` into RGB ``(H, W, 3)`` of the same dtype.

    ``pattern`` names the colours of the top-left 2×2 block, row by row (``"gbrg"``: green,
    blue / red, green). Missing samples are the mean of their measured neighbours (normalised
    convolution, so borders are exact too).
    """
    pattern = pattern.lower()
    if pattern not in BAYER_PATTERNS:
        raise ValueError(f"pattern must be one of {BAYER_PATTERNS}, got {pattern!r}")
    if raw.ndim != 2:
        raise ValueError(f"expected a (H, W) raw image, got shape {raw.shape}")
    H, W = raw.shape
    values = raw.astype(np.float32)
    out = np.empty((H, W, 3), dtype=np.float32)
    rows, cols = np.mgrid[0:H, 0:W]
    site = (rows % 2) * 2 + (cols % 2)
    for channel, letter in enumerate("rgb"):
        mask = np.zeros((H, W), dtype=np.float32)
        for position, colour in enumerate(pattern):
            if colour == letter:
                mask[site == position] = 1.0
        kernel = _KERNEL_G if letter == "g" else _KERNEL_RB
        numerator = convolve(values * mask, kernel, mode="mirror")
        denominator = convolve(mask, kernel, mode="mirror")
        interpolated = numerator / np.maximum(denominator, 1e-6)
        out[..., channel] = np.where(mask > 0, values, interpolated)
    if np.issubdtype(raw.dtype, np.integer):
        info = np.iinfo(raw.dtype)
        out = np.clip(np.rint(out), info.min, info.max)
    return out.astype(raw.dtype)
