"""The gyro rotation loss (``--gyro loss``, beyond the paper): the term against hand-computed
values, its targets against a synthetic drive's exact poses, in adaptation, replay, resume
and pretraining, and the errors where a source has no gyro."""

from __future__ import annotations

import copy
import csv
import dataclasses
import math

import numpy as np
import pytest
import torch

import covio.online
from covio.batch import TripletBatch, flip_horizontally
from covio.cli import build_parser
from covio.cli.options import learner_config
from covio.data.frame import DataError, FrameList
from covio.errors import OptionError
from covio.inertial import so3_exp, so3_log
from covio.losses import LossConfig, rotation_loss, self_supervised_loss
from covio.models.bundle import ModelConfig, Networks
from covio.online import Learner, OnlineConfig
from covio.pretrain import PretrainConfig, TripletDataset, pretrain
from covio.replay import ReplayBuffer, ReplayConfig, ReplaySample
from helpers.drives import drive_frames

pytestmark = pytest.mark.usefixtures("one_torch_thread")
H = W = 64
GYRO = OnlineConfig(gyro="loss", loss=LossConfig(rotation_weight=1.0), update_cycles=1)


@pytest.fixture(scope="module")
def networks() -> Networks:
    torch.manual_seed(0)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny"))


def _relative_rotation(pose_earlier: np.ndarray, pose_later: np.ndarray) -> np.ndarray:
    """PoseNet's convention from ground-truth ``T_world_cam``: the rotation of
    ``T_later_earlier`` as axis-angle."""
    return so3_log(pose_later[:3, :3].T @ pose_earlier[:3, :3])


# ---------------------------------------------------------------- the term
def test_rotation_loss_by_hand():
    predicted = torch.tensor([[[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]], [[0.0, 0.0, 0.3], [1, 1, 1]]])
    gyro = torch.tensor(
        [[[0.1, 0.0, 0.4], [0.0, -0.1, 0.0]], [[0.0, 0.0, 0.0], [math.nan, 0.0, 0.0]]]
    )
    loss = rotation_loss(predicted, gyro)
    # sample 0: (0.4 + 0.3) / 2; sample 1: the second pair has no reading, so 0.3 alone
    assert loss.tolist() == pytest.approx([0.35, 0.3], abs=1e-6)
    none = rotation_loss(predicted, torch.full_like(gyro, math.nan))
    assert none.tolist() == [0.0, 0.0]


def test_rotation_loss_gradient_is_finite_at_zero_error():
    predicted = torch.zeros(1, 2, 3, requires_grad=True)
    rotation_loss(predicted, torch.zeros(1, 2, 3)).sum().backward()
    assert predicted.grad is not None and torch.isfinite(predicted.grad).all()


def _random_batch(rotations: torch.Tensor | None) -> TripletBatch:
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[20.0, 0, 16], [0, 20.0, 8], [0, 0, 1]])
    return TripletBatch(
        images=torch.rand(2, 3, 3, 16, 32, generator=g),
        intrinsics=K.expand(2, 3, 3).clone(),
        distances_m=torch.tensor([[0.5, 0.6], [0.4, 0.5]]),
        rotations=rotations,
    )


