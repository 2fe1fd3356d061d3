"""benchmarks/realtime_frontier.py's choice of the asynchronous default, on hand-made rows."""

from __future__ import annotations

from pathlib import Path

from helpers.scripts import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "realtime_frontier.py"


def _module():
    return load_script(SCRIPT)


def row(t_err: float, fraction: float, cost: float) -> dict:
    return {"t_err_percent": t_err, "adapted_fraction": fraction, "learner_seconds_per_frame": cost}


def results(a: list[dict], b: list[dict]) -> dict:
    names = ["paper", "cheap", "cheaper"]
    return {
        drive: {"only-source": row(30.0, 0.0, 0.0), **dict(zip(names, rows, strict=True))}
        for drive, rows in (("d1", a), ("d2", b))
    }


def test_the_lowest_error_that_keeps_up_and_the_cheaper_of_two_within_half_a_point() -> None:
    choose = _module().choose
    # paper keeps up on d1 only; cheap and cheaper keep up everywhere, 0.4 points apart.
    data = results(
        [row(5.0, 0.6, 0.9), row(8.0, 0.9, 0.3), row(8.2, 1.0, 0.1)],
        [row(5.0, 0.2, 0.9), row(9.0, 0.8, 0.3), row(9.6, 1.0, 0.1)],
    )
    choice = choose(data, ["paper", "cheap", "cheaper"])
    assert choice["chosen"] == "cheaper"  # 8.9 vs 8.5: within 0.5, and cheaper per frame
    assert choice["only_source_mean"] == 30.0
    data["d2"]["cheaper"] = row(10.0, 1.0, 0.1)  # now 9.1 vs 8.5: more than half a point
    assert choose(data, ["paper", "cheap", "cheaper"])["chosen"] == "cheap"


def test_when_nothing_keeps_up_the_highest_smallest_fraction_below_only_source() -> None:
    choose = _module().choose
    data = results(
        [row(5.0, 0.3, 0.9), row(40.0, 0.45, 0.3), row(8.0, 0.4, 0.1)],
        [row(5.0, 0.2, 0.9), row(40.0, 0.45, 0.3), row(8.0, 0.35, 0.1)],
    )
    choice = choose(data, ["paper", "cheap", "cheaper"])
    assert choice["chosen"] == "cheaper"  # "cheap" adapts more but is worse than only-source
    assert "no setting adapts half" in choice["why"]


def _lr_results(rates: dict[str, list[tuple[float, float, float]]]) -> dict:
    """Two drives; per setting, per drive, three runs of (t_err, r_err, adapted fraction)."""
    out: dict = {}
    for d, drive in enumerate(("d1", "d2")):
        rows: dict = {"frames": 51}
        for setting, runs in rates.items():
            for k in range(3):
                t, r, f = runs[d]
                name = setting if k == 0 else f"{setting} (run {k + 1})"
                rows[name] = {
                    "t_err_percent": t + k - 1,
                    "r_err_deg_per_100m": r,
                    "adapted_fraction": f,
                }
        out[drive] = rows
    return out


def test_the_learning_rate_rule_by_hand() -> None:
    m = _module()
    base, lr3, lr10 = m.DEFAULT_SETTING, *m.LEARNING_RATE_SETTINGS
    # Per drive the runs are t - 1, t, t + 1: the pooled means are the middle values.
    data = _lr_results(
        {
            base: [(10.0, 5.0, 0.7), (20.0, 5.0, 0.7)],  # mean t 15.0, r 5.0
            lr3: [(9.0, 4.0, 0.7), (20.0, 5.0, 0.7)],  # 14.5: only 0.5 lower
            lr10: [(8.0, 5.0, 0.6), (19.0, 5.0, 0.7)],  # 13.5, r 5.0: adopted
        }
    )
    choice = m.choose_learning_rate(data)
    assert choice["rows"][base]["mean_t_err_percent"] == 15.0
    assert choice["best_candidate"] == lr10 and choice["adopt"] and choice["chosen"] == lr10
    # A higher rotation error, or one run below half adapted, keeps the default.
    data[("d2")][f"{lr10} (run 3)"]["r_err_deg_per_100m"] = 8.0
    assert m.choose_learning_rate(data)["chosen"] == base
    data["d2"][f"{lr10} (run 3)"]["r_err_deg_per_100m"] = 5.0
    data["d1"][f"{lr10} (run 2)"]["adapted_fraction"] = 0.45
    choice = m.choose_learning_rate(data)
    assert choice["chosen"] == base and not choice["checks"]["adapts_half_everywhere"]
    # Within 0.5 points: not adopted.
    data["d1"][f"{lr10} (run 2)"]["adapted_fraction"] = 0.6
    for k in ("", " (run 2)", " (run 3)"):
        data["d1"][f"{lr10}{k}"]["t_err_percent"] += 2.2
    choice = m.choose_learning_rate(data)
    assert choice["best_candidate"] == lr3 and choice["chosen"] == base
