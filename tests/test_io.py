"""Atomic writes: whole files only, and the mode the umask gives a new file."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from covio.io import atomic_write, atomic_write_bytes, atomic_write_text, current_umask


@pytest.fixture
def umask() -> Iterator[object]:
    """Set the process's umask for one test (``umask(0o077)``), restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize(("mask", "expected"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_take_the_umasks_mode(tmp_path, umask, mask, expected):
    umask(mask)
    assert current_umask() == mask
    atomic_write_text(tmp_path / "metrics.json", "{}\n")
    atomic_write_bytes(tmp_path / "learner.pt", b"\x00\x01")
    assert _mode(tmp_path / "metrics.json") == expected
    assert _mode(tmp_path / "learner.pt") == expected


def test_a_replaced_file_takes_the_umasks_mode_too(tmp_path, umask):
    path = tmp_path / "log.csv"
    umask(0o077)
    atomic_write_text(path, "a\n")
    assert _mode(path) == 0o600
    umask(0o022)
    atomic_write_text(path, "b\n")
    assert (_mode(path), path.read_text()) == (0o644, "b\n")


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "trajectory.txt"
    atomic_write_text(path, "old\n")

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError, match="disk gone"):
        atomic_write(path, fail)
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectory.txt"]


def test_the_evaluate_command_writes_its_json_under_the_umask(tmp_path, umask):
    """A command's output file, written the way every run file is (through atomic_write)."""
    from covio.cli import main

    poses = np.tile(np.eye(4)[:3].reshape(1, 12), (120, 1))
    poses[:, 11] = np.arange(120) * 1.0  # 1 m per frame forward: one 100 m segment
    gt = tmp_path / "gt.txt"
    np.savetxt(gt, poses)
    umask(0o022)
    out = tmp_path / "metrics.json"
    assert main(["evaluate", "--gt", str(gt), "--est", str(gt), "--output", str(out)]) == 0
    assert _mode(out) == 0o644


def test_write_json_writes_atomically_and_returns_the_text(tmp_path: Path) -> None:
    from covio.io import write_json

    path = tmp_path / "new" / "results.json"  # its folder created
    text = write_json(path, {"a": [1, 2], "b": None})
    assert path.read_text() == text == '{\n "a": [\n  1,\n  2\n ],\n "b": null\n}\n'
    assert write_json(path, {"c": 1}, indent=2) == '{\n  "c": 1\n}\n' == path.read_text()
    assert sorted(p.name for p in path.parent.iterdir()) == ["results.json"]  # no temporary left
