"""benchmarks/ros2_install.py's parts that need no network: the extra's requirements, read from
the project's pyproject.toml, and the byte count of a folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
bench = load_script(ROOT / "benchmarks" / "ros2_install.py")


def test_the_ros2_extras_requirements_are_read_from_pyproject() -> None:
    requirements = bench.ros2_requirements()
    assert "ros-rclpy>=9.1" in requirements
    assert all(r.startswith("ros-") for r in requirements)


def test_a_pyproject_without_the_extra_is_named(tmp_path: Path) -> None:
    pyproject = tmp_path / "pyproject.toml"
    pyproject.write_text('[project]\nname = "x"\n[project.optional-dependencies]\ntest = []\n')
    with pytest.raises(KeyError, match=r"pyproject\.toml: no .ros2. extra"):
        bench.ros2_requirements(pyproject)


def test_folder_bytes_counts_files_not_links(tmp_path: Path) -> None:
    (tmp_path / "a").write_bytes(b"x" * 10)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b").write_bytes(b"y" * 32)
    (tmp_path / "link").symlink_to(tmp_path / "a")
    assert bench.folder_bytes(tmp_path) == 42
