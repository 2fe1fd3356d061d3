"""The triplet history: kept frames at network resolution and the current triplet's batch row.

The learner keeps the last three frames the distance gate kept, ``(t−2, t−1, t)``, each resized
once to network resolution (:func:`keep_frame`), or is handed such a triplet by the
asynchronous learner's caller (:func:`triplet_from_arrays`). :func:`current_batch` makes it the
first row of the update batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from covio.batch import TripletBatch, image_to_tensor
from covio.data.frame import Frame
from covio.data.resize import resize_frame

__all__ = [
    "GatedTriplet",
    "KeptFrame",
    "current_batch",
    "keep_frame",
    "triplet_from_arrays",
    "triplet_rotations",
]


@dataclass
class KeptFrame:
    """A kept frame at network resolution.

    Attributes:
        index: the frame's index in its sequence.
        image: ``(H, W, 3)`` uint8 RGB.
        tensor: ``(3, H, W)`` float in [0, 1], on the learner's device.
        intrinsics: ``(3, 3)`` float64, pixels at ``H × W``.
        distance_m: IMU distance from the previous kept frame in metres (NaN where unknown).
        gyro_rotation: ``(3,)`` the gyro's rotation since the previous kept frame, axis-angle
            in radians, PoseNet's convention (the rotation of ``T_cur_prev``); ``None`` where the
            learner does not integrate the gyro, NaN where unknown.
    """

    index: int
    image: np.ndarray
    tensor: Tensor
    intrinsics: np.ndarray
    distance_m: float
    gyro_rotation: np.ndarray | None = None


@dataclass(frozen=True)
class GatedTriplet:
    """A triplet of consecutive kept frames gated by the caller, as
    :meth:`covio.online.Learner.adapt_triplet` takes it (the arguments of
    :func:`triplet_from_arrays`, and PoseNet-encoder maps of its two pairs where known).

    Attributes:
        indices: ``(t−2, t−1, t)``, increasing.
        images: ``(3, H, W, 3)`` uint8 RGB at network resolution, oldest first.
        intrinsics: ``(3, 3, 3)`` or ``(3, 3)`` pixels at network resolution.
        distances_m: ``(2,)`` IMU distances ``t−2 → t−1``, ``t−1 → t``.
        rotations: ``(2, 3)`` the gyro's turns of the same pairs, or ``None``.
        pose_features: ``(2, C, H/32, W/32)`` PoseNet's frozen-encoder maps of the pairs, or
            ``None``.
    """

    indices: tuple[int, int, int]
    images: np.ndarray
    intrinsics: np.ndarray
    distances_m: tuple[float, float] | np.ndarray
    rotations: np.ndarray | None = None
    pose_features: np.ndarray | Tensor | None = None


def keep_frame(
    frame: Frame,
    index: int,
    distance_m: float,
    height: int,
    width: int,
    device: torch.device,
    gyro_rotation: np.ndarray | None = None,
) -> KeptFrame:
    """``frame`` (any resolution) resized to ``height × width`` once, as a :class:`KeptFrame`."""
    small = resize_frame(frame, height, width)
    return KeptFrame(
        index,
        np.ascontiguousarray(small.image),
        image_to_tensor(small.image).to(device),
        np.asarray(small.intrinsics, dtype=np.float64),
        distance_m,
        None if gyro_rotation is None else np.asarray(gyro_rotation, dtype=np.float64).reshape(3),
    )


def triplet_from_arrays(
    indices: tuple[int, int, int],
    images: np.ndarray,
    intrinsics: np.ndarray,
    distances_m: tuple[float, float] | np.ndarray,
    height: int,
    width: int,
    device: torch.device,
    rotations: np.ndarray | None = None,
) -> list[KeptFrame]:
    """A triplet gated by the caller, checked, as the history ``[t−2, t−1, t]``.

    Args:
        indices: the frames' indices ``(t−2, t−1, t)`` in the sequence, increasing.
        images: ``(3, H, W, 3)`` uint8 RGB at network resolution ``height × width``, oldest
            first.
        intrinsics: ``(3, 3, 3)`` per frame or ``(3, 3)`` for all three, pixels at network
            resolution.
        distances_m: ``(2,)`` IMU distances in metres ``t−2 → t−1`` and ``t−1 → t``.
        height, width: the network resolution.
        device: where the image tensors go.
        rotations: ``(2, 3)`` the gyro's rotations of the pairs ``t−2 → t−1`` and ``t−1 → t``
            (axis-angle, radians, PoseNet's convention: the rotation of ``T_cur_prev``), the
            gyro loss's targets; ``None``: none (the frames carry no ``gyro_rotation``).

    Raises:
        ValueError: naming the frames and the argument that does not fit.
    """
    index = tuple(int(i) for i in indices)
    if len(index) != 3 or not index[0] < index[1] < index[2]:
        raise ValueError(f"adapt_triplet: indices: expected 3 increasing, got {indices}")
    where = f"adapt_triplet (frames {index[0]}, {index[1]}, {index[2]})"
    images = np.asarray(images)
    if images.shape != (3, height, width, 3) or images.dtype != np.uint8:
        raise ValueError(
            f"{where}: images: expected uint8 (3, {height}, {width}, 3) at network "
            f"resolution, got {images.dtype} {images.shape}"
        )
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (3, 3, 3))
    if K.shape != (3, 3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"{where}: intrinsics: expected finite (3, 3, 3) or (3, 3), got {K}")
    gaps = np.asarray(distances_m, dtype=np.float64)
    if gaps.shape != (2,) or not np.all(np.isfinite(gaps)) or np.any(gaps < 0):
        raise ValueError(f"{where}: distances_m: expected 2 finite values >= 0, got {gaps}")
    gyro: list[np.ndarray | None] = [None, None, None]
    if rotations is not None:
        turns = np.asarray(rotations, dtype=np.float64)
        if turns.shape != (2, 3) or not np.all(np.isfinite(turns)):
            raise ValueError(f"{where}: rotations: expected finite (2, 3), got {turns}")
        gyro = [np.full(3, math.nan), turns[0].copy(), turns[1].copy()]
    # Frame t−2's own gate distance (and gyro turn) is never trained on: NaN, not made up.
    return [
        KeptFrame(i, np.ascontiguousarray(image), image_to_tensor(image).to(device), k, d, g)
        for i, image, k, d, g in zip(
            index,
            images,
            np.array(K),
            (math.nan, float(gaps[0]), float(gaps[1])),
            gyro,
            strict=True,
        )
    ]


def current_batch(history: list[KeptFrame], device: torch.device) -> TripletBatch:
    """The triplet ``history`` ``[t−2, t−1, t]`` as a batch of one (not augmented): images
    ``(1, 3, 3, H, W)``, the centre's intrinsics ``(1, 3, 3)``, distances ``(1, 2)`` in
    metres (t−2 → t−1, t−1 → t), and the gyro's rotations ``(1, 2, 3)`` of the same pairs
    where the frames carry them."""
    previous, centre, current = history
    images = torch.stack([previous.tensor, centre.tensor, current.tensor], 0)[None]
    rotations = triplet_rotations(history)
    return TripletBatch(
        images=images,
        intrinsics=torch.from_numpy(centre.intrinsics).float()[None].to(device),
        distances_m=torch.tensor(
            [[centre.distance_m, current.distance_m]], dtype=torch.float32, device=device
        ),
        rotations=None
        if rotations is None
        else torch.from_numpy(rotations).float()[None].to(device),
    )


def triplet_rotations(history: list[KeptFrame]) -> np.ndarray | None:
    """``(2, 3)`` the gyro's rotations of the pairs (t−2 → t−1, t−1 → t) of the triplet
    ``history``, or ``None`` where its frames carry none."""
    _, centre, current = history
    if centre.gyro_rotation is None or current.gyro_rotation is None:
        return None
    return np.stack([centre.gyro_rotation, current.gyro_rotation]).astype(np.float32)
