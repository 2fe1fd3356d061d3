"""Training at a lower resolution than the networks run at (``OnlineConfig.train_height`` /
``train_width``): the batch and its intrinsics are resized, poses are read at full resolution."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import covio.online.cycles
from covio.batch import TripletBatch
from covio.cli import build_parser
from covio.cli.options import learner_config
from covio.data.resize import scale_intrinsics
from covio.models.bundle import ModelConfig, Networks
from covio.online import Learner, OnlineConfig
from helpers.drives import drive_frames


def test_resized_batch_scales_the_intrinsics_for_pixel_centres_and_keeps_constant_images():
    K = np.array([[200.0, 0.0, 159.5], [0.0, 190.0, 47.5], [0.0, 0.0, 1.0]])
    images = torch.full((2, 3, 3, 96, 320), 0.25)
    images[1] = 0.75
    batch = TripletBatch(
        images=images,
        intrinsics=torch.from_numpy(np.stack([K, K])).float(),
        distances_m=torch.ones(2, 2),
        augmented=images.clone(),
        mask=torch.ones(2, 1, 96, 320, dtype=torch.bool),
        depth_m=torch.ones(2, 1, 96, 320),
    )
    small = batch.resized(64, 192)
    assert small.images.shape == (2, 3, 3, 64, 192) and small.augmented is not None
    np.testing.assert_allclose(small.images[0].numpy(), 0.25, atol=1e-6)
    np.testing.assert_allclose(small.images[1].numpy(), 0.75, atol=1e-6)
    expected = scale_intrinsics(K, (96, 320), (64, 192))
    np.testing.assert_allclose(small.intrinsics[1].numpy(), expected, rtol=1e-6)
    # The principal point of a centred camera stays at the centre: (192 - 1) / 2, (64 - 1) / 2.
    assert small.intrinsics[0, 0, 2].item() == pytest.approx(95.5)
    assert small.intrinsics[0, 1, 2].item() == pytest.approx(31.5)
    assert small.mask is not None and small.mask.shape == (2, 1, 64, 192) and small.mask.all()
    assert small.depth_m is None
    assert batch.resized(96, 320) is batch


@pytest.mark.parametrize(
    ("height", "width", "message"),
    [(64, None, "both or neither"), (48, 96, "multiple of 32"), (64, 32, "at least 64")],
)
def test_train_resolution_is_validated(height, width, message) -> None:
    with pytest.raises(ValueError, match=message):
        OnlineConfig(train_height=height, train_width=width)


def test_the_cli_passes_the_train_resolution() -> None:
    argv = ["adapt", "synth:sunny_city", "--checkpoint", "shipped", "--out", "x"]
    args = build_parser().parse_args([*argv, "--train-height", "64", "--train-width", "96"])
    config = learner_config(args)
    assert (config.train_height, config.train_width) == (64, 96)


@pytest.mark.heavy
def test_a_learner_trains_at_the_lower_resolution_and_reads_poses_at_the_full_one(monkeypatch):
    seen: list[tuple[int, int]] = []
    original = covio.online.cycles.UpdateCycles.optimised

    def spy(self, batch, features, *args, **kwargs):
        seen.append((batch.height, batch.width))
        assert features[-1].shape[-2:] == (2, 3)  # the encoder's 1/32 map of 64 × 96
        return original(self, batch, features, *args, **kwargs)

    monkeypatch.setattr(covio.online.cycles.UpdateCycles, "optimised", spy)
    torch.manual_seed(0)
    nets = Networks(ModelConfig(height=128, width=192, backbone="tiny"))
    config = OnlineConfig(batch_size=2, update_cycles=2, train_height=64, train_width=96)
    learner = Learner(nets, config, device="cpu")
    learner.begin_sequence("drive")
    frames = drive_frames(8, height=128, width=192)
    decoder_before = [p.detach().clone() for p in nets.depth_decoder.parameters()]
    results = [learner.step(frame) for frame in frames]
    adapted = [r for r in results if r.adapted]
    assert adapted and set(seen) == {(64, 96)}
    assert all(np.isfinite(r.losses["loss"]) for r in adapted)
    assert any(
        not torch.equal(a, b)
        for a, b in zip(decoder_before, nets.depth_decoder.parameters(), strict=True)
    )
    # The output pose is PoseNet's on the full-resolution pair, after the update.
    last = learner._history
    expected = learner._predict_pose(last[-2].tensor, last[-1].tensor)
    assert results[-1].adapted
    np.testing.assert_allclose(results[-1].pose, expected, atol=1e-6)
