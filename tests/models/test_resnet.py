"""covio's ResNets against torchvision's: the same keys and shapes, the same weights from the same
seed, the same outputs; and covio's model path imports no torchvision."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
import torchvision

from covio.models import resnet


@pytest.mark.parametrize("name", ["resnet18", "resnet34", "resnet50"])
def test_same_weights_and_outputs_as_torchvision_from_the_same_seed(name: str) -> None:
    torch.manual_seed(7)
    ours = getattr(resnet, name)()
    torch.manual_seed(7)
    theirs = getattr(torchvision.models, name)(weights=None)
    mine, other = ours.state_dict(), theirs.state_dict()
    assert list(mine) == list(other)
    for key, value in other.items():
        assert torch.equal(mine[key], value), key
    x = torch.rand(2, 3, 64, 64)
    ours.train(), theirs.train()
    torch.testing.assert_close(ours(x), theirs(x), rtol=0, atol=0)
    ours.eval(), theirs.eval()
    torch.testing.assert_close(ours(x), theirs(x), rtol=0, atol=0)


def test_torchvision_weights_load_key_for_key() -> None:
    theirs = torchvision.models.resnet18(weights=None)
    ours = resnet.resnet18()
    result = ours.load_state_dict(theirs.state_dict(), strict=True)
    assert not result.missing_keys and not result.unexpected_keys


def test_loading_a_model_imports_no_torchvision(tmp_path) -> None:
    code = (
        "import sys, torch\n"
        "from covio.models import ModelConfig, Networks\n"
        "from covio.pretrained import load_shipped\n"
        "Networks(ModelConfig(height=64, width=64)); load_shipped()\n"
        "print('torchvision' in sys.modules, 'torch._dynamo' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "False"]
