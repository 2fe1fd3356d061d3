"""Pretraining: metrics, exact resume, DDP on two CPU processes, and a learning test."""

from __future__ import annotations

import copy
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.pretrain import (
    PretrainConfig,
    depth_metrics,
    pose_errors,
    pretrain,
)

synth = pytest.importorskip("covio.synth")

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# The smallest run: 64x64 (the smallest size the networks take), two steps of two triplets,
# with the narrow test backbone (``tiny``: 3.8 M parameters, against 28 M with the ResNet-18s,
# whose checkpoint and run state cost more to write each epoch than the steps). The tests share
# the runs below where they can.
TINY = PretrainConfig(
    frames=14,
    height=64,
    width=64,
    backbone="tiny",
    epochs=1,
    batch_size=2,
    max_steps_per_epoch=2,
    flip_probability=0.5,
    pose_warmup_steps=0,
)


@dataclasses.dataclass(frozen=True)
class Run:
    """A finished pretraining run of the module: its directory and final weights."""

    path: Path
    weights: dict[str, torch.Tensor]

    def copy_to(self, path: Path) -> Path:
        """A copy of the run directory (for tests that resume or edit it)."""
        shutil.copytree(self.path, path)
        return path


@pytest.fixture(scope="module")
def one_epoch(tmp_path_factory: pytest.TempPathFactory, one_torch_thread: None) -> Run:
    """``TINY``: one epoch."""
    path = tmp_path_factory.mktemp("pretrain") / "one_epoch"
    return Run(path, _weights(pretrain(TINY, path, progress=False)))


@pytest.fixture(scope="module")
def two_epochs(tmp_path_factory: pytest.TempPathFactory, one_torch_thread: None) -> Run:
    """``TINY`` with two epochs, straight through."""
    path = tmp_path_factory.mktemp("pretrain") / "two_epochs"
    config = dataclasses.replace(TINY, epochs=2)
    return Run(path, _weights(pretrain(config, path, progress=False)))


def _weights(nets: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in nets.state_dict().items()}


def _assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_depth_metrics_by_hand() -> None:
    gt = torch.tensor([[[[2.0, 4.0, 0.0, 8.0]]]])
    pred = torch.tensor([[[[1.0, 4.0, 5.0, 10.0]]]])
    m = depth_metrics(pred, gt, median_scaling=False)
    assert m["abs_rel"] == pytest.approx((0.5 + 0 + 0.25) / 3)
    assert m["sq_rel"] == pytest.approx((1 / 2 + 0 + 4 / 8) / 3)
    assert m["rmse"] == pytest.approx(((1 + 0 + 4) / 3) ** 0.5)
    assert m["delta_1_25"] == pytest.approx(1 / 3)  # ratios 2, 1, 1.25 (not < 1.25)
    scaled = depth_metrics(pred * 3, gt, median_scaling=True)  # scale-invariant
    assert scaled == pytest.approx(depth_metrics(pred, gt, median_scaling=True))


def test_pose_errors_by_hand() -> None:
    gt = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    pred = gt.clone()
    pred[0, :3, 3] = torch.tensor([0.3, 0.4, 0.0])
    c, s = torch.cos(torch.tensor(0.1)), torch.sin(torch.tensor(0.1))
    pred[1, :2, :2] = torch.tensor([[c, -s], [s, c]])
    e = pose_errors(pred, gt)
    assert e["translation_m"] == pytest.approx(0.25)
    assert e["rotation_deg"] == pytest.approx(torch.rad2deg(torch.tensor(0.1)).item() / 2, rel=1e-4)
    assert np.isnan(e["translation_norm_corr"])  # the ground truth does not move: undefined
    # Translation norms: a prediction at twice the true motion correlates exactly; one speed
    # for every pair does not correlate at all (NaN); an anti-correlated one gives -1.
    gt = torch.eye(4, dtype=torch.float64)[None].repeat(4, 1, 1)
    gt[:, 2, 3] = torch.tensor([0.5, 1.0, 1.5, 3.0])
    twice, constant, reversed_ = gt.clone(), gt.clone(), gt.clone()
    twice[:, 2, 3] *= 2
    constant[:, 2, 3] = 1.2
    reversed_[:, 2, 3] = 4.0 - gt[:, 2, 3]
    assert pose_errors(twice, gt)["translation_norm_corr"] == pytest.approx(1.0)
    assert np.isnan(pose_errors(constant, gt)["translation_norm_corr"])
    assert pose_errors(reversed_, gt)["translation_norm_corr"] == pytest.approx(-1.0)


