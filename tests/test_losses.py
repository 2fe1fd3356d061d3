"""Tests of covio.losses against hand-computed and brute-force references."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from covio.batch import TripletBatch
from covio.geometry import matrix_to_pose_vector, pose_vector_to_matrix, warp
from covio.losses import (
    LossConfig,
    LossContext,
    box_mean3,
    identity_losses,
    prepare_loss_context,
    reprojection_loss,
    self_supervised_loss,
    smoothness_loss,
    ssim_dissimilarity,
    velocity_loss,
    warp_sources,
)
from covio.models.bundle import DepthOutputs
from helpers.planar import planar_triplet, random_outputs


def _disparities_from_depth(depth: torch.Tensor, scales: tuple[int, ...], min_depth: float = 0.1):
    disp = min_depth / depth
    h, w = depth.shape[2:]
    return [
        disp if s == 0 else F.interpolate(disp, size=(h // 2**s, w // 2**s), mode="area")
        for s in scales
    ]


# ---------------------------------------------------------------- photometric pieces
@pytest.mark.parametrize("fused", [True, False])
def test_ssim_brute_force(fused: bool) -> None:
    torch.manual_seed(0)
    x, y = torch.rand(1, 2, 5, 6, dtype=torch.float64), torch.rand(1, 2, 5, 6, dtype=torch.float64)
    got = ssim_dissimilarity(x, y, fused=fused)
    px = F.pad(x, (1, 1, 1, 1), mode="reflect")[0]
    py = F.pad(y, (1, 1, 1, 1), mode="reflect")[0]
    for c in range(2):
        for i in range(5):
            for j in range(6):
                a, b = (
                    px[c, i : i + 3, j : j + 3].reshape(-1),
                    py[c, i : i + 3, j : j + 3].reshape(-1),
                )
                ma, mb = a.mean(), b.mean()
                va, vb = (a * a).mean() - ma**2, (b * b).mean() - mb**2
                cov = (a * b).mean() - ma * mb
                c1, c2 = 0.01**2, 0.03**2
                ssim = (2 * ma * mb + c1) * (2 * cov + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2))
                expected = torch.clamp((1 - ssim) / 2, 0, 1)
                torch.testing.assert_close(got[0, c, i, j], expected)
    assert ssim_dissimilarity(x, x).abs().max() < 1e-12


def test_reprojection_loss_combines_ssim_and_l1() -> None:
    x = torch.rand(2, 3, 4, 4, dtype=torch.float64)
    y = torch.rand(2, 3, 4, 4, dtype=torch.float64)
    expected = 0.85 * ssim_dissimilarity(x, y).mean(1, True) + 0.15 * (x - y).abs().mean(1, True)
    torch.testing.assert_close(reprojection_loss(x, y), expected)
    assert reprojection_loss(x, y).shape == (2, 1, 4, 4)


def test_warp_sources_equals_warp_per_source() -> None:
    batch, aa, t = planar_triplet(16, 32)
    depth = batch.depth_m
    transforms = torch.stack(
        [
            pose_vector_to_matrix(aa[:, 0], t[:, 0], invert=True),
            pose_vector_to_matrix(aa[:, 1], t[:, 1]),
        ],
        1,
    )
    ctx = prepare_loss_context(batch, LossConfig(), depth_outputs=DepthOutputs())
    sources = batch.images[:, [0, 2]]
    got = warp_sources(sources, depth, transforms, batch.intrinsics, ctx.rays)
    for s in range(2):
        torch.testing.assert_close(
            got[:, s],
            warp(sources[:, s], depth, transforms[:, s], batch.intrinsics),
            atol=1e-5,
            rtol=0,
        )


def test_ground_truth_photometric_loss_far_below_identity() -> None:
    batch, aa, t = planar_triplet()
    config = LossConfig(automask=False, smoothness_weight=0.0, velocity_weight=0.0)
    disps = _disparities_from_depth(batch.depth_m, (0,))
    one = DepthOutputs(scales=(0,))
    gt = self_supervised_loss(batch, disps, aa, t, config, depth_outputs=one)
    identity = identity_losses(batch, noise_std=0.0).min(1).values.mean()
    assert gt.photometric.item() < 0.25 * identity.item(), (gt.photometric, identity)
    # a wrong pose (no motion) is much worse than the true one
    zero = self_supervised_loss(batch, disps, aa * 0, t * 0, config, depth_outputs=one)
    assert gt.photometric.item() < 0.5 * zero.photometric.item()


def test_automask_takes_the_minimum_with_identity() -> None:
    batch, aa, t = planar_triplet(16, 32)
    disps = _disparities_from_depth(batch.depth_m * 3, (0,))  # wrong depth
    one = DepthOutputs(scales=(0,))
    with_mask = self_supervised_loss(batch, disps, aa * 0, t * 0, depth_outputs=one)
    without = self_supervised_loss(
        batch, disps, aa * 0, t * 0, LossConfig(automask=False), depth_outputs=one
    )
    assert with_mask.photometric.item() <= without.photometric.item() + 1e-4


# ---------------------------------------------------------------- smoothness
def _brute_force_smoothness(disp: torch.Tensor, img: torch.Tensor, mask=None) -> torch.Tensor:
    b, _, h, w = disp.shape
    out = torch.zeros(b, dtype=disp.dtype)
    for i in range(b):
        d = disp[i, 0] / (disp[i, 0].mean() + 1e-7)
        sx, nx, sy, ny = 0.0, 0, 0.0, 0
        for r in range(h):
            for c in range(w):
                if mask is not None and not mask[i, 0, r, c]:
                    continue
                if c + 1 < w:
                    edge = (img[i, :, r, c] - img[i, :, r, c + 1]).abs().mean()
                    sx += (d[r, c] - d[r, c + 1]).abs() * torch.exp(-edge)
                    nx += 1
                if r + 1 < h:
                    edge = (img[i, :, r, c] - img[i, :, r + 1, c]).abs().mean()
                    sy += (d[r, c] - d[r + 1, c]).abs() * torch.exp(-edge)
                    ny += 1
        out[i] = sx / max(nx, 1) + sy / max(ny, 1)
    return out


@pytest.mark.parametrize("with_mask", [False, True])
def test_smoothness_equals_brute_force_per_image_mean(with_mask: bool) -> None:
    torch.manual_seed(3)
    disp = torch.rand(3, 1, 5, 7, dtype=torch.float64) + 0.1
    img = torch.rand(3, 3, 5, 7, dtype=torch.float64)
    mask = torch.rand(3, 1, 5, 7) > 0.3 if with_mask else None
    torch.testing.assert_close(
        smoothness_loss(disp, img, mask), _brute_force_smoothness(disp, img, mask)
    )


def test_reference_smoothness_reproduces_flattened_indexing() -> None:
    torch.manual_seed(4)
    disp = torch.rand(3, 1, 5, 7, dtype=torch.float64) + 0.1
    img = torch.rand(3, 3, 5, 7, dtype=torch.float64)
    ref = smoothness_loss(disp, img, mode="reference")
    # sample i gets element i of the flattened batch gradients: row 0 of sample 0.
    d = disp[0, 0] / (disp[0, 0].mean() + 1e-7)
    for i in range(3):
        gx = (d[0, i] - d[0, i + 1]).abs() * torch.exp(
            -(img[0, :, 0, i] - img[0, :, 0, i + 1]).abs().mean()
        )
        gy = (d[0, i] - d[1, i]).abs() * torch.exp(
            -(img[0, :, 0, i] - img[0, :, 1, i]).abs().mean()
        )
        torch.testing.assert_close(ref[i], gx + gy)
    # and it is not the per-image mean
    assert not torch.allclose(ref, smoothness_loss(disp, img))


def test_smoothness_is_zero_for_constant_disparity() -> None:
    assert smoothness_loss(torch.ones(2, 1, 4, 4), torch.rand(2, 3, 4, 4)).abs().max() < 1e-6


# ---------------------------------------------------------------- velocity and totals
def test_velocity_loss_by_hand() -> None:
    t = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0]]])
    d = torch.tensor([[4.0, 1.5]])
    torch.testing.assert_close(velocity_loss(t, d), torch.tensor([(1.0 + 0.5) / 2]))


def test_relative_velocity_loss_by_hand() -> None:
    """Per metre of the pair's distance, the floor under distances below it."""
    t = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.3]], [[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]]])
    d = torch.tensor([[4.0, 0.1], [0.0, -2.0]])  # a still pair; a reversing one (|d| = 2)
    # |5 − 4| / 4, |0.3 − 0.1| / max(0.1, 0.2); |0.1 − 0| / 0.2, |0 − 2| / 2
    expected = torch.tensor([(0.25 + 1.0) / 2, (0.5 + 1.0) / 2])
    torch.testing.assert_close(velocity_loss(t, d, relative_floor_m=0.2), expected)
    config = dataclasses.replace(LossConfig(), relative_velocity_floor_m=0.2)
    assert LossConfig.from_dict(dataclasses.asdict(config)) == config
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="relative_velocity_floor_m"):
            LossConfig(relative_velocity_floor_m=bad)


