"""iter_frames: a truncated PNG in a KITTI-layout sequence, skipped or reported."""

from __future__ import annotations

from pathlib import Path

import pytest

from covio.data import DataError, KittiSequence, iter_frames, write_kitti_sequence
from covio.synth import SyntheticSequence


def truncate_png(path: Path) -> None:
    """Keep the header and the first bytes of the image data: opens, fails to decode."""
    data = path.read_bytes()
    path.write_bytes(data[: max(100, len(data) // 3)])


@pytest.fixture
def truncated_kitti(tmp_path) -> Path:
    """A 5-frame KITTI-layout sequence ``00`` whose frame 2 is a truncated PNG."""
    synthetic = SyntheticSequence("night_city", frames=5, height=32, width=96, seed=3)
    seq_dir = write_kitti_sequence(synthetic, tmp_path, "00", imu=synthetic.imu_stream)
    truncate_png(seq_dir / "image_2" / "000002.png")
    return tmp_path


def test_without_skipping_the_error_names_the_frame_and_the_file(truncated_kitti) -> None:
    sequence = KittiSequence(truncated_kitti, "00")
    assert len(sequence) == 5  # the header still reads: only decoding fails
    seen = []
    with pytest.raises(DataError, match=r"frame 2.*unreadable image") as info:
        for index, _frame in iter_frames(sequence):
            seen.append(index)
    assert seen == [0, 1]
    assert "000002.png" in str(info.value)


def test_skipping_records_the_frame_and_goes_on(truncated_kitti) -> None:
    sequence = KittiSequence(truncated_kitti, "00")
    skipped: list[tuple[int, str]] = []
    indices = [i for i, frame in iter_frames(sequence, skip_bad_frames=True, skipped=skipped)]
    assert indices == [0, 1, 3, 4]
    assert len(skipped) == 1 and skipped[0][0] == 2
    assert "000002.png" in skipped[0][1] and "unreadable image" in skipped[0][1]


def test_start_resumes_from_an_index(truncated_kitti) -> None:
    sequence = KittiSequence(truncated_kitti, "00")
    assert [i for i, _ in iter_frames(sequence, start=3)] == [3, 4]
