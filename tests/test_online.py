"""The online learner: frozen parts stay bit-identical, gating, optimised == straightforward,
modes, non-finite updates, exact state round trip; ``covio adapt`` resumes after a kill."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.data.frame import Frame, Imu
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import save_checkpoint
from covio.online import Learner, OnlineConfig, buffer_feature
from covio.replay import ReplayConfig
from covio.synth import SyntheticSequence
from helpers.images import assert_figure_png
from helpers.online import assert_same_run_up_to_rounding, run_learner

H = W = 64  # the smallest resolution the networks accept


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def networks() -> Networks:
    torch.manual_seed(0)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny"))


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    seq = SyntheticSequence("forest_road", frames=6, height=H, width=W, seed=1)
    return [seq[i] for i in range(len(seq))]


# Threshold above 1: every triplet enters the buffer, so replay is exercised at once.
FAST = OnlineConfig(update_cycles=2, replay=ReplayConfig(threshold=1.01))


def test_frozen_parts_bit_identical_decoders_change(networks, frames):
    nets = copy.deepcopy(networks)
    before = {k: v.clone() for k, v in nets.state_dict().items()}
    _, results = run_learner(nets, frames, FAST)
    assert sum(r.adapted for r in results) == len(frames) - 2
    after = nets.state_dict()
    for key, value in before.items():
        same = torch.equal(value, after[key])
        if key.startswith(("depth_encoder.", "pose_encoder.")) or "bn" in key:
            assert same, f"{key} changed"
    for part in ("depth_decoder", "pose_decoder"):
        changed = [k for k in before if k.startswith(part) and not torch.equal(before[k], after[k])]
        assert changed, f"{part} did not learn"
    bn = [m for m in nets.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bn and all(not m.training for m in bn)
    assert all(not p.requires_grad for m in bn for p in m.parameters())


def test_frozen_depth_stages_keep_their_weights_and_the_rest_steps_as_before(networks, frames):
    """With the low-resolution depth stages frozen, the first update of every other weight is
    the paper learner's: backpropagation to a later layer does not pass the earlier ones, and
    Adam's first step depends on the gradient alone."""
    config = OnlineConfig(update_cycles=1, batch_size=1)
    frozen = dataclasses.replace(config, frozen_depth_stages=2)
    source = {k: v.clone() for k, v in networks.state_dict().items()}
    results = {}
    for name, cfg in (("paper", config), ("frozen", frozen)):
        nets = copy.deepcopy(networks)
        learner = Learner(nets, cfg)
        learner.begin_sequence("s")
        steps = [learner.step(f, i) for i, f in enumerate(frames[:3])]
        assert [s.adapted for s in steps] == [False, False, True] and learner.updates == 1
        results[name] = (nets.state_dict(), len(learner.parameters), steps[-1].losses)
    (paper, n_paper, loss_paper), (after, n_frozen, loss_frozen) = (
        results["paper"],
        results["frozen"],
    )
    assert n_frozen == n_paper - 8  # upconv_4_0/1, upconv_3_0/1: a weight and a bias each
    assert loss_frozen == pytest.approx(loss_paper, rel=1e-6)  # the same forward pass
    for key, value in after.items():
        if key.startswith(("depth_decoder.upconv_4_", "depth_decoder.upconv_3_")):
            assert torch.equal(value, source[key]), key
        elif key.startswith(("depth_decoder.", "pose_decoder.")):
            assert not torch.equal(value, source[key]), key
            torch.testing.assert_close(value, paper[key], rtol=1e-5, atol=1e-7, msg=key)
    with pytest.raises(ValueError, match=r"frozen_depth_stages must be an integer in 0\.\.5"):
        OnlineConfig(frozen_depth_stages=6)


@pytest.mark.heavy
def test_optimised_equals_straightforward(networks, frames):
    # The straightforward path recomputes everything every cycle and takes the loss in its
    # reference formulation (pooling box means, one scale after the other); the optimised one
    # computes the encoders and the loss context once per frame and fuses the scales. Same
    # numbers up to float rounding: the box means sum in another order.
    outputs = []
    for straightforward in (False, True):
        nets = copy.deepcopy(networks)
        config = OnlineConfig(
            update_cycles=2, replay=ReplayConfig(threshold=1.01), straightforward=straightforward
        )
        _, results = run_learner(nets, frames, config)
        outputs.append((nets.state_dict(), [r.pose for r in results], results))
    assert max(r.replay_samples for r in outputs[0][2]) == 2  # b - 1 replay samples were used
    assert sum(r.adapted for r in outputs[0][2]) >= 3
    assert_same_run_up_to_rounding(outputs[0], outputs[1], networks.state_dict())


