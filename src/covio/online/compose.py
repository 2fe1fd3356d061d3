"""The replay buffer's part of a step and the update batch it composes.

The current triplet is offered to the buffer with its feature (:func:`buffer_feature` of the
un-augmented centre image's last DepthNet-encoder map), ``b − 1`` replay samples are drawn
uniformly without replacement (never the current one, :func:`offer_and_draw`), colour-jittered
per sample (:func:`replay_batch`), and stacked after the current triplet, which is not
augmented (:func:`compose_batch`): the losses compare against the un-jittered images.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from covio.batch import TripletBatch, jitter_colours
from covio.online.result import StepResult
from covio.online.triplet import KeptFrame, triplet_rotations
from covio.replay import ReplayBuffer, ReplaySample

__all__ = ["buffer_feature", "compose_batch", "offer_and_draw", "replay_batch", "triplet_sample"]


def buffer_feature(last_feature: Tensor) -> Tensor:
    """Replay-buffer feature: ``(B, C, h, w)`` encoder map → ``(B, C)`` global average pooled
    and L2-normalised."""
    pooled = last_feature.mean((2, 3))
    return pooled / pooled.norm(dim=1, keepdim=True).clamp_min(1e-12)


def triplet_sample(
    history: list[KeptFrame], key: str, feature: np.ndarray, sequence_name: str
) -> ReplaySample:
    """The triplet ``history`` ``[t−2, t−1, t]`` as a replay sample: images ``(3, H, W, 3)``
    uint8, the centre's intrinsics, the two IMU distances, the gyro's two rotations where the
    frames carry them, ``feature`` ``(d,)`` as float32."""
    return ReplaySample(
        key=key,
        images=np.stack([k.image for k in history], 0),
        intrinsics=history[1].intrinsics,
        distances_m=np.array([history[1].distance_m, history[2].distance_m]),
        feature=feature.astype(np.float32),
        meta={"sequence": sequence_name, "frame": history[1].index},
        rotations=triplet_rotations(history),
    )


def offer_and_draw(
    buffer: ReplayBuffer, sample: ReplaySample, count: int, result: StepResult
) -> list[ReplaySample]:
    """Offer ``sample`` to ``buffer``, then draw up to ``count`` others; says what happened in
    ``result`` (``added``, ``evicted``, ``max_similarity``, ``replay_samples``,
    ``replay_short``, ``replay_other``)."""
    added, evicted = buffer.offer(sample)
    result.added, result.evicted = added, evicted
    result.max_similarity = buffer.last_max_similarity
    draw = buffer.sample(count, exclude=sample.key)
    result.replay_samples = len(draw.samples)
    result.replay_short = draw.short
    here = sample.meta.get("sequence")
    result.replay_other = sum(s.meta.get("sequence") != here for s in draw.samples)
    return draw.samples


def replay_batch(
    samples: list[ReplaySample],
    device: torch.device,
    generator: torch.Generator,
    jitter: bool,
) -> TripletBatch:
    """Replay samples as a batch: images ``(R, 3, 3, H, W)`` in [0, 1], intrinsics
    ``(R, 3, 3)``, distances ``(R, 2)`` in metres, the gyro's rotations ``(R, 2, 3)`` where any
    sample has them (NaN for the others), and with ``jitter`` the colour-jittered copy
    (:func:`covio.batch.jitter_colours`, one draw per sample from ``generator``)."""
    images = torch.stack(
        [torch.from_numpy(np.array(s.images)).permute(0, 3, 1, 2).float() / 255 for s in samples],
        0,
    ).to(device)
    intrinsics = torch.stack(
        [torch.from_numpy(np.asarray(s.intrinsics, dtype=np.float32)) for s in samples]
    )
    distances = torch.stack(
        [torch.from_numpy(np.asarray(s.distances_m, dtype=np.float32)) for s in samples]
    )
    augmented = jitter_colours(images.cpu(), generator).to(device) if jitter else None
    rotations = None
    if any(s.rotations is not None for s in samples):
        rotations = torch.stack(
            [
                torch.full((2, 3), float("nan"))
                if s.rotations is None
                else torch.from_numpy(np.asarray(s.rotations, dtype=np.float32).reshape(2, 3))
                for s in samples
            ]
        ).to(device)
    return TripletBatch(
        images=images,
        intrinsics=intrinsics.to(device),
        distances_m=distances.to(device),
        augmented=augmented,
        rotations=rotations,
    )


def compose_batch(
    current: TripletBatch, replay: TripletBatch | None, recent: Sequence[TripletBatch] = ()
) -> TripletBatch:
    """The update batch: the current triplet (row 0, its own images as the "augmented" ones),
    then ``recent`` (earlier triplets of the stream, not augmented either), then the replay
    samples; the current triplet alone without any."""
    if replay is None and not recent:
        return current
    rows = [dataclasses.replace(r, augmented=r.images) for r in (current, *recent)]
    return TripletBatch.collate(rows if replay is None else [*rows, replay])
