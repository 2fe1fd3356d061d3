"""The asynchronous learner's defaults (covio.realtime.defaults) in `covio run` and the node."""

from __future__ import annotations

import pytest
import torch

from covio.cli import build_parser
from covio.cli.options import apply_realtime_defaults, learner_config
from covio.cli.ros2 import node_settings
from covio.errors import OptionError
from covio.online import OnlineConfig
from covio.realtime.defaults import PAPER_LEARNER, REALTIME_LEARNER, realtime_online_config

KEYS = ("update_cycles", "batch_size", "train_height", "train_width", "frozen_depth_stages")


def config_of(*argv: str) -> OnlineConfig:
    args = build_parser().parse_args(
        ["run", "synth:sunny_city", "--checkpoint", "shipped", "--out", "x", *argv]
    )
    apply_realtime_defaults(args, args.asynchronous)
    return learner_config(args)


def settings(config: OnlineConfig) -> dict:
    return {k: getattr(config, k) for k in KEYS}


def expected(preset: dict) -> dict:
    base = settings(OnlineConfig())
    return {**base, **preset}


def test_async_runs_the_real_time_settings_and_sync_the_papers() -> None:
    assert settings(config_of("--async")) == expected(REALTIME_LEARNER)
    assert settings(config_of()) == expected(PAPER_LEARNER)
    assert settings(config_of("--async", "--paper-settings")) == expected(PAPER_LEARNER)
    assert settings(realtime_online_config(OnlineConfig())) == expected(REALTIME_LEARNER)
    assert settings(realtime_online_config(OnlineConfig(), paper=True)) == expected(PAPER_LEARNER)


@pytest.mark.parametrize(
    ("argv", "key", "value"),
    [
        (("--update-cycles", "4"), "update_cycles", 4),
        (("--batch-size", "2"), "batch_size", 2),
        (("--train-height", "64", "--train-width", "128"), "train_width", 128),
        (("--frozen-depth-stages", "3"), "frozen_depth_stages", 3),
    ],
)
def test_an_explicit_flag_wins_over_the_real_time_settings(argv, key, value) -> None:
    config = config_of("--async", *argv)
    assert getattr(config, key) == value
    others = {k: v for k, v in expected(REALTIME_LEARNER).items() if k != key}
    if key == "train_width":
        others.pop("train_height")
    assert {k: v for k, v in settings(config).items() if k in others} == others


def test_the_real_time_precision_is_bf16_only_on_amx_cpus_where_the_check_held() -> None:
    from covio.realtime.defaults import realtime_precision

    assert realtime_precision("cpu", amx_bf16=True, accuracy_holds=True)[0] == "bf16"
    precision, why = realtime_precision("cpu", amx_bf16=False, accuracy_holds=True)
    assert precision == "fp32" and "no AMX-BF16" in why
    precision, why = realtime_precision("cpu", amx_bf16=True, accuracy_holds=False)
    assert precision == "fp32" and "failed" in why
    assert realtime_precision("cuda", amx_bf16=True, accuracy_holds=True)[0] == "fp32"
    precision, why = realtime_precision(
        "cpu", amx_bf16=True, accuracy_holds=True, predictor_backend="onnxruntime"
    )
    assert precision == "fp32" and "ONNX Runtime" in why
    precision, why = realtime_precision(
        "cpu", amx_bf16=True, accuracy_holds=True, predictor_backend="onnxruntime-int8"
    )
    assert precision == "fp32" and "onnxruntime-int8" in why
    # auto (the CLI's default) leaves bf16 to the AMX CPU: the predictor then runs PyTorch
    assert realtime_precision("cpu", True, True, predictor_backend="auto")[0] == "bf16"


def test_the_cli_fills_the_precision_from_the_cpu_for_the_real_time_settings_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import covio.provenance
    import covio.realtime.defaults

    monkeypatch.setattr(covio.realtime.defaults, "BF16_ACCURACY_HOLDS", True)
    monkeypatch.setattr(covio.provenance, "cpu_description", lambda: {"amx_bf16": True})
    device = ("--device", "cpu")
    assert config_of("--async", *device).precision == "bf16"
    assert config_of("--async", *device, "--precision", "fp32").precision == "fp32"
    assert config_of("--async", *device, "--paper-settings").precision == "fp32"
    assert config_of(*device).precision == "fp32"
    monkeypatch.setattr(covio.provenance, "cpu_description", lambda: {"amx_bf16": False})
    assert config_of("--async", *device).precision == "fp32"


def test_the_precision_choice_keeps_fp32_where_bf16_cannot_run_and_says_why(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import covio.provenance
    import covio.realtime.defaults
    from covio.realtime.defaults import realtime_precision
    from covio.ros2.node import NodeSettings

    monkeypatch.setattr(covio.provenance, "cpu_description", lambda: {"amx_bf16": True})
    monkeypatch.setattr(covio.realtime.defaults, "BF16_ACCURACY_HOLDS", None)
    precision, why = realtime_precision("cpu")
    assert precision == "fp32" and "has not been run" in why
    monkeypatch.setattr(covio.realtime.defaults, "BF16_ACCURACY_HOLDS", True)
    # ONNX Runtime runs the predictor in fp32 only.
    onnx = config_of("--async", "--device", "cpu", "--predictor-backend", "onnxruntime")
    assert onnx.precision == "fp32"
    # The node picks for the device its learner runs on, and runs the networks there.
    args = build_parser().parse_args(["ros2", "node", "--device", "cpu"])
    settings = node_settings(args)
    assert args.precision == "bf16" and "AMX-BF16" in args.precision_choice
    assert (settings.device, settings.predictor_device) == ("cpu", "cpu")
    assert settings.online.precision == "bf16"
    if not torch.cuda.is_available():
        args = build_parser().parse_args(["ros2", "node", "--device", "cuda:0"])
        with pytest.raises(OptionError, match=r"--device/--precision: .*CUDA is not available"):
            node_settings(args)
        args = build_parser().parse_args(["ros2", "node", "--predictor-device", "cuda"])
        with pytest.raises(OptionError, match="--predictor-device/--precision"):
            node_settings(args)
    with pytest.raises(ValueError, match="predictor_device: device: expected auto, cpu"):
        NodeSettings(predictor_device="tpu")
    with pytest.raises(ValueError, match="catch_up: an integer >= 0"):
        NodeSettings(catch_up=-1)


def test_split_cpus_option_fills_from_the_default_and_needs_the_async_learner(
    monkeypatch: pytest.MonkeyPatch, tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    import covio.realtime.defaults
    from covio.cli import main

    run = ["run", "synth:sunny_city", "--checkpoint", "shipped", "--out", str(tmp_path / "r")]
    for default in (False, True):
        monkeypatch.setattr(covio.realtime.defaults, "SPLIT_CPUS", default)
        args = build_parser().parse_args(["ros2", "node", "--device", "cpu"])
        assert node_settings(args).split_cpus is default
        args = build_parser().parse_args([*run, "--async"])
        apply_realtime_defaults(args, True)
        assert args.split_cpus == ("on" if default else "off")
        args = build_parser().parse_args(run)
        apply_realtime_defaults(args, False)
        assert args.split_cpus == "off"  # the synchronous learner has nothing to split
    args = build_parser().parse_args(["ros2", "node", "--split-cpus", "off", "--device", "cpu"])
    assert node_settings(args).split_cpus is False
    assert main([*run, "--split-cpus", "on"]) == 2
    assert "--split-cpus places the asynchronous predictor and learner" in capsys.readouterr().err
