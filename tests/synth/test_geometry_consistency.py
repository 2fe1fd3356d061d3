"""The renderer is geometrically consistent: warping frame t+1 into frame t with the ground-truth
depth, relative pose and intrinsics reproduces frame t far better than the unwarped frame."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import map_coordinates, maximum_filter, minimum_filter

from covio.synth import SyntheticSequence, list_domains, load_domain


def noise_free(domain: str):
    cfg = load_domain(domain)
    return cfg.model_copy(update={"noise": cfg.noise.model_copy(update={"image_std": 0.0})})


def warp_errors(target, source) -> tuple[float, float]:
    """Mean absolute photometric error (8-bit levels) of the warped and the unwarped source
    over pixels with depth, inside the source view and away from depth discontinuities."""
    H, W = target.depth.shape
    K = target.intrinsics
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    depth = target.depth.astype(np.float64)
    points = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)]) * depth.ravel()
    T_source_target = np.linalg.inv(source.pose) @ target.pose
    moved = T_source_target[:3, :3] @ points + T_source_target[:3, 3:4]
    proj = K @ moved
    us, vs = proj[0] / proj[2], proj[1] / proj[2]
    near_edge = (maximum_filter(depth, 3) - minimum_filter(depth, 3)) > 0.03 * np.maximum(
        depth, 1e-6
    )
    valid = (
        (depth.ravel() > 0)
        & ~near_edge.ravel()
        & (proj[2] > 0.1)
        & (us >= 0)
        & (us <= W - 1)
        & (vs >= 0)
        & (vs <= H - 1)
    )
    src = source.image.astype(np.float64)
    warped = np.stack(
        [map_coordinates(src[..., c], [vs, us], order=1, mode="nearest") for c in range(3)], -1
    )
    tgt = target.image.reshape(-1, 3).astype(np.float64)
    err_warped = np.abs(warped - tgt).mean(axis=1)[valid].mean()
    err_identity = np.abs(src.reshape(-1, 3) - tgt).mean(axis=1)[valid].mean()
    return float(err_warped), float(err_identity)


@pytest.mark.parametrize("domain", list_domains())
def test_warping_with_ground_truth_reproduces_the_frame(domain: str) -> None:
    seq = SyntheticSequence(noise_free(domain), frames=30, height=96, width=320, seed=3)
    ratios = []
    for k in (8, 24):
        err_w, err_i = warp_errors(seq[k], seq[k + 1])
        ratios.append(err_w / err_i)
    ratio = float(np.mean(ratios))
    print(f"{domain}: warped/identity photometric error ratio = {ratio:.3f}")
    # Measured (seed 3): 0.06 (sunny_city) to 0.20 (forest_road).
    assert ratio < 0.3, f"{domain}: ratio {ratio:.3f}"


def test_wrong_pose_breaks_the_warp() -> None:
    """The check above can fail: a wrong relative pose gives a much larger error."""
    seq = SyntheticSequence(noise_free("sunny_city"), frames=20, height=96, width=320, seed=3)
    target, source = seq[10], seq[11]
    good, _ = warp_errors(target, source)
    shifted = source.pose.copy()
    shifted[:3, 3] += shifted[:3, :3] @ np.array([0.3, 0.0, 0.5])
    import dataclasses

    bad, _ = warp_errors(target, dataclasses.replace(source, pose=shifted))
    assert bad > 2.5 * good
