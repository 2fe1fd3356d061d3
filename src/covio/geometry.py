"""Rigid transforms from pose vectors, back-projection, projection and image warping.

Conventions: pixel centres at integer coordinates (the top-left pixel's centre is ``(0, 0)``),
KITTI camera axes (x right, y down, z forward), depth in metres along z. ``T_b_a`` maps points
from frame ``a`` into frame ``b``. Everything is differentiable and batched.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "axis_angle_to_matrix",
    "backproject",
    "matrix_to_axis_angle",
    "matrix_to_pose_vector",
    "pixel_grid",
    "pose_vector_to_matrix",
    "project",
    "safe_grid",
    "warp",
]

_SMALL_ANGLE = 1e-4


def _check(name: str, tensor: Tensor, shape: str, ok: bool) -> None:
    if not ok:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(tensor.shape)}")


def _skew(v: Tensor) -> Tensor:
    """``(..., 3)`` → ``(..., 3, 3)`` cross-product matrix."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(*v.shape, 3)


def axis_angle_to_matrix(axis_angle: Tensor) -> Tensor:
    """Rodrigues' formula: ``(..., 3)`` rotation vectors (radians) → ``(..., 3, 3)`` rotations.

    Uses ``R = I + A·[w]× + B·[w]×²`` with ``A = sin θ/θ``, ``B = (1 − cos θ)/θ²`` and their
    Taylor expansions below θ = 1e-4, so values and gradients are finite at zero.
    """
    _check("axis_angle", axis_angle, "(..., 3)", axis_angle.shape[-1:] == (3,))
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < _SMALL_ANGLE**2
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    k = _skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def matrix_to_axis_angle(rotation: Tensor) -> Tensor:
    """``(..., 3, 3)`` rotations → ``(..., 3)`` rotation vectors with angle in ``[0, π]``.

    Inverse of :func:`axis_angle_to_matrix` for angles below π (via kornia's quaternion path,
    which is stable near 0 and π).
    """
    from kornia.geometry.conversions import rotation_matrix_to_axis_angle

    _check("rotation", rotation, "(..., 3, 3)", rotation.shape[-2:] == (3, 3))
    flat = rotation.reshape(-1, 3, 3)
    return rotation_matrix_to_axis_angle(flat).reshape(*rotation.shape[:-2], 3)


