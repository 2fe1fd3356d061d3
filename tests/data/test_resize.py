"""Resizing to network resolution adjusts the intrinsics so that projections stay consistent."""

from __future__ import annotations

import numpy as np
import pytest

from covio.data import DataError, Frame, Imu, crop_frame, resize_frame, scale_intrinsics

K = np.array([[718.0, 0.0, 607.0], [0.0, 718.0, 185.0], [0.0, 0.0, 1.0]])


def test_projection_maps_like_pixel_centres() -> None:
    points = np.array([[1.0, -0.5, 10.0], [-3.0, 1.2, 25.0], [0.0, 0.0, 5.0]])
    from_hw, to_hw = (370, 1226), (192, 640)
    K2 = scale_intrinsics(K, from_hw, to_hw)
    p1 = (K @ points.T).T
    p2 = (K2 @ points.T).T
    uv1, uv2 = p1[:, :2] / p1[:, 2:], p2[:, :2] / p2[:, 2:]
    scale = np.array([to_hw[1] / from_hw[1], to_hw[0] / from_hw[0]])
    np.testing.assert_allclose(uv2, (uv1 + 0.5) * scale - 0.5, atol=1e-9)


def test_reference_convention_scales_the_principal_point() -> None:
    K2 = scale_intrinsics(K, (370, 1226), (185, 613), pixel_centers=False)
    np.testing.assert_allclose(K2[:2, 2], K[:2, 2] / 2)
    np.testing.assert_allclose(np.diag(K2)[:2], np.diag(K)[:2] / 2)


def test_resize_frame_image_depth_and_intrinsics() -> None:
    image = np.zeros((40, 80, 3), np.uint8)
    image[:, 40:] = 200
    depth = np.ones((40, 80), np.float32)
    depth[:, 40:] = 9.0
    Kf = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 19.5], [0.0, 0.0, 1.0]])
    f = Frame(image, 0.0, Kf, Imu.constant_speed(0.0, 1.0), depth=depth)
    g = resize_frame(f, 20, 40)
    assert g.image.shape == (20, 40, 3) and g.depth.shape == (20, 40)
    # Nearest-neighbour depth never invents values between 1 and 9 m.
    assert set(np.unique(g.depth)) == {1.0, 9.0}
    np.testing.assert_allclose(g.intrinsics[:2, 2], [19.5, 9.5])
    assert g.intrinsics[0, 0] == pytest.approx(30.0)
    assert resize_frame(f, 40, 80) is f


def test_crop_frame_moves_principal_point() -> None:
    Kf = np.array([[60.0, 0.0, 39.5], [0.0, 60.0, 19.5], [0.0, 0.0, 1.0]])
    f = Frame(np.zeros((40, 80, 3), np.uint8), 0.0, Kf, Imu.constant_speed(0.0, 1.0))
    g = crop_frame(f, top=10, left=4, height=30, width=70)
    assert g.image.shape == (30, 70, 3)
    np.testing.assert_allclose(g.intrinsics[:2, 2], [35.5, 9.5])
    with pytest.raises(DataError, match="does not fit"):
        crop_frame(f, top=20, left=0, height=30, width=80)