@pytest.mark.heavy
def test_channels_last_equals_contiguous_up_to_rounding(networks, frames):
    outputs = []
    for channels_last in (True, False):
        nets = copy.deepcopy(networks)
        config = OnlineConfig(
            update_cycles=2, replay=ReplayConfig(threshold=1.01), channels_last=channels_last
        )
        _, results = run_learner(nets, frames[:5], config)
        outputs.append((nets.state_dict(), [r.pose for r in results], results))
    assert nets.depth_decoder.upconv_4_0.conv.conv.weight.is_contiguous()
    assert_same_run_up_to_rounding(outputs[0], outputs[1], networks.state_dict())


@pytest.mark.heavy
def test_micro_batches_equal_the_whole_batch_up_to_rounding(networks, frames):
    # Batch norm is frozen, so one sample per forward/backward with accumulated gradients is
    # the same update as the whole batch at once.
    outputs = []
    for micro in (1, None):
        nets = copy.deepcopy(networks)
        config = OnlineConfig(
            update_cycles=2, replay=ReplayConfig(threshold=1.01), micro_batch_size=micro
        )
        _, results = run_learner(nets, frames, config)
        outputs.append((nets.state_dict(), [r.pose for r in results], results))
    assert max(r.replay_samples for r in outputs[0][2]) == 2
    assert_same_run_up_to_rounding(outputs[0], outputs[1], networks.state_dict())
    with pytest.raises(ValueError, match="micro_batch_size"):
        OnlineConfig(micro_batch_size=0)
    with pytest.raises(ValueError, match="micro_batch_size"):
        OnlineConfig(micro_batch_size="some")  # type: ignore[arg-type]
    # the default: one sample at a time on the CPU from 640×192 up (smaller images and a GPU
    # take the whole batch)
    assert OnlineConfig().micro_batch_size == "auto"
    assert Learner(copy.deepcopy(networks), OnlineConfig()).micro_batch_size is None
    large = Networks(ModelConfig(height=192, width=640))
    assert Learner(large, OnlineConfig()).micro_batch_size == 1
    whole = Learner(copy.deepcopy(networks), OnlineConfig(micro_batch_size=None))
    assert whole.micro_batch_size is None


def _posenet_by_hand(
    source: Networks, pose_decoder: dict[str, torch.Tensor], earlier: Frame, later: Frame
) -> np.ndarray:
    """``T_later_earlier`` from a fresh PoseNet forward: the source's (frozen) pose encoder with
    the given pose-decoder weights, on the two frames (already at network resolution)."""
    from covio.geometry import pose_vector_to_matrix

    nets = copy.deepcopy(source).eval()
    nets.pose_decoder.load_state_dict(pose_decoder)

    def tensor(frame: Frame) -> torch.Tensor:
        assert frame.image.shape == (H, W, 3)
        return torch.from_numpy(frame.image.copy()).permute(2, 0, 1)[None].float() / 255.0

    with torch.no_grad():
        axis_angle, translation = nets.pose(tensor(earlier), tensor(later))
    return pose_vector_to_matrix(axis_angle.double(), translation.double())[0].numpy()


