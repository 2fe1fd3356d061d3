"""benchmarks/posenet_motion.py's measurements against an oracle PoseNet built from the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from covio.geometry import matrix_to_axis_angle
from helpers.scripts import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "posenet_motion.py"


def _module():
    return load_script(SCRIPT)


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


@pytest.mark.parametrize("scale", [1.0, 1.5])
def test_oracle_reads_every_bin_at_its_scale_on_a_turning_drive(scale: float) -> None:
    from covio.synth import SyntheticSequence

    sequence = SyntheticSequence("forest_road", 60, 16, 48, seed=5, drive="intersection")
    frames = [sequence[i] for i in range(len(sequence))]
    module = _module()
    readings = module.consecutive_readings(OraclePoseNet(frames, scale), frames)
    bins = module.motion_bins(readings)
    assert bins["pairs"] == 59
    filled = [b for g in ("speed_bins", "yaw_bins") for b in bins[g].values() if b["pairs"]]
    assert len(filled) >= 3
    speed_slopes = [b["slope"] for b in bins["speed_bins"].values() if b["pairs"]]
    np.testing.assert_allclose(speed_slopes, scale, rtol=1e-4)
    # The oracle's rotation is the truth at every scale: the yaw bins' slopes are 1.
    yaw_slopes = [b["slope"] for b in bins["yaw_bins"].values() if b["pairs"]]
    assert yaw_slopes and np.allclose(yaw_slopes, 1.0, rtol=1e-4)
    assert module.reads_motion(bins) is (scale == 1.0)


def test_bins_by_hand_and_a_network_that_reads_one_speed_fails_the_rule() -> None:
    module = _module()
    true_m = np.array([0.1, 0.2, 0.5, 0.6, 2.0, 0.005])
    readings = {
        "true_m": true_m,
        "pred_m": np.full(6, 0.5),  # always half a metre, whatever the motion
        "true_yaw": np.array([0.5, -0.5, 2.0, 0.0, 0.0, 0.0]),
        "pred_yaw": np.array([0.25, -0.25, 1.0, 0.0, 0.0, 0.0]),
    }
    bins = module.motion_bins(readings)
    slow = bins["speed_bins"]["0.01-0.3 m"]
    assert slow["pairs"] == 2
    assert slow["slope"] == pytest.approx((0.5 * 0.1 + 0.5 * 0.2) / (0.1**2 + 0.2**2))
    assert bins["speed_bins"]["0.3-0.8 m"]["slope"] == pytest.approx(0.55 / 0.61)
    assert bins["yaw_bins"]["0.3-1.0 deg"]["slope"] == pytest.approx(0.5)
    assert bins["yaw_bins"]["1.0-2.5 deg"]["pairs"] == 1
    assert bins["standing"] == {"pairs": 1, "predicted_mean_m": 0.5}
    # Too few pairs per bin to judge: no verdict of "reads motion"; with enough, it fails.
    assert module.reads_motion(bins) is False
    many = {k: np.tile(v, 10) for k, v in readings.items()}
    assert module.reads_motion(module.motion_bins(many)) is False
    exact = dict(many, pred_m=many["true_m"], pred_yaw=many["true_yaw"])
    assert module.reads_motion(module.motion_bins(exact)) is True


class ConstantPoseNet:
    """Reads half a metre forward and no turn, whatever the pair."""

    def pose(self, a: torch.Tensor, b: torch.Tensor):
        return torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 0.5]])


def test_pooled_stress_bins_pool_every_drive_of_the_domains(monkeypatch) -> None:
    import covio.synth
    from covio.synth import SyntheticSequence

    module = _module()
    drives = ["stop_and_go", "highway"]  # two presets keep it cheap; slow and fast pairs
    monkeypatch.setattr(covio.synth, "list_drives", lambda: drives)
    monkeypatch.setattr(module, "STRESS_FRAMES", 6)
    per_set: dict = {}
    pooled = module.pooled_stress_bins(ConstantPoseNet(), ("sunny_city",), 16, 48, per_set)
    assert sorted(per_set) == sorted(f"sunny_city:{d}" for d in drives)
    assert pooled["pairs"] == sum(b["pairs"] for b in per_set.values()) == 5 * len(drives)
    # The truth, gathered independently from the same seeded drives.
    true_m = []
    for drive in drives:
        sequence = SyntheticSequence("sunny_city", 6, 16, 48, seed=module.STRESS_SEED, drive=drive)
        poses = [np.asarray(sequence[i].pose, dtype=np.float64) for i in range(len(sequence))]
        true_m += [np.linalg.norm(poses[k + 1][:3, 3] - poses[k][:3, 3]) for k in range(5)]
    true_m = np.array(true_m)
    filled = 0
    for name, b in pooled["speed_bins"].items():
        lo, hi = (float(x) for x in name.removesuffix(" m").split("-"))
        inside = true_m[(true_m >= lo) & (true_m < hi)]
        assert b["pairs"] == inside.size
        if inside.size:
            filled += 1
            assert b["slope"] == pytest.approx(0.5 * inside.sum() / (inside**2).sum(), rel=1e-4)
    assert filled >= 2  # creeping and highway pairs both binned


def test_source_domains_may_not_be_the_rules_unseen_ones(monkeypatch, capsys) -> None:
    import sys

    module = _module()
    monkeypatch.setattr(sys, "argv", ["posenet_motion.py", "--source-domains", "night_city"])
    with pytest.raises(SystemExit) as exit_info:
        module.main()
    assert exit_info.value.code == 2
    assert "['night_city'] are the rule's unseen domains" in capsys.readouterr().err