def test_relative_velocity_enters_the_total() -> None:
    batch, _, _ = planar_triplet(16, 32)
    config = LossConfig(relative_velocity_floor_m=0.2)
    outputs = DepthOutputs(scales=(0,))
    disps, aa, t = random_outputs(batch, outputs.scales)
    ctx = prepare_loss_context(
        batch, config, torch.Generator().manual_seed(0), depth_outputs=outputs
    )
    relative = self_supervised_loss(batch, disps, aa, t, config, depth_outputs=outputs, context=ctx)
    paper = self_supervised_loss(
        batch, disps, aa, t, LossConfig(), depth_outputs=outputs, context=ctx
    )
    torch.testing.assert_close(relative.velocity, velocity_loss(t, batch.distances_m, 0.2))
    assert not torch.allclose(relative.velocity, paper.velocity)  # the pairs are ~0.6 m, not 1
    torch.testing.assert_close(
        relative.per_sample - paper.per_sample, 0.05 * (relative.velocity - paper.velocity)
    )


def _double(batch: TripletBatch) -> TripletBatch:
    return dataclasses.replace(
        batch,
        images=batch.images.double(),
        intrinsics=batch.intrinsics.double(),
        distances_m=batch.distances_m.double(),
    )


def test_total_is_the_documented_combination() -> None:
    batch, _, _ = planar_triplet(16, 32)
    batch = TripletBatch.collate([batch, batch])
    config, outputs = LossConfig(), DepthOutputs(scales=(0, 1))
    disps, aa, t = random_outputs(batch, outputs.scales)
    ctx = prepare_loss_context(
        batch, config, torch.Generator().manual_seed(0), depth_outputs=outputs
    )
    terms = self_supervised_loss(batch, disps, aa, t, config, depth_outputs=outputs, context=ctx)
    sm = [smoothness_loss(d, ctx.targets[i]) for i, d in enumerate(disps)]
    expected = (
        terms.per_scale_photometric[0]
        + 1e-3 * sm[0]
        + terms.per_scale_photometric[1]
        + 1e-3 / 2 * sm[1]
    ) / 2
    expected = expected + 0.05 * velocity_loss(t, batch.distances_m)
    torch.testing.assert_close(terms.per_sample, expected)
    torch.testing.assert_close(terms.total, expected.mean())
    weights = torch.tensor([0.8, 0.2])
    weighted = self_supervised_loss(
        batch, disps, aa, t, config, depth_outputs=outputs, context=ctx, sample_weights=weights
    )
    torch.testing.assert_close(weighted.total, (expected * weights).sum())


