"""The synchronous learner over one sequence, frame by frame, into a :class:`SequenceRecord`."""

from __future__ import annotations

import time
from collections.abc import Callable

from covio.data.frame import Sequence
from covio.data.iterate import iter_frames
from covio.online import Learner, StepResult
from covio.runs.record import SequenceRecord

__all__ = ["run_learner_on", "step_frames"]


def step_frames(
    learner: Learner,
    sequence: Sequence,
    record: SequenceRecord,
    *,
    start: int = 0,
    skip_bad_frames: bool = False,
    on_step: Callable[[int, StepResult], None] | None = None,
) -> SequenceRecord:
    """Feed ``sequence[start:]`` to ``learner`` (its sequence already begun) and append every
    frame to ``record`` (its ``seconds`` grow by the wall time).

    ``skip_bad_frames``: a frame that cannot be decoded (:class:`covio.data.DataError`) is left
    out and noted in ``record.bad_frames``; otherwise the error stops the run (its message
    names the file and frame). ``on_step(index, result)`` is called after every frame (e.g.
    to commit state or show progress); the time it takes is not counted.
    """
    skipped: list[tuple[int, str]] = []
    frames = iter_frames(sequence, skip_bad_frames=skip_bad_frames, skipped=skipped, start=start)
    began = time.perf_counter()
    for index, frame in frames:
        result = learner.step(frame, index)
        record.add(index, result.T_world_cam, frame.timestamp_s, result.log_row(), frame.pose)
        record.bad_frames.extend(skipped)
        skipped.clear()
        if on_step is not None:
            record.seconds += time.perf_counter() - began
            on_step(index, result)
            began = time.perf_counter()
    record.bad_frames.extend(skipped)
    record.seconds += time.perf_counter() - began
    return record


def run_learner_on(
    learner: Learner,
    sequence: Sequence,
    name: str,
    *,
    skip_bad_frames: bool = False,
    progress: bool = False,
) -> SequenceRecord:
    """Run ``learner`` over a whole sequence from its start (a new deployment: the gate, the
    triplet history and the trajectory restart; weights, optimiser and buffer carry on) and
    return its record. Not resumable: :class:`covio.runs.AdaptRun` is."""
    from tqdm import tqdm

    learner.begin_sequence(name)
    bar = tqdm(total=len(sequence), desc=name, disable=not progress, leave=False)

    def show(index: int, result: StepResult) -> None:
        bar.update(1)
        if result.adapted:
            bar.set_postfix(loss=f"{result.losses['loss']:.4f}", buffer=result.buffer_size)

    record = step_frames(
        learner,
        sequence,
        SequenceRecord(name),
        skip_bad_frames=skip_bad_frames,
        on_step=show if progress else None,
    )
    bar.close()
    return record
