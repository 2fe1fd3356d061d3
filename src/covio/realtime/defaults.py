"""The asynchronous learner's default settings: what keeps up in real time on a robot's CPU.

The paper's ``c = 5`` update cycles on ``b = 3`` triplets at the network resolution cost one to
two seconds per step on a 2-core CPU at 320×96, so at 10 Hz the learner adapts a few per cent
of the triplets. ``benchmarks/realtime_frontier.py`` runs asynchronous CoVIO across the
settings that trade the learner's cost for learning and picks, by a rule fixed before the sweep,
the one :data:`REALTIME_LEARNER` holds; ``covio run --async`` and ``covio ros2 node`` use it
unless ``--paper-settings`` (or an explicit ``--update-cycles``, ``--batch-size``,
``--frozen-depth-stages``, ``--train-height/--train-width``) says otherwise. Measured numbers:
docs/realtime-and-robot.md.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from covio.online import OnlineConfig

__all__ = ["PAPER_LEARNER", "REALTIME_LEARNER", "realtime_online_config"]

PAPER_LEARNER: dict[str, Any] = {"update_cycles": 5, "batch_size": 3, "frozen_depth_stages": 0}
# benchmarks/results/realtime_frontier.json (2026-12-23, commit c04e2b2, AMD EPYC Zen 2, 2 cores,
# no AMX; the shipped model at 320×96, 10 Hz, one run per drive and setting, the learner taking
# the predictor's PoseNet-encoder maps): the one setting that adapted at least half the
# triplets on every drive (53–64 %, 0.15–0.18 s per step) is one update cycle on the current
# triplet alone with the depth decoder's four lowest-resolution stages kept at their source
# weights (only its full-resolution stage, the disparity heads and the pose decoder learn); its
# mean t_err over the four drives, 35.2 %, is also the lowest of the thirteen settings (38.2 %
# with the whole decoder learning at 34–45 % adapted, 45.8 % for the paper's c = 5, b = 3 at
# 3–6 %, 61.5 % for only-source). b = 1: no replay samples in the batch.
REALTIME_LEARNER: dict[str, Any] = {"update_cycles": 1, "batch_size": 1, "frozen_depth_stages": 4}


def realtime_online_config(config: OnlineConfig, *, paper: bool = False) -> OnlineConfig:
    """``config`` with the asynchronous defaults (or the paper's settings with ``paper``)."""
    return dataclasses.replace(config, **(PAPER_LEARNER if paper else REALTIME_LEARNER))
