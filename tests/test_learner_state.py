"""The learner's state directory runs no code on load: ``learner.pt`` holds tensors and plain
values (read with ``weights_only=True``), older or foreign files only load when trusted, and
the replay buffer's files are read without pickle."""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from covio.data.frame import Frame
from covio.errors import CovioError
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import save_checkpoint
from covio.online import Learner, LearnerStateError, OnlineConfig, StepResult
from covio.replay import ReplayBuffer, ReplayBufferError, ReplayConfig, read_buffer
from covio.synth import SyntheticSequence

H = W = 64  # the smallest images the networks take: each test takes a few seconds
pytestmark = pytest.mark.usefixtures("one_torch_thread")
# Threshold above 1: every triplet enters the buffer, so the buffer is saved non-empty.
FAST = OnlineConfig(update_cycles=1, replay=ReplayConfig(threshold=1.01))


@pytest.fixture(scope="module")
def networks() -> Networks:
    torch.manual_seed(0)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny"))


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    seq = SyntheticSequence("forest_road", frames=6, height=H, width=W, seed=1)
    return [seq[i] for i in range(len(seq))]


@pytest.fixture(scope="module")
def saved(
    networks: Networks, frames: list[Frame], tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, list[StepResult], dict[str, torch.Tensor]]:
    """A learner saved after 4 frames; what the uninterrupted learner did with frames 4 and 5
    and its weights after them."""
    reference = Learner(copy.deepcopy(networks), FAST)
    reference.begin_sequence("s")
    expected = [reference.step(f, i) for i, f in enumerate(frames)]
    first = Learner(copy.deepcopy(networks), FAST)
    first.begin_sequence("s")
    for i, f in enumerate(frames[:4]):
        first.step(f, i)
    directory = tmp_path_factory.mktemp("learner") / "state"
    first.save(directory)
    return directory, expected[4:], reference.nets.state_dict()


def _continue(learner: Learner, frames: list[Frame]) -> list[StepResult]:
    return [learner.step(f, i) for i, f in enumerate(frames[4:], start=4)]


def _assert_same(
    expected: list[StepResult], got: list[StepResult], weights: dict, learner: Learner
) -> None:
    for a, b in zip(expected, got, strict=True):
        assert (a.kept, a.distance_m, a.added) == (b.kept, b.distance_m, b.added)
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        assert a.losses == b.losses
    for key, value in weights.items():
        assert torch.equal(value, learner.nets.state_dict()[key]), key


def _numpy_layout(state: dict[str, Any]) -> dict[str, Any]:
    """The layout written before format 3: numpy arrays for the images, intrinsics, the
    trajectory pose and the gate's IMU samples; version 2."""
    old = dict(state, version=2)
    old["history"] = [
        dict(h, image=h["image"].numpy(), intrinsics=h["intrinsics"].numpy())
        for h in state["history"]
    ]
    old["T_world_cam"] = state["T_world_cam"].numpy()
    previous = state["gate"]["previous"]
    old["gate"] = dict(
        state["gate"],
        previous=dict(
            previous,
            imu_timestamps_s=previous["imu_timestamps_s"].numpy(),
            imu_speed_mps=previous["imu_speed_mps"].numpy(),
        ),
    )
    return old


def _copy_state(directory: Path, target: Path) -> Path:
    import shutil

    shutil.copytree(directory, target)
    return target


