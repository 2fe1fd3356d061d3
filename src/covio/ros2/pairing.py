"""Pairs each camera image with the vehicle speed by time (covio's own; no message_filters).

Speed messages (``geometry_msgs/TwistStamped``, the twist of ``nav_msgs/Odometry``) and images
arrive on separate topics, in any interleaving. :class:`ImagePairer` keeps the speed samples in
stamp order and holds each image until it can be paired:

* an image stamped ``t`` is paired as soon as a speed sample stamped ``>= t`` has arrived (the
  interval since the previous image is then covered); its :class:`~covio.data.frame.Imu` holds
  the samples in ``(t_previous_image, t]`` (or, where none fell in it, the last sample before
  ``t``, held);
* an image is decided without such a sample when it waited ``max_wait_s`` (wall time) while
  no speed sample arrived for ``max_wait_s`` (the speed stream is silent, not just behind), or
  when ``max_pending`` newer images wait: it is paired with what there is when the newest
  speed sample is at most ``tolerance_s`` before ``t`` (the speed held over the gap), else
  dropped (the speed is missing or late).

Every drop has a reason (:data:`DROP_REASONS`), counted in :attr:`ImagePairer.dropped` and
passed to the ``on_drop`` callback with a message that names the stamps: images out of order
(a stamp not after the previous image's), speed missing or late, speed samples out of order
(a sample not after the newest one).

With a gyro stream (``ImagePairer(gyro=GyroHistory())``, :meth:`ImagePairer.add_gyro`: the
angular velocity in the camera's axes, from ``sensor_msgs/Imu`` or a twist's angular part) an
image waits for both streams to reach its stamp, and one that is decided by waiting is dropped
as ``gyro_missing`` / ``gyro_late`` where the gyro ends more than ``tolerance_s`` before it. Its
:class:`~covio.data.frame.Imu` then holds every speed and gyro stamp of the interval: the speed
interpolated linearly at the gyro's stamps and the gyro at the speed's (both held beyond their
ends), which leaves the distance the gate integrates (linear between samples) and the rotation
the gyro integrates unchanged.
"""

from __future__ import annotations

import bisect
import collections
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np

from covio.data.frame import Imu

__all__ = ["DROP_REASONS", "GyroHistory", "ImagePairer", "PairedImage", "SpeedHistory"]

T = TypeVar("T")

DROP_REASONS = (
    "image_out_of_order",
    "speed_missing",
    "speed_late",
    "speed_out_of_order",
    "gyro_missing",
    "gyro_late",
    "gyro_out_of_order",
)


class _Samples:
    """Stamped samples in strictly increasing stamp order.

    Args:
        keep_s: samples older than the newest by more than this are forgotten (the last one
            before that window is kept, to hold the value over a gap).
    """

    def __init__(self, keep_s: float = 10.0) -> None:
        self.keep_s = float(keep_s)
        self.stamps_s: list[float] = []
        self.values: list[Any] = []

    def __len__(self) -> int:
        return len(self.stamps_s)

    @property
    def newest_s(self) -> float | None:
        """The newest sample's stamp (s), ``None`` before the first."""
        return self.stamps_s[-1] if self.stamps_s else None

    def _append(self, stamp_s: float, value: object, finite: bool) -> bool:
        """Append a sample; ``False`` (not stored) when its stamp is not after the newest or
        its values are not ``finite``."""
        if not (np.isfinite(stamp_s) and finite):
            return False
        if self.stamps_s and stamp_s <= self.stamps_s[-1]:
            return False
        self.stamps_s.append(float(stamp_s))
        self.values.append(value)
        cut = bisect.bisect_left(self.stamps_s, stamp_s - self.keep_s) - 1
        if cut > 0:
            del self.stamps_s[:cut]
            del self.values[:cut]
        return True


class SpeedHistory(_Samples):
    """Speed samples (m/s) in strictly increasing stamp order (``keep_s``: :class:`_Samples`)."""

    @property
    def speeds_mps(self) -> list[float]:
        return self.values

    def add(self, stamp_s: float, speed_mps: float) -> bool:
        """Append a sample; ``False`` (not stored) when its stamp is not after the newest or the
        value is not finite."""
        return self._append(stamp_s, float(speed_mps), bool(np.isfinite(speed_mps)))

    def samples(self, after_s: float | None, until_s: float) -> Imu | None:
        """The samples in ``(after_s, until_s]`` (``after_s=None``: all up to ``until_s``); where
        none fell in it, the last sample before ``until_s`` (held), else the first after it;
        ``None`` when there is no sample at all."""
        if not self.stamps_s:
            return None
        lo = 0 if after_s is None else bisect.bisect_right(self.stamps_s, after_s)
        hi = bisect.bisect_right(self.stamps_s, until_s)
        if hi <= lo:
            # Nothing inside: hold the last sample before the interval (or the first after).
            lo, hi = (hi - 1, hi) if hi > 0 else (0, 1)
        return Imu(np.array(self.stamps_s[lo:hi]), np.array(self.speeds_mps[lo:hi]))


