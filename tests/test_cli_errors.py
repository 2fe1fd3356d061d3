"""The ``covio`` command's bad-input paths: one line on stderr, the right exit status, never a
traceback for a user error, always one for a bug.

Run in-process through :func:`covio.cli.main` (what the ``covio`` script calls); two run as the
user runs them, in a fresh interpreter: a closed pipe and an interrupt."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from covio.cli import main

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "COVIO_TRACEBACK": ""}


@pytest.fixture(autouse=True)
def _no_traceback_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("COVIO_TRACEBACK", raising=False)


def user_error(capsys: pytest.CaptureFixture[str], argv: list[str], *names: str) -> str:
    """``main(argv)`` exits 1 with one ``covio CMD: error: ...`` line naming ``names``."""
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 1, (status, err)
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if ": error: " in line]
    assert len(errors) == 1, err
    for name in names:
        assert name in errors[0], (name, errors[0])
    return errors[0]


def usage_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """``main(argv)`` is a usage error (exit 2, argparse's or an OptionError); its stderr."""
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse
        status = int(exc.code or 0)
    err = capsys.readouterr().err
    assert status == 2, (status, err)
    assert "Traceback" not in err, err
    return err


# ------------------------------------------------------------------------------- user errors
def test_adapt_with_a_nonexistent_checkpoint(tmp_path: Path, capsys) -> None:
    argv = ["adapt", "synth:night_city:frames=3", "--checkpoint", "/nonexistent"]
    user_error(capsys, [*argv, "--out", str(tmp_path / "run"), "--no-progress"], "/nonexistent")


@pytest.mark.slow
def test_adapt_with_a_covz_checkpoint(tmp_path: Path, capsys) -> None:
    from covio.models import ModelConfig, Networks
    from covio.pretrained import save_covz

    covz = save_covz(
        Networks(ModelConfig(height=64, width=96, backbone="tiny")),
        tmp_path / "x.covz",
        preset=None,
    )
    argv = ["adapt", "synth:night_city:frames=3", "--checkpoint", str(covz), "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "run"), "--lengths-m", "1", "2"]) == 0
    assert (tmp_path / "run" / "run.json").is_file()


def test_missing_trajectory_file_is_named(tmp_path: Path, capsys) -> None:
    missing = str(tmp_path / "missing.txt")
    user_error(capsys, ["evaluate", "--gt", missing, "--est", missing], "missing.txt")


def test_unknown_domain_is_a_user_error(tmp_path: Path, capsys) -> None:
    line = user_error(capsys, ["synth", "--domain", "no_such_domain", "--out", str(tmp_path)])
    assert line.startswith("covio synth: error: unknown domain 'no_such_domain'; built-in: ")


def test_infer_with_a_nonexistent_checkpoint(tmp_path: Path, capsys) -> None:
    argv = ["infer", "--checkpoint", "/nonexistent", "a.png", "--out", str(tmp_path)]
    user_error(capsys, [*argv, "--device", "cpu"], "/nonexistent")


def test_checkpoint_info_of_a_covz_file_and_the_shipped_model(tmp_path: Path, capsys) -> None:
    from covio.models import ModelConfig, Networks
    from covio.pretrained import save_covz

    covz = save_covz(
        Networks(ModelConfig(height=64, width=96, backbone="tiny")),
        tmp_path / "x.covz",
        preset=None,
    )
    assert main(["checkpoint", "info", str(covz)]) == 0
    out = capsys.readouterr().out
    assert "format:      covz" in out and "96x64" in out
    assert main(["checkpoint", "info", "shipped"]) == 0
    out = capsys.readouterr().out
    assert "format:      shipped" in out and "320x96" in out
    user_error(capsys, ["checkpoint", "info", str(tmp_path)], str(tmp_path))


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


def test_data_check_stops_at_a_truncated_png(truncated_kitti: Path, capsys) -> None:
    argv = ["data", "check", str(truncated_kitti)]
    user_error(capsys, argv, "covio data check:", "000002.png", "frame 2", "unreadable image")


def test_data_check_skips_a_truncated_png_with_skip_bad_frames(truncated_kitti: Path, capsys):
    assert main(["data", "check", str(truncated_kitti), "--skip-bad-frames"]) == 0
    captured = capsys.readouterr()
    assert "4 frames decoded, 1 skipped" in captured.out
    assert "000002.png" in captured.err and "Traceback" not in captured.err


def test_infer_on_a_truncated_png(truncated_kitti: Path, tmp_path: Path, capsys) -> None:
    from covio.models import ModelConfig, Networks
    from covio.models.checkpoint import save_checkpoint

    ckpt = save_checkpoint(
        Networks(ModelConfig(height=64, width=96, backbone="tiny")), tmp_path / "ckpt"
    )
    png = truncated_kitti / "sequences" / "00" / "image_2" / "000002.png"
    argv = ["infer", "--checkpoint", str(ckpt), str(png), "--out", str(tmp_path / "out")]
    user_error(capsys, argv, "000002.png", "unreadable image")


def test_a_missing_file_the_user_named_is_one_line(tmp_path: Path, capsys) -> None:
    user_error(capsys, ["buffer", "inspect", str(tmp_path / "nothing")], "nothing")


# ------------------------------------------------------------------------------ usage errors
def test_unknown_option_is_a_usage_error(capsys) -> None:
    assert "unrecognized arguments: --no-such-option" in usage_error(
        capsys, ["synth", "--no-such-option"]
    )


def test_unknown_command_is_a_usage_error(capsys) -> None:
    assert "invalid choice: 'no-such-command'" in usage_error(capsys, ["no-such-command"])


@pytest.mark.parametrize(
    "argv",
    [
        ["evaluate", "--gt", "a.txt", "--est", "b.txt"],
        ["report", "run"],
        ["adapt", "synth:night_city", "--checkpoint", "c", "--out", "o"],
        ["transfer", "synth:night_city", "--checkpoint", "c", "--out", "o"],
        ["run", "synth:night_city", "--checkpoint", "c", "--out", "o"],
    ],
    ids=lambda argv: argv[0],
)
@pytest.mark.parametrize("lengths", [["--lengths-m", "10", "x"], ["--lengths-m", "-5"]])
def test_bad_lengths_are_a_usage_error_at_parse_time(argv, lengths, capsys) -> None:
    err = usage_error(capsys, [*argv, *lengths])
    assert "argument --lengths-m: " in err and "segment lengths" in err


def test_bad_lengths_under_the_old_spelling_name_it(capsys) -> None:
    err = usage_error(capsys, ["evaluate", "--gt", "a", "--est", "b", "--lengths", "10,x"])
    assert "argument --lengths: " in err


@pytest.mark.parametrize("seeds", [["1", "x"], ["0,y"]])
def test_bad_seeds_are_a_usage_error(seeds, capsys) -> None:
    assert "argument --seeds: " in usage_error(capsys, ["experiment", "smoke", "--seeds", *seeds])


def test_a_bad_synthetic_spec_is_a_usage_error_naming_it(tmp_path: Path, capsys) -> None:
    for command in ("adapt", "transfer", "run"):
        argv = [command, "synth:moon", "--checkpoint", "c", "--out", str(tmp_path / "o")]
        err = usage_error(capsys, argv)
        assert f"covio {command}: error: synth:moon: unknown domain 'moon'" in err
        assert not (tmp_path / "o").exists()
    err = usage_error(
        capsys, ["adapt", "synth:night_city:fps=3", "--checkpoint", "c", "--out", "o"]
    )
    assert "bad option 'fps=3'" in err


def test_a_bad_learner_setting_is_a_usage_error(tmp_path: Path, capsys) -> None:
    argv = ["adapt", "synth:night_city", "--checkpoint", "c", "--out", str(tmp_path / "o")]
    err = usage_error(capsys, [*argv, "--batch-size", "0"])
    assert "covio adapt: error: invalid option value: batch_size must be >= 1" in err
    assert not (tmp_path / "o").exists()


def test_missing_out_and_positive_ints(tmp_path: Path, capsys) -> None:
    assert "covio synth: error: --out is required" in usage_error(capsys, ["synth"])
    assert "argument --frames: expected a positive integer" in usage_error(
        capsys, ["synth", "--frames", "0", "--out", str(tmp_path)]
    )
    err = usage_error(capsys, ["synth", "--height", "4", "--out", str(tmp_path)])
    assert "image size must be at least 8x8" in err


def test_export_without_checkpoint_or_out(capsys) -> None:
    err = usage_error(capsys, ["export", "onnx", "--out", "o"])
    assert "the following arguments are required: --checkpoint" in err
    err = usage_error(capsys, ["export", "ros2bag", "run"])
    assert "the following arguments are required: --out" in err


# ---------------------------------------------------------------------------- bugs and pipes
def test_a_value_error_is_a_bug_with_its_traceback(monkeypatch, capsys) -> None:
    import covio.cli.buffer as buffer_cli

    def broken(args):
        raise ValueError("a bug, not the user's input")

    def disk_full(args):
        raise OSError(28, "No space left on device")  # names no file: not the user's input

    monkeypatch.setattr(buffer_cli, "run_inspect", broken)
    with pytest.raises(ValueError, match="a bug"):
        main(["buffer", "inspect", "x"])
    monkeypatch.setattr(buffer_cli, "run_inspect", disk_full)
    with pytest.raises(OSError, match="No space left"):
        main(["buffer", "inspect", "x"])


def test_covio_traceback_shows_user_errors_too(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("COVIO_TRACEBACK", "1")
    with pytest.raises(FileNotFoundError):
        main(["buffer", "inspect", str(tmp_path / "nothing")])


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


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_an_interrupted_command_says_so_in_one_line(tmp_path: Path) -> None:
    """Ctrl-C on a running ``covio synth``: exit 130, ``covio synth: interrupted``."""
    out = tmp_path / "out"
    argv = ["synth", "--frames", "5000", "--height", "32", "--width", "96", "--no-progress"]
    process = subprocess.Popen(
        [sys.executable, "-m", "covio.cli", *argv, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        # A pytest-xdist worker ignores SIGINT, and an ignored signal stays ignored across
        # exec: give the command the default disposition a shell gives it.
        preexec_fn=_default_sigint,
    )
    deadline = time.monotonic() + 240
    while not list(out.rglob("*.png")) and time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        time.sleep(0.1)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert err.strip().splitlines() == ["covio synth: interrupted"], err


def test_the_real_time_paths_refuse_the_baselines_and_a_gyro_they_do_not_have(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """--async and the ROS 2 node run PoseNet's predictor: not the baselines; the node's gyro
    (--gyro rotation, loss, loss+rotation) needs --gyro-source (checked before rclpy is
    needed)."""
    spec = "synth:forest_road:frames=5"
    argv = ["run", spec, "--checkpoint", "shipped", "--async", "--mode", "imu"]
    err = usage_error(capsys, [*argv, "--out", str(tmp_path)])
    assert "baselines" in err and "drop --async" in err
    argv = ["run", spec, "--checkpoint", "shipped", "--async", "--generalizer-rate", "0.001"]
    err = usage_error(capsys, [*argv, "--out", str(tmp_path)])
    assert "--generalizer-rate" in err and "synchronous" in err
    err = usage_error(capsys, ["ros2", "node", "--generalizer-rate", "0.001"])
    assert "--generalizer-rate" in err and "synchronous" in err
    err = usage_error(capsys, ["ros2", "node", "--generalizer-mean"])
    assert "--generalizer-mean" in err and "synchronous" in err
    err = usage_error(capsys, ["ros2", "node", "--mode", "speed-only"])
    assert "baselines" in err
    for gyro in ("loss", "loss+rotation"):
        err = usage_error(capsys, ["ros2", "node", "--gyro", gyro])
        assert "gyro_source imu" in err, gyro
    err = usage_error(capsys, ["ros2", "node", "--gyro", "rotation"])
    assert "gyro_source imu" in err
    err = usage_error(
        capsys, ["ros2", "node", "--gyro-source", "imu", "--imu-to-base", "0", "0", "0", "2"]
    )
    assert "imu_to_base" in err and "unit length" in err