@pytest.mark.heavy
def test_resume_is_exact(one_epoch: Run, two_epochs: Run, tmp_path: Path) -> None:
    # One epoch, then resumed for the second: the weights and the log of two straight epochs.
    config = dataclasses.replace(TINY, epochs=2)
    run = one_epoch.copy_to(tmp_path / "run")
    _assert_same_weights(
        two_epochs.weights, _weights(pretrain(config, run, resume=True, progress=False))
    )
    log_straight = (two_epochs.path / "log.csv").read_text().splitlines()
    log_resumed = (run / "log.csv").read_text().splitlines()
    assert len(log_straight) == len(log_resumed) == 1 + 2 * 2
    assert [r.split(",")[:6] for r in log_straight] == [r.split(",")[:6] for r in log_resumed]
    assert (run / "checkpoints" / "epoch_002" / "covio.json").exists()
    with pytest.raises(ValueError, match="different configuration"):
        pretrain(dataclasses.replace(config, learning_rate=1.0), run, resume=True, progress=False)


@pytest.mark.slow
def test_ddp_two_cpu_processes_end_with_identical_weights(tmp_path: Path, free_port: int) -> None:
    script = tmp_path / "ddp.py"
    script.write_text(
        textwrap.dedent(f"""
        import os, torch
        from covio.pretrain import PretrainConfig, pretrain
        torch.set_num_threads(1)
        config = PretrainConfig(frames=14, height=64, width=64, epochs=1, batch_size=1,
                                max_steps_per_epoch=2, pose_warmup_steps=2, still_pairs=True,
                                backbone="tiny")
        nets = pretrain(config, {str(tmp_path / "run")!r}, progress=False)
        torch.save(nets.state_dict(), {str(tmp_path)!r} + f"/rank{{os.environ['RANK']}}.pt")
    """)
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_port",
            str(free_port),
            str(script),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    a = torch.load(tmp_path / "rank0.pt", weights_only=True)
    b = torch.load(tmp_path / "rank1.pt", weights_only=True)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert (tmp_path / "run" / "checkpoints" / "epoch_001" / "covio.json").exists()
    assert (tmp_path / "run" / "pose_warmup.csv").exists()  # warmed up before DDP wrapped


def test_initialised_heads_start_at_the_prior() -> None:
    from covio.models.bundle import ModelConfig, Networks

    torch.manual_seed(0)
    images = torch.rand(2, 3, 64, 64)
    for max_depth in (None, 80.0):
        nets = Networks(ModelConfig(height=64, width=64, max_depth_m=max_depth)).eval()
        nets.initialise_heads(initial_depth_m=10.0, initial_forward_m=0.5)
        with torch.no_grad():
            depth = nets.depth(nets.disparities(images)[0])
            axis_angle, translation = nets.pose(images, images.flip(0))
        assert 5.0 < depth.median().item() < 20.0, max_depth
        assert torch.allclose(translation, torch.tensor([0.0, 0.0, -0.5]).expand(2, 3), atol=0.01)
        assert axis_angle.abs().max().item() < 1e-3
    nets = Networks(ModelConfig(height=64, width=64, max_depth_m=80.0))
    with pytest.raises(ValueError, match="outside the depth range"):
        nets.initialise_heads(initial_depth_m=100.0)
    before = {k: v.clone() for k, v in nets.state_dict().items()}
    nets.initialise_heads(initial_depth_m=None, initial_forward_m=None)  # the reference's init
    assert all(torch.equal(before[k], v) for k, v in nets.state_dict().items())


@pytest.mark.slow
def test_pretraining_lowers_photometric_loss_and_depth_error(tmp_path: Path) -> None:
    """Pretraining on sunny_city for 80 steps at 64x64 beats the untrained networks on
    held-out frames.

    Compared with the same networks before training (covio's head initialisation) and with
    PyTorch's default initialisation (the reference's): lower photometric loss, lower depth
    AbsRel (median-scaled) and lower frame-to-frame translation error. Measured (one thread,
    the tiny backbone): AbsRel 0.92 -> 0.62, translation error 0.24 m -> 0.04 m, photometric
    0.0252 -> 0.0216 (with ResNet-18s: 0.92 -> 0.63, 0.24 -> 0.07 m, 0.0242 -> 0.0211, at three
    times the cost; after 60 steps AbsRel was still 0.86 there).
    """
    from covio.models.bundle import Networks
    from covio.pretrain import TripletDataset, evaluate

    config = PretrainConfig(
        frames=100,
        height=64,
        width=64,
        epochs=4,
        batch_size=4,
        max_steps_per_epoch=20,
        seed=0,
        pose_warmup_steps=0,  # the paper's schedule
        backbone="tiny",
    )
    held_out = TripletDataset(
        [synth.SyntheticSequence("sunny_city", frames=30, height=64, width=64, seed=1000)],
        64,
        64,
    )
    torch.manual_seed(config.seed)
    untrained = Networks(config.model_config())
    default_init = evaluate(untrained, held_out)
    untrained.initialise_heads(config.initial_depth_m, config.initial_forward_m)
    prior_init = evaluate(untrained, held_out)
    nets = pretrain(config, tmp_path / "run", progress=False)
    trained = evaluate(nets, held_out)
    assert trained["photometric"] < default_init["photometric"]
    # From the head initialisation (10 m everywhere, 0.5 m forward) the steps hardly move the
    # held-out photometric loss (measured at 64x128 after 100 steps: 0.0306 -> 0.0304 with the
    # loss's torch kernels, 0.0313 with the native kernel: float rounding sends the runs
    # apart), while depth and motion improve by far: those are the claims; the photometric
    # one within 5 %.
    assert trained["photometric"] < 1.05 * prior_init["photometric"]
    for before in (default_init, prior_init):
        assert trained["abs_rel_median"] < 0.8 * before["abs_rel_median"]
        assert trained["pose_translation_m"] < 0.5 * before["pose_translation_m"]
    assert trained["delta_1_25_median"] > default_init["delta_1_25_median"]
    # The motion diagnostics (what they are worth: benchmarks/posenet_motion.py) are those of
    # PoseNet's own outputs: ‖t‖ of each centre frame with itself, and the correlation of ‖t‖
    # from each centre to the next frame with the true distance.
    still, moved, truth = [], [], []
    with torch.no_grad():
        for start in range(0, len(held_out), 4):
            batch = held_out.batch(range(start, min(len(held_out), start + 4)))
            images, poses = batch.network_images, batch.poses.double()
            still.append(nets.pose(images[:, 1], images[:, 1])[1].norm(dim=1))
            moved.append(nets.pose(images[:, 1], images[:, 2])[1].norm(dim=1))
            truth.append((torch.linalg.inv(poses[:, 2]) @ poses[:, 1])[:, :3, 3].norm(dim=1))
    assert trained["pose_still_translation_m"] == pytest.approx(
        float(torch.cat(still).mean()), rel=1e-4
    )
    corr = np.corrcoef(torch.cat(moved).numpy(), torch.cat(truth).numpy())[0, 1]
    assert trained["pose_translation_norm_corr"] == pytest.approx(corr, abs=1e-4)


def test_triplet_dataset_skips_undecodable_frames_when_asked(tmp_path) -> None:
    from covio.data import DataError, FrameList, KittiSequence, write_kitti_sequence
    from covio.pretrain import TripletDataset
    from covio.synth import SyntheticSequence

    synthetic = SyntheticSequence("night_city", frames=8, height=32, width=96, seed=3)
    write_kitti_sequence(synthetic, tmp_path, "00", imu=synthetic.imu_stream)
    png = tmp_path / "sequences" / "00" / "image_2" / "000004.png"
    if not png.is_file():
        png = next(tmp_path.rglob("000004.png"))
    png.write_bytes(png.read_bytes()[:100])
    sequence = KittiSequence(tmp_path, "00")
    with pytest.raises(DataError, match=r"frame 4.*000004\.png|000004\.png.*frame 4"):
        TripletDataset([sequence], 32, 96)
    dataset = TripletDataset([sequence], 32, 96, skip_bad_frames=True)
    assert [(name, index) for name, index, _ in dataset.bad_frames] == [(sequence.name, 4)]
    # The same as gating the readable frames directly (the gate measures across frame 4).
    readable = FrameList([sequence[i] for i in range(8) if i != 4], name="readable")
    expected = TripletDataset([readable], 32, 96)
    assert len(dataset) == len(expected) > 0
    for ours, theirs in zip(dataset.triplets, expected.triplets, strict=True):
        assert ours.distances_m == theirs.distances_m
        assert [f.timestamp_s for f in ours.frames] == [f.timestamp_s for f in theirs.frames]


@pytest.mark.heavy
def test_randomisation_off_is_bit_identical_and_on_trains(one_epoch: Run, tmp_path: Path) -> None:
    none = dataclasses.replace(TINY, randomisation="none")
    _assert_same_weights(
        one_epoch.weights, _weights(pretrain(none, tmp_path / "b", progress=False))
    )
    full = dataclasses.replace(TINY, randomisation="full")
    trained = pretrain(full, tmp_path / "c", progress=False).state_dict()
    assert any(not torch.equal(one_epoch.weights[k], v) for k, v in trained.items())
    assert all(torch.isfinite(v).all() for v in trained.values() if v.is_floating_point())
    with pytest.raises(ValueError, match="unknown randomisation preset"):
        PretrainConfig(randomisation="strong")


def test_source_sequences_get_the_preset_s_camera_layout_and_look() -> None:
    from covio.pretrain import synthetic_sequences
    from covio.synth import load_domain
    from covio.synth.randomise import preset, randomise_camera, randomise_layout, randomise_look

    def configs(name: str | None) -> list:
        config = dataclasses.replace(TINY, randomisation=name, domains=["sunny_city"], seeds=[4, 5])
        return [s.config for s in synthetic_sequences(config)]

    base = load_domain("sunny_city")
    full, layout, plain = configs("full"), configs("full-layout"), configs(None)
    camera = preset("full").camera
    assert plain == [base, base]
    assert full == [randomise_camera(base, camera, s) for s in (4, 5)]
    assert layout == [
        randomise_layout(randomise_camera(base, camera, s), preset("full-layout").layout, s)
        for s in (4, 5)
    ]
    assert [c.road.width_m for c in layout] != [c.road.width_m for c in full]
    look = preset("full-look").look
    assert look is not None
    assert configs("full-look") == [
        randomise_look(c, look, s) for c, s in zip(layout, (4, 5), strict=True)
    ]


def test_randomisation_draws_once_per_triplet_noise_per_frame() -> None:
    from covio.batch import TripletBatch
    from covio.pretrain import _randomise

    images = torch.rand(8, 3, 3, 16, 24).mul(255).round().div(255)
    batch = TripletBatch(images, torch.eye(3).repeat(8, 1, 1), torch.ones(8, 2))
    generator = torch.Generator().manual_seed(0)
    state = generator.get_state()
    off = dataclasses.replace(TINY, randomisation=None)
    assert _randomise(batch, off, generator) is batch
    assert torch.equal(generator.get_state(), state)  # the run's draws are untouched when off
    config = dataclasses.replace(TINY, randomisation="photometric")
    out = _randomise(batch, config, generator).images
    again = _randomise(batch, config, torch.Generator().manual_seed(0)).images
    assert torch.equal(out, again) and out.shape == images.shape
    grey = (out[:, :, 0] == out[:, :, 1]).flatten(2).all(-1)  # (B, 3): per frame
    assert torch.equal(grey, grey[:, :1].expand_as(grey))  # one coin per triplet
    assert not torch.equal(out[:, 0], out[:, 1])


@pytest.mark.heavy
def test_init_from_starts_at_the_checkpoints_weights_at_another_resolution(tmp_path: Path) -> None:
    from covio.models.bundle import ModelConfig, Networks
    from covio.models.checkpoint import save_checkpoint

    torch.manual_seed(5)
    start = Networks(ModelConfig(height=64, width=128, backbone="tiny"))
    path = save_checkpoint(start, tmp_path / "start")
    # No epoch: the run's weights are exactly the checkpoint's, at the run's own resolution.
    frozen = dataclasses.replace(TINY, init_from=str(path), epochs=0)
    nets = pretrain(frozen, tmp_path / "a", progress=False)
    assert (nets.config.height, nets.config.width) == (TINY.height, TINY.width) != (64, 128)
    _assert_same_weights(start.state_dict(), nets.state_dict())
    # With an epoch it trains from there.
    tuned = pretrain(dataclasses.replace(frozen, epochs=1), tmp_path / "b", progress=False)
    assert any(not torch.equal(tuned.state_dict()[k], v) for k, v in start.state_dict().items())
    # the checkpoint must have the run's backbone and scales (a one-scale one here)
    one_scale = ModelConfig(height=64, width=64, scales=(0,), backbone="tiny")
    other = save_checkpoint(Networks(one_scale), tmp_path / "s")
    with pytest.raises(ValueError, match=r"backbone tiny scales \[0\], but"):
        pretrain(dataclasses.replace(TINY, init_from=str(other)), tmp_path / "c", progress=False)


def test_strided_triplets_are_every_sth_kept_frame_with_summed_distances() -> None:
    from covio.data.gating import gate_sequence
    from covio.pretrain import TripletDataset
    from covio.synth import SyntheticSequence

    sequence = SyntheticSequence("sunny_city", frames=12, height=32, width=96, seed=4)
    kept = list(gate_sequence((sequence[i] for i in range(len(sequence))), 0.2))
    images = [np.asarray(frame.image) for _, frame, _ in kept]
    distances = [distance for _, _, distance in kept]
    one = TripletDataset([sequence], 32, 96)
    both = TripletDataset([sequence], 32, 96, strides=(1, 3))
    n = len(kept)
    assert len(one) == n - 2 and len(both) == (n - 2) + (n - 6)
    # the stride-1 triplets come first, unchanged
    for a, b in zip(one.triplets, both.triplets, strict=False):
        assert a.distances_m == b.distances_m
    # stride 3: frames k-3, k, k+3 of the kept ones; distances summed over the three steps
    for j, triplet in enumerate(both.triplets[n - 2 :]):
        k = j + 3
        for image, expected in zip(triplet.frames, (k - 3, k, k + 3), strict=True):
            np.testing.assert_array_equal(np.asarray(image.image), images[expected])
        before, after = triplet.distances_m
        assert before == pytest.approx(sum(distances[k - 2 : k + 1]))
        assert after == pytest.approx(sum(distances[k + 1 : k + 4]))
    with pytest.raises(ValueError, match="strides"):
        TripletDataset([sequence], 32, 96, strides=(0,))


@pytest.mark.heavy
def test_pose_warmup_fits_posenet_to_the_imu_distances_and_leaves_depthnet(tmp_path: Path) -> None:
    import csv

    from covio.models.bundle import ModelConfig, Networks
    from covio.pretrain import TripletDataset, pose_warmup
    from covio.synth import SyntheticSequence

    sequence = SyntheticSequence("sunny_city", frames=10, height=64, width=64, seed=2)
    dataset = TripletDataset([sequence], 64, 64, strides=(1, 2))
    config = dataclasses.replace(
        TINY,
        height=64,
        width=64,
        pose_warmup_steps=80,
        learning_rate=1e-3,
        jitter_probability=0,
    )

    def velocity_on_all(networks: Networks) -> float:
        """The warm-up's velocity loss over every triplet at once (batch-norm in training
        mode, as the warm-up runs it; on a copy): the same numbers before and after, unlike
        the per-step losses of random batches."""
        from covio.batch import pose_pair_inputs, split_pose_pairs
        from covio.losses import velocity_loss

        copied = copy.deepcopy(networks).train()
        every = dataset.batch(list(range(len(dataset))))
        with torch.no_grad():
            _, t = copied.pose(*pose_pair_inputs(every.network_images))
        t = split_pose_pairs(t.float(), every.batch_size)
        return float(velocity_loss(t, every.distances_m).mean())

    def warmed(
        config: PretrainConfig = config,
    ) -> tuple[Networks, Networks, list[dict[str, float]]]:
        torch.manual_seed(1)
        nets = Networks(ModelConfig(height=64, width=64, backbone="tiny"))
        nets.initialise_heads()
        before = Networks(ModelConfig(height=64, width=64, backbone="tiny"))
        before.load_state_dict(nets.state_dict())
        rows = pose_warmup(
            nets, dataset, config, torch.Generator().manual_seed(0), torch.device("cpu")
        )
        return before, nets, rows

    before, nets, rows = warmed()
    assert [r["step"] for r in rows] == list(range(1, 81))
    # Measured with the tiny backbone: 0.50 -> 0.28 with one torch thread (with ResNet-18s
    # 0.50 -> 0.41, and 40 steps were not enough: 0.49; the run's path depends on the float
    # summation order).
    start_loss, end_loss = velocity_on_all(before), velocity_on_all(nets)
    assert end_loss < 0.9 * start_loss, (start_loss, end_loss)
    nets.eval()
    triplet = dataset.batch([0])
    images = triplet.network_images
    with torch.no_grad():
        _, t_prev = nets.pose(images[:, 0], images[:, 1])
        _, t_still = nets.pose(images[:, 1], images[:, 1])
    assert float(t_still.norm()) < float(t_prev.norm())  # a frame with itself: less motion
    state, start = nets.state_dict(), before.state_dict()
    for key in start:
        changed = not torch.equal(state[key], start[key])
        if key.startswith(("depth_encoder.", "depth_decoder.")):
            assert not changed, key  # DepthNet is not touched
    assert any(not torch.equal(state[k], start[k]) for k in start if k.startswith("pose_"))
    # The first step's loss, recomputed from the starting weights: |‖t‖ − d| over the pairs
    # (previous, centre) and (centre, next) at their IMU distances and (centre, centre) at 0.
    # One step without augmentation (flip and jitter off), on the warm-up's own draws.
    plain = dataclasses.replace(config, pose_warmup_steps=1, flip_probability=0)
    initial, _, first_row = warmed(plain)
    draws = torch.Generator().manual_seed(plain.seed * 7919 + 1)
    picked = dataset.batch(torch.randint(0, len(dataset), (2,), generator=draws).tolist())
    initial.train()
    x = picked.images
    with torch.no_grad():
        _, t = initial.pose(
            torch.cat([x[:, 0], x[:, 1], x[:, 1]]), torch.cat([x[:, 1], x[:, 2], x[:, 1]])
        )
    d = picked.distances_m
    targets = torch.cat([d[:, 0], d[:, 1], torch.zeros(2)])
    assert first_row[0]["velocity"] == pytest.approx(float((t.norm(dim=1) - targets).abs().mean()))
    # Deterministic: the same seed gives the same log (a shorter warm-up: the same first steps)
    # and the same weights.
    short = dataclasses.replace(config, pose_warmup_steps=4)
    _, again, rows_again = warmed(short)
    assert [r["velocity"] for r in rows_again] == [r["velocity"] for r in rows[:4]]
    _, once_more, _ = warmed(short)
    _assert_same_weights(again.state_dict(), once_more.state_dict())
    # Through pretrain(): before the first epoch (here none), logged in pose_warmup.csv.
    run = dataclasses.replace(TINY, pose_warmup_steps=3, epochs=0)
    pretrain(run, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "pose_warmup.csv") as f:
        logged = list(csv.DictReader(f))
    assert [int(r["step"]) for r in logged] == [1, 2, 3]


@pytest.mark.slow
def test_still_pairs_add_a_frame_with_itself_at_zero_speed(tmp_path: Path) -> None:
    import csv

    from covio.models.bundle import ModelConfig, Networks
    from covio.pretrain import TripletDataset, TripletForward, evaluate

    # The forward pass: the moving pairs as without still pairs, plus (centre, centre).
    torch.manual_seed(0)
    nets = Networks(ModelConfig(height=64, width=64)).eval()
    sequence = synth.SyntheticSequence("sunny_city", frames=10, height=64, width=64, seed=2)
    dataset = TripletDataset([sequence], 64, 64)
    images = dataset.batch([0, 1]).network_images
    with torch.no_grad():
        plain = TripletForward(nets)(images)
        with_still = TripletForward(nets, still_pairs=True)(images)
        _, t_still = nets.pose(images[:, 1], images[:, 1])
    assert plain[3] is None and with_still[3] is not None
    for a, b in zip(plain[0], with_still[0], strict=True):  # disparities, per scale
        torch.testing.assert_close(a, b)
    for a, b in zip(plain[1:3], with_still[1:3], strict=True):  # rotation, translation
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(with_still[3][:, 0], t_still)

    # In pretraining: the logged loss is the triplet loss plus λ · mean ‖t_still‖; off (the
    # paper's loss) the column reads 0 and the loss is the triplet loss alone. What it is for:
    # the same short run with still pairs reads less motion for a frame with itself (λ = 1
    # here, so that 8 steps show it: measured 0.50 m against 0.67 m).
    from covio.losses import LossConfig

    source = [synth.SyntheticSequence("sunny_city", frames=20, height=64, width=64, seed=0)]
    config = dataclasses.replace(
        TINY,
        height=64,
        width=64,
        learning_rate=1e-3,
        max_steps_per_epoch=8,
        loss=LossConfig(velocity_weight=1.0),
        backbone="resnet18",  # measured with it (the tiny one: 0.50 against 0.58 m)
    )

    def run(still_pairs: bool) -> tuple[list[dict[str, str]], list[float], float]:
        totals: list[float] = []
        name = f"still_{still_pairs}"
        trained = pretrain(
            dataclasses.replace(config, still_pairs=still_pairs),
            tmp_path / name,
            sequences=source,
            progress=False,
            on_step=lambda _, t: totals.append(t.total.item()),
        )
        with open(tmp_path / name / "log.csv") as f:
            rows = list(csv.DictReader(f))
        return rows, totals, evaluate(trained, dataset)["pose_still_translation_m"]

    rows, totals, with_pairs = run(True)
    assert len(rows) == len(totals) == 8
    for row, total in zip(rows, totals, strict=True):
        assert float(row["still"]) > 0
        expected = total + config.loss.velocity_weight * float(row["still"])
        assert float(row["loss"]) == pytest.approx(expected, rel=1e-5)
    rows, totals, without = run(False)
    assert [float(r["still"]) for r in rows] == [0.0] * 8
    assert [float(r["loss"]) for r in rows] == pytest.approx(totals, rel=1e-6)
    assert with_pairs < 0.85 * without, (with_pairs, without)


@pytest.mark.heavy
def test_a_run_written_before_still_pairs_resumes_with_the_column_empty(
    one_epoch: Run, two_epochs: Run, tmp_path: Path
) -> None:
    import csv
    import json

    from covio.pretrain import LOG_FIELDS

    run = one_epoch.copy_to(tmp_path / "run")
    # Make it look like a run written before the setting and the log column existed.
    config = json.loads((run / "config.json").read_text())
    del config["still_pairs"]
    (run / "config.json").write_text(json.dumps(config))
    with open(run / "log.csv", newline="") as f:
        old_rows = list(csv.DictReader(f))
    old_fields = [k for k in LOG_FIELDS if k != "still"]
    with open(run / "log.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, old_fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(old_rows)
    nets = pretrain(dataclasses.replace(TINY, epochs=2), run, resume=True, progress=False)
    _assert_same_weights(two_epochs.weights, _weights(nets))  # as if it had not stopped
    with open(run / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == LOG_FIELDS
    assert [r["epoch"] for r in rows] == ["1", "1", "2", "2"]
    assert [r["still"] for r in rows] == ["", "", "0.0", "0.0"]
    assert [r["loss"] for r in rows[:2]] == [r["loss"] for r in old_rows]


@pytest.mark.heavy
def test_a_run_from_shipped_records_which_file_that_was(one_epoch: Run, tmp_path: Path) -> None:
    import json

    from covio.pretrained import SHIPPED

    config = dataclasses.replace(
        TINY, init_from="shipped", max_steps_per_epoch=1, backbone="resnet18"
    )
    pretrain(config, tmp_path / "run", progress=False)
    meta = json.loads((tmp_path / "run" / "checkpoints" / "epoch_001" / "covio.json").read_text())
    assert meta["metadata"]["init_from_file"] == SHIPPED
    plain = json.loads((one_epoch.path / "checkpoints" / "epoch_001" / "covio.json").read_text())
    assert "init_from_file" not in plain["metadata"]


def test_motion_bins_by_hand() -> None:
    from covio.pretrain.data import motion_bin

    # speed edges 0.3 / 0.8 / 1.5 / 2.5 m, turn edges 0.3 / 1 / 2.5 degrees: 5 × 4 bins
    assert motion_bin(0.1, None) == 0 and motion_bin(0.1, 0.1) == 0
    assert motion_bin(0.3, 0.0) == 4  # an edge belongs to the bin above it
    assert motion_bin(1.0, 3.0) == 2 * 4 + 3
    assert motion_bin(3.0, 0.5) == 4 * 4 + 1


def test_balanced_order_gives_every_occupied_bin_an_equal_share() -> None:
    from covio.pretrain.data import balanced_order

    bins = [3] * 90 + [7] * 10  # a common bin and a rare one
    order = balanced_order(bins, 2000, seed=1)
    assert len(order) == 2000 and order == balanced_order(bins, 2000, seed=1)
    assert order != balanced_order(bins, 2000, seed=2)
    rare = [i for i in order if i >= 90]
    assert 0.45 < len(rare) / len(order) < 0.55  # uniform over the two bins, not 10 %
    # a bin's triplets in shuffled cycles: every 10 draws of the rare bin are all of its 10
    for start in range(0, len(rare) - 9, 10):
        assert sorted(rare[start : start + 10]) == list(range(90, 100))
    assert balanced_order([], 5, seed=0) == []


def test_a_weaker_balance_keeps_part_of_each_bins_share() -> None:
    from covio.pretrain.data import balanced_order

    bins = [3] * 90 + [7] * 10
    share = {}
    for strength in (0.0, 0.5, 1.0):
        order = balanced_order(bins, 4000, seed=3, strength=strength)
        assert len(order) == 4000
        share[strength] = sum(i >= 90 for i in order) / len(order)
    # n_b ** (1 - s): 10 / 100 at 0; sqrt(10) / (sqrt(10) + sqrt(90)) = 0.25 at 0.5; 0.5 at 1
    assert share[0.0] == pytest.approx(0.10, abs=0.02)
    assert share[0.5] == pytest.approx(0.25, abs=0.02)
    assert share[1.0] == pytest.approx(0.50, abs=0.025)
    assert balanced_order(bins, 50, seed=1) == balanced_order(bins, 50, seed=1, strength=1.0)
    with pytest.raises(ValueError, match="strength must be in"):
        balanced_order(bins, 5, seed=0, strength=1.5)
    with pytest.raises(ValueError, match="only with balance='motion'"):
        PretrainConfig(balance_strength=0.5)
    with pytest.raises(ValueError, match=r"balance_strength must be in \[0, 1\]"):
        PretrainConfig(balance="motion", balance_strength=-0.1)


def _turning_sequence(gyro: bool, poses: bool):  # type: ignore[no-untyped-def]
    """10 Hz, 5 m/s, a constant turn of 0.2 rad/s about the camera's y axis (yaw)."""
    from covio.data.frame import Frame, FrameList, Imu
    from covio.inertial import so3_exp

    omega = np.array([0.0, 0.2, 0.0])
    K = np.array([[50.0, 0, 32], [0, 50.0, 32], [0, 0, 1]])
    rng = np.random.default_rng(0)
    frames = []
    for i in range(8):
        t = i / 10
        ts = t - np.arange(10)[::-1] / 100 if i else np.array([0.0])
        imu = Imu(ts, np.full(ts.size, 5.0), np.tile(omega, (ts.size, 1)) if gyro else None)
        pose = np.eye(4)
        pose[:3, :3] = so3_exp(omega * t)
        pose[:3, 3] = [0.0, 0.0, 5.0 * t]
        image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        frames.append(Frame(image, t, K, imu, pose=pose if poses else None))
    return FrameList(frames, "turning")


def test_the_triplets_motion_bins_take_the_turn_from_the_gyro_or_the_poses() -> None:
    from covio.pretrain import TripletDataset
    from covio.pretrain.data import motion_bin

    turn = np.degrees(0.2 * 0.1)  # 1.15 degrees per pair: the 1–2.5 bin
    for gyro, poses in ((True, False), (False, True), (True, True)):
        dataset = TripletDataset([_turning_sequence(gyro, poses)], 64, 64)
        assert len(dataset) == 6
        for triplet in dataset.triplets:
            assert triplet.turn_deg == pytest.approx(turn, rel=1e-6)
        assert dataset.motion_bins == [motion_bin(0.5, turn)] * 6 == [1 * 4 + 2] * 6
    unknown = TripletDataset([_turning_sequence(False, False)], 64, 64)
    assert {t.turn_deg for t in unknown.triplets} == {None}
    assert unknown.motion_bins == [1 * 4 + 0] * 6


def test_a_balanced_run_trains_and_refuses_an_unknown_balance(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import covio.pretrain.loop as loop

    drawn: list[tuple[int, int, float]] = []
    real = loop.balanced_order

    def recorded(bins, count, seed, strength):  # type: ignore[no-untyped-def]
        drawn.append((len(bins), count, strength))
        return real(bins, count, seed, strength)

    monkeypatch.setattr(loop, "balanced_order", recorded)
    config = dataclasses.replace(TINY, balance="motion", balance_strength=0.5)
    nets = pretrain(config, tmp_path / "run", progress=False)
    # the epoch's order came from the balanced draw, one bin per triplet, as many draws
    assert len(drawn) == config.epochs and all(n == count > 0 for n, count, _ in drawn)
    assert {strength for _, _, strength in drawn} == {0.5}
    assert all(torch.isfinite(v).all() for v in nets.state_dict().values() if v.is_floating_point())
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["balance"] == "motion" and stored["balance_strength"] == 0.5
    with pytest.raises(ValueError, match="balance: one of"):
        PretrainConfig(balance="speed")