def pose_vector_to_matrix(axis_angle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """``[R | t]`` as ``(B, 4, 4)`` from ``(B, 3)`` axis-angle and ``(B, 3)`` translation.

    With ``invert=True`` the exact inverse ``[Rᵀ | −Rᵀt]``: PoseNet, fed the pair in temporal
    order ``(t−1, t)``, predicts ``T_t_{t−1}``; the backward pair needs ``T_{t−1}_t``.
    """
    _check("axis_angle", axis_angle, "(B, 3)", axis_angle.ndim == 2 and axis_angle.shape[1] == 3)
    _check("translation", translation, "(B, 3)", translation.shape == axis_angle.shape)
    rotation = axis_angle_to_matrix(axis_angle)
    t = translation[..., None]
    if invert:
        rotation = rotation.transpose(1, 2)
        t = -(rotation @ t)
    top = torch.cat([rotation, t], 2)
    bottom = torch.zeros_like(top[:, :1])
    bottom[..., 3] = 1.0
    return torch.cat([top, bottom], 1)


def matrix_to_pose_vector(transform: Tensor) -> tuple[Tensor, Tensor]:
    """``(B, 4, 4)`` rigid transforms → ``(axis_angle (B, 3), translation (B, 3))``."""
    _check(
        "transform", transform, "(B, 4, 4)", transform.ndim == 3 and transform.shape[1:] == (4, 4)
    )
    return matrix_to_axis_angle(transform[:, :3, :3]), transform[:, :3, 3]


def pixel_grid(
    height: int,
    width: int,
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Homogeneous pixel coordinates ``(3, H·W)``: rows ``u`` (column), ``v`` (row), ``1``."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)


def backproject(depth: Tensor, intrinsics: Tensor) -> Tensor:
    """3-D points of every pixel: ``X = depth · K⁻¹ (u, v, 1)ᵀ``.

    Args:
        depth: ``(B, 1, H, W)`` metres.
        intrinsics: ``(B, 3, 3)`` pixels.

    Returns:
        ``(B, 3, H, W)`` points in the camera frame, metres.
    """
    _check("depth", depth, "(B, 1, H, W)", depth.ndim == 4 and depth.shape[1] == 1)
    _check("intrinsics", intrinsics, "(B, 3, 3)", intrinsics.shape == (depth.shape[0], 3, 3))
    b, _, h, w = depth.shape
    rays = torch.linalg.inv(intrinsics) @ pixel_grid(h, w, dtype=depth.dtype, device=depth.device)
    return (rays * depth.reshape(b, 1, h * w)).reshape(b, 3, h, w)


def project(
    points: Tensor, intrinsics: Tensor, transform: Tensor | None = None, eps: float = 1e-7
) -> Tensor:
    """Pixel coordinates of 3-D points after an optional rigid transform: ``K (R X + t)``.

    Args:
        points: ``(B, 3, H, W)`` metres, in frame ``a``.
        intrinsics: ``(B, 3, 3)`` of the camera of frame ``b``.
        transform: ``(B, 4, 4)`` ``T_b_a``; identity when omitted.
        eps: added to z before the division (points behind the camera are not masked; the
            warp's border padding handles what falls outside).

    Returns:
        ``(B, H, W, 2)`` pixel coordinates ``(u, v)`` in frame ``b``.
    """
    _check("points", points, "(B, 3, H, W)", points.ndim == 4 and points.shape[1] == 3)
    b, _, h, w = points.shape
    _check("intrinsics", intrinsics, "(B, 3, 3)", intrinsics.shape == (b, 3, 3))
    flat = points.reshape(b, 3, h * w)
    if transform is not None:
        _check("transform", transform, "(B, 4, 4)", transform.shape == (b, 4, 4))
        flat = transform[:, :3, :3] @ flat + transform[:, :3, 3:]
    cam = intrinsics @ flat
    uv = cam[:, :2] / (cam[:, 2:3] + eps)
    return uv.reshape(b, 2, h, w).permute(0, 2, 3, 1)


def safe_grid(grid: Tensor, limit: float = 2.0) -> Tensor:
    """Clamp normalised sampling coordinates to ``[-limit, limit]`` and replace NaN by ``limit``.

    With border padding every coordinate beyond ±1 samples the edge anyway, so this changes no
    value; it protects ``grid_sample``, whose CPU backward crashes on non-finite coordinates
    (depth → ∞ when a disparity underflows to 0).
    """
    return torch.nan_to_num(grid, nan=limit, posinf=limit, neginf=-limit).clamp(-limit, limit)


def warp(source: Tensor, depth: Tensor, transform: Tensor, intrinsics: Tensor) -> Tensor:
    """Synthesise the target view from a source image (inverse warping).

    Each target pixel is back-projected with its depth, moved by ``T_source_target`` and projected
    into the source image, which is sampled bilinearly there (border padding: samples outside take
    the nearest edge value).

    Args:
        source: ``(B, C, H, W)`` source image.
        depth: ``(B, 1, H, W)`` target depth in metres.
        transform: ``(B, 4, 4)`` ``T_source_target``.
        intrinsics: ``(B, 3, 3)`` shared by both views, for this resolution.

    Returns:
        ``(B, C, H, W)`` the source resampled into the target view.
    """
    _check("source", source, "(B, C, H, W)", source.ndim == 4 and source.shape[0] == depth.shape[0])
    _check("depth", depth, "(B, 1, H, W)", depth.shape[2:] == source.shape[2:])
    h, w = depth.shape[2:]
    uv = project(backproject(depth, intrinsics), intrinsics, transform)
    scale = torch.tensor(
        [2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device
    )
    grid = safe_grid(uv * scale - 1.0)
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=True)