class _Marker:
    """Unpickling this creates ``path``: what a hostile state file could do."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (str(self.path), "w"))


# ---------------------------------------------------------------- the safe format
def test_saved_state_is_tensors_and_plain_values_and_continues_exactly(
    networks: Networks, frames: list[Frame], saved: tuple
) -> None:
    directory, expected, weights = saved
    state = torch.load(directory / "learner.pt", weights_only=True)
    assert state["version"] == Learner.STATE_VERSION == 3
    assert state["history"][0]["image"].dtype == torch.uint8
    assert state["T_world_cam"].dtype == torch.float64

    def plain(value: Any) -> bool:
        if isinstance(value, dict):
            return all(plain(v) for v in value.values())
        if isinstance(value, list | tuple):
            return all(plain(v) for v in value)
        return value is None or isinstance(value, torch.Tensor | bool | int | float | str)

    assert plain(state)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a safe file loads without a warning
        resumed = Learner.load(directory, copy.deepcopy(networks))
    assert resumed.config == FAST and resumed.frames_seen == 4
    _assert_same(expected, _continue(resumed, frames), weights, resumed)


def test_state_dict_round_trips_in_memory(networks: Networks, frames: list[Frame]) -> None:
    learner = Learner(copy.deepcopy(networks), FAST)
    learner.begin_sequence("s")
    for i, f in enumerate(frames[:3]):
        learner.step(f, i)
    state = learner.state_dict()
    other = Learner(copy.deepcopy(networks), FAST)
    other.load_state_dict(copy.deepcopy(state))
    assert other.history == learner.history
    np.testing.assert_array_equal(other.T_world_cam, learner.T_world_cam)
    assert isinstance(other.T_world_cam, np.ndarray) and other._history[0].image.dtype == np.uint8


# ---------------------------------------------------------------- refused without trust
def test_a_pickle_that_runs_code_is_refused_and_runs_nothing(
    networks: Networks, saved: tuple, tmp_path: Path
) -> None:
    directory = _copy_state(saved[0], tmp_path / "state")
    marker = tmp_path / "marker"
    state = torch.load(directory / "learner.pt", weights_only=True)
    state["sequence_name"] = _Marker(marker)
    torch.save(state, directory / "learner.pt")
    with pytest.raises(LearnerStateError) as caught:
        Learner.load(directory, copy.deepcopy(networks))
    message = str(caught.value)
    assert str(directory / "learner.pt") in message and "--trust-state" in message
    assert "trust where it came from" in message
    assert isinstance(caught.value, CovioError) and isinstance(caught.value, ValueError)
    assert not marker.exists()


def test_an_old_numpy_state_is_refused_then_loads_when_trusted(
    networks: Networks, frames: list[Frame], saved: tuple, tmp_path: Path
) -> None:
    directory, expected, weights = saved
    directory = _copy_state(directory, tmp_path / "old")
    state = torch.load(directory / "learner.pt", weights_only=True)
    torch.save(_numpy_layout(state), directory / "learner.pt")
    with pytest.raises(LearnerStateError, match="--trust-state") as caught:
        Learner.load(directory, copy.deepcopy(networks))
    assert str(directory / "learner.pt") in str(caught.value)
    with pytest.warns(UserWarning, match="full unpickler") as record:
        resumed = Learner.load(directory, copy.deepcopy(networks), trust_state=True)
    assert str(directory / "learner.pt") in str(record[0].message)
    _assert_same(expected, _continue(resumed, frames), weights, resumed)
    # Saved again, it is in the safe format.
    resumed.save(tmp_path / "again")
    assert torch.load(tmp_path / "again" / "learner.pt", weights_only=True)["version"] == 3


@pytest.mark.parametrize("damage", ["garbage", "truncated", "newer", "incomplete", "not_a_dict"])
def test_a_bad_state_file_is_one_error_naming_it(
    networks: Networks, saved: tuple, tmp_path: Path, damage: str
) -> None:
    directory = _copy_state(saved[0], tmp_path / "state")
    path = directory / "learner.pt"
    state = torch.load(path, weights_only=True)
    if damage == "garbage":
        path.write_bytes(b"not a torch file")
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "newer":
        torch.save(dict(state, version=99), path)
    elif damage == "incomplete":
        del state["optimizer"]
        torch.save(state, path)
    else:
        torch.save([1, 2, 3], path)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with pytest.raises(LearnerStateError) as caught:
            Learner.load(directory, copy.deepcopy(networks), trust_state=True)
    assert str(path) in str(caught.value)
    assert not seen  # each fails before any unpickling that could run code
    if damage == "newer":
        assert "99" in str(caught.value)
    if damage == "incomplete":
        assert "optimizer" in str(caught.value)


def test_a_missing_state_names_the_file(networks: Networks, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no saved learner state") as caught:
        Learner.load(tmp_path / "nothing", networks)
    assert caught.value.filename == str(tmp_path / "nothing" / "learner.pt")


# ---------------------------------------------------------------- the run layer passes it on
@pytest.mark.slow
def test_adapt_run_resumes_an_old_state_only_when_trusted(
    networks: Networks, tmp_path: Path
) -> None:
    from covio.runs import AdaptRun

    ckpt = save_checkpoint(networks, tmp_path / "ckpt")
    specs = ["synth:forest_road:seed=1:frames=4"]

    def run(**kwargs: Any) -> AdaptRun:
        return AdaptRun(tmp_path / "run", ckpt, specs, FAST, lengths_m=(1.0,), **kwargs)

    folders = run(save_weights=False).run(progress=False)
    (state_file,) = (tmp_path / "run" / "state").glob("gen-*/learner/learner.pt")
    state = torch.load(state_file, weights_only=True)
    torch.save(_numpy_layout(state), state_file)
    # A finished run resumes from its last state too (and has nothing left to do).
    with pytest.raises(LearnerStateError, match="--trust-state") as caught:
        run(save_weights=False).run(progress=False)
    assert str(state_file) in str(caught.value)
    with pytest.warns(UserWarning, match="full unpickler"):
        again = run(save_weights=False, trust_state=True).run(progress=False)
    assert again == folders


# ---------------------------------------------------------------- the buffer's files
def test_buffer_arrays_are_read_without_pickle(saved: tuple, tmp_path: Path) -> None:
    directory = _copy_state(saved[0], tmp_path / "state") / "buffer"
    assert len(ReplayBuffer.load(directory)) > 0
    marker = tmp_path / "marker"
    with np.load(directory / "selector.npz") as stored:
        arrays = {name: stored[name] for name in stored.files}
    hostile = np.empty(1, dtype=object)
    hostile[0] = _Marker(marker)
    arrays["features"] = hostile
    np.savez(directory / "selector.npz", **arrays)
    with pytest.raises(ReplayBufferError, match="refused") as caught:
        ReplayBuffer.load(directory)
    assert str(directory / "selector.npz") in str(caught.value)
    with pytest.raises(ReplayBufferError, match=r"selector\.npz"):
        read_buffer(directory)
    assert not marker.exists()
