"""Adaptation and retention quality, and the transfer matrix built from callables."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from covio.evaluation import (
    EvaluationError,
    KittiSummary,
    TransferMatrix,
    adaptation_quality,
    build_transfer_matrix,
    retention_quality,
)


def test_adaptation_quality_example_from_the_issue() -> None:
    assert adaptation_quality([10, 30], [18, 36]) == pytest.approx((0.80, 0.85))


def test_adaptation_quality_caps_each_case_at_one() -> None:
    assert adaptation_quality([250.0, 0.0], [360.0, 0.0]) == pytest.approx((0.5, 0.5))


def test_retention_quality_example_from_the_issue() -> None:
    assert retention_quality([(2, 1)], [(3, 0.1)]) == pytest.approx((0.01, -0.005))


def test_continual_metrics_reject_bad_input() -> None:
    with pytest.raises(EvaluationError, match="2 translation errors but 1"):
        adaptation_quality([1, 2], [1])
    with pytest.raises(EvaluationError, match="non-empty"):
        adaptation_quality([], [])
    with pytest.raises(EvaluationError, match="finite"):
        adaptation_quality([float("nan")], [1.0])
    with pytest.raises(EvaluationError, match="1 cases but without_intermediate 2"):
        retention_quality([(1, 1)], [(1, 1), (2, 2)])


class FakeLearner:
    """A model whose error on a sequence falls by half each time it adapts on that sequence."""

    def __init__(self) -> None:
        self.skill: dict[str, int] = {}
        self.calls: list[str] = []

    def error(self, name: str) -> tuple[float, float]:
        level = self.skill.get(name, 0)
        return 10.0 / 2**level, 4.0 / 2**level

    def adapt(self, name: str) -> KittiSummary:
        self.calls.append(f"adapt {name}")
        self.skill[name] = self.skill.get(name, 0) + 1
        t, r = self.error(name)
        return KittiSummary(t, r, r / 100, np.radians(r / 100), 10)

    def evaluate(self, name: str) -> tuple[float, float]:
        self.calls.append(f"evaluate {name}")
        return self.error(name)


def test_transfer_matrix_from_callables(tmp_path: Path) -> None:
    learner = FakeLearner()
    cells: list[tuple[str, str]] = []
    matrix = build_transfer_matrix(
        ["04", "05", "06"],
        learner.adapt,
        learner.evaluate,
        on_cell=lambda sequence, column, _: cells.append((sequence, column)),
    )
    assert matrix.columns == ("only source", "after 04", "after 05", "after 06")
    assert matrix.adapted_cells == ((0, 1), (1, 2), (2, 3))
    # source column: no adaptation yet
    np.testing.assert_allclose(matrix.t_err_percent[:, 0], 10.0)
    # the diagonal holds the adaptation results, the rest the evaluations afterwards
    np.testing.assert_allclose(np.diag(matrix.t_err_percent[:, 1:]), 5.0)
    np.testing.assert_allclose(matrix.t_err_percent[2, 1:3], 10.0)  # 06 not yet seen
    np.testing.assert_allclose(matrix.t_err_percent[0, 2:], 5.0)  # 04 retained
    assert learner.calls[:4] == ["evaluate 04", "evaluate 05", "evaluate 06", "adapt 04"]
    assert len(cells) == 12
    assert [name for name, *_ in matrix.adaptation_results()] == ["04", "05", "06"]

    paths = matrix.save(tmp_path)
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    markdown = paths["markdown"].read_text()
    assert "| sequence | only source | after 04 | after 05 | after 06 |" in markdown
    assert "**5.00 / 2.00**" in markdown
    assert json.loads(paths["json"].read_text())["adapted_cells"] == [[0, 1], [1, 2], [2, 3]]
    loaded = TransferMatrix.load(paths["json"])
    np.testing.assert_array_equal(loaded.t_err_percent, matrix.t_err_percent)
    assert loaded.steps == matrix.steps


def test_transfer_matrix_with_a_revisited_sequence() -> None:
    learner = FakeLearner()
    matrix = build_transfer_matrix(["a", "b", "a"], learner.adapt, learner.evaluate)
    assert matrix.sequences == ("a", "b")
    assert matrix.columns == ("only source", "after a", "after b", "after a (2)")
    assert matrix.cell(0, 3) == (2.5, 1.0)  # adapted twice


def test_transfer_matrix_checks_its_input(tmp_path: Path) -> None:
    with pytest.raises(EvaluationError, match="at least one sequence"):
        build_transfer_matrix([], lambda _: (1.0, 1.0), lambda _: (1.0, 1.0))
    with pytest.raises(EvaluationError, match=r"sequence 'a', column 'only source'.*finite"):
        build_transfer_matrix(["a"], lambda _: (1.0, 1.0), lambda _: (float("nan"), 1.0))
    (tmp_path / "t.json").write_text('{"sequences": ["a"]}')
    with pytest.raises(EvaluationError, match=r"t\.json: not a transfer matrix"):
        TransferMatrix.load(tmp_path / "t.json")
