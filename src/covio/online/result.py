"""What the online learner did with one frame: :class:`StepResult` and its per-frame log row."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["StepResult"]


@dataclass
class StepResult:
    """What :meth:`covio.online.Learner.step` did with one frame.

    Attributes:
        index: the frame's index in its sequence.
        kept: passed the distance gate (``False``: skipped, nothing else ran).
        distance_m: IMU distance from the last kept frame (carried over while skipping).
        pose: ``(4, 4)`` ``T_t_{t−1}`` from the previous kept frame to this one (identity for the
            first frame and for skipped frames).
        T_world_cam: ``(4, 4)`` the trajectory's pose of this frame (the first frame is the
            world origin).
        adapted: update cycles ran on this frame (a full triplet was available).
        losses: of the last cycle's forward pass: ``loss``, ``photometric``, ``smoothness``,
            ``velocity`` (current triplet's velocity term) — empty when not adapted.
        first_loss: total loss of the first cycle (NaN when not adapted).
        seconds: wall time per phase: ``total``, ``prepare`` (resize, tensors), ``buffer``
            (feature + buffer update + draw), ``encode`` (frozen encoders), ``cycles``.
        buffer_size: samples in the replay buffer after this step.
        added: the current triplet entered the buffer.
        max_similarity: the offered triplet's maximum similarity to the buffer before it was
            offered, as the threshold test saw it (the cosine of the features, or the
            configured rule's similarity: :attr:`covio.replay.ReplayConfig.similarity_rule`);
            NaN when no triplet was offered or the buffer was empty.
        evicted: keys removed from the buffer by this step.
        replay_samples: replay samples in the batch; ``replay_short``: fewer than ``b − 1``
            were available; ``replay_other``: how many of them come from another sequence than
            the current triplet's (by the sequence name the learner was given).
        nonfinite_updates: cycles whose update was skipped for a non-finite loss/gradient.
        key: the triplet's buffer key (``"<sequence>/<frame index>"``), or ``None``.
        shared_pose_features: the current triplet's PoseNet-encoder features were given (by the
            real-time predictor, :meth:`covio.online.Learner.adapt_triplet`) and used, not
            computed again.
        recent_triplets: earlier triplets of the stream in the batch beside the current one
            (the asynchronous learner's catch-up: :meth:`covio.online.Learner.adapt_triplet`'s
            ``recent``).
    """

    index: int
    kept: bool
    distance_m: float
    pose: np.ndarray
    T_world_cam: np.ndarray
    adapted: bool = False
    losses: dict[str, float] = field(default_factory=dict)
    first_loss: float = math.nan
    seconds: dict[str, float] = field(default_factory=dict)
    buffer_size: int = 0
    added: bool = False
    max_similarity: float = math.nan
    evicted: list[str] = field(default_factory=list)
    replay_samples: int = 0
    replay_short: bool = False
    replay_other: int = 0
    nonfinite_updates: int = 0
    key: str | None = None
    shared_pose_features: bool = False
    recent_triplets: int = 0

    LOG_COLUMNS = (
        "frame",
        "kept",
        "adapted",
        "distance_m",
        "loss",
        "first_loss",
        "photometric",
        "smoothness",
        "velocity",
        "seconds",
        "seconds_buffer",
        "seconds_encode",
        "seconds_cycles",
        "buffer_size",
        "added",
        "max_similarity",
        "evicted",
        "replay_samples",
        "replay_short",
        "replay_other",
        "nonfinite_updates",
    )

    def log_row(self) -> dict[str, float]:
        """One row of the per-frame CSV log (numbers only; ``evicted`` is a count)."""
        nan = math.nan
        return {
            "frame": float(self.index),
            "kept": float(self.kept),
            "adapted": float(self.adapted),
            "distance_m": self.distance_m,
            "loss": self.losses.get("loss", nan),
            "first_loss": self.first_loss,
            "photometric": self.losses.get("photometric", nan),
            "smoothness": self.losses.get("smoothness", nan),
            "velocity": self.losses.get("velocity", nan),
            "seconds": self.seconds.get("total", 0.0),
            "seconds_buffer": self.seconds.get("buffer", 0.0),
            "seconds_encode": self.seconds.get("encode", 0.0),
            "seconds_cycles": self.seconds.get("cycles", 0.0),
            "buffer_size": float(self.buffer_size),
            "added": float(self.added),
            "max_similarity": self.max_similarity,
            "evicted": float(len(self.evicted)),
            "replay_samples": float(self.replay_samples),
            "replay_short": float(self.replay_short),
            "replay_other": float(self.replay_other),
            "nonfinite_updates": float(self.nonfinite_updates),
        }
