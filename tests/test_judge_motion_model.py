"""benchmarks/judge_motion_model.py: the motion model's rule (motion_model/RULE.md) on hand-made
files, and the provenance its verdict carries."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "judge_motion_model.py"
STRESS = [
    f"{d}:{k}"
    for d in ("night_city", "forest_road", "snowy_road")
    for k in ("stop_and_go", "intersection")
]


def _motion(path: Path, slopes: dict[str, float], who: str) -> Path:
    bins = {
        group: {
            name: {"slope": v, "pairs": 50}
            for name, v in slopes.items()
            if name.startswith(group[:3])
        }
        for group in ("speed_bins", "yaw_bins")
    }
    data = {who: {"motion_bins": {"unseen_stress_pooled": bins}, "provenance": {"model": who}}}
    path.write_text(json.dumps(data))
    return path


def _drives(path: Path, only: float, covio: float, stress: float, who: str) -> Path:
    rows = {
        k: {"only-source": {"t_err_percent": only}, "covio": {"t_err_percent": covio}}
        for k in ("kitti_06_excerpt", "kitti_01_excerpt")
    }
    rows.update({k: {"only-source": {"t_err_percent": stress}} for k in STRESS})
    path.write_text(json.dumps({"results": rows, "provenance": {"model": who, "commit": "abc"}}))
    return path


def _run(tmp_path: Path, candidate_slopes: dict[str, float], covio: float) -> dict:
    args = {
        "--motion-shipped": _motion(
            tmp_path / "m0.json", {"speed 1": 1.05, "yaw 1": 0.5}, "shipped"
        ),
        "--motion-candidate": _motion(tmp_path / "m1.json", candidate_slopes, "cand"),
        "--drives-shipped": _drives(tmp_path / "d0.json", 50.0, 2.0, 80.0, "shipped"),
        "--drives-candidate": _drives(tmp_path / "d1.json", 20.0, covio, 30.0, "cand"),
    }
    out = tmp_path / "v.json"
    argv = [
        sys.executable,
        str(SCRIPT),
        *[x for k, v in args.items() for x in (k, str(v))],
        "--out",
        str(out),
    ]
    subprocess.run(argv, check=True, capture_output=True)
    return json.loads(out.read_text())


def test_the_verdict_follows_the_four_conditions_and_names_its_inputs(tmp_path: Path) -> None:
    good = _run(tmp_path, {"speed 1": 0.95, "yaw 1": 0.9}, covio=2.9)
    assert good["ship"] and good["a_reads_motion_better"]["pass"]
    assert good["provenance"]["motion-candidate"] == {
        "file": str(tmp_path / "m1.json"),
        "model": "cand",
    }
    assert good["provenance"]["drives-shipped"]["commit"] == "abc"
    # a bin the shipped model had within 15 % leaves it: (a) fails, whatever the mean
    left = _run(tmp_path, {"speed 1": 0.8, "yaw 1": 1.0}, covio=2.9)
    assert not left["ship"] and not left["a_reads_motion_better"]["bins_within_15pct_kept"]
    # CoVIO more than 1 point above the shipped model's on a KITTI excerpt: (c) fails
    worse = _run(tmp_path, {"speed 1": 0.95, "yaw 1": 0.9}, covio=3.01)
    assert not worse["ship"] and not worse["c_covio_kitti_within_1_point"]["pass"]