def test_the_term_adds_its_weight_times_the_rotation_loss():
    outputs = ModelConfig(
        height=64, width=64, backbone="tiny"
    ).depth_outputs  # scales and depth range only
    disparities = [torch.rand(2, 1, 16 // 2**s, 32 // 2**s) for s in outputs.scales]
    axis_angle = torch.tensor([[[0.0, 0.01, 0.0], [0.0, 0.02, 0.0]]] * 2)
    translation = torch.tensor([[[0.0, 0.0, 0.5]] * 2] * 2)
    rotations = torch.tensor([[[0.0, 0.05, 0.0], [0.0, 0.05, 0.0]], [[0.0] * 3, [0.0] * 3]])
    batch = _random_batch(rotations)

    def total(weight: float) -> torch.Tensor:
        g = torch.Generator().manual_seed(1)
        terms = self_supervised_loss(
            batch,
            disparities,
            axis_angle,
            translation,
            LossConfig(rotation_weight=weight),
            depth_outputs=outputs,
            generator=g,
        )
        return terms.total, terms.rotation

    plain, rotation = total(0.0)
    weighted, _ = total(0.5)
    # rotation: sample 0 (0.04 + 0.03) / 2, sample 1 (0.01 + 0.02) / 2; weights 1/2 each
    assert rotation.tolist() == pytest.approx([0.035, 0.015], abs=1e-6)
    assert float(weighted - plain) == pytest.approx(0.5 * (0.035 + 0.015) / 2, abs=1e-6)
    with pytest.raises(ValueError, match="needs the batch's rotations"):
        self_supervised_loss(
            _random_batch(None),
            disparities,
            axis_angle,
            translation,
            LossConfig(rotation_weight=0.5),
            depth_outputs=outputs,
        )


def test_mirroring_mirrors_the_rotations_as_a_reflection_does():
    rng = np.random.default_rng(3)
    vectors = rng.normal(0, 0.2, (2, 2, 3))
    flipped = flip_horizontally(_random_batch(torch.tensor(vectors, dtype=torch.float32)))
    M = np.diag([-1.0, 1.0, 1.0])  # x → −x: R ↦ M R M
    for i in range(2):
        for p in range(2):
            expected = so3_log(M @ so3_exp(vectors[i, p]) @ M)
            assert flipped.rotations[i, p].numpy() == pytest.approx(expected, abs=1e-6)


def test_collate_gives_batches_without_a_gyro_no_reading():
    with_gyro = _random_batch(torch.zeros(2, 2, 3))
    without = _random_batch(None)
    both = TripletBatch.collate([with_gyro, without])
    assert both.rotations is not None
    assert torch.isfinite(both.rotations[:2]).all() and torch.isnan(both.rotations[2:]).all()
    assert TripletBatch.collate([without, without]).rotations is None


# ---------------------------------------------------------------- settings
def test_config_needs_a_weight_with_the_loss_and_the_loss_with_a_weight():
    with pytest.raises(ValueError, match="rotation_weight > 0"):
        OnlineConfig(gyro="loss")
    with pytest.raises(ValueError, match="needs gyro='loss'"):
        OnlineConfig(loss=LossConfig(rotation_weight=1.0))
    with pytest.raises(ValueError, match="rotation_weight"):
        LossConfig(rotation_weight=-1.0)
    assert OnlineConfig.from_dict(GYRO.to_dict()) == GYRO


def test_cli_gyro_loss_sets_the_weight():
    parser = build_parser()
    base = ["adapt", "synth:forest_road", "--checkpoint", "shipped", "--out", "x"]
    config = learner_config(parser.parse_args([*base, "--gyro", "loss"]))
    assert config.gyro_loss and not config.gyro_rotation
    assert config.loss.rotation_weight == 1.0
    config = learner_config(
        parser.parse_args([*base, "--gyro", "loss+rotation", "--gyro-loss-weight", "2.5"])
    )
    assert config.gyro_loss and config.gyro_rotation and config.loss.rotation_weight == 2.5
    assert learner_config(parser.parse_args(base)).loss.rotation_weight == 0.0


# ---------------------------------------------------------------- adaptation
def _recording_loss(monkeypatch) -> list:
    """Replace the learner's loss by one that records each call's batch and terms."""
    calls = []

    def recording(batch, *args, **kwargs):
        terms = self_supervised_loss(batch, *args, **kwargs)
        calls.append((batch, terms))
        return terms

    monkeypatch.setattr(covio.online, "self_supervised_loss", recording)
    return calls


@pytest.mark.heavy
def test_the_targets_are_the_drives_exact_rotations(networks, monkeypatch):
    calls = _recording_loss(monkeypatch)
    frames = drive_frames(30, height=H, width=W)
    learner = Learner(copy.deepcopy(networks), dataclasses.replace(GYRO, batch_size=1))
    learner.begin_sequence("s")
    results = [learner.step(f, i) for i, f in enumerate(frames)]
    kept = [r.index for r in results if r.kept]
    assert len(calls) == len(kept) - 2 > 5
    for (batch, terms), k in zip(calls, range(2, len(kept)), strict=True):
        a, b, c = (frames[kept[j]].pose for j in (k - 2, k - 1, k))
        expected = np.stack([_relative_rotation(a, b), _relative_rotation(b, c)])
        assert batch.rotations[0].numpy() == pytest.approx(expected, abs=2e-4)
        assert float(terms.rotation[0].detach()) > 0
    assert "rotation" in results[-1].losses


@pytest.mark.heavy
def test_the_term_teaches_posenet_the_gyros_rotation(networks, monkeypatch):
    """Many cycles on one drive's triplets with a strong weight: PoseNet's rotation error
    against the gyro falls."""
    calls = _recording_loss(monkeypatch)
    config = OnlineConfig(
        gyro="loss",
        loss=LossConfig(rotation_weight=20.0),
        update_cycles=8,
        batch_size=1,
        learning_rate=1e-3,
    )
    learner = Learner(copy.deepcopy(networks), config)
    learner.begin_sequence("s")
    for i, frame in enumerate(drive_frames(12, height=H, width=W)):
        learner.step(frame, i)
    errors = [float(terms.rotation[0].detach()) for _, terms in calls]
    assert len(errors) >= 16
    assert np.mean(errors[-4:]) < 0.5 * np.mean(errors[:4])


def test_the_gyro_loss_gives_the_current_triplet_three_quarters_by_default(networks, monkeypatch):
    """gyro_weight/RULE.md round 2: with the gyro term and ``current_weight`` at its default the
    current triplet weighs 3/4 and each replay sample 1/8; ``"equal"`` gives the paper's 1/3."""
    seen: list[list[float]] = []

    def spy(*args, sample_weights=None, **kwargs):
        seen.append(sample_weights.tolist())
        return self_supervised_loss(*args, sample_weights=sample_weights, **kwargs)

    monkeypatch.setattr(covio.online, "self_supervised_loss", spy)
    replay = ReplayConfig(max_size=10, use_diversity_test=False)
    frames = drive_frames(8, height=H, width=W)
    for current_weight, expected in ((None, [0.75, 0.125, 0.125]), ("equal", [1 / 3] * 3)):
        seen.clear()
        config = dataclasses.replace(
            GYRO, batch_size=3, replay=replay, current_weight=current_weight
        )
        learner = Learner(copy.deepcopy(networks), config)
        learner.begin_sequence("s")
        for i, frame in enumerate(frames):
            learner.step(frame, i)
        assert seen[-1] == pytest.approx(expected) and len(seen) >= 3
    assert OnlineConfig().current_share is None  # the paper's CoVIO: equal shares
    assert OnlineConfig(gyro="rotation").current_share is None
    assert (
        GYRO.current_share == 0.75
        and dataclasses.replace(GYRO, current_weight=0.5).current_share == 0.5
    )
    assert dataclasses.replace(GYRO, current_weight="equal").current_share is None


def test_cli_current_weight_takes_equal_or_a_share(capsys):
    parser = build_parser()
    base = ["adapt", "synth:forest_road", "--checkpoint", "shipped", "--out", "x", "--gyro", "loss"]
    assert learner_config(parser.parse_args(base)).current_share == 0.75
    args = parser.parse_args([*base, "--current-weight", "equal"])
    assert learner_config(args).current_weight == "equal"
    assert (
        learner_config(parser.parse_args([*base, "--current-weight", "0.6"])).current_share == 0.6
    )
    with pytest.raises(SystemExit):
        parser.parse_args([*base, "--current-weight", "half"])
    assert "expected a number or equal, got 'half'" in capsys.readouterr().err
    for bad in ("0", "1.5", "nan"):
        with pytest.raises(OptionError, match=r"current_weight must be in \(0, 1\], 'equal'"):
            learner_config(parser.parse_args([*base, "--current-weight", bad]))


@pytest.mark.heavy
def test_replay_samples_carry_their_rotations(networks, monkeypatch, tmp_path):
    calls = _recording_loss(monkeypatch)
    config = dataclasses.replace(
        GYRO, batch_size=3, replay=ReplayConfig(max_size=10, use_diversity_test=False)
    )
    learner = Learner(copy.deepcopy(networks), config)
    learner.begin_sequence("s")
    for i, frame in enumerate(drive_frames(16, height=H, width=W)):
        learner.step(frame, i)
    batch, _ = calls[-1]
    assert batch.batch_size == 3 and torch.isfinite(batch.rotations).all()
    stored = {s.key: s for s in learner.buffer.samples()}
    assert all(s.rotations is not None for s in stored.values())
    loaded = ReplayBuffer.load(learner.buffer.save(tmp_path / "buffer"))
    assert len(loaded) == len(stored) > 2
    for sample in loaded.samples():
        assert sample.rotations == pytest.approx(stored[sample.key].rotations)


def test_a_buffer_sample_without_rotations_stays_without(tmp_path):
    buffer = ReplayBuffer(ReplayConfig(max_size=4, use_diversity_test=False))
    images = np.zeros((3, 8, 8, 3), np.uint8)
    feature = np.ones(4, np.float32) / 2
    buffer.offer(ReplaySample("a", images, np.eye(3), np.array([0.5, 0.5]), feature))
    loaded = ReplayBuffer.load(buffer.save(tmp_path / "b"))
    assert [s.rotations for s in loaded.samples()] == [None]


def test_resume_keeps_the_historys_rotations(networks, tmp_path):
    frames = drive_frames(14, height=H, width=W)
    learner = Learner(copy.deepcopy(networks), dataclasses.replace(GYRO, batch_size=1))
    learner.begin_sequence("s")
    for i, frame in enumerate(frames):
        learner.step(frame, i)
    learner.save(tmp_path / "state")
    again = Learner.load(tmp_path / "state", copy.deepcopy(networks))
    assert [k.gyro_rotation.tolist() for k in again._history] == [
        k.gyro_rotation.tolist() for k in learner._history
    ]


def test_adapting_with_the_loss_without_a_gyro_is_a_clear_error(networks):
    learner = Learner(copy.deepcopy(networks), GYRO)
    learner.begin_sequence("s")
    with pytest.raises(DataError, match="gyro") as caught:
        for i, frame in enumerate(drive_frames(6, gyro=False, height=H, width=W)):
            learner.step(frame, i)
    assert caught.value.field == "imu.angular_velocity_radps"


# ---------------------------------------------------------------- pretraining
def test_pretraining_triplets_carry_the_rotation_over_every_frame_between():
    from covio.synth import SyntheticSequence

    sequence = SyntheticSequence("forest_road", frames=24, height=32, width=32, seed=2)
    dataset = TripletDataset([sequence], 32, 32, 0.2, strides=(1, 2), gyro=True)
    assert all(t.rotations is not None for t in dataset.triplets)
    for t in dataset.triplets:
        a, b, c = (f.pose for f in t.frames)
        expected = np.stack([_relative_rotation(a, b), _relative_rotation(b, c)])
        # the synthetic IMU's gyro carries an ADIS16448's noise: well under a milliradian here
        assert t.rotations == pytest.approx(expected, abs=1e-3)
    assert dataset[0].rotations is not None
    assert TripletDataset([sequence], 32, 32, 0.2).triplets[0].rotations is None


def test_pretraining_without_a_gyro_names_the_sequence_frame_and_field():
    sequence = FrameList(drive_frames(8, gyro=False, height=32, width=32), name="no_gyro")
    with pytest.raises(DataError) as caught:
        TripletDataset([sequence], 32, 32, 0.2, gyro=True)
    assert caught.value.source == "no_gyro" and caught.value.frame == 0
    assert caught.value.field == "imu.angular_velocity_radps"


@pytest.mark.heavy
def test_pretraining_with_the_gyro_loss_logs_the_term(tmp_path):
    config = PretrainConfig(
        frames=14,
        height=64,
        width=64,
        epochs=1,
        batch_size=2,
        max_steps_per_epoch=2,
        pose_warmup_steps=0,
        loss=LossConfig(rotation_weight=1.0),
    )
    pretrain(config, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "log.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 and all(float(r["rotation"]) > 0 for r in rows)
