"""Tests of DepthNet / PoseNet architecture, weights loading and gradient flow."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torchvision

from covio.batch import TripletBatch
from covio.losses import LossConfig, self_supervised_loss
from covio.models import ModelConfig, Networks, ResnetEncoder, disp_to_depth

FORMATS = Path(__file__).resolve().parents[2] / ".." / "shared" / "formats"


def _tiny_config(**kw) -> ModelConfig:
    return ModelConfig(height=64, width=64, **kw)


def test_feature_and_output_shapes() -> None:
    nets = Networks(_tiny_config())
    x = torch.rand(2, 3, 64, 64)
    features = nets.depth_encoder(x)
    assert [tuple(f.shape) for f in features] == [
        (2, 64, 32, 32),
        (2, 64, 16, 16),
        (2, 128, 8, 8),
        (2, 256, 4, 4),
        (2, 512, 2, 2),
    ]
    disps = nets.disparities(x)
    assert [tuple(d.shape) for d in disps] == [(2, 1, 64 // 2**s, 64 // 2**s) for s in range(4)]
    assert all(((d > 0) & (d < 1)).all() for d in disps)
    aa, t = nets.pose(x, x)
    assert aa.shape == t.shape == (2, 3)


@pytest.mark.needs_shared
@pytest.mark.parametrize("fmt", ["clslam", "monodepth2"])
def test_state_dicts_have_the_published_key_count_and_shapes(fmt: str) -> None:
    path = FORMATS / f"{fmt}_checkpoint_keys.json"
    if not path.exists():
        pytest.skip(f"{path} not available")
    published = json.loads(path.read_text())
    nets = Networks(_tiny_config())
    for part, file_keys in zip(Networks.PARTS, published.values(), strict=True):
        ours = getattr(nets, part).state_dict()
        assert sorted(list(v.shape) for v in ours.values()) == sorted(file_keys.values())
        if fmt == "clslam":
            assert {k: list(v.shape) for k, v in ours.items()} == file_keys


@pytest.mark.parametrize("backbone", ["resnet34", "resnet50"])
def test_other_backbones(backbone: str) -> None:
    nets = Networks(_tiny_config(backbone=backbone))
    disps = nets.disparities(torch.rand(1, 3, 64, 64))
    assert disps[0].shape == (1, 1, 64, 64)
    assert nets.pose(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64))[0].shape == (1, 3)


def test_imagenet_weights_from_local_file(tmp_path: Path) -> None:
    reference = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(reference.state_dict(), path)
    depth = ResnetEncoder("resnet18", 1, path)
    pose = ResnetEncoder("resnet18", 2, path)
    w = reference.conv1.weight
    assert torch.equal(depth.resnet.conv1.weight, w)
    torch.testing.assert_close(pose.resnet.conv1.weight, torch.cat([w, w], 1) / 2)
    # identical frames through the pose encoder give the single-image response at conv1
    x = torch.rand(1, 3, 32, 32)
    torch.testing.assert_close(pose.resnet.conv1(torch.cat([x, x], 1)), depth.resnet.conv1(x))
    torch.save({"nonsense": torch.zeros(1)}, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="missing"):
        ResnetEncoder("resnet18", 1, tmp_path / "bad.pth")


def test_disp_to_depth_range() -> None:
    disp = torch.tensor([1e-3, 0.5, 1.0])
    torch.testing.assert_close(disp_to_depth(disp), 0.1 / disp)
    bounded = disp_to_depth(torch.tensor([0.0, 1.0]), 0.1, 100.0)
    torch.testing.assert_close(bounded, torch.tensor([100.0, 0.1]))


def test_gradient_reaches_only_the_modules_it_should() -> None:
    torch.manual_seed(0)
    nets = Networks(_tiny_config())
    images = torch.rand(1, 3, 3, 64, 64)
    batch = TripletBatch(
        images=images,
        intrinsics=torch.tensor([[[50.0, 0, 31.5], [0, 50, 15.5], [0, 0, 1]]]),
        distances_m=torch.tensor([[0.5, 0.6]]),
    )

    def grads(config: LossConfig) -> dict[str, bool]:
        nets.zero_grad(set_to_none=True)
        disps = nets.disparities(images[:, 1])
        aa0, t0 = nets.pose(images[:, 0], images[:, 1])
        aa1, t1 = nets.pose(images[:, 1], images[:, 2])
        terms = self_supervised_loss(
            batch,
            disps,
            torch.stack([aa0, aa1], 1),
            torch.stack([t0, t1], 1),
            config,
            depth_outputs=nets.config.depth_outputs,
        )
        terms.total.backward()
        out = {}
        for part in Networks.PARTS:
            params = [p for n, p in getattr(nets, part).named_parameters() if "fc." not in n]
            out[part] = any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
        assert all(p.grad is None for n, p in nets.named_parameters() if ".fc." in n)
        return out

    full = grads(LossConfig())
    assert all(full.values())
    # velocity alone: only PoseNet; smoothness alone: only DepthNet
    only_velocity = grads(
        LossConfig(
            velocity_weight=1.0,
            smoothness_weight=0.0,
            ssim_weight=0.0,
            automask=False,
        )
    )
    assert only_velocity["pose_encoder"] and only_velocity["pose_decoder"]
    nets.zero_grad(set_to_none=True)
    disps = nets.disparities(images[:, 1])
    from covio.losses import smoothness_loss

    smoothness_loss(disps[0], images[:, 1]).sum().backward()
    assert all(p.grad is None for p in nets.pose_encoder.parameters())
    assert all(p.grad is None for p in nets.pose_decoder.parameters())
    assert any(p.grad is not None for p in nets.depth_decoder.parameters())


def test_model_config_round_trip_and_validation() -> None:
    config = ModelConfig(backbone="resnet34", height=96, width=320, max_depth_m=80.0)
    assert ModelConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="multiples of 32"):
        ModelConfig(height=100)
    with pytest.raises(ValueError, match="backbone"):
        ModelConfig(backbone="vgg")


def test_depth_to_disp_inverts_disp_to_depth() -> None:
    from covio.models.depth import depth_to_disp, disp_to_depth

    for max_depth in (None, 80.0):
        for depth in (0.5, 10.0, 79.0):
            disp = depth_to_disp(depth, 0.1, max_depth)
            assert 0 < disp < 1
            back = disp_to_depth(torch.tensor(disp, dtype=torch.float64), 0.1, max_depth)
            assert back.item() == pytest.approx(depth, rel=1e-12)
    with pytest.raises(ValueError, match="outside the depth range"):
        depth_to_disp(0.05, 0.1, None)
    with pytest.raises(ValueError, match="outside the depth range"):
        depth_to_disp(80.0, 0.1, 80.0)


def test_the_tiny_backbone_is_a_narrow_resnet_with_the_same_pyramid(tmp_path: Path) -> None:
    from covio.models import encoder_channels, load_checkpoint, save_checkpoint

    torch.manual_seed(0)
    nets = Networks(_tiny_config(backbone="tiny"))
    x = torch.rand(2, 3, 64, 64)
    features = nets.depth_encoder(x)
    assert encoder_channels("tiny") == (16, 16, 32, 64, 128)
    assert [tuple(f.shape) for f in features] == [
        (2, 16, 32, 32),
        (2, 16, 16, 16),
        (2, 32, 8, 8),
        (2, 64, 4, 4),
        (2, 128, 2, 2),
    ]
    pose_features = nets.pose_encoder(torch.cat([x, x], 1))
    assert pose_features[0].shape == (2, 16, 32, 32)
    # one basic block per stage: 8 convolutions of 3x3 and the 7x7 stem, 3 downsamples
    convs = [m for m in nets.depth_encoder.resnet.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 1 + 8 + 3
    encoder_params = sum(p.numel() for p in nets.depth_encoder.parameters() if p.requires_grad)
    assert encoder_params < 0.05 * sum(
        p.numel() for p in ResnetEncoder("resnet18").parameters() if p.requires_grad
    )
    # the whole model through the covio checkpoint format, outputs and all
    loaded = load_checkpoint(save_checkpoint(nets, tmp_path / "ckpt"))
    assert loaded.config.backbone == "tiny"
    with torch.no_grad():
        for a, b in zip(nets.eval().disparities(x), loaded.eval().disparities(x), strict=True):
            torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="no pretrained weights"):
        ResnetEncoder("tiny", 1, tmp_path / "imagenet.pth")