def _context_by_hand(
    batch: TripletBatch, scales: tuple[int, ...], seed: int, noise_std: float = 1e-5
) -> LossContext:
    """:class:`LossContext` recomputed from its definition, without prepare_loss_context's code:
    identity losses from ssim_dissimilarity (tested against brute force) and L1 with the
    seeded tie noise, rays ``((u − cx)/fx, (v − cy)/fy, 1)`` pixel by pixel, targets as block
    means, masks as every 2^s-th pixel, the SSIM's target statistics by average pooling."""
    b, h, w = batch.batch_size, batch.height, batch.width
    centre = batch.images[:, 1]
    identity = torch.stack(
        [
            0.85 * ssim_dissimilarity(batch.images[:, k], centre).mean(1)
            + 0.15 * (batch.images[:, k] - centre).abs().mean(1)
            for k in (0, 2)
        ],
        1,
    )
    noise = torch.randn((b, 2, h, w), generator=torch.Generator().manual_seed(seed))
    identity = identity + noise_std * noise
    rays = torch.empty(b, 3, h * w)
    for i in range(b):
        fx, fy = float(batch.intrinsics[i, 0, 0]), float(batch.intrinsics[i, 1, 1])
        cx, cy = float(batch.intrinsics[i, 0, 2]), float(batch.intrinsics[i, 1, 2])
        assert float(batch.intrinsics[i, 0, 1]) == 0.0  # no skew in these tests
        for v in range(h):
            for u in range(w):
                rays[i, :, v * w + u] = torch.tensor([(u - cx) / fx, (v - cy) / fy, 1.0])
    targets = [centre.reshape(b, 3, h // 2**s, 2**s, w // 2**s, 2**s).mean((3, 5)) for s in scales]
    masks = None
    if batch.mask is not None:
        masks = [batch.mask[..., :: 2**s, :: 2**s] for s in scales]
    padded = F.pad(centre, (1, 1, 1, 1), mode="reflect")
    padded_sq = F.pad(centre * centre, (1, 1, 1, 1), mode="reflect")
    return LossContext(
        identity, rays, targets, masks, F.avg_pool2d(padded, 3, 1), F.avg_pool2d(padded_sq, 3, 1)
    )


@pytest.mark.parametrize("masked", [False, True])
def test_precomputed_context_equals_fresh_computation(masked: bool) -> None:
    """The prepared context against its definition recomputed by hand, and the loss from it
    against the loss from the hand-made context and against the loss preparing its own."""
    batch, _, _ = planar_triplet(16, 32)
    batch = TripletBatch.collate([batch, batch])
    if masked:
        mask = torch.rand(2, 1, 16, 32, generator=torch.Generator().manual_seed(1)) > 0.3
        batch = dataclasses.replace(batch, mask=mask)
    config, outputs = LossConfig(), DepthOutputs(scales=(0, 1, 2))
    disps, aa, t = random_outputs(batch, outputs.scales)
    ctx = prepare_loss_context(
        batch, config, torch.Generator().manual_seed(5), depth_outputs=outputs
    )
    by_hand = _context_by_hand(batch, outputs.scales, seed=5)
    tol = {"rtol": 1e-5, "atol": 1e-6}
    assert ctx.identity is not None and by_hand.identity is not None
    torch.testing.assert_close(ctx.identity, by_hand.identity, **tol)
    torch.testing.assert_close(ctx.rays, by_hand.rays, **tol)
    assert len(ctx.targets) == 3
    for got, want in zip(ctx.targets, by_hand.targets, strict=True):
        torch.testing.assert_close(got, want, **tol)
    if masked:
        assert ctx.masks is not None and by_hand.masks is not None
        for got_mask, want_mask in zip(ctx.masks, by_hand.masks, strict=True):
            assert torch.equal(got_mask, want_mask)
    else:
        assert ctx.masks is None
    assert ctx.target_mean is not None and ctx.target_mean_sq is not None
    torch.testing.assert_close(ctx.target_mean, by_hand.target_mean, **tol)
    torch.testing.assert_close(ctx.target_mean_sq, by_hand.target_mean_sq, **tol)

    a = self_supervised_loss(batch, disps, aa, t, config, depth_outputs=outputs, context=ctx)
    hand = self_supervised_loss(batch, disps, aa, t, config, depth_outputs=outputs, context=by_hand)
    torch.testing.assert_close(a.per_sample, hand.per_sample, **tol)
    fresh = self_supervised_loss(
        batch,
        disps,
        aa,
        t,
        config,
        depth_outputs=outputs,
        generator=torch.Generator().manual_seed(5),
    )
    assert torch.equal(a.total, fresh.total)  # the same computation: identical


def test_full_mask_equals_no_mask_and_mask_restricts() -> None:
    batch, _, _ = planar_triplet(16, 32)
    config, outputs = LossConfig(), DepthOutputs(scales=(0, 1))
    disps, aa, t = random_outputs(batch, outputs.scales)
    g = torch.Generator
    plain = self_supervised_loss(
        batch, disps, aa, t, config, depth_outputs=outputs, generator=g().manual_seed(1)
    )
    full = dataclasses.replace(batch, mask=torch.ones(1, 1, 16, 32, dtype=torch.bool))
    masked_all = self_supervised_loss(
        full, disps, aa, t, config, depth_outputs=outputs, generator=g().manual_seed(1)
    )
    torch.testing.assert_close(plain.total, masked_all.total)
    half = torch.zeros(1, 1, 16, 32, dtype=torch.bool)
    half[..., :16] = True
    # pixels outside the mask do not matter: perturb the disparity there
    changed = [d.clone() for d in disps]
    changed[0][..., 20:] = 0.9
    a = self_supervised_loss(
        dataclasses.replace(batch, mask=half),
        disps[:1],
        aa,
        t,
        config,
        depth_outputs=DepthOutputs(scales=(0,)),
        generator=g().manual_seed(1),
    )
    b = self_supervised_loss(
        dataclasses.replace(batch, mask=half),
        changed[:1],
        aa,
        t,
        dataclasses.replace(config, smoothness_weight=0.0),
        depth_outputs=DepthOutputs(scales=(0,)),
        generator=g().manual_seed(1),
    )
    torch.testing.assert_close(a.photometric, b.photometric)


def test_box_mean3_equals_pooling_of_the_reflected_image() -> None:
    x = torch.rand(2, 3, 7, 9, dtype=torch.float64)
    expected = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, 1)
    torch.testing.assert_close(box_mean3(x), expected, rtol=0, atol=1e-15)
    assert box_mean3(torch.full((1, 1, 4, 5), 0.3)).sub(0.3).abs().max() < 1e-7


@pytest.mark.parametrize(
    ("dtype", "native"),
    [(torch.float64, False), (torch.float32, False), (torch.float32, True)],
)
@pytest.mark.parametrize("masked", [False, True])
def test_fused_loss_equals_reference_formulation(
    dtype: torch.dtype, native: bool, masked: bool
) -> None:
    """All scales in one batched warp with the target's SSIM statistics precomputed (with the
    torch kernels, and in float32 also with the native C kernel) against the reference
    formulation (scale by scale, pooling box means): the same terms and gradients, to float64
    rounding and to float32 rounding."""
    batch, _, _ = planar_triplet(16, 32)
    batch = _double(TripletBatch.collate([batch, batch]))
    if dtype == torch.float32:
        batch = dataclasses.replace(
            batch,
            images=batch.images.float(),
            intrinsics=batch.intrinsics.float(),
            distances_m=batch.distances_m.float(),
        )
    if masked:
        mask = torch.rand(2, 1, 16, 32, generator=torch.Generator().manual_seed(3)) > 0.3
        batch = dataclasses.replace(batch, mask=mask)
    config, outputs = LossConfig(), DepthOutputs(scales=(0, 1, 2))
    disps, aa, t = random_outputs(batch, outputs.scales, dtype, seed=4)
    terms, grads = [], []
    for fused in (True, False):
        inputs = [x.clone().requires_grad_() for x in (*disps, aa, t)]
        out = self_supervised_loss(
            batch,
            inputs[:3],
            inputs[3],
            inputs[4],
            config,
            depth_outputs=outputs,
            generator=torch.Generator().manual_seed(9),
            fused=fused,
            native=native,
        )
        out.total.backward()
        terms.append(out)
        grads.append([x.grad for x in inputs])
    tol = {"rtol": 1e-10, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 1e-5, "atol": 1e-7}
    for name in ("per_sample", "photometric", "smoothness", "velocity"):
        torch.testing.assert_close(getattr(terms[0], name), getattr(terms[1], name), **tol)
    for ga, gb in zip(grads[0], grads[1], strict=True):
        scale = float(gb.abs().max())
        assert scale > 0
        torch.testing.assert_close(
            ga, gb, rtol=0, atol=scale * (1e-9 if dtype == torch.float64 else 1e-4)
        )


@pytest.mark.parametrize("fused", [True, False])
def test_loss_gradcheck(fused: bool) -> None:
    batch, _, _ = planar_triplet(8, 16)
    batch = _double(batch)
    config, outputs = LossConfig(automask=False), DepthOutputs(scales=(0, 1))
    disps, aa, t = random_outputs(batch, outputs.scales, torch.float64, seed=2)
    ctx = prepare_loss_context(batch, config, depth_outputs=outputs, fused=fused)

    def f(d0, d1, aa_, t_):
        return self_supervised_loss(
            batch, [d0, d1], aa_, t_, config, depth_outputs=outputs, context=ctx, fused=fused
        ).total

    inputs = tuple(x.clone().requires_grad_() for x in (*disps, aa, t))
    # Fast mode: the gradient along random directions of all 172 inputs against finite
    # differences (a wrong entry shows in every direction but a measure-zero set of them);
    # the full Jacobian, one input at a time, took 20 s.
    assert torch.autograd.gradcheck(f, inputs, atol=1e-5, fast_mode=True)


def test_shape_errors() -> None:
    batch, aa, t = planar_triplet(16, 32)
    one = DepthOutputs(scales=(0,))
    with pytest.raises(ValueError, match="disparities"):
        self_supervised_loss(batch, [torch.rand(1, 1, 8, 8)], aa, t, depth_outputs=one)
    with pytest.raises(ValueError, match="disparities"):  # two scales for a one-scale decoder
        self_supervised_loss(
            batch, [torch.rand(1, 1, 16, 32), torch.rand(1, 1, 8, 16)], aa, t, depth_outputs=one
        )
    with pytest.raises(ValueError, match="translation"):
        self_supervised_loss(batch, [torch.rand(1, 1, 16, 32)], aa, t[:, :1], depth_outputs=one)
    two = DepthOutputs(scales=(0, 1))
    ctx = prepare_loss_context(batch, LossConfig(), depth_outputs=two)
    with pytest.raises(ValueError, match="context"):  # prepared for other networks
        self_supervised_loss(
            batch, [torch.rand(1, 1, 16, 32)], aa, t, depth_outputs=one, context=ctx
        )


def _synthetic_ground_truth_triplet(h: int = 64, w: int = 192, start: int = 3):
    synth = pytest.importorskip("covio.synth")
    seq = synth.SyntheticSequence("sunny_city", frames=start + 3, height=h, width=w, seed=0)
    frames = [seq[start + i] for i in range(3)]
    batch = TripletBatch.from_frames(*frames, height=h, width=w)
    T = torch.tensor(np.stack([f.pose for f in frames]), dtype=torch.float64)
    pairs = torch.stack([torch.linalg.inv(T[1]) @ T[0], torch.linalg.inv(T[2]) @ T[1]])
    aa, t = matrix_to_pose_vector(pairs)
    return batch, aa.float()[None], t.float()[None]


def test_synthetic_ground_truth_photometric_loss_far_below_identity() -> None:
    batch, aa, t = _synthetic_ground_truth_triplet()
    assert batch.depth_m is not None
    depth = torch.where(batch.depth_m > 0, batch.depth_m, torch.full_like(batch.depth_m, 1e3))
    config = LossConfig(automask=False, smoothness_weight=0.0, velocity_weight=0.0)
    gt = self_supervised_loss(
        batch,
        _disparities_from_depth(depth, (0,)),
        aa,
        t,
        config,
        depth_outputs=DepthOutputs(scales=(0,)),
    )
    identity = identity_losses(batch, noise_std=0.0).min(1).values.mean()
    assert gt.photometric.item() < 0.4 * identity.item(), (gt.photometric, identity)
    # the IMU distance agrees with the ground-truth translation
    torch.testing.assert_close(t.norm(dim=-1), batch.distances_m, atol=0.02, rtol=0.02)


@pytest.mark.slow
def test_compiled_kernels_equal_the_eager_ones() -> None:
    """The SSIM + L1 kernels through torch.compile: the same loss and gradients."""
    batch, _, _ = planar_triplet(16, 32)
    batch = TripletBatch.collate([batch, batch])
    config, depth = LossConfig(), DepthOutputs(scales=(0, 1, 2))
    disps, aa, t = random_outputs(batch, depth.scales, seed=6)
    outputs = []
    for compiled in (False, True):
        inputs = [x.clone().requires_grad_() for x in (*disps, aa, t)]
        terms = self_supervised_loss(
            batch,
            inputs[:3],
            inputs[3],
            inputs[4],
            config,
            depth_outputs=depth,
            generator=torch.Generator().manual_seed(2),
            compiled=compiled,
            native=False,
        )
        terms.total.backward()
        outputs.append((terms.per_sample.detach(), [x.grad for x in inputs]))
    torch.testing.assert_close(outputs[0][0], outputs[1][0], rtol=1e-5, atol=1e-7)
    for a, b in zip(outputs[0][1], outputs[1][1], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4 * float(b.abs().max()))


def test_hand_written_ssim_backward_gradcheck() -> None:
    """The custom autograd function behind the compiled loss, eager, against finite
    differences (float64), and its forward against :func:`reprojection_loss`."""
    from covio.losses import _ReprojectionAgainstTarget

    g = torch.Generator().manual_seed(3)
    warped = torch.rand(2, 1, 2, 3, 6, 7, dtype=torch.float64, generator=g).requires_grad_()
    target = torch.rand(1, 3, 6, 7, dtype=torch.float64, generator=g)
    stats = (target[:, None], box_mean3(target)[:, None], box_mean3(target * target)[:, None])

    def f(w: torch.Tensor) -> torch.Tensor:
        return _ReprojectionAgainstTarget.apply(w, *stats, 0.85, False)

    assert torch.autograd.gradcheck(f, (warped,), fast_mode=True)  # as test_loss_gradcheck
    expected = reprojection_loss(
        warped.reshape(4, 3, 6, 7), target.expand(4, 3, 6, 7), fused=False
    ).reshape(2, 1, 2, 6, 7)
    torch.testing.assert_close(f(warped), expected, rtol=1e-12, atol=1e-12)


def test_loss_config_reads_dicts_written_with_the_architecture() -> None:
    """Run files and learner states written before the scales and the depth range moved to the
    networks have them in the loss settings: read, and ignored (the networks' values win)."""
    old = {
        **dataclasses.asdict(LossConfig(velocity_weight=0.1)),
        "scales": [0, 1],
        "min_depth_m": 0.5,
        "max_depth_m": 80.0,
    }
    assert LossConfig.from_dict(old) == LossConfig(velocity_weight=0.1)
    assert not {"scales", "min_depth_m", "max_depth_m"} & set(dataclasses.asdict(LossConfig()))
    with pytest.raises(TypeError):
        LossConfig.from_dict({"smoothness": 1.0})
