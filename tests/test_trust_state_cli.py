"""``--trust-state`` on the command line: a learner state that only a full unpickler reads is
refused with one line naming the file, a hostile one runs nothing, and a trusted old one
resumes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from covio.cli import main
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import save_checkpoint

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_torch_thread")]


class _Marker:
    """Unpickling this creates ``path``: what a hostile state file could do."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (str(self.path), "w"))


def _argv(ckpt: Path, run: Path, *extra: str) -> list[str]:
    return [
        "adapt",
        "synth:forest_road:seed=1:frames=4",
        "--checkpoint",
        str(ckpt),
        "--out",
        str(run),
        "--update-cycles",
        "1",
        "--lengths-m",
        "1",
        "--no-weights",
        "--no-progress",
        *extra,
    ]


def test_adapt_refuses_an_unsafe_state_unless_trusted(tmp_path, capsys):
    torch.manual_seed(0)
    ckpt = save_checkpoint(
        Networks(ModelConfig(height=64, width=64, backbone="tiny")), tmp_path / "ckpt"
    )
    run = tmp_path / "run"
    assert main(_argv(ckpt, run)) == 0
    (state_file,) = run.glob("state/gen-*/learner/learner.pt")
    safe = torch.load(state_file, weights_only=True)

    marker = tmp_path / "pwned"
    torch.save({**safe, "extra": _Marker(marker)}, state_file)
    capsys.readouterr()
    assert main(_argv(ckpt, run)) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(state_file) in err and "--trust-state" in err
    assert not marker.exists()

    # The layout written before format 3: numpy arrays (here the trajectory pose).
    torch.save({**safe, "version": 2, "T_world_cam": safe["T_world_cam"].numpy()}, state_file)
    assert main(_argv(ckpt, run)) == 1
    with pytest.warns(UserWarning, match="full unpickler"):
        assert main(_argv(ckpt, run, "--trust-state")) == 0
