"""The synchronous learner's default settings: what retains, beyond the paper's CoVIO.

:class:`~covio.online.OnlineConfig`'s own defaults are the paper's learner, and every
experiment spec, the library and the asynchronous learner keep them. The commands that run the
synchronous learner in the ``covio`` mode (``covio adapt``, ``covio run`` without ``--async``,
``covio transfer``, ``covio demo``) default to :data:`RETENTION_LEARNER` instead, unless
``--paper-settings`` (or the option itself, given explicitly) says otherwise.

:data:`RETENTION_LEARNER` is round 10's candidate of ``benchmarks/results/retention/RULE.md``
(chosen on seeds 7–11) with round 14's ``resume_experts``, made the default by round 14's rule,
written before its run, on held-out seeds 22–26 and the two KITTI excerpts: a buffer of N = 25
that fills (the centred similarity, reservoir eviction), the current triplet's share of the
loss 3/4, a slow generalizer (an exponential moving average of the decoder weights at 2e-3 per
update, which each new sequence starts from), the deployments kept as experts (for frozen
evaluations, and each sequence resuming the expert whose look is nearest its first frame), and
each pose's length from the IMU distance. Measured numbers and their costs (the real highway's
frozen after-all error among them, and a resume that did not beat carrying on):
docs/online-learning.md, "Forgetting and retention".
"""

from __future__ import annotations

import dataclasses
from typing import Any

from covio.online.config import OnlineConfig

__all__ = [
    "RETENTION_LEARNER",
    "RETENTION_REPLAY",
    "mode_defaults",
    "retention_online_config",
]

# OnlineConfig's fields (the replay buffer's apart, below).
RETENTION_LEARNER: dict[str, Any] = {
    "current_weight": 0.75,
    "generalizer_rate": 0.002,
    "experts": True,
    "resume_experts": True,
    "pose_length": "imu",
}
# ReplayConfig's fields.
RETENTION_REPLAY: dict[str, Any] = {
    "max_size": 25,
    "similarity_rule": "centred",
    "policy": "reservoir",
}


def retention_online_config(config: OnlineConfig, mode: str = "covio") -> OnlineConfig:
    """``config`` with the synchronous commands' defaults for ``mode`` (:func:`mode_defaults`;
    the covio mode: :data:`RETENTION_LEARNER` and :data:`RETENTION_REPLAY`) in place of its own
    values of those fields."""
    learner, replay = mode_defaults(mode)
    return dataclasses.replace(
        config, replay=dataclasses.replace(config.replay, **replay), **learner
    )


def mode_defaults(mode: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The synchronous commands' defaults for one mode: ``(OnlineConfig fields, ReplayConfig
    fields)``. The covio mode: :data:`RETENTION_LEARNER` and :data:`RETENTION_REPLAY`; the
    no-replay and only-source modes: its pose length alone (so that the modes compare like with
    like); the baselines: none."""
    if mode == "covio":
        return RETENTION_LEARNER, RETENTION_REPLAY
    if mode in ("no-replay", "only-source"):
        return {"pose_length": RETENTION_LEARNER["pose_length"]}, {}
    return {}, {}
