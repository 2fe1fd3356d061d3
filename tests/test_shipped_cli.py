"""The shipped model by name (``--checkpoint shipped``) in every command that takes a
checkpoint, and ``covio checkpoint convert`` to and from ``.covz``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from covio.cli import main
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import load_checkpoint, save_checkpoint
from covio.synth import SyntheticSequence

pytestmark = pytest.mark.usefixtures("one_torch_thread")
SEQ = "synth:night_city:seed=1:frames=4"
FAST = ["--update-cycles", "1", "--lengths-m", "1", "--no-weights"]


@pytest.mark.heavy  # seconds: a conversion of the shipped model / a pretraining run
def test_convert_to_covz_and_back(tmp_path: Path) -> None:
    torch.manual_seed(0)
    nets = Networks(ModelConfig(height=64, width=64, backbone="tiny"))
    source = save_checkpoint(nets, tmp_path / "ckpt")
    covz = tmp_path / "m.covz"
    assert main(["checkpoint", "convert", str(source), "--output", str(covz), "--fast"]) == 0
    back = tmp_path / "back"
    assert main(["checkpoint", "convert", str(covz), "--out", str(back)]) == 0
    loaded = load_checkpoint(back)
    for key, value in nets.state_dict().items():
        other = loaded.state_dict()[key]
        expected = value.half().float() if value.is_floating_point() else value
        assert torch.equal(other, expected), key


@pytest.mark.slow
def test_checkpoint_shipped_works_in_every_command(tmp_path: Path, capsys) -> None:
    common = ["--checkpoint", "shipped", *FAST]
    assert main(["adapt", *common, "--no-progress", "--out", str(tmp_path / "a"), SEQ]) == 0
    assert json.loads((tmp_path / "a" / "run.json").read_text())["checkpoint"] == "shipped"
    assert main(["run", *common, "--out", str(tmp_path / "r"), SEQ]) == 0
    transfer = ["transfer", *common[:-1], "--no-progress", "--out", str(tmp_path / "t"), SEQ]
    assert main(transfer) == 0
    assert (tmp_path / "t" / "transfer.json").is_file()
    argv = ["demo", "--checkpoint", "shipped", "--frames", "4", "--update-cycles", "1"]
    assert (
        main([*argv, "--modes", "only-source", "--no-progress", "--out", str(tmp_path / "d")]) == 0
    )
    assert "shipped" in json.loads((tmp_path / "d" / "results.json").read_text())["model"]
    frames = SyntheticSequence("night_city", 2, 64, 192, seed=1)
    for i in range(2):
        Image.fromarray(frames[i].image).save(tmp_path / f"{i}.png")
    infer = ["infer", "--checkpoint", "shipped", "--out", str(tmp_path / "i")]
    assert main([*infer, str(tmp_path / "0.png"), str(tmp_path / "1.png")]) == 0
    pose = np.loadtxt(tmp_path / "i" / "pose.txt")
    assert pose.shape == (4, 4) and np.allclose(pose[3], [0, 0, 0, 1])
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.heavy  # seconds: a conversion of the shipped model / a pretraining run
def test_lineage_keeps_every_stage_s_recipe(tmp_path: Path, monkeypatch, capsys) -> None:
    from covio.models.checkpoint import SHIPPED_NAME
    from covio.pretrained import SHIPPED, lineage, load_covz, save_covz, shipped_metadata

    nets = Networks(ModelConfig(height=64, width=64, backbone="tiny"))
    first = save_covz(nets, tmp_path / "first.covz", {"pretrain": {"stage": 1}}, preset=None)
    second = save_checkpoint(
        nets, tmp_path / "second", metadata={"pretrain": {"stage": 2, "init_from": str(first)}}
    )
    third = save_checkpoint(
        nets, tmp_path / "third", metadata={"pretrain": {"stage": 3, "init_from": str(second)}}
    )
    meta = lineage({"pretrain": {"stage": 4, "init_from": str(third)}})
    stages, node = [], meta
    while node is not None:
        stages.append(node["pretrain"]["stage"])
        start = node.get("init_from_model")
        if start is not None:
            assert start["checkpoint"] == node["pretrain"]["init_from"]
        node = None if start is None else start["metadata"]
    assert stages == [4, 3, 2, 1]
    # A start that is gone is kept by name; "shipped" is the file that ships now.
    gone = lineage({"pretrain": {"init_from": str(tmp_path / "deleted")}})
    assert gone["init_from_model"] == {"checkpoint": str(tmp_path / "deleted"), "metadata": None}
    # "shipped" is what shipped when the run started: recorded as init_from_file by pretrain().
    shipped = lineage({"pretrain": {"init_from": SHIPPED_NAME}, "init_from_file": SHIPPED})
    assert shipped["init_from_model"] == {"file": SHIPPED, "metadata": shipped_metadata()}
    assert lineage({"pretrain": {"init_from": SHIPPED_NAME}}) == {  # the stage being packed
        "pretrain": {"init_from": SHIPPED_NAME},
        "init_from_model": {"file": SHIPPED, "metadata": shipped_metadata()},
    }
    older = lineage({"pretrain": {"init_from": SHIPPED_NAME}, "init_from_file": "old.covz"})
    assert older["init_from_model"] == {"file": "old.covz", "metadata": None}
    # A deeper stage that said "shipped" without the record is not guessed (it may have been
    # an ancestor of what ships now).
    unrecorded = save_checkpoint(
        nets, tmp_path / "unrecorded", metadata={"pretrain": {"init_from": SHIPPED_NAME}}
    )
    deep = lineage({"pretrain": {"init_from": str(unrecorded)}})["init_from_model"]["metadata"]
    assert deep["init_from_model"] == {"file": SHIPPED_NAME, "metadata": None}
    assert lineage({"pretrain": {}}) == {"pretrain": {}}
    # Packed by `covio checkpoint convert SRC --output FILE.covz` (and by the old spelling,
    # `python -m covio.pretrained pack`): the .covz file's metadata carry the chain.
    monkeypatch.setattr(
        "covio.pretrained.save_covz", lambda n, p, m: save_covz(n, p, m, preset=None)
    )
    from covio.pretrained import _read
    from covio.pretrained.__main__ import main as pack_main

    header_meta = json.loads((third / "covio.json").read_text())["metadata"]  # the checkpoint's
    packed, old = tmp_path / "packed.covz", tmp_path / "old.covz"
    assert main(["checkpoint", "convert", str(third), "--output", str(packed)]) == 0
    assert pack_main(["pack", str(third), str(old)]) == 0
    assert "python -m covio.pretrained pack is deprecated" in capsys.readouterr().err
    assert pack_main(["pack", str(third)]) == 2
    for path in (packed, old):
        stored = _read(path.read_bytes(), str(path))[0]["metadata"]
        assert stored["pretrain"] == header_meta["pretrain"]
        assert stored["pretrain"] == {"stage": 3, "init_from": str(second)}
        assert stored["source_checkpoint"] == str(third)
        first_stage = stored["init_from_model"]["metadata"]["init_from_model"]["metadata"]
        assert first_stage["pretrain"] == {"stage": 1}
        assert load_covz(path).config == nets.config
    assert old.read_bytes() == packed.read_bytes()  # the same code
