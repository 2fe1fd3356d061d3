"""The pretraining run state (``training_state.pt``, :mod:`covio.pretrain.state`): written with
tensors and plain containers only, read with ``weights_only=True``; a file that holds anything
else is refused (its code does not run) unless ``trust_state=True``, which warns."""

from __future__ import annotations

import dataclasses
import pickle
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.errors import CovioError
from covio.pretrain import PretrainConfig, PretrainStateError, pretrain
from covio.pretrain.state import load_training_state, rng_state, set_rng_state

pytest.importorskip("covio.synth")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = PretrainConfig(
    frames=10,
    height=64,
    width=64,
    epochs=1,
    batch_size=1,
    max_steps_per_epoch=1,
    pose_warmup_steps=0,
    jitter_probability=0.0,
    backbone="tiny",
)


@pytest.fixture(scope="module")
def one_epoch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run after one epoch (copied by the tests that change it)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("state") / "run"
    pretrain(TINY, run, progress=False)
    torch.set_num_threads(threads)
    return run


def _copy(run: Path, to: Path) -> Path:
    shutil.copytree(run, to)
    return to


class _Payload:
    """Unpickling this creates the file ``marker``: what a crafted state file could run."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_the_state_holds_tensors_and_plain_containers_only(one_epoch: Path) -> None:
    state = torch.load(one_epoch / "training_state.pt", weights_only=True)
    assert state["epoch"] == 1 and state["format"] == "covio-pretrain-state"
    assert set(state["rng"][0]) == {"generator", "torch"}
    assert all(isinstance(v, torch.Tensor) for v in state["rng"][0].values())
    # rng_state / set_rng_state restore the draws exactly
    generator = torch.Generator().manual_seed(3)
    saved = rng_state(generator)
    first = (torch.rand(4, generator=generator), torch.rand(4))
    set_rng_state(generator, saved)
    assert torch.equal(first[0], torch.rand(4, generator=generator))
    assert torch.equal(first[1], torch.rand(4))


@pytest.mark.parametrize("writer", ["pickle", "torch.save"])
def test_a_crafted_state_is_refused_and_its_code_does_not_run(
    one_epoch: Path, tmp_path: Path, writer: str
) -> None:
    run = _copy(one_epoch, tmp_path / "run")
    marker = tmp_path / "ran"
    state_file = run / "training_state.pt"
    evil = {"networks": _Payload(marker), "epoch": 1}
    if writer == "pickle":
        state_file.write_bytes(pickle.dumps(evil, protocol=2))
    else:
        torch.save(evil, state_file)
    with pytest.raises(PretrainStateError) as caught:
        pretrain(dataclasses.replace(TINY, epochs=2), run, resume=True, progress=False)
    message = str(caught.value)
    assert str(state_file) in message and "--trust-state" in message
    assert isinstance(caught.value, CovioError)
    assert not marker.exists()
    with pytest.raises(PretrainStateError, match="--trust-state"):
        load_training_state(state_file)
    assert not marker.exists()


@pytest.mark.heavy  # seconds: a conversion of the shipped model / a pretraining run
def test_an_old_format_state_loads_only_when_trusted_with_a_warning(
    one_epoch: Path, tmp_path: Path
) -> None:
    safe = _copy(one_epoch, tmp_path / "safe")
    old = _copy(one_epoch, tmp_path / "old")
    # A state that also pickled numpy's random state (objects weights_only=True refuses), the
    # way an older tool might have written it.
    state = torch.load(old / "training_state.pt", weights_only=True)
    for key in ("format", "version"):
        del state[key]
    state["rng"] = [{**r, "numpy": np.random.get_state()} for r in state["rng"]]  # noqa: NPY002
    torch.save(state, old / "training_state.pt")
    with pytest.raises(PretrainStateError, match="--trust-state"):
        load_training_state(old / "training_state.pt")
    two = dataclasses.replace(TINY, epochs=2)
    with pytest.warns(UserWarning, match=r"training_state\.pt.*trust_state=True"):
        trusted = pretrain(two, old, resume=True, progress=False, trust_state=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the safe file loads without a word
        expected = pretrain(two, safe, resume=True, progress=False)
    for key, value in expected.state_dict().items():
        assert torch.equal(trusted.state_dict()[key], value), key
    # The next epoch rewrote it in the safe format.
    assert torch.load(old / "training_state.pt", weights_only=True)["epoch"] == 2


def test_a_damaged_or_incomplete_state_names_the_file(tmp_path: Path) -> None:
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(b"PK\x03\x04 not a zip file")
    with pytest.raises(PretrainStateError, match=r"damaged\.pt: cannot read"):
        load_training_state(damaged)
    incomplete = tmp_path / "incomplete.pt"
    torch.save({"epoch": 1, "networks": {}}, incomplete)
    with pytest.raises(PretrainStateError, match=r"incomplete\.pt: missing .*optimizer"):
        load_training_state(incomplete, trust_state=True)
    listed = tmp_path / "list.pt"
    torch.save([1, 2], listed)
    with pytest.raises(PretrainStateError, match=r"list\.pt: expected a mapping"):
        load_training_state(listed)
