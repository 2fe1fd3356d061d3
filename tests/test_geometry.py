"""Tests of covio.geometry: rotations, transforms, back-projection, projection, warping."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from covio.geometry import (
    axis_angle_to_matrix,
    backproject,
    matrix_to_pose_vector,
    pixel_grid,
    pose_vector_to_matrix,
    project,
    warp,
)


def _intrinsics(b: int, h: int, w: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    K = torch.tensor([[0.9 * w, 0, (w - 1) / 2], [0, 0.9 * w, (h - 1) / 2], [0, 0, 1]], dtype=dtype)
    return K.expand(b, 3, 3).clone()


def test_axis_angle_matches_scipy_and_is_a_rotation() -> None:
    rng = np.random.default_rng(0)
    vectors = np.concatenate([rng.normal(size=(20, 3)), 1e-6 * rng.normal(size=(3, 3))])
    R = axis_angle_to_matrix(torch.from_numpy(vectors)).numpy()
    np.testing.assert_allclose(R, Rotation.from_rotvec(vectors).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )


def test_axis_angle_gradient_is_finite_at_zero() -> None:
    w = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    axis_angle_to_matrix(w).sum().backward()
    assert w.grad is not None and torch.isfinite(w.grad).all()
    assert torch.autograd.gradcheck(
        axis_angle_to_matrix, (torch.randn(4, 3, dtype=torch.float64, requires_grad=True),)
    )


def test_pose_vector_inverse_and_round_trip() -> None:
    torch.manual_seed(0)
    aa = 0.5 * torch.randn(6, 3, dtype=torch.float64)
    t = torch.randn(6, 3, dtype=torch.float64)
    T = pose_vector_to_matrix(aa, t)
    T_inv = pose_vector_to_matrix(aa, t, invert=True)
    torch.testing.assert_close(T_inv, torch.linalg.inv(T))
    torch.testing.assert_close(T @ T_inv, torch.eye(4, dtype=torch.float64).expand(6, 4, 4))
    aa2, t2 = matrix_to_pose_vector(T)
    torch.testing.assert_close(aa2, aa)
    torch.testing.assert_close(t2, t)
    assert T[:, 3].tolist() == [[0.0, 0.0, 0.0, 1.0]] * 6


def test_project_inverts_backproject() -> None:
    b, h, w = 2, 5, 7
    depth = 1 + torch.rand(b, 1, h, w, dtype=torch.float64) * 10
    K = _intrinsics(b, h, w)
    uv = project(backproject(depth, K), K)
    grid = pixel_grid(h, w, dtype=torch.float64)[:2].T.reshape(h, w, 2)
    torch.testing.assert_close(uv, grid.expand(b, h, w, 2), atol=1e-6, rtol=0)  # eps in z
    points = backproject(depth, K)
    torch.testing.assert_close(points[:, 2:], depth)


def test_backproject_matches_kornia() -> None:
    from kornia.geometry.depth import depth_to_3d

    depth = 1 + torch.rand(2, 1, 6, 9, dtype=torch.float64)
    K = _intrinsics(2, 6, 9)
    torch.testing.assert_close(backproject(depth, K), depth_to_3d(depth, K))


def test_warp_with_identity_returns_the_source() -> None:
    source = torch.rand(2, 3, 6, 10, dtype=torch.float64)
    depth = 1 + torch.rand(2, 1, 6, 10, dtype=torch.float64)
    eye = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    out = warp(source, depth, eye, _intrinsics(2, 6, 10))
    torch.testing.assert_close(out, source, atol=1e-5, rtol=0)  # eps added to z


def test_warp_translation_shifts_by_disparity() -> None:
    # A fronto-parallel plane at 4 m, camera moved 0.1·4/fx·... : one pixel per step exactly.
    h, w = 4, 12
    K = _intrinsics(1, h, w)
    fx = K[0, 0, 0].item()
    depth = torch.full((1, 1, h, w), 4.0, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = 2 * 4.0 / fx  # points move +2 px in the source
    source = torch.arange(w, dtype=torch.float64).expand(1, 1, h, w).clone()
    out = warp(source, depth, T, K)
    torch.testing.assert_close(out[..., :-2], source[..., 2:], atol=1e-5, rtol=0)
    torch.testing.assert_close(
        out[..., -2:], source[..., -1:].expand(1, 1, h, 2), atol=1e-5, rtol=0
    )


def test_warp_gradcheck() -> None:
    torch.manual_seed(1)
    h, w = 4, 5
    source = torch.rand(1, 2, h, w, dtype=torch.float64)
    K = _intrinsics(1, h, w)

    def f(depth: torch.Tensor, aa: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return warp(source, depth, pose_vector_to_matrix(aa, t), K)

    depth = (2 + torch.rand(1, 1, h, w, dtype=torch.float64)).requires_grad_()
    aa = (0.01 * torch.randn(1, 3, dtype=torch.float64)).requires_grad_()
    t = (0.05 * torch.randn(1, 3, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(f, (depth, aa, t))


def test_shape_errors_name_the_argument() -> None:
    with pytest.raises(ValueError, match="depth"):
        backproject(torch.ones(1, 2, 3, 3), torch.eye(3)[None])
    with pytest.raises(ValueError, match="axis_angle"):
        pose_vector_to_matrix(torch.ones(2, 4), torch.ones(2, 3))


def test_rotation_of_known_angle() -> None:
    R = axis_angle_to_matrix(torch.tensor([[0.0, math.pi / 2, 0.0]], dtype=torch.float64))[0]
    expected = torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=torch.float64)
    torch.testing.assert_close(R, expected, atol=1e-12, rtol=0)
