"""What the ``ros2`` extra costs to install: wall time, packages and disk.

Reads the ``ros2`` extra's requirements from ``pyproject.toml``, makes a fresh virtualenv in
a temporary folder (the Python running this script, with pip), installs just those
requirements into it with ``pip install --no-compile`` (as ``make install`` installs), and
records the wall time of that install, the packages it added (``pip list`` after against
before) and the bytes they added to the virtualenv. The network reaches the package index
only; the time includes the downloads (pip's cache is kept, so a second run reads the wheels
from there: ``--no-cache`` measures a cold install). Writes
``benchmarks/results/ros2_install.json`` (with the provenance: commit, CPU, date) and prints
it.

    python benchmarks/ros2_install.py [--no-cache] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

from covio.io import atomic_write_text
from covio.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "ros2_install.json"


def ros2_requirements(pyproject: Path = ROOT / "pyproject.toml") -> list[str]:
    """The ``ros2`` extra's requirement strings."""
    extras = tomllib.loads(pyproject.read_text())["project"]["optional-dependencies"]
    if "ros2" not in extras:
        raise KeyError(f"{pyproject}: no 'ros2' extra in [project.optional-dependencies]")
    return list(extras["ros2"])


def folder_bytes(folder: Path) -> int:
    """The bytes of the files under ``folder`` (links not followed)."""
    total = 0
    for path, _, files in os.walk(folder):
        for name in files:
            file = Path(path, name)
            if not file.is_symlink():
                total += file.stat().st_size
    return total


def _packages(python: Path) -> set[str]:
    listed = subprocess.run(
        [str(python), "-m", "pip", "list", "--format", "json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return {f"{p['name']}=={p['version']}" for p in json.loads(listed)}


def measure(requirements: list[str], no_cache: bool) -> dict[str, Any]:
    """Install ``requirements`` into a fresh virtualenv; time, packages added, bytes added."""
    with tempfile.TemporaryDirectory(prefix="covio-ros2-install-") as tmp:
        venv = Path(tmp) / "venv"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        python = venv / "bin" / "python"
        before_packages = _packages(python)
        before_bytes = folder_bytes(venv)
        command = [str(python), "-m", "pip", "install", "-q", "--no-compile", *requirements]
        if no_cache:
            command.insert(4, "--no-cache-dir")
        start = time.perf_counter()
        subprocess.run(command, check=True)
        seconds = time.perf_counter() - start
        added = sorted(_packages(python) - before_packages)
        return {
            "install_s": round(seconds, 1),
            "packages_added": len(added),
            "bytes_added": folder_bytes(venv) - before_bytes,
            "added": added,
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-cache", action="store_true", help="pip --no-cache-dir")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    requirements = ros2_requirements()
    found = measure(requirements, args.no_cache)
    results = {
        "provenance": provenance(),
        "settings": {
            "requirements": requirements,
            "python": sys.version.split()[0],
            "pip_cache": not args.no_cache,
        },
        **found,
        "megabytes_added": round(found["bytes_added"] / 1e6, 1),
    }
    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