def test_output_pose_is_posenet_with_the_documented_weights(networks, frames):
    """``last_cycle``: the current pair's pose with the weights after c − 1 of this frame's
    updates; ``after_update``: after all c; ``before_update``: before any of them. Each checked
    against a PoseNet forward of its own with the pose-decoder weights recorded after every
    optimiser step."""
    poses, snapshots = {}, {}
    for pose_from in ("last_cycle", "after_update", "before_update"):
        config = OnlineConfig(
            update_cycles=2, replay=ReplayConfig(threshold=1.01), pose_from=pose_from
        )
        learner = Learner(copy.deepcopy(networks), config)
        recorded: list[dict[str, torch.Tensor]] = []
        step = learner.optimizer.step

        def recording_step(*args, _step=step, _learner=learner, _recorded=recorded, **kwargs):
            out = _step(*args, **kwargs)
            _recorded.append(copy.deepcopy(_learner.nets.pose_decoder.state_dict()))
            return out

        learner.optimizer.step = recording_step  # type: ignore[method-assign]
        learner.begin_sequence("test")
        results = [learner.step(f, i) for i, f in enumerate(frames[:4])]
        assert [r.adapted for r in results] == [False, False, True, True]
        assert len(recorded) == 4  # two frames with a triplet, c = 2 updates each
        poses[pose_from], snapshots[pose_from] = [r.pose for r in results], recorded
    source_decoder = networks.pose_decoder.state_dict()
    for pose_from in poses:  # no triplet yet: the source's PoseNet
        expected = _posenet_by_hand(networks, source_decoder, frames[0], frames[1])
        np.testing.assert_allclose(poses[pose_from][1], expected, atol=1e-5, rtol=0)
    # Frame 3, c = 2: last_cycle saw its first update (snapshot 2 of 4), after_update both.
    last = _posenet_by_hand(networks, snapshots["last_cycle"][2], frames[2], frames[3])
    np.testing.assert_allclose(poses["last_cycle"][3], last, atol=1e-5, rtol=0)
    after = _posenet_by_hand(networks, snapshots["after_update"][3], frames[2], frames[3])
    np.testing.assert_allclose(poses["after_update"][3], after, atol=1e-5, rtol=0)
    # before_update: frame 2 with the source's weights, frame 3 with frame 2's two updates.
    first = _posenet_by_hand(networks, source_decoder, frames[1], frames[2])
    np.testing.assert_allclose(poses["before_update"][2], first, atol=1e-5, rtol=0)
    before = _posenet_by_hand(networks, snapshots["before_update"][1], frames[2], frames[3])
    np.testing.assert_allclose(poses["before_update"][3], before, atol=1e-5, rtol=0)
    # The modes ran the same updates; only the pose's forward pass differs.
    for other in ("after_update", "before_update"):
        for key, value in snapshots["last_cycle"][3].items():
            torch.testing.assert_close(value, snapshots[other][3][key])
    assert np.abs(poses["last_cycle"][3] - poses["after_update"][3]).max() > 1e-4


def _moving_frames(speeds_mps: list[float], rate_hz: float = 10.0) -> list[Frame]:
    rng = np.random.default_rng(0)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 31.5], [0, 0, 1]])
    return [
        Frame(
            rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
            i / rate_hz,
            K,
            Imu.constant_speed(i / rate_hz, s),
        )
        for i, s in enumerate(speeds_mps)
    ]


def test_gating_by_imu_distance(networks):
    # 1 m/s at 10 Hz: 0.1 m per frame, so every second frame is kept (0.2 m).
    frames = _moving_frames([1.0] * 9)
    learner, results = run_learner(copy.deepcopy(networks), frames, FAST)
    assert [r.kept for r in results] == [True, False] * 4 + [True]
    np.testing.assert_allclose([r.distance_m for r in results[1:]], [0.1, 0.2] * 4, atol=1e-9)
    # Skipped frames hold the last kept pose; the triplet distances are the carried-over ones.
    for previous, skipped in zip(results[::2], results[1::2], strict=False):
        np.testing.assert_array_equal(previous.T_world_cam, skipped.T_world_cam)
        assert not skipped.adapted and not skipped.losses
    assert [r.adapted for r in results if r.kept] == [False, False, True, True, True]
    for sample in learner.buffer.samples():
        np.testing.assert_allclose(sample.distances_m, [0.2, 0.2], atol=1e-9)
        assert sample.images.shape == (3, H, W, 3)


def test_only_source_and_no_replay_modes(networks, frames):
    nets = copy.deepcopy(networks)
    before = {k: v.clone() for k, v in nets.state_dict().items()}
    learner, results = run_learner(nets, frames, OnlineConfig(adapt=False))
    assert all(torch.equal(v, nets.state_dict()[k]) for k, v in before.items())
    assert len(learner.buffer) == 0 and not any(r.adapted for r in results)
    # Only-source poses are PoseNet's on consecutive kept frames.
    with torch.no_grad():
        from covio.batch import image_to_tensor

        a, b = (image_to_tensor(f.image)[None] for f in frames[2:4])
        axis_angle, translation = nets.pose(a, b)
    from covio.geometry import pose_vector_to_matrix

    expected = pose_vector_to_matrix(axis_angle.double(), translation.double())[0].numpy()
    np.testing.assert_allclose(results[3].pose, expected, atol=1e-12)

    learner, results = run_learner(
        copy.deepcopy(networks), frames, OnlineConfig(batch_size=1, update_cycles=1)
    )
    assert len(learner.buffer) == 0 and all(r.replay_samples == 0 for r in results)
    assert sum(r.adapted for r in results) == len(frames) - 2


