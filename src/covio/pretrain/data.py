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

__all__ = ["SPEED_EDGES_M", "TURN_EDGES_DEG", "TripletDataset", "balanced_order", "motion_bin"]

# The motion bins of ``PretrainConfig.balance = "motion"``: metres per pair (creeping, slow,
# city, fast, highway at 10 Hz) and degrees of turn per pair (straight, gentle, curve, sharp).
SPEED_EDGES_M = (0.3, 0.8, 1.5, 2.5)
TURN_EDGES_DEG = (0.3, 1.0, 2.5)


@dataclass
class _Triplet:
    frames: tuple[Frame, Frame, Frame]
    distances_m: tuple[float, float]
    rotations: np.ndarray | None  # (2, 3) the gyro's, PoseNet's convention
    turn_deg: float | None = None  # mean turn of its two pairs (the gyro's, else the poses')


def motion_bin(distance_m: float, turn_deg: float | None) -> int:
    """The motion bin of a pair: ``speed bin × (len(TURN_EDGES_DEG) + 1) + turn bin``, the turn
    bin 0 where the turn is unknown (``None``)."""
    speed = int(np.searchsorted(SPEED_EDGES_M, distance_m, side="right"))
    turn = 0 if turn_deg is None else int(np.searchsorted(TURN_EDGES_DEG, turn_deg, side="right"))
    return speed * (len(TURN_EDGES_DEG) + 1) + turn


def balanced_order(bins: Sequence[int], count: int, seed: int, strength: float = 1.0) -> list[int]:
    """``count`` indices of triplets whose motion bins are ``bins``: a bin drawn with
    probability proportional to ``n_b ** (1 − strength)`` (``n_b`` its triplets; ``strength``
    1: every occupied bin equally likely; 0.5: square-root balanced; 0: as often as a shuffle
    would draw it), then its triplets in a shuffled cycle: no triplet of a bin again before all
    of that bin's were drawn; seeded, deterministic."""
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"balance strength must be in [0, 1], got {strength}")
    rng = np.random.default_rng(seed)
    groups: dict[int, list[int]] = {}
    for index, b in enumerate(bins):
        groups.setdefault(int(b), []).append(index)
    if not groups:
        return []
    occupied = sorted(groups)
    weights = np.array([len(groups[b]) for b in occupied], dtype=np.float64) ** (1.0 - strength)
    # strength 1 draws without ``p``: the same stream, so the same order, as before it existed
    p = None if strength == 1.0 else weights / weights.sum()
    cycles: dict[int, list[int]] = {b: [] for b in occupied}
    order = []
    for b in rng.choice(occupied, size=count, p=p):
        cycle = cycles[int(b)]
        if not cycle:
            cycle.extend(rng.permutation(groups[int(b)]).tolist())
        order.append(cycle.pop())
    return order


class TripletDataset:
    """All gated triplets of some sequences, resized to network resolution and held in memory.

    Frames are kept when the IMU says they are ``min_distance_m`` from the previous kept frame
    (:func:`covio.data.gating.gate_sequence`); each run of three consecutive kept frames is a
    triplet, with the carried-over distances. ``strides`` other than 1 add the triplets of
    every ``s``-th kept frame, ``(k − s, k, k + s)``, their distances the sums of the ``s``
    steps between (see :attr:`PretrainConfig.strides`). With ``gyro`` each triplet also carries
    the gyro's rotation of its two pairs, integrated over every frame between (the gyro rotation
    loss's targets; :attr:`TripletBatch.rotations`). ``dataset[i]`` is a :class:`TripletBatch`
    of one. :attr:`motion_bins` gives each triplet's motion bin (:func:`motion_bin` of its mean
    pair distance and mean pair turn: the gyro's where the frames have one, else the
    ground-truth poses', else unknown) for :func:`balanced_order`.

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
            turning = RotationIntegrator()  # the turn of each pair, for the motion bins
            kept: list[tuple[Frame, float]] = []
            # ``R_prevkept_cur`` of every kept frame: the gyro over all frames since the last.
            turns: list[np.ndarray] = []
            angles: list[float | None] = []
            for _, frame, distance in gate_sequence(
                _turning(_integrated(frames, integrator, seq.name), turning), min_distance_m
            ):
                if kept:
                    angles.append(_turn_deg(turning, kept[-1][0], frame))
                else:
                    turning.take()  # the first kept frame starts the count
                    angles.append(None)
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
                    pair_turns = [
                        _sum_or_none(angles[k - stride + 1 : k + 1]),
                        _sum_or_none(angles[k + 1 : k + stride + 1]),
                    ]
                    turn = (
                        None
                        if pair_turns[0] is None or pair_turns[1] is None
                        else (pair_turns[0] + pair_turns[1]) / 2
                    )
                    self.triplets.append(
                        _Triplet(
                            (kept[k - stride][0], kept[k][0], kept[k + stride][0]),
                            (before, after),
                            rotations,
                            turn,
                        )
                    )
        if not self.triplets:
            raise DataError("no triplets: sequences too short or the vehicle did not move")
        self.height, self.width = height, width
        self._cache: dict[int, TripletBatch] = {}

    def __len__(self) -> int:
        return len(self.triplets)

    @property
    def motion_bins(self) -> list[int]:
        """Each triplet's :func:`motion_bin` (mean pair distance, mean pair turn)."""
        return [motion_bin(sum(t.distances_m) / 2, t.turn_deg) for t in self.triplets]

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


def _turning(frames: Iterator[Frame], turning: RotationIntegrator) -> Iterator[Frame]:
    """The frames, each offered to ``turning`` where it has a gyro (the motion bins' turns)."""
    for frame in frames:
        if frame.imu.angular_velocity_radps is not None:
            turning.offer(frame)
        yield frame


def _turn_deg(turning: RotationIntegrator, previous: Frame, frame: Frame) -> float | None:
    """Degrees turned from the kept frame ``previous`` (already resized: its pose is kept) to
    ``frame``: the gyro's where ``frame`` has one, else the ground-truth poses', else None."""
    rotation = turning.take()
    if frame.imu.angular_velocity_radps is not None:
        return float(np.degrees(np.linalg.norm(so3_log(rotation))))
    if previous.pose is not None and frame.pose is not None:
        relative = np.linalg.inv(np.asarray(previous.pose)) @ np.asarray(frame.pose)
        return float(np.degrees(np.linalg.norm(so3_log(relative[:3, :3]))))
    return None


def _sum_or_none(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(sum(known)) if len(known) == len(values) else None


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
