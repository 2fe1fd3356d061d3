"""benchmarks/posenet_motion.py's measurements against an oracle PoseNet built from the truth."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.geometry import matrix_to_axis_angle

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "posenet_motion.py"


def _module():
    spec = importlib.util.spec_from_file_location("posenet_motion", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class OraclePoseNet:
    """Returns the true ``T_b_a`` of two frames it recognises by their pixels (× ``scale``)."""

    def __init__(self, frames, scale: float = 1.0) -> None:
        self.poses = [np.asarray(f.pose, dtype=np.float64) for f in frames]
        self.keys = [torch.from_numpy(np.asarray(f.image)).float().sum().item() for f in frames]
        self.scale = scale

    def _index(self, image: torch.Tensor) -> int:
        total = (image * 255).sum().item()
        return int(np.argmin([abs(total - k) for k in self.keys]))

    def pose(self, a: torch.Tensor, b: torch.Tensor):
        i, j = self._index(a), self._index(b)
        relative = np.linalg.inv(self.poses[j]) @ self.poses[i]
        axis_angle = matrix_to_axis_angle(torch.from_numpy(relative[:3, :3])).float()
        t = torch.from_numpy(relative[:3, 3]).float() * self.scale
        return axis_angle[None], t[None]


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_oracle_posenet_measures_true_motion_and_rotation(scale: float) -> None:
    from covio.synth import SyntheticSequence

    sequence = SyntheticSequence("forest_road", 16, 32, 96, seed=5)
    frames = [sequence[i] for i in range(len(sequence))]
    row = _module().measure(OraclePoseNet(frames, scale), frames)
    assert row["scale_s1"] == pytest.approx(scale, rel=1e-4)
    assert row["translation_norm_corr"] == pytest.approx(1.0, abs=1e-4)
    assert row["still_translation_m"] == pytest.approx(0.0, abs=1e-6)
    rotation = row["rotation_s1_deg"]
    np.testing.assert_allclose(rotation["predicted_mean"], rotation["true_mean"], atol=1e-4)
    np.testing.assert_allclose(rotation["mean_abs_error"], 0.0, atol=1e-4)
    # The synthetic drive turns: the yaw about the camera's y axis is what moves.
    assert abs(rotation["true_mean"][1]) > abs(rotation["true_mean"][0])
