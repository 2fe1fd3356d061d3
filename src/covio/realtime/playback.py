"""Replay a recorded sequence through the asynchronous variant at its real (or a given) rate.

:class:`covio.runs.RealtimeRun` turns a :class:`PlaybackResult` into a sequence folder
(:func:`covio.runs.playback_record`, :func:`covio.runs.write_sequence_folder`).

Frame ``i`` is pushed at ``start + (t_i − t_0)`` (its recorded timestamps) or ``start + i / rate``;
when a push finishes late, the next one starts at once (its delay is logged as ``late_s``).

The per-frame log (:data:`LOG_COLUMNS`, numbers only, NaN where not applicable):

* ``predictor_kept``: the predictor's gate kept the frame (a PoseNet pass);
* ``learner_kept``, ``learner_distance_m``: the learner's gate (main process) kept the frame,
  and its IMU distance from the previous kept frame (NaN when not kept);
* ``learner_took``: 1 on frame ``t`` when the learner trained on the triplet ending there;
  then ``learner_triplet_0/1/2`` are that triplet's frame indices ``t−2, t−1, t`` and
  ``learner_distance_0_m`` / ``learner_distance_1_m`` the distances it trained on
  (``t−2 → t−1``, ``t−1 → t``), ``learner_skipped_before`` the update steps skipped since the
  previous one it took; ``learner_adapted``, ``learner_seconds``, ``learner_waited_s``, ``loss``,
  ``buffer_size``, ``published_version`` describe that update step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from covio.data.frame import Frame
from covio.realtime.learner import LearnerReport
from covio.realtime.predictor import PoseEstimate
from covio.realtime.stream import RealtimeOdometry

__all__ = ["LOG_COLUMNS", "PlaybackResult", "play"]

LOG_COLUMNS = (
    "frame",
    "timestamp_s",
    "latency_s",
    "late_s",
    "weights_version",
    "predictor_kept",
    "learner_kept",
    "learner_distance_m",
    "learner_took",
    "learner_triplet_0",
    "learner_triplet_1",
    "learner_triplet_2",
    "learner_distance_0_m",
    "learner_distance_1_m",
    "learner_skipped_before",
    "learner_adapted",
    "learner_seconds",
    "learner_waited_s",
    "loss",
    "buffer_size",
    "published_version",
)


@dataclass
class PlaybackResult:
    """What a replay produced.

    Attributes:
        estimates: one per frame, in order.
        late_s: ``(N,)`` how far behind schedule each push started (seconds, >= 0).
        reports: the learner's reports (triplets it trained on), in order.
        skipped: update steps (triplets) the learner never trained on.
        triplets: update steps offered (kept frames that completed a triplet).
        kept_distances_m: frames the learner's gate kept → IMU distance from the previous one.
        wall_s: duration of the replay (first push to last pose).
        learner_status: at the end (``"running"``, ``"dead"``, ``"disabled"``, ...).
        learner_error: the learner's failure, if any.
    """

    estimates: list[PoseEstimate]
    late_s: np.ndarray
    reports: list[LearnerReport] = field(default_factory=list)
    skipped: int = 0
    triplets: int = 0
    kept_distances_m: dict[int, float] = field(default_factory=dict)
    wall_s: float = 0.0
    learner_status: str = "disabled"
    learner_error: str | None = None

    @property
    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` ``T_world_cam`` of every frame."""
        return np.stack([e.T_world_cam for e in self.estimates])

    def log(self) -> dict[str, np.ndarray]:
        """The per-frame log (columns :data:`LOG_COLUMNS`, see the module docstring)."""
        n = len(self.estimates)
        out = {name: np.full(n, math.nan) for name in LOG_COLUMNS}
        out["frame"] = np.arange(n, dtype=np.float64)
        out["timestamp_s"] = np.array([e.timestamp_s for e in self.estimates])
        out["latency_s"] = np.array([e.latency_s for e in self.estimates])
        out["late_s"] = np.asarray(self.late_s, dtype=np.float64)
        out["weights_version"] = np.array([e.weights_version for e in self.estimates], float)
        out["predictor_kept"] = np.array([e.kept for e in self.estimates], float)
        out["learner_took"] = np.zeros(n)
        if self.learner_status != "disabled":
            out["learner_kept"] = np.zeros(n)
        for i, distance in self.kept_distances_m.items():
            if 0 <= i < n:
                out["learner_kept"][i] = 1.0
                out["learner_distance_m"][i] = distance
        for r in self.reports:
            if not 0 <= r.index < n:
                continue
            i = r.index
            out["learner_took"][i] = 1.0
            for k in range(3):
                out[f"learner_triplet_{k}"][i] = r.triplet[k]
            out["learner_distance_0_m"][i], out["learner_distance_1_m"][i] = r.distances_m
            out["learner_skipped_before"][i] = r.skipped_before
            out["learner_adapted"][i] = float(r.adapted)
            out["learner_seconds"][i] = r.seconds
            out["learner_waited_s"][i] = r.waited_s
            out["loss"][i] = r.losses.get("loss", math.nan)
            out["buffer_size"][i] = r.buffer_size
            out["published_version"][i] = (
                math.nan if r.published_version is None else r.published_version
            )
        return out

    def metrics(self) -> dict[str, float | int | str | None]:
        """Summary numbers: latency percentiles, the learner's update steps (offered, skipped,
        adapted and the adapted fraction = adapted / offered; with catch-up the skipped
        triplets trained on beside them, and the trained fraction = (adapted + those) /
        offered), updates, versions."""
        latency = np.array([e.latency_s for e in self.estimates])
        adapted = [r for r in self.reports if r.adapted]
        recent = sum(r.recent for r in adapted)  # skipped triplets trained on (catch-up)
        return {
            "frames": len(self.estimates),
            "wall_s": self.wall_s,
            "latency_p50_s": float(np.percentile(latency, 50)) if latency.size else math.nan,
            "latency_p95_s": float(np.percentile(latency, 95)) if latency.size else math.nan,
            "latency_max_s": float(latency.max()) if latency.size else math.nan,
            "late_frames": int(np.sum(self.late_s > 1e-3)),
            "learner_kept_frames": len(self.kept_distances_m),
            "learner_triplets": self.triplets,
            "learner_took": len(self.reports),
            "learner_skipped": self.skipped,
            "learner_adapted_steps": len(adapted),
            "learner_adapted_fraction": (
                len(adapted) / self.triplets if self.triplets else math.nan
            ),
            "learner_shared_pose_features": sum(r.shared_pose_features for r in adapted),
            "learner_recent_triplets": recent,
            "learner_trained_fraction": (
                (len(adapted) + recent) / self.triplets if self.triplets else math.nan
            ),
            "learner_updates": self.reports[-1].updates if self.reports else 0,
            "learner_steps_per_s": len(adapted) / self.wall_s if self.wall_s > 0 else math.nan,
            "weights_versions_used": len({e.weights_version for e in self.estimates}),
            "final_weights_version": self.estimates[-1].weights_version if self.estimates else 0,
            "learner_status": self.learner_status,
            "learner_error": self.learner_error,
        }


