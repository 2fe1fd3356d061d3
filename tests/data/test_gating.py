"""Minimum-distance gating from IMU speed, checked against hand-computed distances."""

from __future__ import annotations

import numpy as np
import pytest

from covio.data import DistanceGate, Frame, Imu, gate_sequence, imu_distance_m

K = np.array([[50.0, 0.0, 7.5], [0.0, 50.0, 3.5], [0.0, 0.0, 1.0]])


def frame(t: float, imu_t: list[float], speeds: list[float]) -> Frame:
    return Frame(np.zeros((8, 16, 3), np.uint8), t, K, Imu(np.array(imu_t), np.array(speeds)))


def test_distance_of_constant_speed() -> None:
    a = frame(0.0, [0.0], [2.0])
    b = frame(0.1, [0.05, 0.1], [2.0, 2.0])
    assert imu_distance_m(a, b) == pytest.approx(0.2)


def test_distance_of_linear_ramp_is_exact() -> None:
    # Speed rises linearly 0 -> 4 m/s over 1 s: distance = 2 m (area of the triangle).
    a = frame(0.0, [0.0], [0.0])
    b = frame(1.0, [0.25, 0.5, 1.0], [1.0, 2.0, 4.0])
    assert imu_distance_m(a, b) == pytest.approx(2.0)


def test_speed_is_held_before_the_first_sample_of_an_interval() -> None:
    # The current frame's only sample is at its own time; the previous frame's last sample
    # gives the speed at the interval's start.
    a = frame(0.0, [0.0], [1.0])
    b = frame(0.5, [0.5], [3.0])
    assert imu_distance_m(a, b) == pytest.approx(0.5 * (1.0 + 3.0) / 2)


def test_gate_keeps_frames_every_min_distance_and_carries_skipped_distance() -> None:
    # 1 m/s at 10 Hz: 0.1 m per frame, so with 0.25 m every third frame is kept, carrying 0.3 m.
    frames = [frame(0.1 * k, [0.1 * k], [1.0]) for k in range(10)]
    kept = list(gate_sequence(frames, min_distance_m=0.25))
    assert [k for k, _, _ in kept] == [0, 3, 6, 9]
    assert [d for _, _, d in kept] == pytest.approx([0.0, 0.3, 0.3, 0.3])


def test_gate_skips_standstill() -> None:
    speeds = [1.0, 0.0, 0.0, 0.0, 0.0, 3.0, 3.0]
    frames = [frame(0.1 * k, [0.1 * k], [s]) for k, s in enumerate(speeds)]
    gate = DistanceGate(0.2)
    decisions = [gate.offer(f) for f in frames]
    assert [d.keep for d in decisions] == [True, False, False, False, False, True, True]
    # Frame 5: 0.05 (ramp 1->0) + 0.15 (ramp 0->3) = 0.2 m since frame 0.
    assert decisions[5].distance_m == pytest.approx(0.2)


def test_gate_rejects_a_negative_distance() -> None:
    with pytest.raises(ValueError):
        DistanceGate(-1.0)
