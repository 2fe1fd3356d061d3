"""The ``covio`` command's bad-input paths, run as the user runs them: one line on stderr, the
right exit status, never a traceback for a user error."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "COVIO_TRACEBACK": ""}


def covio(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``covio ARGV`` in a fresh interpreter (``python -m covio.cli``)."""
    return subprocess.run(
        [sys.executable, "-m", "covio.cli", *argv],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        timeout=600,
    )


def assert_user_error(result: subprocess.CompletedProcess[str], command: str, *names: str) -> str:
    """Exit 1, one ``covio CMD: error: ...`` line naming ``names``, no traceback."""
    assert result.returncode == 1, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(f"covio {command}: error: ")]
    assert len(errors) == 1, result.stderr
    for name in names:
        assert name in errors[0], (name, errors[0])
    return errors[0]


def test_adapt_with_a_nonexistent_checkpoint(tmp_path: Path) -> None:
    result = covio(
        "adapt",
        "synth:night_city:frames=3",
        "--checkpoint",
        "/nonexistent",
        "--out",
        str(tmp_path / "run"),
        "--no-progress",
    )
    assert_user_error(result, "adapt", "/nonexistent")


@pytest.mark.slow
def test_adapt_with_a_covz_checkpoint(tmp_path: Path) -> None:
    from covio.models import ModelConfig, Networks
    from covio.pretrained import save_covz

    covz = save_covz(Networks(ModelConfig(height=64, width=96)), tmp_path / "x.covz", preset=None)
    result = covio(
        "adapt",
        "synth:night_city:frames=3",
        "--checkpoint",
        str(covz),
        "--out",
        str(tmp_path / "run"),
        "--no-progress",
        "--lengths",
        "1,2",
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "run" / "run.json").is_file()


def test_synth_list_into_head_ends_quietly() -> None:
    command = f"{sys.executable} -m covio.cli synth --list | head -1"
    result = subprocess.run(
        ["bash", "-c", f"set -o pipefail; {command}"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=300,
    )
    assert len(result.stdout.splitlines()) == 1
    assert result.stderr == "", result.stderr
    assert result.returncode in (0, 141)


def test_unknown_option_is_a_usage_error() -> None:
    result = covio("synth", "--no-such-option")
    assert result.returncode == 2
    assert "unrecognized arguments: --no-such-option" in result.stderr
    assert "Traceback" not in result.stderr


def test_bad_lengths_value_is_a_usage_error(tmp_path: Path) -> None:
    result = covio("evaluate", "--gt", "a.txt", "--est", "b.txt", "--lengths", "10,x")
    assert result.returncode == 2
    assert "--lengths" in result.stderr and "Traceback" not in result.stderr


def test_missing_trajectory_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "missing.txt"
    result = covio("evaluate", "--gt", str(missing), "--est", str(missing))
    assert_user_error(result, "evaluate", "missing.txt")


def test_unknown_domain_is_a_user_error(tmp_path: Path) -> None:
    result = covio("synth", "--domain", "no_such_domain", "--out", str(tmp_path))
    assert_user_error(result, "synth", "no_such_domain")


def test_infer_with_a_nonexistent_checkpoint(tmp_path: Path) -> None:
    result = covio(
        "infer", "--checkpoint", "/nonexistent", "a.png", "--out", str(tmp_path), "--device", "cpu"
    )
    assert_user_error(result, "infer", "/nonexistent")


def test_checkpoint_info_of_a_covz_file_and_the_shipped_model(tmp_path: Path) -> None:
    from covio.models import ModelConfig, Networks
    from covio.pretrained import save_covz

    covz = save_covz(Networks(ModelConfig(height=64, width=96)), tmp_path / "x.covz", preset=None)
    result = covio("checkpoint", "info", str(covz))
    assert result.returncode == 0, result.stderr
    assert "format:      covz" in result.stdout and "96x64" in result.stdout
    result = covio("checkpoint", "info", "shipped", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "format:      shipped" in result.stdout and "320x96" in result.stdout


@pytest.fixture(scope="module")
def truncated_kitti(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 5-frame KITTI-layout dataset (sequence 00) whose frame 2 is a truncated PNG."""
    from covio.data import write_kitti_sequence
    from covio.synth import SyntheticSequence

    root = tmp_path_factory.mktemp("kitti")
    synthetic = SyntheticSequence("night_city", frames=5, height=64, width=96, seed=3)
    seq_dir = write_kitti_sequence(synthetic, root, "00", imu=synthetic.imu_stream)
    png = seq_dir / "image_2" / "000002.png"
    png.write_bytes(png.read_bytes()[:200])  # the header reads, the pixels do not
    return root


def test_data_check_stops_at_a_truncated_png(truncated_kitti: Path) -> None:
    result = covio("data", "check", str(truncated_kitti))
    assert_user_error(result, "data check", "000002.png", "frame 2", "unreadable image")


def test_data_check_skips_a_truncated_png_with_skip_bad_frames(truncated_kitti: Path) -> None:
    result = covio("data", "check", str(truncated_kitti), "--skip-bad-frames")
    assert result.returncode == 0, result.stderr
    assert "4 frames decoded, 1 skipped" in result.stdout
    assert "000002.png" in result.stderr and "Traceback" not in result.stderr


def test_infer_on_a_truncated_png(truncated_kitti: Path, tmp_path: Path) -> None:
    from covio.models import ModelConfig, Networks
    from covio.models.checkpoint import save_checkpoint

    ckpt = save_checkpoint(Networks(ModelConfig(height=64, width=96)), tmp_path / "ckpt")
    png = truncated_kitti / "sequences" / "00" / "image_2" / "000002.png"
    result = covio("infer", "--checkpoint", str(ckpt), str(png), "--out", str(tmp_path / "out"))
    assert_user_error(result, "infer", "000002.png", "unreadable image")


def test_old_spellings_are_hidden_aliases(capsys: pytest.CaptureFixture[str]) -> None:
    from covio.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(
        ["evaluate", "--pred", "e.txt", "--gt", "g.txt", "--format", "tum", "--out", "m.json"]
    )
    assert (str(args.est), args.trajectory_format, str(args.output)) == ("e.txt", "tum", "m.json")
    err = capsys.readouterr().err
    assert "--pred is deprecated, use --est" in err and "use --trajectory-format" in err
    args = parser.parse_args(["pretrain", "--out", "r", "--lr", "0.5", "--lr-step", "3"])
    assert (args.lr, args.lr_step) == (0.5, 3)
    args = parser.parse_args(["data", "info", "x", "--format", "kitti"])
    assert args.source_format == "kitti"
    args = parser.parse_args(["report", "run", "--out", "r.html"])
    assert str(args.output) == "r.html"
    helps = subprocess.run(
        [sys.executable, "-m", "covio.cli", "evaluate", "--help"], capture_output=True, text=True
    ).stdout
    assert "--est" in helps and "--pred" not in helps and "--format " not in helps