def test_fifo_buffer_and_size(networks, frames):
    config = OnlineConfig(
        update_cycles=1, replay=ReplayConfig(max_size=2, threshold=1.01, policy="fifo")
    )
    learner, results = run_learner(copy.deepcopy(networks), frames, config)
    assert len(learner.buffer) == 2
    assert learner.buffer.keys() == ["test/3", "test/4"]  # keys name the centre frame
    assert results[-1].evicted == ["test/2"]


def test_buffer_feature_is_normalised_pooled_map():
    x = torch.rand(2, 512, 2, 2)
    f = buffer_feature(x)
    torch.testing.assert_close(f.norm(dim=1), torch.ones(2))
    torch.testing.assert_close(f, torch.nn.functional.normalize(x.mean((2, 3)), dim=1))


def test_nonfinite_loss_skips_update(networks, frames, monkeypatch):
    import covio.online as online

    real = online.self_supervised_loss
    calls = [0]

    def poisoned(*args, **kwargs):
        terms = real(*args, **kwargs)
        calls[0] += 1
        if calls[0] == 1:
            terms.total = terms.total * float("nan")
        return terms

    monkeypatch.setattr(online, "self_supervised_loss", poisoned)
    nets = copy.deepcopy(networks)
    before = {k: v.clone() for k, v in nets.state_dict().items()}
    learner = Learner(nets, OnlineConfig(update_cycles=1, batch_size=1))
    learner.begin_sequence("s")
    results = [learner.step(f, i) for i, f in enumerate(frames[:3])]
    assert results[2].nonfinite_updates == 1 and learner.updates == 0
    assert all(torch.equal(v, nets.state_dict()[k]) for k, v in before.items())
    assert np.all(np.isfinite(results[2].T_world_cam))
    result = learner.step(frames[3], 3)  # the next frame updates normally
    assert result.nonfinite_updates == 0 and learner.updates == 1


@pytest.mark.heavy
def test_state_round_trip_continues_exactly(networks, frames, tmp_path):
    # One run through all frames; its state after frame 2 (weights, optimiser, buffer copied
    # to another folder), loaded into a new learner, continues it bit for bit.
    reference = Learner(copy.deepcopy(networks), FAST)
    reference.begin_sequence("test")
    results = [reference.step(f, i) for i, f in enumerate(frames[:3])]
    state = copy.deepcopy(reference.state_dict())
    buffer = reference.buffer.copy_to(tmp_path / "buffer")
    results += [reference.step(f, i) for i, f in enumerate(frames[3:], start=3)]
    assert len(buffer) == 1 and len(reference.buffer) == 4  # the copy is not the live buffer
    resumed = Learner(copy.deepcopy(networks), FAST, buffer)
    resumed.load_state_dict(state, previous_frame=frames[2])
    rest = [resumed.step(f, i) for i, f in enumerate(frames[3:], start=3)]
    for a, b in zip(results[3:], rest, strict=True):
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        assert a.losses == b.losses
    for key, value in reference.nets.state_dict().items():
        assert torch.equal(value, resumed.nets.state_dict()[key]), key


# ---------------------------------------------------------------- covio adapt: kill and resume
def _adapt_argv(ckpt: Path, run: Path) -> list[str]:
    return [
        "adapt",
        "--checkpoint",
        str(ckpt),
        "--out",
        str(run),
        "--save-every",
        "2",
        "--update-cycles",
        "1",
        "--threshold",
        "1.01",
        "--lengths",
        "1,2",
        "--no-progress",
        "--no-weights",
        "synth:forest_road:seed=1:frames=8",
        "synth:snowy_road:seed=2:frames=8",
    ]


