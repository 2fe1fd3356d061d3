"""benchmarks/judge_gyro_loss.py: round 2 of the gyro loss's rule (gyro_weight/RULE.md) on
hand-made rows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from helpers.scripts import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "judge_gyro_loss.py"


def _gyro_judge():
    return load_script(SCRIPT)


def _gyro_rows(paper, candidate, same_share) -> dict:
    def row(pair):
        return {"t_err_percent": pair[0], "r_err_deg_per_100m": pair[1]}

    return {
        "covio": row(paper),
        "covio + gyro loss, current 3/4": row(candidate),
        "covio, current 3/4": row(same_share),
    }


def test_gyro_judge_adopts_only_when_every_drive_meets_all_three(tmp_path) -> None:
    judge = _gyro_judge()
    good = _gyro_rows((2.0, 10.0), (2.1, 5.0), (1.5, 8.0))  # halved at the limit, +0.1 points
    verdict = judge.judge({"a": good, "b": good})
    assert verdict["adopt"] and verdict["drives"]["a"]["r_ratio_to_covio"] == 0.5
    cases = {
        "1_r_err_halved": _gyro_rows((2.0, 10.0), (2.0, 5.01), (2.0, 9.0)),
        "2_t_err_no_worse": _gyro_rows((2.0, 10.0), (2.21, 4.0), (2.0, 9.0)),
        "3_gyro_term_cuts_rotation": _gyro_rows((2.0, 10.0), (2.0, 4.0), (2.0, 4.0)),
    }
    for condition, rows in cases.items():
        verdict = judge.judge({"a": good, "b": rows})
        assert not verdict["adopt"] and verdict["failed"][condition] == ["b"]
        assert sum(len(v) for v in verdict["failed"].values()) == 1
    with pytest.raises(ValueError, match="no row for covio, current 3/4"):
        judge.judge({"a": {k: v for k, v in good.items() if k != "covio, current 3/4"}})
    # files: a later file's drive replaces an earlier one's; the command writes the verdict
    first, second = tmp_path / "1.json", tmp_path / "2.json"
    first.write_text(json.dumps({"results": {"a": good, "b": cases["1_r_err_halved"]}}))
    second.write_text(json.dumps({"results": {"b": {**good, "provenance": {"commit": "x"}}}}))
    out = tmp_path / "v.json"
    done = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            str(first),
            str(second),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    saved = json.loads(out.read_text())
    assert saved["adopt"] and saved["provenance"]["b"]["commit"] == "x" and "adopt" in done.stdout
