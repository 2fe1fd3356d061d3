"""The asynchronous learner's defaults (covio.realtime.defaults) in `covio run` and the node."""

from __future__ import annotations

import pytest

from covio.cli import build_parser
from covio.cli.options import apply_realtime_defaults, learner_config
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