@pytest.mark.slow
def test_adapt_resumes_after_kill(networks, tmp_path, capsys):
    from covio.cli import main

    # The reference, the resumed run and the refused one in this process (one torch thread,
    # as the killed process); only the run to kill is a process of its own.
    ckpt = save_checkpoint(networks, tmp_path / "ckpt")
    reference = tmp_path / "reference"
    assert main(_adapt_argv(ckpt, reference)) == 0

    run = tmp_path / "run"
    current = run / "state" / "current.json"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    command = [str(Path(sys.executable).parent / "covio"), *_adapt_argv(ckpt, run)]
    process = subprocess.Popen(command, env=env, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    # Kill mid-way through the second sequence, after at least one commit inside it.
    while time.monotonic() < deadline and process.poll() is None:
        if current.is_file():
            state = json.loads(current.read_text())
            if state["sequence"] == 1 and state["next_frame"] >= 2:
                break
        time.sleep(0.05)
    assert process.poll() is None, "the run finished before it could be killed"
    process.send_signal(signal.SIGKILL)
    process.wait()
    first = run / "00_forest_road_s1" / "trajectory_kitti.txt"
    finished_at = first.stat().st_mtime_ns
    buffer_keys = json.loads((run / "state" / "current.json").read_text())
    assert buffer_keys["finished"] == ["00_forest_road_s1"]

    assert main(_adapt_argv(ckpt, run)) == 0
    assert first.stat().st_mtime_ns == finished_at  # the finished sequence was not repeated
    for folder in ("00_forest_road_s1", "01_snowy_road_s2"):
        for name in ("trajectory_kitti.txt", "trajectory_tum.txt", "gt_kitti.txt"):
            assert (run / folder / name).read_text() == (reference / folder / name).read_text()
        ours = json.loads((run / folder / "buffer" / "index.json").read_text())
        theirs = json.loads((reference / folder / "buffer" / "index.json").read_text())
        assert [s["key"] for s in ours["samples"]] == [s["key"] for s in theirs["samples"]]
        log = (run / folder / "log.csv").read_text().splitlines()
        assert len(log) == 1 + 8 and log[0].startswith("frame,kept,adapted")
    metrics = json.loads((run / "01_snowy_road_s2" / "metrics.json").read_text())
    assert metrics["frames"] == 8 and "t_err_percent" in metrics

    # A different command on the same run directory is refused.
    other = _adapt_argv(ckpt, run)
    other[other.index("--update-cycles") + 1] = "2"
    capsys.readouterr()
    try:
        status = main(other)
    except ValueError as error:  # not (yet) a one-line user error: the process's traceback
        message = str(error)
    else:
        assert status != 0
        message = capsys.readouterr().err
    assert "holds a run with a different online" in message, message


def test_covz_round_trip(networks, tmp_path):
    from covio.pretrained import load_covz, save_covz

    path = save_covz(networks, tmp_path / "m.covz", {"made_by": "test"}, preset=None)
    loaded = load_covz(path)
    for key, value in networks.state_dict().items():
        other = loaded.state_dict()[key]
        assert other.dtype == value.dtype and other.shape == value.shape
        if value.is_floating_point():
            torch.testing.assert_close(other, value.half().float(), rtol=0, atol=0)
        else:
            assert torch.equal(other, value)


@pytest.mark.heavy
def test_shipped_model_is_small_and_loads():
    import covio.pretrained
    from covio.pretrained import SHIPPED, load_shipped, shipped_metadata

    size = (Path(covio.pretrained.__file__).parent / SHIPPED).stat().st_size
    assert size <= 50 * 1024**2
    nets = load_shipped()
    metadata = shipped_metadata()
    # The file's recipe is the recipe of the networks it holds, trained with still pairs (the
    # PretrainConfig docstring says so).
    top = metadata["pretrain"]
    assert (top["height"], top["width"]) == (nets.config.height, nets.config.width)
    assert top["backbone"] == nets.config.backbone and top["still_pairs"] is True
    # Fine-tuned in stages; the file keeps each stage's recipe, back to the first one: each
    # stage starts from the next one down the chain, the last one from scratch.
    stages = [metadata]
    while "init_from_model" in stages[-1]:
        start = stages[-1]["init_from_model"]
        assert start["metadata"] is not None, "a stage's start without its recipe"
        stages.append(start["metadata"])
    assert len(stages) >= 2 and stages[-1]["pretrain"].get("init_from") is None
    for stage, below in itertools.pairwise(stages):
        recipe, start = stage["pretrain"], stage["init_from_model"]
        if recipe.get("init_from") == "shipped":  # the file that shipped then
            assert start["file"].endswith(".covz") and start["file"] != SHIPPED
        else:  # a checkpoint of that stage's run, at the epoch that stage ended with
            assert start["checkpoint"] == recipe["init_from"]
            assert start["checkpoint"].endswith(f"epoch_{below['epoch']:03d}")
    for stage in stages:
        recipe = stage["pretrain"]
        assert 1 <= stage["epoch"] <= recipe["epochs"]
        # init_from needs the same architecture; the oldest recipes predate the scales field
        assert recipe["backbone"] == nets.config.backbone
        assert recipe.get("scales") in (None, list(nets.config.scales))
        # the demo's and the experiments' targets stay out of the source set
        assert not {"night_city", "forest_road", "snowy_road"} & set(recipe["domains"])


def test_demo_modes_default_to_the_retaining_learner_and_the_paper_s_on_request():
    from covio.online.defaults import RETENTION_LEARNER, RETENTION_REPLAY
    from covio.runs.demo import DemoSettings, demo_configs

    configs = demo_configs(DemoSettings())
    covio = configs["covio"]
    for key, value in RETENTION_LEARNER.items():
        assert getattr(covio, key) == value, key
    for key, value in RETENTION_REPLAY.items():
        assert getattr(covio.replay, key) == value, key
    assert (covio.batch_size, covio.update_cycles) == (3, 5)
    # the other modes give their poses the same length, nothing else of the default
    assert configs["no-replay"] == OnlineConfig(batch_size=1, update_cycles=5, pose_length="imu")
    assert configs["only-source"] == OnlineConfig(adapt=False, pose_length="imu")
    paper = demo_configs(DemoSettings(paper_settings=True))
    assert paper["covio"] == OnlineConfig(batch_size=3, update_cycles=5)
    assert paper["only-source"] == OnlineConfig(adapt=False)


def test_the_library_s_default_learner_is_the_command_line_s():
    from covio.cli import build_parser
    from covio.cli.options import learner_config
    from covio.online.defaults import retention_online_config

    argv = ["adapt", "synth:sunny_city", "--checkpoint", "shipped", "--out", "x"]
    for mode in ("covio", "no-replay", "only-source"):
        cli = learner_config(build_parser().parse_args([*argv, "--mode", mode]))
        paper = learner_config(
            build_parser().parse_args([*argv, "--mode", mode, "--paper-settings"])
        )
        assert cli == retention_online_config(paper, mode), mode
    assert retention_online_config(OnlineConfig()) == retention_online_config(
        OnlineConfig(), "covio"
    )
    assert retention_online_config(OnlineConfig(), "imu") == OnlineConfig()  # a baseline: none


@pytest.mark.slow
def test_demo_runs(networks, tmp_path):
    from covio.cli import main

    # The demo's layout and numbers, of a 64x64 model (the shipped one: test_shipped_cli.py).
    ckpt = save_checkpoint(networks, tmp_path / "ckpt")
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--frames", "6", "--update-cycles", "1", "--no-progress"]
    assert main([*argv, "--checkpoint", str(ckpt)]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["results"]) == {"only-source", "no-replay", "covio"}
    assert results["resolution"] == [W, H]
    # the results name the model that made them: the checkpoint folder's files, hashed
    from covio.provenance import file_sha256

    hashes = results["provenance"]["model"]["sha256"]
    assert hashes and all(hashes[name] == file_sha256(ckpt / name) for name in hashes)
    for name in ("night_city_s1", "forest_road_s2"):  # 600x500 px, a line for each mode
        assert_figure_png(out / f"trajectory_{name}.png", (600, 500), series=3)
    assert (out / "runs" / "covio" / "01_forest_road_s2" / "trajectory_kitti.txt").is_file()
    # Every mode's sequence folders hold the errors the table shows (one metrics function).
    for mode, cells in results["results"].items():
        folders = sorted((out / "runs" / mode).iterdir())
        assert [f.name for f in folders] == [
            "00_night_city_s1",
            "01_forest_road_s2",
            "02_night_city_s1_after_all",
        ]
        for folder, column in zip(
            folders, ["night_city_s1", "forest_road_s2", "night_city_s1 after all"], strict=True
        ):
            metrics = json.loads((folder / "metrics.json").read_text())
            assert metrics["mode"] == mode and metrics["lengths_m"] == [10.0, 20.0, 30.0, 40.0]
            if cells[column] is None:
                assert "t_err_percent" not in metrics
            else:
                assert [metrics["t_err_percent"], metrics["r_err_deg_per_100m"]] == cells[column]


def test_online_config_round_trips_through_json():
    from covio.losses import LossConfig

    replay = ReplayConfig(
        max_size=None, threshold=0.9, policy="fifo", use_diversity_test=False, max_bytes=5000
    )
    config = OnlineConfig(
        batch_size=2,
        update_cycles=3,
        replay=replay,
        precision="bf16",
        channels_last=False,
        compile_loss=True,
        micro_batch_size=1,
        loss=LossConfig(velocity_weight=0.1),
    )
    data = config.to_dict()
    assert data["replay"] == {
        "max_size": None,
        "threshold": 0.9,
        "policy": "fifo",
        "use_diversity_test": False,
        "max_bytes": 5000,
    }
    assert not {"buffer_size", "threshold", "policy", "max_buffer_bytes"} & set(data)
    assert "scales" not in data["loss"]  # the networks' setting, not the learner's
    assert OnlineConfig.from_dict(data) == config
    assert OnlineConfig.from_dict(json.loads(json.dumps(data))) == config
    assert OnlineConfig.from_dict({}) == OnlineConfig()  # settings added later read as defaults
    assert OnlineConfig.from_dict({"replay": {"threshold": 0.5}}).replay == ReplayConfig(
        threshold=0.5
    )


def test_online_config_reads_the_old_flat_form():
    """run.json files and learner states written before ReplayConfig: flat replay settings,
    and the loss with the networks' scales and depth range (ignored: the networks' win)."""
    old = {
        "adapt": True,
        "batch_size": 2,
        "update_cycles": 3,
        "learning_rate": 1e-4,
        "min_distance_m": 0.2,
        "buffer_size": 7,
        "threshold": 0.9,
        "policy": "reservoir",
        "use_diversity_test": False,
        "max_buffer_bytes": None,
        "jitter_replay": True,
        "seed": 4,
        "loss": {"scales": [0, 1, 2, 3], "min_depth_m": 0.1, "max_depth_m": None},
    }
    config = OnlineConfig.from_dict(json.loads(json.dumps(old)))
    assert config.replay == ReplayConfig(
        max_size=7, threshold=0.9, policy="reservoir", use_diversity_test=False, max_bytes=None
    )
    assert (config.batch_size, config.update_cycles, config.seed) == (2, 3, 4)
    assert config == OnlineConfig(
        batch_size=2,
        update_cycles=3,
        seed=4,
        replay=ReplayConfig(7, 0.9, "reservoir", use_diversity_test=False),
    )
    assert OnlineConfig.from_dict({"buffer_size": None}).replay.max_size is None
    with pytest.raises(ValueError, match="contradicts"):
        OnlineConfig.from_dict({"threshold": 0.9, "replay": {"threshold": 0.5}})
    with pytest.raises(ValueError, match="policy"):
        OnlineConfig.from_dict({"policy": "lifo"})
    with pytest.raises(TypeError, match="ReplayConfig"):
        OnlineConfig(replay={"max_size": 3})  # type: ignore[arg-type]
    buffer = config.make_buffer()
    assert buffer.config == config.replay


def test_the_gradient_check_finds_every_non_finite_value_by_hand():
    from covio.online.cycles import _all_finite

    grads = [torch.randn(40, 3), torch.randn(7), torch.zeros(2, 2, 2)]
    assert _all_finite(grads)
    for bad in (float("nan"), float("inf"), float("-inf")):
        for k in range(3):
            broken = [g.clone() for g in grads]
            broken[k].view(-1)[-1] = bad
            assert not _all_finite(broken), (bad, k)
    # +inf in one tensor and -inf in another do not cancel: each tensor has its own sum
    assert not _all_finite([torch.tensor([float("inf")]), torch.tensor([float("-inf")])])
    # a sum beyond float32's range counts as non-finite (documented: a divergent step)
    assert not _all_finite([torch.full((4,), 3e38)])
    assert _all_finite([torch.full((4,), 3e37)])