def play(
    odometry: RealtimeOdometry,
    frames: Sequence[Frame],
    *,
    rate_hz: float | None = None,
    drain_s: float = 0.0,
) -> PlaybackResult:
    """Push ``frames`` into a started ``odometry`` on schedule and collect the estimates.

    Args:
        odometry: started (``start()``), not yet stopped.
        frames: the frames in order (loaded beforehand, so reading them does not eat into the
            schedule; a lazy sequence works too and then counts into ``late_s``).
        rate_hz: replay rate; ``None``: the recorded timestamps.
        drain_s: after the last frame, wait up to this long for the learner to finish the frame
            it holds (its report then appears in the result). A triplet left in the mailbox
            stays there (a later push may replace it; ``stop`` counts it as skipped).
    """
    n = len(frames)
    if rate_hz is not None and not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    estimates: list[PoseEstimate] = []
    late = np.zeros(n)
    start = time.perf_counter()
    t0: float | None = None
    for i in range(n):
        frame = frames[i]
        if rate_hz is None:
            if t0 is None:
                t0 = float(frame.timestamp_s)
            due = start + float(frame.timestamp_s) - t0
        else:
            due = start + i / rate_hz
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
        else:
            late[i] = now - due
        estimates.append(odometry.push_frame(frame))
    wall = time.perf_counter() - start
    learner = odometry.learner
    if learner is not None and drain_s > 0:
        learner.wait_idle(drain_s)
    return PlaybackResult(
        estimates=estimates,
        late_s=late,
        reports=odometry.learner_reports,
        skipped=odometry.skipped_steps,
        triplets=odometry.learner_triplets,
        kept_distances_m=odometry.learner_kept_distances_m,
        wall_s=wall,
        learner_status=odometry.learner_status,
        learner_error=odometry.learner_error,
    )
