"""benchmarks/judge_retention.py: the retention rule (RULE.md) on hand-made tables."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from covio.evaluation.tables import SeedTable
from helpers.scripts import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "judge_retention.py"
COLUMNS = (
    "t_err night_city (online)",
    "t_err forest_road (online)",
    "t_err night_city (after all)",
)


def _module():
    return load_script(SCRIPT)


def _table(rows: dict[str, list[tuple[float, float, float]]], name: str = "t") -> dict:
    """``rows``: variant → per seed (online first, online second, first after all)."""
    names = tuple(rows)
    values = np.array([[rows[r][s] for r in names] for s in range(len(rows[names[0]]))])
    table = SeedTable(name, name, names, COLUMNS, tuple(range(values.shape[0])), values)
    return json.loads(json.dumps(table.to_dict()))


SELECT = {
    "only-source": [(5.0, 6.0, 5.0), (10.0, 8.0, 10.0)],
    "no-replay": [(1.0, 1.0, 40.0), (1.0, 1.0, 30.0)],
    "covio": [(1.0, 1.2, 25.0), (1.2, 1.2, 10.0)],  # ratios 5, 1: score 3
    "covio centred": [(1.1, 1.2, 10.0), (1.2, 1.2, 10.0)],  # 2, 1: 1.5
    "covio decay": [(2.0, 1.2, 5.0), (2.0, 1.2, 5.0)],  # 1, 0.5: 0.75 but online 2 > 1.25
}


def test_select_takes_the_lowest_eligible_score() -> None:
    verdict = _module().select(_table(SELECT))
    assert verdict["scores"]["covio"]["score"] == pytest.approx(3.0)
    assert verdict["scores"]["covio centred"]["score"] == pytest.approx(1.5)
    assert verdict["scores"]["covio decay"]["score"] == pytest.approx(0.75)
    assert verdict["scores"]["covio decay"]["online"]["pass"] is False  # 2.0 > 1.25 × 1.0
    assert verdict["eligible"] == ["covio", "covio centred"]
    assert verdict["winner"] == "covio centred" and verdict["to_confirm"] is True


def test_select_keeps_the_paper_when_it_wins() -> None:
    rows = {k: v for k, v in SELECT.items() if k != "covio centred"}
    verdict = _module().select(_table(rows))
    assert verdict["winner"] == "covio" and verdict["to_confirm"] is False


def _confirm_tables(after: list[float], rq: list[float]) -> tuple[dict, dict]:
    seeds = len(after)
    t_err = _table(
        {
            "only-source": [(5.0, 5.0, 5.0)] * seeds,
            "no-replay": [(1.0, 1.0, 30.0)] * seeds,
            "covio": [(1.0, 1.2, 20.0)] * seeds,
            "win": [(1.1, 1.2, a) for a in after],
        }
    )
    quality = SeedTable(
        "q",
        "q",
        ("only-source", "no-replay", "covio", "win"),
        ("RQ_trans",),
        tuple(range(seeds)),
        np.array([[[0.0], [-0.2], [-0.1], [r]] for r in rq]),
    )
    return t_err, json.loads(json.dumps(quality.to_dict()))


def test_confirm_the_targets_by_hand() -> None:
    judge = _module()
    # Four of five seeds at or below only-source's 5 %, mean 4.6 ≤ 5, RQ ≥ 0: target met.
    t_err, quality = _confirm_tables([4.0, 5.0, 3.0, 4.0, 7.0], [0.01, 0.0, 0.02, 0.01, -0.02])
    verdict = judge.confirm(t_err, quality, "win")
    win = verdict["rows"]["win"]
    assert win["seeds_not_worse_than_only_source"] == 4 and win["target_retention"] is True
    assert verdict["becomes_default"] is True  # 4.6 < covio's 20 and online within 1.25×
    assert verdict["rows"]["covio"]["target_retention"] is False
    # Three of five seeds: not enough, though the mean (4.8) is below only-source's.
    t_err, quality = _confirm_tables([4.0, 5.0, 3.0, 6.0, 6.0], [0.01] * 5)
    assert judge.confirm(t_err, quality, "win")["rows"]["win"]["target_retention"] is False


def test_next_round_needs_all_four_conditions_by_hand() -> None:
    judge = _module()
    # Four of five seeds ≤ 5 (mean 4.6), RQ mean 0.004 ≥ 0, online 1.1/1.2 ≤ 1.25 × 1.0,
    # 4.6 < the paper's 20: the candidate becomes the default; the paper's CoVIO (20 > 5) does
    # not meet (1), so the IMU length alone does not.
    t_err, quality = _confirm_tables([4.0, 5.0, 3.0, 4.0, 7.0], [0.01, 0.0, 0.02, 0.01, -0.02])
    verdict = judge.next_round(t_err, quality, "win")
    assert verdict["conditions"]["win"] == {
        "1_after_all_not_worse_than_only_source": True,
        "2_mean_RQ_trans_at_least_0": True,
        "3_online_within_1.25x_no_replay": True,
        "4_below_paper_covio_after_all": True,
    }
    assert verdict["candidate_becomes_default"] is True
    assert verdict["pose_length_imu_becomes_default"] is False
    # A negative mean RQ_trans alone (−0.004) keeps the paper's default.
    t_err, quality = _confirm_tables([4.0, 5.0, 3.0, 4.0, 7.0], [0.01, 0.0, 0.0, -0.01, -0.02])
    verdict = judge.next_round(t_err, quality, "win")
    assert verdict["conditions"]["win"]["2_mean_RQ_trans_at_least_0"] is False
    assert verdict["candidate_becomes_default"] is False


def test_the_script_writes_the_verdict_with_the_tables_provenance(tmp_path: Path) -> None:
    table = _table(SELECT, "retention-select_t_err")
    table["provenance"] = {"models": [{"file": "m.covz", "sha256": "ab"}], "dates": ["d"]}
    (tmp_path / "exp" / "tables").mkdir(parents=True)
    (tmp_path / "exp" / "tables" / "retention-select_t_err.json").write_text(json.dumps(table))
    out = tmp_path / "verdict.json"
    subprocess.run(
        [sys.executable, str(SCRIPT), "select", str(tmp_path / "exp"), "--out", str(out)],
        check=True,
        capture_output=True,
    )
    verdict = json.loads(out.read_text())
    assert verdict["step"] == "select" and verdict["winner"] == "covio centred"
    assert verdict["provenance"][0]["models"][0]["sha256"] == "ab"


def test_rounds_merge_by_row_and_shared_rows_must_agree() -> None:
    judge = _module()
    first = _table({k: SELECT[k] for k in ("only-source", "no-replay", "covio")})
    second = _table({k: SELECT[k] for k in ("only-source", "no-replay", "covio centred")})
    merged = judge.merge([first, second])
    assert merged["rows"] == ["only-source", "no-replay", "covio", "covio centred"]
    assert judge.select(merged)["winner"] == "covio centred"
    changed = _table({**{k: SELECT[k] for k in ("no-replay",)}, "only-source": SELECT["covio"]})
    with pytest.raises(ValueError, match="differs"):
        judge.merge([first, changed])


def _buffer_tables(after: dict[str, list[float]], full: dict[str, list[float | None]]):
    t_err = _table({row: [(1.0, 1.0, a) for a in values] for row, values in after.items()})
    rows = tuple(after)
    seeds = len(next(iter(after.values())))
    buffers = SeedTable(
        "b",
        "b",
        rows,
        ("buffer night_city: full at frame",),
        tuple(range(seeds)),
        np.array(
            [[[np.nan if full[r][s] is None else full[r][s]] for r in rows] for s in range(seeds)]
        ),
    )
    return t_err, json.loads(json.dumps(buffers.to_dict()))


def test_buffer_rule_by_hand() -> None:
    judge = _module()
    full = {
        "diversity N=25": [30.0, 31.0],
        "fifo N=25": [26.0, 27.0],
        "reservoir N=25": [40.0, 41.0],
    }
    # diversity 2 ± 1.414 (2 seeds: 1, 3); fifo 6 ± 1.414: gap 4 > 1.414; reservoir 3 ± 0: gap
    # 1 < 1.414, so diversity does not retain better than both.
    after = {"diversity N=25": [1.0, 3.0], "fifo N=25": [5.0, 7.0], "reservoir N=25": [3.0, 3.0]}
    verdict = judge.buffer(*_buffer_tables(after, full))
    assert verdict["full_within_first_domain"] is True
    assert verdict["diversity_std"] == pytest.approx(2**0.5)
    fifo, reservoir = verdict["against"]["fifo N=25"], verdict["against"]["reservoir N=25"]
    assert fifo["gap"] == pytest.approx(4.0) and fifo["pass"] is True
    assert reservoir["larger_std"] == pytest.approx(2**0.5) and reservoir["pass"] is False
    # seed by seed: fifo − diversity = 4, 4 (spread 0); reservoir − diversity = 2, 0
    assert fifo["paired_gap_std"] == pytest.approx(0.0) and fifo["seeds_diversity_lower"] == 2
    assert reservoir["paired_gap_std"] == pytest.approx(2**0.5)
    assert reservoir["seeds_diversity_lower"] == 1
    assert verdict["diversity_retains_better"] is False
    after["reservoir N=25"] = [6.0, 6.0]
    full["fifo N=25"] = [26.0, None]  # one seed never full: the first condition fails
    verdict = judge.buffer(*_buffer_tables(after, full))
    assert verdict["diversity_retains_better"] is True
    assert verdict["full_within_first_domain"] is False


def test_buffer_rule_finds_the_first_domain_of_a_kitti_table() -> None:
    judge = _module()
    rows = ("diversity N=25", "fifo N=25", "reservoir N=25")
    columns = ("t_err 06 (online)", "t_err 01 (online)", "t_err 06 (after all)")
    after = {"diversity N=25": (1.0, 1.5), "fifo N=25": (4.0, 5.0), "reservoir N=25": (3.0, 4.0)}
    values = np.array([[[1.0, 2.0, after[r][s]] for r in rows] for s in range(2)])
    t_err = SeedTable("t", "t", rows, columns, (0, 1), values)
    full = SeedTable(
        "b", "b", rows, ("buffer 06: full at frame",), (0, 1), np.full((2, 3, 1), 26.0)
    )
    as_json = [json.loads(json.dumps(t.to_dict())) for t in (t_err, full)]
    verdict = judge.buffer(*as_json)
    assert verdict["first_domain"] == "06" and verdict["full_within_first_domain"] is True
    assert verdict["diversity_mean"] == pytest.approx(1.25)
    assert verdict["against"]["reservoir N=25"]["gap"] == pytest.approx(2.25)
    assert verdict["diversity_retains_better"] is True  # gaps 3.25, 2.25 > spreads 0.71
    with pytest.raises(ValueError, match="online"):
        judge.buffer({**as_json[0], "columns": ["t_err 06 (after all)"]}, as_json[1])


def test_the_return_reads_the_first_meeting_against_the_return() -> None:
    columns = (
        "t_err night_city (1) (online)",
        "t_err forest_road (online)",
        "t_err night_city (2) (online)",
    )
    values = np.array([[[2.0, 3.0, 2.0], [1.0, 1.5, 0.5]], [[4.0, 3.0, 4.0], [1.0, 1.5, 1.25]]])
    table = SeedTable("t", "t", ("only-source", "covio"), columns, (0, 1), values)
    quality_values = np.array([[[0.0], [0.005]], [[0.0], [-0.0025]]])
    quality = SeedTable("q", "q", table.rows, ("RQ_trans (return)",), (0, 1), quality_values)
    as_json = [json.loads(json.dumps(t.to_dict())) for t in (table, quality)]
    verdict = _module().the_return(*as_json)
    only, covio = verdict["rows"]["only-source"], verdict["rows"]["covio"]
    assert only["return_RQ_trans"] == 0.0 and only["seeds_return_not_higher"] == 2
    assert covio["first"] == [1.0, 1.0] and covio["return"] == [0.5, 1.25]
    assert covio["mean_first"] == 1.0 and covio["mean_return"] == 0.875
    assert covio["seeds_return_not_higher"] == 1  # 0.5 <= 1.0, 1.25 > 1.0
    assert covio["return_RQ_trans"] == pytest.approx(0.00125)  # (0.5 − 0.25) / 2 / 100
    assert covio["std_return"] == pytest.approx(np.std([0.5, 1.25], ddof=1))
    # A quality table that disagrees with the t_err table is refused.
    quality_values[1, 1, 0] = 0.0025
    wrong = SeedTable("q", "q", table.rows, ("RQ_trans (return)",), (0, 1), quality_values)
    with pytest.raises(ValueError, match="RQ_trans"):
        _module().the_return(as_json[0], json.loads(json.dumps(wrong.to_dict())))
    assert verdict["revisited"] == "night_city"


def test_the_return_finds_the_domain_met_twice_or_refuses() -> None:
    columns = ("t_err 06 (1) (online)", "t_err 01 (online)", "t_err 06 (2) (online)")
    values = np.array([[[0.75, 6.97, 0.70]], [[0.74, 8.26, 0.69]]])
    table = SeedTable("t", "t", ("covio",), columns, (0, 1), values)
    verdict = _module().the_return(json.loads(json.dumps(table.to_dict())))
    assert verdict["revisited"] == "06"
    assert verdict["rows"]["covio"]["return_RQ_trans"] == pytest.approx(0.0005)
    # No domain met twice: refused, naming the columns.
    once = SeedTable("t", "t", ("covio",), columns[:2], (0, 1), values[:, :, :2])
    with pytest.raises(ValueError, match="meets one domain twice"):
        _module().the_return(json.loads(json.dumps(once.to_dict())))
