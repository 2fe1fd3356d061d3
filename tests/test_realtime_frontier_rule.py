"""benchmarks/realtime_frontier.py's choice of the asynchronous default, on hand-made rows."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "realtime_frontier.py"


def _module():
    spec = importlib.util.spec_from_file_location("realtime_frontier", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
