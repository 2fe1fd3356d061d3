"""Iterating over a sequence's frames, optionally skipping the ones that cannot be decoded.

Sources check what they can when they are opened (timestamps, file presence, image headers;
their ``on_error="skip"`` drops the rows that fail), but images are decoded only when a frame
is loaded (``sequence[i]``), so a truncated PNG shows up mid-run. :func:`iter_frames` is where
``--skip-bad-frames`` takes effect for those.
"""

from __future__ import annotations

from collections.abc import Iterator

from covio.data.frame import DataError, Frame, Sequence

__all__ = ["iter_frames"]


def iter_frames(
    sequence: Sequence,
    *,
    skip_bad_frames: bool = False,
    skipped: list[tuple[int, str]] | None = None,
    start: int = 0,
) -> Iterator[tuple[int, Frame]]:
    """Yield ``(index, frame)`` for the frames of ``sequence`` from ``start`` on, in order.

    Args:
        sequence: any :class:`~covio.data.Sequence`; ``index`` is the frame's index in it.
        skip_bad_frames: when a frame raises :class:`~covio.data.DataError` as it is loaded
            (an unreadable or truncated image, a frame that fails validation), record it and
            go on with the next one; otherwise the error propagates, its message naming the
            sequence, the frame index and the file.
        skipped: where skipped frames are recorded, as ``(index, message)`` (appended to).
        start: the first index (to resume a run).

    Only :class:`DataError` is skipped: any other exception is a bug and propagates.
    """
    for index in range(start, len(sequence)):
        try:
            frame = sequence[index]
        except DataError as exc:
            if not skip_bad_frames:
                raise
            if skipped is not None:
                skipped.append((index, str(exc)))
            continue
        yield index, frame
