"""Augmentations of triplet batches: horizontal flip and colour jitter."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from covio.batch import TripletBatch, flip_horizontally, jitter_colours

B, H, W = 2, 6, 10


def _batch(seed: int = 0) -> TripletBatch:
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(B, 3, 3, H, W, generator=g)
    K = torch.tensor([[20.0, 0.0, 3.25], [0.0, 18.0, 2.5], [0.0, 0.0, 1.0]])
    return TripletBatch(
        images=images,
        intrinsics=torch.stack([K, K * torch.tensor([[1.5], [1.5], [1.0]])]),
        distances_m=torch.tensor([[0.4, 0.5], [0.6, 0.7]]),
        augmented=torch.rand(B, 3, 3, H, W, generator=g),
        mask=torch.rand(B, 1, H, W, generator=g) > 0.5,
        depth_m=torch.rand(B, 1, H, W, generator=g) * 50,
        poses=torch.eye(4).expand(B, 3, 4, 4).clone(),
    )


# ---------------------------------------------------------------- flip_horizontally
def test_flip_mirrors_every_image_column_by_column() -> None:
    batch = _batch()
    flipped = flip_horizontally(batch)
    for j in range(W):
        mirror = W - 1 - j
        assert torch.equal(flipped.images[..., j], batch.images[..., mirror])
        assert flipped.augmented is not None and batch.augmented is not None
        assert torch.equal(flipped.augmented[..., j], batch.augmented[..., mirror])
        assert flipped.mask is not None and batch.mask is not None
        assert torch.equal(flipped.mask[..., j], batch.mask[..., mirror])
        assert flipped.depth_m is not None and batch.depth_m is not None
        assert torch.equal(flipped.depth_m[..., j], batch.depth_m[..., mirror])
    assert flipped.images.shape == batch.images.shape
    assert flipped.mask is not None and flipped.mask.dtype == torch.bool


def test_flip_adjusts_the_principal_point_only_and_drops_poses() -> None:
    batch = _batch()
    before = batch.intrinsics.clone()
    flipped = flip_horizontally(batch)
    expected = before.clone()
    expected[:, 0, 2] = (W - 1) - before[:, 0, 2]  # 3.25 → 5.75 on a 10-pixel-wide image
    assert torch.equal(flipped.intrinsics, expected)
    assert flipped.intrinsics[0, 0, 2].item() == 5.75
    assert torch.equal(batch.intrinsics, before)  # the input is not modified
    assert torch.equal(flipped.distances_m, batch.distances_m)  # distances do not change
    assert flipped.poses is None  # a mirrored world has no rigid ground truth here


def test_flip_is_the_mirror_camera() -> None:
    """The ray of the mirrored pixel is the original ray with x negated, and flipping twice
    gives the batch back (without poses)."""
    batch = _batch()
    flipped = flip_horizontally(batch)
    for i in range(B):
        K, K_flipped = batch.intrinsics[i].double(), flipped.intrinsics[i].double()
        for u, v in ((0, 0), (3, 2), (9, 5)):
            ray = torch.linalg.solve(K, torch.tensor([u, v, 1.0], dtype=torch.float64))
            mirrored = torch.linalg.solve(
                K_flipped, torch.tensor([W - 1 - u, v, 1.0], dtype=torch.float64)
            )
            torch.testing.assert_close(mirrored, ray * torch.tensor([-1.0, 1.0, 1.0]).double())
    twice = flip_horizontally(flipped)
    for f in dataclasses.fields(TripletBatch):
        got, want = getattr(twice, f.name), getattr(batch, f.name)
        if f.name == "poses" or want is None:
            assert got is None, f.name
        else:
            assert torch.equal(got, want), f.name


def test_flip_keeps_absent_fields_absent() -> None:
    batch = _batch()
    bare = TripletBatch(batch.images, batch.intrinsics, batch.distances_m)
    flipped = flip_horizontally(bare)
    assert flipped.augmented is None and flipped.mask is None and flipped.depth_m is None
    with pytest.raises(AttributeError):
        flip_horizontally(batch.images)  # type: ignore[arg-type]


# ---------------------------------------------------------------- jitter_colours
def test_jitter_shape_range_and_the_input_unchanged() -> None:
    images = _batch().images
    before = images.clone()
    out = jitter_colours(images, torch.Generator().manual_seed(0))
    assert out.shape == images.shape and out.dtype == images.dtype
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    assert torch.equal(images, before)
    assert not torch.equal(out, images)


def test_jitter_is_determined_by_the_generator() -> None:
    images = _batch().images
    a = jitter_colours(images, torch.Generator().manual_seed(3))
    b = jitter_colours(images, torch.Generator().manual_seed(3))
    c = jitter_colours(images, torch.Generator().manual_seed(4))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    # The global random state plays no part.
    torch.manual_seed(123)
    d = jitter_colours(images, torch.Generator().manual_seed(3))
    assert torch.equal(a, d)


def test_jitter_brightness_by_hand() -> None:
    """Brightness alone: each sample scaled by ``1 − 0.2 + 0.4 u₀`` with ``u₀`` the first of
    the sample's five uniform draws, clamped to [0, 1]; one factor for all frames of a sample."""
    images = _batch().images
    out = jitter_colours(
        images, torch.Generator().manual_seed(7), contrast=0.0, saturation=0.0, hue=0.0
    )
    g = torch.Generator().manual_seed(7)
    for i in range(B):
        u = torch.rand(5, generator=g)
        torch.randperm(4, generator=g)  # the order of the four operations
        factor = 0.8 + 0.4 * u[0].item()
        expected = (images[i] * factor).clamp(0, 1)
        torch.testing.assert_close(out[i], expected, atol=2e-6, rtol=0)


def test_jitter_one_draw_per_sample_shared_by_its_frames() -> None:
    frame = torch.rand(1, 1, 3, H, W, generator=torch.Generator().manual_seed(1))
    images = frame.expand(2, 3, 3, H, W).clone()  # two samples, three identical frames each
    out = jitter_colours(images, torch.Generator().manual_seed(0))
    for i in range(2):
        assert torch.equal(out[i, 0], out[i, 1]) and torch.equal(out[i, 1], out[i, 2])
    assert not torch.equal(out[0], out[1])  # each sample its own draw


def test_jitter_probability_and_the_random_stream() -> None:
    images = _batch().images
    g0, g1 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    untouched = jitter_colours(images, g0, probability=0.0)
    assert torch.equal(untouched, images) and untouched.data_ptr() != images.data_ptr()
    jitter_colours(images, g1, probability=1.0)
    # The same draws are consumed whether a sample is jittered or not.
    assert torch.equal(g0.get_state(), g1.get_state())
    # Grey pixels stay grey under saturation and hue (no brightness or contrast change).
    grey = torch.full((1, 3, 3, H, W), 0.4)
    out = jitter_colours(grey, torch.Generator().manual_seed(2), brightness=0.0, contrast=0.0)
    torch.testing.assert_close(out, grey, atol=1e-5, rtol=0)


@pytest.mark.parametrize("shape", [(2, 3, 8, 8), (2, 3, 4, 8, 8), (3, 8, 8)])
def test_jitter_rejects_bad_shapes(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"images: expected \(B, F, 3, H, W\)"):
        jitter_colours(torch.rand(*shape), torch.Generator())
