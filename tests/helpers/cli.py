"""``covio ARGV`` in the test's own process."""

from __future__ import annotations

import subprocess

import pytest


def run_covio(capsys: pytest.CaptureFixture[str], *argv: str) -> subprocess.CompletedProcess[str]:
    """``covio ARGV`` in this process (a subprocess would spend most of the test importing
    torch): its exit status and what it wrote, as a finished process's."""
    from covio.cli import main

    capsys.readouterr()
    status = main(list(argv))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(["covio", *argv], status, out, err)
