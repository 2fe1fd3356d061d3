"""The training data: gated triplets of the source sequences (:class:`TripletDataset`) and the
synthetic source sequences a configuration names (:func:`synthetic_sequences`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from covio.batch import TripletBatch
from covio.data.frame import DataError, Frame
from covio.data.frame import Sequence as FrameSequence
from covio.data.gating import gate_sequence
from covio.data.iterate import iter_frames
from covio.data.resize import resize_frame
from covio.inertial import RotationIntegrator, so3_log
from covio.pretrain.config import PretrainConfig

__all__ = ["TripletDataset", "synthetic_sequences"]


@dataclass
class _Triplet:
    frames: tuple[Frame, Frame, Frame]
    distances_m: tuple[float, float]
    rotations: np.ndarray | None  # (2, 3) the gyro's, PoseNet's convention


class TripletDataset:
    """All gated triplets of some sequences, resized to network resolution and held in memory.

    Frames are kept when the IMU says they are ``min_distance_m`` from the previous kept frame
    (:func:`covio.data.gating.gate_sequence`); each run of three consecutive kept frames is a
    triplet, with the carried-over distances. ``strides`` other than 1 add the triplets of
    every ``s``-th kept frame, ``(k − s, k, k + s)``, their distances the sums of the ``s``
    steps between (see :attr:`PretrainConfig.strides`). With ``gyro`` each triplet also carries
    the gyro's rotation of its two pairs, integrated over every frame between (the gyro rotation
    loss's targets; :attr:`TripletBatch.rotations`). ``dataset[i]`` is a :class:`TripletBatch`
    of one.

    Raises:
        covio.data.DataError: with ``gyro``, naming the sequence, frame and field, where a
            frame has no gyro.
    """

    def __init__(
        self,
        sequences: Sequence[FrameSequence],
        height: int,
        width: int,
        min_distance_m: float = 0.2,
        *,
        skip_bad_frames: bool = False,
        strides: Sequence[int] = (1,),
        gyro: bool = False,
    ) -> None:
        if not strides or any(int(s) < 1 for s in strides):
            raise ValueError(f"strides must be integers >= 1, got {list(strides)}")
        self.triplets: list[_Triplet] = []
        self.bad_frames: list[tuple[str, int, str]] = []
        for seq in sequences:
            skipped: list[tuple[int, str]] = []
            frames = iter_frames(seq, skip_bad_frames=skip_bad_frames, skipped=skipped)
            integrator = RotationIntegrator() if gyro else None
            kept = []
            # ``R_prevkept_cur`` of every kept frame: the gyro over all frames since the last.
            turns: list[np.ndarray] = []
            for _, frame, distance in gate_sequence(
                _integrated(frames, integrator, seq.name), min_distance_m
            ):
                kept.append((resize_frame(frame, height, width), distance))
                if integrator is not None:
                    turns.append(integrator.take())
            self.bad_frames += [(seq.name, index, message) for index, message in skipped]
            for stride in strides:
                for k in range(stride, len(kept) - stride):
                    before = sum(kept[j][1] for j in range(k - stride + 1, k + 1))
                    after = sum(kept[j][1] for j in range(k + 1, k + stride + 1))
                    rotations = None
                    if integrator is not None:
                        rotations = np.stack(
                            [
                                _pair_rotation(turns[k - stride + 1 : k + 1]),
                                _pair_rotation(turns[k + 1 : k + stride + 1]),
                            ]
                        )
                    self.triplets.append(
                        _Triplet(
                            (kept[k - stride][0], kept[k][0], kept[k + stride][0]),
                            (before, after),
                            rotations,
                        )
                    )
        if not self.triplets:
            raise DataError("no triplets: sequences too short or the vehicle did not move")
        self.height, self.width = height, width
        self._cache: dict[int, TripletBatch] = {}

    def __len__(self) -> int:
        return len(self.triplets)

    def __getitem__(self, index: int) -> TripletBatch:
        if index not in self._cache:
            t = self.triplets[index]
            self._cache[index] = TripletBatch.from_frames(
                *t.frames,
                height=self.height,
                width=self.width,
                distances_m=t.distances_m,
                rotations=t.rotations,
            )
        return self._cache[index]

    def batch(self, indices: Sequence[int]) -> TripletBatch:
        return TripletBatch.collate([self[i] for i in indices])


def _integrated(
    frames: Iterator[tuple[int, Frame]], integrator: RotationIntegrator | None, name: str
) -> Iterator[Frame]:
    """The frames of ``frames``, each offered to ``integrator`` first (errors name the
    sequence and the frame)."""
    for index, frame in frames:
        if integrator is not None:
            try:
                integrator.offer(frame)
            except DataError as error:
                raise DataError(
                    f"{error.message} (the gyro rotation loss needs a gyro in every frame)",
                    source=name,
                    frame=index,
                    field=error.field,
                ) from error
        yield frame


def _pair_rotation(turns: list[np.ndarray]) -> np.ndarray:
    """``(3,)`` PoseNet's rotation (of ``T_later_earlier``) of a pair whose kept-frame steps
    turned by ``turns`` (each ``R_prev_cur``), axis-angle."""
    rotation = np.eye(3)
    for turn in turns:
        rotation = rotation @ turn
    return so3_log(rotation.T)


def synthetic_sequences(config: PretrainConfig) -> list[FrameSequence]:
    """The synthetic source sequences named by ``config`` (rendered at network resolution)."""
    from covio.synth import SyntheticSequence
    from covio.synth.randomise import preset

    # The preset's per-sequence parts (camera, layout) here; its image part is drawn per
    # training triplet instead (see _randomise).
    chosen = preset(config.randomisation) if config.randomisation else None
    per_sequence = None if chosen is None else dataclasses.replace(chosen, image=None)
    randomisation = per_sequence if per_sequence is not None and per_sequence.enabled else None
    return [
        SyntheticSequence(
            d,
            frames=config.frames,
            height=config.height,
            width=config.width,
            seed=s,
            randomisation=randomisation,
            drive=config.drives[i % len(config.drives)] if config.drives else None,
        )
        for d in config.domains
        for i, s in enumerate(config.seeds)
    ]
