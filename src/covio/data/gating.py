"""Minimum-distance frame selection from IMU speed.

CoVIO only learns from frames that the IMU says are at least ``min_distance_m`` (0.2 m in the
paper) from the last frame it kept; the distance driven over skipped frames is carried over, so
the distance attached to a kept frame is always measured from the previous *kept* frame.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from covio.data.frame import Frame, Imu

__all__ = ["DistanceGate", "GateDecision", "gate_sequence", "imu_distance_m"]


def imu_distance_m(previous: Frame | _GateFrame, current: Frame) -> float:
    """Distance in metres driven between two consecutive frames, from the IMU speed.

    The speed is interpolated linearly between samples (held constant before the first and after
    the last) and integrated exactly from ``previous.timestamp_s`` to ``current.timestamp_s``.
    The samples used are those of both frames, so a frame whose own samples start after the
    previous frame still gets the speed at the interval's start from its predecessor.
    """
    t0, t1 = previous.timestamp_s, current.timestamp_s
    if t1 <= t0:
        return 0.0
    times = np.concatenate([previous.imu.timestamps_s, current.imu.timestamps_s])
    speeds = np.abs(np.concatenate([previous.imu.speed_mps, current.imu.speed_mps]))
    order = np.argsort(times, kind="stable")
    times, speeds = times[order], speeds[order]
    keep = np.concatenate([[True], np.diff(times) > 0])
    times, speeds = times[keep], speeds[keep]
    inside = times[(times > t0) & (times < t1)]
    knots = np.concatenate([[t0], inside, [t1]])
    values = np.interp(knots, times, speeds)
    return float(np.sum(0.5 * (values[1:] + values[:-1]) * np.diff(knots)))


@dataclass(frozen=True)
class GateDecision:
    """Whether a frame is kept, and the IMU distance from the last kept frame (metres)."""

    keep: bool
    distance_m: float


class DistanceGate:
    """Streaming minimum-distance gate: feed frames in order with :meth:`offer`.

    The first frame is always kept (distance 0). A later frame is kept when the distance since
    the last kept frame reaches ``min_distance_m``; that distance is then reset.
    """

    def __init__(self, min_distance_m: float = 0.2) -> None:
        if not np.isfinite(min_distance_m) or min_distance_m < 0:
            raise ValueError(f"min_distance_m must be >= 0, got {min_distance_m}")
        self.min_distance_m = float(min_distance_m)
        self._previous: Frame | _GateFrame | None = None
        self._since_kept_m = 0.0

    def offer(self, frame: Frame) -> GateDecision:
        if self._previous is None:
            self._previous = frame
            self._since_kept_m = 0.0
            return GateDecision(True, 0.0)
        self._since_kept_m += imu_distance_m(self._previous, frame)
        self._previous = frame
        if self._since_kept_m >= self.min_distance_m - 1e-9:  # summation round-off
            distance, self._since_kept_m = self._since_kept_m, 0.0
            return GateDecision(True, distance)
        return GateDecision(False, self._since_kept_m)

    def state(self) -> dict[str, object]:
        """Everything :meth:`load_state` needs to continue exactly here: the carried-over
        distance and the last frame's timestamp and IMU speed samples (numbers and arrays
        only; the images are not needed)."""
        previous = None
        if self._previous is not None:
            previous = {
                "timestamp_s": float(self._previous.timestamp_s),
                "imu_timestamps_s": np.array(self._previous.imu.timestamps_s),
                "imu_speed_mps": np.array(self._previous.imu.speed_mps),
            }
        return {
            "min_distance_m": self.min_distance_m,
            "since_kept_m": self._since_kept_m,
            "previous": previous,
        }

    def load_state(self, state: dict[str, object]) -> None:
        """Continue from :meth:`state` (the threshold stays this gate's own)."""
        self._since_kept_m = float(state["since_kept_m"])  # type: ignore[arg-type]
        previous = state.get("previous")
        if previous is None:
            self._previous = None
            return
        assert isinstance(previous, dict)
        self._previous = _GateFrame(
            float(previous["timestamp_s"]),
            Imu(
                np.asarray(previous["imu_timestamps_s"], dtype=np.float64),
                np.asarray(previous["imu_speed_mps"], dtype=np.float64),
            ),
        )

    def restore(self, previous: Frame, since_kept_m: float) -> None:
        """Continue a saved run: ``previous`` is the last frame offered before the save and
        ``since_kept_m`` the carried-over distance."""
        self._previous = previous
        self._since_kept_m = float(since_kept_m)


@dataclass(frozen=True)
class _GateFrame:
    """What the gate keeps of the last frame it saw (all :func:`imu_distance_m` reads)."""

    timestamp_s: float
    imu: Imu


def gate_sequence(
    frames: Iterable[Frame], min_distance_m: float = 0.2
) -> Iterator[tuple[int, Frame, float]]:
    """Yield ``(index, frame, distance_from_previous_kept_m)`` for every kept frame."""
    gate = DistanceGate(min_distance_m)
    for index, frame in enumerate(frames):
        decision = gate.offer(frame)
        if decision.keep:
            yield index, frame, decision.distance_m
