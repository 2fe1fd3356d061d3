"""`covio pretrain --source` trains on any dataset format, here the KITTI layout on disk."""

from __future__ import annotations

import argparse

import pytest

from covio.cli import pretrain as pretrain_cli
from covio.errors import OptionError
from covio.models.checkpoint import load_checkpoint
from covio.synth import SyntheticSequence
from covio.synth.export import write_synthetic


@pytest.mark.heavy
def test_pretrain_on_a_kitti_layout_source(tmp_path) -> None:
    write_synthetic(
        SyntheticSequence("forest_road", 14, 64, 96, seed=3),
        tmp_path / "data",
        "05",
        progress=False,
    )
    parser = argparse.ArgumentParser()
    pretrain_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        [
            "pretrain",
            "--out",
            str(tmp_path / "run"),
            "--source",
            str(tmp_path / "data"),
            "--height",
            "64",
            "--width",
            "64",
            "--backbone",
            "tiny",
            "--epochs",
            "1",
            "--max-steps-per-epoch",
            "1",
            "--batch-size",
            "2",
            "--no-progress",
            "--pose-warmup-steps",
            "0",
        ]
    )
    assert args.func(args) == 0
    checkpoints = sorted((tmp_path / "run" / "checkpoints").iterdir())
    assert checkpoints, "a checkpoint per epoch"
    nets = load_checkpoint(checkpoints[-1])
    assert (nets.config.height, nets.config.width) == (64, 64)


@pytest.mark.heavy
def test_pretrain_source_takes_a_synthetic_spec_and_skips_bad_frames(tmp_path, capsys) -> None:
    from covio.cli import main

    write_synthetic(
        SyntheticSequence("forest_road", 10, 64, 96, seed=3),
        tmp_path / "data",
        "05",
        progress=False,
    )
    png = next((tmp_path / "data").rglob("000004.png"))
    png.write_bytes(png.read_bytes()[:100])
    argv = ["pretrain", "--height", "64", "--width", "64", "--epochs", "1"]
    argv += ["--max-steps-per-epoch", "1", "--batch-size", "2", "--no-progress"]
    argv += ["--pose-warmup-steps", "0", "--backbone", "tiny"]
    bad = [*argv, "--out", str(tmp_path / "a"), "--source", str(tmp_path / "data")]
    assert main(bad) == 1
    err = capsys.readouterr().err
    assert "000004.png" in err and "Traceback" not in err
    assert main([*bad[:-4], "--out", str(tmp_path / "b"), *bad[-2:], "--skip-bad-frames"]) == 0
    both = ["--source", "synth:sunny_city:frames=6", "--source", str(tmp_path / "data")]
    assert main([*argv, "--out", str(tmp_path / "c"), *both, "--skip-bad-frames"]) == 0
    assert sorted((tmp_path / "c" / "checkpoints").iterdir())


def test_drives_cycle_over_the_seeds_of_every_domain() -> None:
    from covio.pretrain import PretrainConfig
    from covio.pretrain.data import synthetic_sequences

    config = PretrainConfig(
        domains=("sunny_city", "desert_road"),
        seeds=(3, 4, 5),
        frames=4,
        height=16,
        width=48,
        drives=("highway", "stop_and_go"),
    )
    names = [s.name for s in synthetic_sequences(config)]
    assert names == [
        "sunny_city-highway-seed3",
        "sunny_city-stop_and_go-seed4",
        "sunny_city-highway-seed5",
        "desert_road-highway-seed3",
        "desert_road-stop_and_go-seed4",
        "desert_road-highway-seed5",
    ]
    assert PretrainConfig.from_dict(config.to_dict()) == config
    assert [s.name for s in synthetic_sequences(PretrainConfig(frames=4))] == ["sunny_city-seed0"]
    with pytest.raises(ValueError, match="unknown drive 'rally'"):
        PretrainConfig(drives=("rally",))
    parser = argparse.ArgumentParser()
    pretrain_cli.register(parser.add_subparsers())
    args = parser.parse_args(["pretrain", "--out", "x", "--drives", "city", "u_turn"])
    assert args.drives == ["city", "u_turn"]
    assert pretrain_cli.pretrain_config(args).loss.velocity_weight == 0.05  # the paper's λ


def test_velocity_weight_and_keyframe_distance_options() -> None:
    parser = argparse.ArgumentParser()
    pretrain_cli.register(parser.add_subparsers())
    base = ["pretrain", "--out", "x", "--gyro", "loss"]
    config = pretrain_cli.pretrain_config(parser.parse_args([*base, "--velocity-weight", "0.5"]))
    assert config.loss.velocity_weight == 0.5 and config.loss.rotation_weight == 1.0
    assert config.min_distance_m == 0.2  # the paper's keyframe distance
    args = parser.parse_args([*base, "--min-distance-m", "0.05"])
    assert pretrain_cli.pretrain_config(args).min_distance_m == 0.05
    with pytest.raises(OptionError, match="min_distance_m"):
        pretrain_cli.pretrain_config(parser.parse_args([*base, "--min-distance-m", "-0.1"]))
    with pytest.raises(OptionError, match="velocity_weight"):
        pretrain_cli.pretrain_config(parser.parse_args([*base, "--velocity-weight", "-1"]))
    assert (
        pretrain_cli.pretrain_config(parser.parse_args(base)).loss.relative_velocity_floor_m is None
    )
    args = parser.parse_args([*base, "--relative-velocity-floor-m", "0.2"])
    assert pretrain_cli.pretrain_config(args).loss.relative_velocity_floor_m == 0.2
    with pytest.raises(OptionError, match="relative_velocity_floor_m"):
        pretrain_cli.pretrain_config(parser.parse_args([*base, "--relative-velocity-floor-m", "0"]))