class GyroHistory(_Samples):
    """Angular-velocity samples (rad/s, ``(3,)``, the camera's axes) in strictly increasing
    stamp order (``keep_s``: :class:`_Samples`)."""

    @property
    def rates_radps(self) -> list[np.ndarray]:
        return self.values

    def add(self, stamp_s: float, rates_radps: np.ndarray) -> bool:
        """Append a sample; ``False`` (not stored) when its stamp is not after the newest or a
        value is not finite."""
        rates = np.asarray(rates_radps, dtype=np.float64).reshape(3)
        return self._append(stamp_s, rates, bool(np.all(np.isfinite(rates))))

    def stamps_in(self, after_s: float | None, until_s: float) -> np.ndarray:
        """The stamps in ``(after_s, until_s]`` (``after_s=None``: all up to ``until_s``)."""
        lo = 0 if after_s is None else bisect.bisect_right(self.stamps_s, after_s)
        hi = bisect.bisect_right(self.stamps_s, until_s)
        return np.array(self.stamps_s[lo:hi], dtype=np.float64)

    def at(self, times_s: np.ndarray) -> np.ndarray:
        """``(N, 3)``: the rates at ``times_s``, linear between samples, held beyond the ends."""
        rates = np.stack(self.rates_radps)
        return np.stack([np.interp(times_s, self.stamps_s, rates[:, i]) for i in range(3)], axis=1)


def _with_gyro(
    imu: Imu, speeds: SpeedHistory, gyro: GyroHistory, after_s: float | None, until_s: float
) -> Imu:
    """``imu`` (the speed samples of the interval) with the gyro's stamps of the interval added
    (module docstring)."""
    stamps = np.union1d(imu.timestamps_s, gyro.stamps_in(after_s, until_s))
    speed = np.interp(stamps, speeds.stamps_s, speeds.speeds_mps)
    return Imu(stamps, speed, gyro.at(stamps))


@dataclass(frozen=True)
class PairedImage(Generic[T]):
    """An image paired with its speed samples.

    Attributes:
        stamp_s: the image's stamp (s).
        payload: what was given to :meth:`ImagePairer.add_image` (the decoded image, ...).
        imu: the speed (and gyro) samples since the previous paired image.
        held: paired after waiting, with the speed held over a gap (no sample at or after the
            stamp).
    """

    stamp_s: float
    payload: T
    imu: Imu
    held: bool = False


@dataclass
class _Pending(Generic[T]):
    stamp_s: float
    payload: T
    arrived_s: float


