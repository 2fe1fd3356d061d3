"""Validation of frames and sequences: every bad field is named, with sequence and frame."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from covio.data import DataError, Frame, FrameList, Imu, Sequence

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 15.5], [0.0, 0.0, 1.0]])


def make_frame(t: float = 0.0, **overrides) -> Frame:
    fields = dict(
        image=np.zeros((32, 64, 3), np.uint8),
        timestamp_s=t,
        intrinsics=K,
        imu=Imu(np.array([t]), np.array([5.0])),
        pose=np.eye(4),
        depth=np.ones((32, 64), np.float32),
    )
    fields.update(overrides)
    return Frame(**fields)


def test_a_valid_frame() -> None:
    f = make_frame()
    assert (f.height, f.width) == (32, 64)
    assert f.intrinsics.dtype == np.float64


@pytest.mark.parametrize(
    ("overrides", "field", "text"),
    [
        ({"image": np.zeros((32, 64, 3), np.float32)}, "image", "uint8"),
        ({"image": np.zeros((32, 64), np.uint8)}, "image", "(H, W, 3)"),
        ({"timestamp_s": float("nan")}, "timestamp_s", "not finite"),
        ({"intrinsics": np.eye(4)}, "intrinsics", "shape (3, 3)"),
        (
            {"intrinsics": np.array([[100.0, 0, 10], [0, -100.0, 10], [0, 0, 1]])},
            "intrinsics",
            "positive",
        ),
        (
            {"intrinsics": np.array([[100.0, 0, 10], [0, 100.0, 10], [0.1, 0, 1]])},
            "intrinsics",
            "pinhole",
        ),
        (
            {"intrinsics": np.array([[100.0, 0, 500], [0, 100.0, 10], [0, 0, 1]])},
            "intrinsics",
            "outside",
        ),
        (
            {"intrinsics": np.array([[np.inf, 0, 10], [0, 100.0, 10], [0, 0, 1]])},
            "intrinsics",
            "non-finite",
        ),
        ({"pose": np.diag([1.0, 1.0, -1.0, 1.0])}, "pose", "rotation"),
        ({"pose": np.ones((3, 4))}, "pose", "shape"),
        ({"depth": np.ones((31, 64), np.float32)}, "depth", "shape"),
        ({"depth": np.full((32, 64), np.nan, np.float32)}, "depth", "non-finite"),
        ({"depth": -np.ones((32, 64), np.float32)}, "depth", "negative"),
        ({"mask": np.ones((32, 64), np.uint8)}, "mask", "bool"),
    ],
)
def test_bad_fields_are_named(overrides: dict, field: str, text: str) -> None:
    with pytest.raises(DataError, match=re.escape(text)) as info:
        make_frame(**overrides)
    assert info.value.field == field
    assert f"field '{field}'" in str(info.value)


@pytest.mark.parametrize(
    ("imu_args", "field"),
    [
        ((np.array([]), np.array([])), "imu.timestamps_s"),
        ((np.array([0.0, 0.0]), np.array([1.0, 1.0])), "imu.timestamps_s"),
        ((np.array([0.0, 1.0]), np.array([1.0])), "imu.speed_mps"),
        ((np.array([0.0, 1.0]), np.array([1.0, np.nan])), "imu.speed_mps"),
        ((np.array([0.0]), np.array([1.0]), np.zeros((1, 2))), "imu.angular_velocity_radps"),
    ],
)
def test_bad_imu_is_named(imu_args: tuple, field: str) -> None:
    with pytest.raises(DataError) as info:
        Imu(*imu_args)
    assert info.value.field == field


def test_sequence_rejects_non_increasing_timestamps_naming_the_frame() -> None:
    frames = [make_frame(0.0), make_frame(0.1), make_frame(0.1)]
    with pytest.raises(DataError, match="increase strictly") as info:
        FrameList(frames, name="drive-7")
    assert info.value.frame == 2
    assert "sequence 'drive-7'" in str(info.value) and "frame 2" in str(info.value)


class BrokenSequence(Sequence):
    """Frame 1 has an invalid pose: the error must carry the sequence name and index."""

    def __init__(self) -> None:
        super().__init__("broken", "test")

    @property
    def timestamps_s(self) -> np.ndarray:
        return np.array([0.0, 0.1, 0.2])

    def _load(self, index: int) -> Frame:
        pose = np.eye(4)
        if index == 1:
            pose[:3, :3] *= 2.0
        return make_frame(0.1 * index, pose=pose)


def test_lazy_sequence_errors_carry_name_frame_and_field() -> None:
    seq = BrokenSequence()
    assert len(seq) == 3 and seq[0].timestamp_s == 0.0 and seq[-1].timestamp_s == pytest.approx(0.2)
    with pytest.raises(DataError) as info:
        seq[1]
    message = str(info.value)
    assert "sequence 'broken'" in message and "frame 1" in message and "field 'pose'" in message
    with pytest.raises(IndexError):
        seq[3]
    assert [f.timestamp_s for f in seq[::2]] == [0.0, pytest.approx(0.2)]


def test_frame_list_rejects_non_frames() -> None:
    with pytest.raises(DataError, match="expected a Frame"):
        FrameList([make_frame(), "not a frame"], name="x")  # type: ignore[list-item]


def test_frames_are_immutable_records() -> None:
    f = make_frame()
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.timestamp_s = 3.0  # type: ignore[misc]