@dataclass
class ImagePairer(Generic[T]):
    """Holds images until their speed has arrived (module docstring).

    Attributes:
        tolerance_s: an image waited ``max_wait_s`` for is paired when the newest speed sample
            is at most this long before its stamp (else dropped as ``speed_late``).
        max_wait_s: how long (wall time, s) an image waits for a speed sample at or after it
            while the speed stream is silent.
        max_pending: images waiting at most (the oldest is then decided).
        on_drop: ``on_drop(reason, message)`` for every drop.
        gyro: the gyro stream's samples (``None``: no gyro; the images' IMU has speed only).
        dropped: drops so far by reason (:data:`DROP_REASONS`).
    """

    tolerance_s: float = 0.1
    max_wait_s: float = 0.1
    max_pending: int = 5
    on_drop: Callable[[str, str], None] | None = None
    speeds: SpeedHistory = field(default_factory=SpeedHistory)
    gyro: GyroHistory | None = None
    dropped: collections.Counter[str] = field(default_factory=collections.Counter)
    paired: int = 0

    def __post_init__(self) -> None:
        if not self.tolerance_s >= 0 or not self.max_wait_s >= 0:
            raise ValueError(
                f"tolerance_s and max_wait_s must be >= 0, got {self.tolerance_s}, "
                f"{self.max_wait_s}"
            )
        if self.max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {self.max_pending}")
        self._pending: collections.deque[_Pending[T]] = collections.deque()
        self._last_image_s: float | None = None  # the newest image accepted (paired or waiting)
        self._last_paired_s: float | None = None
        self._speed_arrived_s: float | None = None  # wall time of the newest stored sample
        self._gyro_arrived_s: float | None = None

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _drop(self, reason: str, message: str) -> None:
        self.dropped[reason] += 1
        if self.on_drop is not None:
            self.on_drop(reason, message)

    def add_speed(self, stamp_s: float, speed_mps: float, now_s: float) -> list[PairedImage[T]]:
        """A speed sample; returns the images it made ready, oldest first."""
        newest = self.speeds.newest_s
        if self.speeds.add(stamp_s, speed_mps):
            self._speed_arrived_s = now_s
        else:
            self._drop(
                "speed_out_of_order",
                f"speed sample at {stamp_s:.6f} s dropped: not after the newest "
                f"({newest if newest is None else f'{newest:.6f}'} s) or not finite "
                f"({speed_mps!r} m/s)",
            )
        return self._release(now_s, waited=False)

    def add_gyro(
        self, stamp_s: float, rates_radps: np.ndarray, now_s: float
    ) -> list[PairedImage[T]]:
        """A gyro sample (rad/s, the camera's axes); returns the images it made ready."""
        if self.gyro is None:
            raise RuntimeError("this pairer has no gyro stream (ImagePairer(gyro=GyroHistory()))")
        newest = self.gyro.newest_s
        if self.gyro.add(stamp_s, rates_radps):
            self._gyro_arrived_s = now_s
        else:
            self._drop(
                "gyro_out_of_order",
                f"gyro sample at {stamp_s:.6f} s dropped: not after the newest "
                f"({newest if newest is None else f'{newest:.6f}'} s) or not finite",
            )
        return self._release(now_s, waited=False)

    def _behind(self, stamp_s: float) -> list[float | None]:
        """The wall arrival times of the streams that have not reached ``stamp_s`` yet."""
        behind = []
        newest = self.speeds.newest_s
        if newest is None or newest < stamp_s:
            behind.append(self._speed_arrived_s)
        if self.gyro is not None:
            newest = self.gyro.newest_s
            if newest is None or newest < stamp_s:
                behind.append(self._gyro_arrived_s)
        return behind

    def add_image(self, stamp_s: float, payload: T, now_s: float) -> list[PairedImage[T]]:
        """An image (any payload, e.g. the decoded frame); returns the images ready now."""
        last = self._last_image_s
        if last is not None and stamp_s <= last:
            self._drop(
                "image_out_of_order",
                f"image at {stamp_s:.6f} s dropped: not after the previous image ({last:.6f} s)",
            )
            return self.poll(now_s)
        self._last_image_s = stamp_s
        self._pending.append(_Pending(stamp_s, payload, now_s))
        ready = []
        while len(self._pending) > self.max_pending:
            paired = self._decide(self._pending.popleft(), "queue_full")
            if paired is not None:
                ready.append(paired)
        return ready + self._release(now_s, waited=False)

    def _decide(self, head: _Pending[T], why: str) -> PairedImage[T] | None:
        """Pair ``head`` with the speed (and gyro) there is, held within the tolerance, or drop
        it."""
        newest = self.speeds.newest_s
        covered = newest is not None and newest >= head.stamp_s
        waited = (
            f"{self.max_pending} newer images waiting"
            if why == "queue_full"
            else f"no message for {self.max_wait_s:.3f} s"
        )
        if covered or (newest is not None and newest >= head.stamp_s - self.tolerance_s):
            if self.gyro is not None:
                gyro_newest = self.gyro.newest_s
                if gyro_newest is None:
                    self._drop(
                        "gyro_missing",
                        f"image at {head.stamp_s:.6f} s dropped: no gyro message yet ({waited})",
                    )
                    return None
                if gyro_newest < head.stamp_s - self.tolerance_s:
                    self._drop(
                        "gyro_late",
                        f"image at {head.stamp_s:.6f} s dropped: the newest gyro sample is "
                        f"{head.stamp_s - gyro_newest:.3f} s older (tolerance "
                        f"{self.tolerance_s:.3f} s; {waited})",
                    )
                    return None
                covered = covered and gyro_newest >= head.stamp_s
            imu = self.speeds.samples(self._last_paired_s, head.stamp_s)
            assert imu is not None
            if self.gyro is not None:
                imu = _with_gyro(imu, self.speeds, self.gyro, self._last_paired_s, head.stamp_s)
            self._last_paired_s = head.stamp_s
            self.paired += 1
            return PairedImage(head.stamp_s, head.payload, imu, held=not covered)
        if newest is None:
            self._drop(
                "speed_missing",
                f"image at {head.stamp_s:.6f} s dropped: no speed message yet ({waited})",
            )
        else:
            self._drop(
                "speed_late",
                f"image at {head.stamp_s:.6f} s dropped: the newest speed is "
                f"{head.stamp_s - newest:.3f} s older (tolerance {self.tolerance_s:.3f} s; "
                f"{waited})",
            )
        return None

    def poll(self, now_s: float) -> list[PairedImage[T]]:
        """Pair or drop the waiting images that can be decided now (oldest first): those whose
        speed has arrived, and, while the speed stream is silent (no sample for
        ``max_wait_s``), those that waited ``max_wait_s``. (:meth:`add_image` and
        :meth:`add_speed` release only the first kind: call this from a timer that runs only
        when the messages that arrived have been taken.)"""
        return self._release(now_s, waited=True)

    def _release(self, now_s: float, waited: bool) -> list[PairedImage[T]]:
        ready: list[PairedImage[T]] = []
        while self._pending:
            head = self._pending[0]
            behind = self._behind(head.stamp_s)
            # Silent: every stream that has not reached the image sent nothing for max_wait_s.
            silent = waited and all(a is None or now_s - a >= self.max_wait_s for a in behind)
            if behind and not (silent and now_s - head.arrived_s >= self.max_wait_s):
                break
            self._pending.popleft()
            paired = self._decide(head, "waited")
            if paired is not None:
                ready.append(paired)
        return ready
