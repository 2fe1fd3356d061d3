"""The per-frame online continual learner of CoVIO (synchronous).

For every incoming frame, :meth:`Learner.step` does the paper's steps:

1. **Gate.** Only frames at least ``min_distance_m`` (0.2 m) from the last kept frame by the
   IMU are used (:class:`covio.data.gating.DistanceGate`, distance of skipped frames carried
   over). A kept frame is resized to network resolution once.
2. **Triplet.** The last three kept frames ``(t−2, t−1, t)`` with their IMU distances.
3. **Replay-buffer update.** The feature of the triplet (the last DepthNet-encoder map of the
   un-augmented centre image, global-average-pooled, L2-normalised) is offered to the
   :class:`~covio.replay.ReplayBuffer`.
4. **Batch.** The current triplet (not augmented) and ``b − 1`` replay samples drawn uniformly
   without replacement (never the current one), colour-jittered per sample
   (:func:`covio.batch.jitter_colours`); the losses compare against the un-jittered images.
5. **Update cycles.** ``c`` times: forward, full self-supervised loss
   (:func:`covio.losses.self_supervised_loss`), backward, one Adam step. Only the decoders
   learn: both encoders and every batch-norm parameter are frozen and batch norm is in eval
   mode. One Adam optimiser (lr 1e-4) lives across frames and sequences.
6. **Output.** The pose ``T_t_{t−1}`` (maps points from camera ``t−1`` into camera ``t``) and
   the trajectory extended by it.

Which forward pass gives the output pose (``OnlineConfig.pose_from``):

* ``"last_cycle"`` (default, the reference implementation's choice): the pose of the current
  pair computed in the last cycle's forward pass, *before* that cycle's optimiser step — so it
  has seen ``c − 1`` updates on this frame.
* ``"after_update"``: a fresh PoseNet forward after the last update (all ``c`` updates; one
  pose-decoder pass more).

Optimised path (default): since the encoders are frozen, their features of the batch are
computed once per frame and the decoders alone run in every cycle; the loss terms that do not
depend on the networks (identity reprojection with its tie noise, target pyramid, rays) are
computed once per frame (:func:`covio.losses.prepare_loss_context`); replay images are kept
decoded at network resolution by the buffer. ``OnlineConfig(straightforward=True)`` recomputes
everything in every cycle (full networks, loss context) and gives the same numbers — the test
suite checks that, ``benchmarks/online.py`` measures the speed-up. The tie noise of the
identity losses is one draw per frame in both paths.

Modes of the same engine: only-source (``adapt=False``: PoseNet only, nothing learns),
no-replay (``batch_size=1``: the buffer is not used), and any buffer size / policy
(``"diversity"``, ``"fifo"``, ``"reservoir"``) / diversity test / ``b`` / ``c`` / ``θ``.

Skipped frames (closer than ``min_distance_m``) get no network pass; their pose in the
trajectory is the last kept frame's (the vehicle moved less than ``min_distance_m``), and the
next kept frame's motion is measured from that kept frame.

A non-finite loss or gradient skips that update (weights and optimiser state unchanged) and is
counted in :attr:`StepResult.nonfinite_updates`. Masks of dynamic objects are not used online
(replay samples do not store them).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from covio.accel import (
    Precision,
    autocast,
    check_precision,
    check_precision_name,
    grad_scaler,
    resolve_device,
    set_memory_format,
)
from covio.batch import TripletBatch, image_to_tensor, jitter_colours
from covio.data.frame import Frame
from covio.data.gating import DistanceGate
from covio.data.resize import resize_frame
from covio.geometry import pose_vector_to_matrix
from covio.io import atomic_write_bytes
from covio.losses import LossConfig, LossTerms, prepare_loss_context, self_supervised_loss
from covio.models.bundle import Networks
from covio.replay import ReplayBuffer, ReplayConfig, ReplaySample

__all__ = [
    "Learner",
    "OnlineConfig",
    "StepResult",
    "buffer_feature",
    "freeze_for_adaptation",
]

PoseFrom = Literal["last_cycle", "after_update"]
# ``micro_batch_size="auto"``: one sample at a time on the CPU from this many pixels (640×192).
AUTO_MICRO_BATCH_PIXELS = 640 * 192


@dataclass(frozen=True)
class OnlineConfig:
    """Settings of the online learner (defaults: the paper's CoVIO).

    Attributes:
        adapt: learn online; ``False`` is the only-source baseline (PoseNet only).
        batch_size: ``b``, the current triplet plus ``b − 1`` replay samples; 1 = no replay.
        update_cycles: ``c``, optimiser steps per kept frame.
        learning_rate: Adam learning rate of the decoders.
        min_distance_m: IMU distance gate between kept frames, metres.
        replay: the replay buffer's settings (capacity ``N``, threshold ``θ``, policy,
            diversity test, storage budget; :class:`covio.replay.ReplayConfig`).
        jitter_replay: colour-jitter the replay samples (per sample).
        pose_from: which forward pass gives the output pose (see the module docstring).
        straightforward: the reference implementation's workload: recompute everything in every
            cycle (both encoders, the loss context) and the loss in its reference formulation
            (one scale after the other, pooling box means); the same results up to float
            rounding, slower. For tests and benchmarks.
        precision: ``"fp32"`` (default), ``"bf16"`` (CPU and CUDA) or ``"fp16"`` (CUDA, with
            gradient scaling) for the networks' forward passes (see :mod:`covio.accel`: the
            loss, poses, buffer features and the optimiser's master weights stay float32).
        channels_last: networks and their inputs in channels-last memory order (default: faster
            for the CPU's convolutions in both precisions; same values up to float rounding).
        compile_loss: run the loss's SSIM + L1 kernels through ``torch.compile`` (see
            :func:`covio.losses.self_supervised_loss`; optimised path only; on the CPU in
            float32 the native kernel takes precedence where it is on and compiled).
        native_loss: the photometric SSIM + L1 and per-pixel minimum in covio's C kernel
            (:mod:`covio.native`; default; optimised path, float32 on the CPU, compiled at first
            use, else the torch kernels with one warning). Same values up to float rounding.
        micro_batch_size: samples per forward/backward pass in the optimised path, gradients
            accumulated over the batch before the one optimiser step (``None``: the whole batch
            at once; ``"auto"``, the default: 1 on the CPU from 640×192 pixels up, else the
            whole batch). Batch norm is frozen, so the samples are independent and the update
            is the same up to float rounding. One sample at a time keeps a third of the
            activations of b = 3 in memory: at 640×192 (``benchmarks/online.py``) 1.35 instead of
            1.65 GB peak for 0–10 % of the speed on the CPU; at 320×96 it saves 0.06 GB for
            10–25 %, so smaller images take the whole batch, and so does a GPU.
        seed: seeds the jitter, the tie noise and the buffer's sampling.
        loss: loss weights and settings (the scales and the depth range are the networks').
    """

    adapt: bool = True
    batch_size: int = 3
    update_cycles: int = 5
    learning_rate: float = 1e-4
    min_distance_m: float = 0.2
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    jitter_replay: bool = True
    pose_from: PoseFrom = "last_cycle"
    straightforward: bool = False
    precision: Precision = "fp32"
    channels_last: bool = True
    compile_loss: bool = False
    native_loss: bool = True
    micro_batch_size: int | Literal["auto"] | None = "auto"
    seed: int = 0
    loss: LossConfig = field(default_factory=LossConfig)

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.update_cycles < 0:
            raise ValueError(f"update_cycles must be >= 0, got {self.update_cycles}")
        if self.pose_from not in ("last_cycle", "after_update"):
            raise ValueError(
                f"pose_from: expected 'last_cycle' or 'after_update', got {self.pose_from!r}"
            )
        size = self.micro_batch_size
        if size != "auto" and size is not None and (not isinstance(size, int) or size < 1):
            raise ValueError(f"micro_batch_size must be >= 1, 'auto' or None, got {size!r}")
        check_precision_name(self.precision)
        if not isinstance(self.replay, ReplayConfig):
            raise TypeError(f"replay: expected a ReplayConfig, got {type(self.replay).__name__}")
        if not isinstance(self.loss, LossConfig):
            raise TypeError(f"loss: expected a LossConfig, got {type(self.loss).__name__}")

    @property
    def uses_replay(self) -> bool:
        return self.adapt and self.batch_size > 1

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, with ``replay`` and ``loss`` as nested dicts."""
        d = dataclasses.asdict(self)
        d["replay"] = self.replay.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> OnlineConfig:
        """From :meth:`to_dict` output, or from the flat form written before the replay settings
        became :class:`~covio.replay.ReplayConfig` (``buffer_size``, ``threshold``, ``policy``,
        ``use_diversity_test``, ``max_buffer_bytes`` at the top level: old ``run.json`` files
        and learner states). Missing settings take their defaults."""
        data = dict(data)
        loss = LossConfig.from_dict(data.pop("loss", {}))
        replay = dict(data.pop("replay", {}))
        for old, new in _FLAT_REPLAY_KEYS.items():
            if old in data:
                value = data.pop(old)
                if new in replay and replay[new] != value:
                    raise ValueError(
                        f"online config: {old}={value!r} contradicts replay.{new}={replay[new]!r}"
                    )
                replay[new] = value
        return cls(**data, replay=ReplayConfig.from_dict(replay), loss=loss)

    def make_buffer(self) -> ReplayBuffer:
        """An empty replay buffer with this configuration's settings (in memory)."""
        return ReplayBuffer(self.replay, seed=self.seed)


# The flat OnlineConfig keys of the replay settings before ReplayConfig, and their new names.
_FLAT_REPLAY_KEYS = {
    "buffer_size": "max_size",
    "threshold": "threshold",
    "policy": "policy",
    "use_diversity_test": "use_diversity_test",
    "max_buffer_bytes": "max_bytes",
}


@dataclass
class StepResult:
    """What :meth:`Learner.step` did with one frame.

    Attributes:
        index: the frame's index in its sequence.
        kept: passed the distance gate (``False``: skipped, nothing else ran).
        distance_m: IMU distance from the last kept frame (carried over while skipping).
        pose: ``(4, 4)`` ``T_t_{t−1}`` from the previous kept frame to this one (identity for the
            first frame and for skipped frames).
        T_world_cam: ``(4, 4)`` the trajectory's pose of this frame (the first frame is the
            world origin).
        adapted: update cycles ran on this frame (a full triplet was available).
        losses: of the last cycle's forward pass: ``loss``, ``photometric``, ``smoothness``,
            ``velocity`` (current triplet's velocity term) — empty when not adapted.
        first_loss: total loss of the first cycle (NaN when not adapted).
        seconds: wall time per phase: ``total``, ``prepare`` (resize, tensors), ``buffer``
            (feature + buffer update + draw), ``encode`` (frozen encoders), ``cycles``.
        buffer_size: samples in the replay buffer after this step.
        added: the current triplet entered the buffer.
        max_similarity: the offered triplet's maximum similarity to the buffer before it was
            offered, as the threshold test saw it (the cosine of the features, or the
            configured rule's similarity: :attr:`covio.replay.ReplayConfig.similarity_rule`);
            NaN when no triplet was offered or the buffer was empty.
        evicted: keys removed from the buffer by this step.
        replay_samples: replay samples in the batch; ``replay_short``: fewer than ``b − 1``
            were available.
        nonfinite_updates: cycles whose update was skipped for a non-finite loss/gradient.
        key: the triplet's buffer key (``"<sequence>/<frame index>"``), or ``None``.
    """

    index: int
    kept: bool
    distance_m: float
    pose: np.ndarray
    T_world_cam: np.ndarray
    adapted: bool = False
    losses: dict[str, float] = field(default_factory=dict)
    first_loss: float = math.nan
    seconds: dict[str, float] = field(default_factory=dict)
    buffer_size: int = 0
    added: bool = False
    max_similarity: float = math.nan
    evicted: list[str] = field(default_factory=list)
    replay_samples: int = 0
    replay_short: bool = False
    nonfinite_updates: int = 0
    key: str | None = None

    LOG_COLUMNS = (
        "frame",
        "kept",
        "adapted",
        "distance_m",
        "loss",
        "first_loss",
        "photometric",
        "smoothness",
        "velocity",
        "seconds",
        "seconds_buffer",
        "seconds_encode",
        "seconds_cycles",
        "buffer_size",
        "added",
        "max_similarity",
        "evicted",
        "replay_samples",
        "replay_short",
        "nonfinite_updates",
    )

    def log_row(self) -> dict[str, float]:
        """One row of the per-frame CSV log (numbers only; ``evicted`` is a count)."""
        nan = math.nan
        return {
            "frame": float(self.index),
            "kept": float(self.kept),
            "adapted": float(self.adapted),
            "distance_m": self.distance_m,
            "loss": self.losses.get("loss", nan),
            "first_loss": self.first_loss,
            "photometric": self.losses.get("photometric", nan),
            "smoothness": self.losses.get("smoothness", nan),
            "velocity": self.losses.get("velocity", nan),
            "seconds": self.seconds.get("total", 0.0),
            "seconds_buffer": self.seconds.get("buffer", 0.0),
            "seconds_encode": self.seconds.get("encode", 0.0),
            "seconds_cycles": self.seconds.get("cycles", 0.0),
            "buffer_size": float(self.buffer_size),
            "added": float(self.added),
            "max_similarity": self.max_similarity,
            "evicted": float(len(self.evicted)),
            "replay_samples": float(self.replay_samples),
            "replay_short": float(self.replay_short),
            "nonfinite_updates": float(self.nonfinite_updates),
        }


def freeze_for_adaptation(nets: Networks) -> list[nn.Parameter]:
    """Freeze both encoders and every batch-norm parameter, put batch norm in eval mode, and
    return the parameters that still learn (the decoders', minus any batch norm)."""
    nets.depth_encoder.requires_grad_(False)
    nets.pose_encoder.requires_grad_(False)
    nets.train()
    for module in nets.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.eval()
            module.requires_grad_(False)
    nets.depth_encoder.eval()
    nets.pose_encoder.eval()
    trainable = [p for p in nets.parameters() if p.requires_grad]
    return trainable


def buffer_feature(last_feature: Tensor) -> Tensor:
    """Replay-buffer feature: ``(B, C, h, w)`` encoder map → ``(B, C)`` global average pooled
    and L2-normalised."""
    pooled = last_feature.mean((2, 3))
    return pooled / pooled.norm(dim=1, keepdim=True).clamp_min(1e-12)


@dataclass
class _Kept:
    """A kept frame at network resolution."""

    index: int
    image: np.ndarray  # (H, W, 3) uint8
    tensor: Tensor  # (3, H, W) float in [0, 1]
    intrinsics: np.ndarray  # (3, 3)
    distance_m: float  # from the previous kept frame


def _pose_to_matrix(axis_angle: Tensor, translation: Tensor) -> np.ndarray:
    """``(3,)``, ``(3,)`` → ``(4, 4)`` float64 ``[R | t]``."""
    T = pose_vector_to_matrix(axis_angle[None].double(), translation[None].double())[0]
    return T.detach().cpu().numpy()


class Learner:
    """The online continual learner (see the module docstring).

    Args:
        networks: the four networks (changed in place: the decoders learn).
        config: the learner's settings.
        buffer: a replay buffer to carry on (default: an empty one from ``config``).
        device: where the networks run (default: where their parameters are); ``"auto"``,
            ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or a :class:`torch.device`.

    Call :meth:`begin_sequence` at the start of every deployment (the weights, optimiser and
    buffer carry over, the gate and trajectory restart), then :meth:`step` for every frame in
    order.
    """

    def __init__(
        self,
        networks: Networks,
        config: OnlineConfig = OnlineConfig(),
        buffer: ReplayBuffer | None = None,
        device: str | torch.device | None = None,
    ) -> None:
        self.nets = networks
        self.config = config
        self.device = (
            resolve_device(device) if device is not None else next(networks.parameters()).device
        )
        check_precision(config.precision, self.device)
        self.nets.to(self.device)
        set_memory_format(self.nets, config.channels_last)
        # The loss's scales and depth range: the networks' own, so they cannot disagree.
        self.depth_outputs = networks.config.depth_outputs
        self.height, self.width = networks.config.height, networks.config.width
        self.parameters = freeze_for_adaptation(self.nets)
        self.optimizer = torch.optim.Adam(self.parameters, lr=config.learning_rate)
        self.scaler = grad_scaler(config.precision, self.device)
        self.buffer = buffer if buffer is not None else config.make_buffer()
        self.generator = torch.Generator().manual_seed(config.seed)
        self.sequence_name = "sequence"
        self.gate = DistanceGate(config.min_distance_m)
        self._history: list[_Kept] = []
        self._T_world_cam = np.eye(4)
        self.frames_seen = 0
        self.updates = 0
        self.nonfinite_updates = 0

    # ------------------------------------------------------------------ sequences
    def begin_sequence(self, name: str) -> None:
        """Start a new deployment: restart the gate, the triplet history and the trajectory."""
        self.sequence_name = name
        self.gate = DistanceGate(self.config.min_distance_m)
        self._history = []
        self._T_world_cam = np.eye(4)

    @property
    def T_world_cam(self) -> np.ndarray:
        """``(4, 4)`` the current pose of the trajectory."""
        return self._T_world_cam.copy()

    # ------------------------------------------------------------------ the step
    def step(self, frame: Frame, index: int | None = None) -> StepResult:
        """Process one frame (in temporal order) and return what happened.

        Args:
            frame: the next frame of the current sequence (any resolution; resized here).
            index: its index in the sequence (default: a running count).
        """
        start = time.perf_counter()
        index = self.frames_seen if index is None else int(index)
        self.frames_seen += 1
        decision = self.gate.offer(frame)
        result = StepResult(
            index=index,
            kept=decision.keep,
            distance_m=decision.distance_m,
            pose=np.eye(4),
            T_world_cam=self.T_world_cam,
            buffer_size=len(self.buffer),
        )
        if not decision.keep:
            result.seconds = {"total": time.perf_counter() - start}
            return result
        small = resize_frame(frame, self.height, self.width)
        kept = _Kept(
            index,
            np.ascontiguousarray(small.image),
            image_to_tensor(small.image).to(self.device),
            np.asarray(small.intrinsics, dtype=np.float64),
            decision.distance_m,
        )
        self._history = [*self._history[-2:], kept]
        seconds = {"prepare": time.perf_counter() - start}
        if len(self._history) == 1:
            pose = np.eye(4)
        elif len(self._history) == 2 or not self.config.adapt:
            pose = self._predict_pose(self._history[-2].tensor, kept.tensor)
        else:
            pose = self._adapt(result, seconds)
        if not np.all(np.isfinite(pose)):
            # Last resort after a non-finite forward: the current weights, else no motion.
            pose = self._predict_pose(self._history[-2].tensor, kept.tensor)
            if not np.all(np.isfinite(pose)):
                pose = np.eye(4)
        self._T_world_cam = self._T_world_cam @ np.linalg.inv(pose)
        result.pose = pose
        result.T_world_cam = self.T_world_cam
        result.buffer_size = len(self.buffer)
        seconds["total"] = time.perf_counter() - start
        result.seconds = seconds
        return result

    def adapt_triplet(
        self,
        indices: tuple[int, int, int],
        images: np.ndarray,
        intrinsics: np.ndarray,
        distances_m: tuple[float, float] | np.ndarray,
    ) -> StepResult:
        """One update step on a triplet gated by the caller (the asynchronous learner's step).

        Asynchronous CoVIO runs the distance gate in the main process on every frame and hands
        the learner the newest triplet of consecutive kept frames ``(t−2, t−1, t)``. This makes
        it the triplet history — what :meth:`step` holds at frame ``t`` — and runs the buffer
        update, the batch and the ``c`` cycles on it. The gate, the frame count and the
        trajectory are left alone (successive triplets given here need not overlap).

        Args:
            indices: the frames' indices ``(t−2, t−1, t)`` in the sequence, increasing.
            images: ``(3, H, W, 3)`` uint8 RGB at network resolution, oldest first.
            intrinsics: ``(3, 3, 3)`` per frame or ``(3, 3)`` for all three, pixels at network
                resolution.
            distances_m: ``(2,)`` IMU distances in metres ``t−2 → t−1`` and ``t−1 → t``, as
                the gate measured them (the velocity loss's targets).

        Returns:
            the result for frame ``t``: ``pose`` is ``T_t_{t−1}`` (see ``pose_from``),
            ``T_world_cam`` the unchanged trajectory pose, ``distance_m`` the ``t−1 → t`` one.
        """
        start = time.perf_counter()
        index = tuple(int(i) for i in indices)
        if len(index) != 3 or not index[0] < index[1] < index[2]:
            raise ValueError(f"adapt_triplet: indices: expected 3 increasing, got {indices}")
        where = f"adapt_triplet (frames {index[0]}, {index[1]}, {index[2]})"
        images = np.asarray(images)
        if images.shape != (3, self.height, self.width, 3) or images.dtype != np.uint8:
            raise ValueError(
                f"{where}: images: expected uint8 (3, {self.height}, {self.width}, 3) at network "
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
        # Frame t−2's own gate distance is never trained on: NaN, not a made-up value.
        self._history = [
            _Kept(i, np.ascontiguousarray(image), image_to_tensor(image).to(self.device), k, d)
            for i, image, k, d in zip(
                index, images, np.array(K), (math.nan, float(gaps[0]), float(gaps[1])), strict=True
            )
        ]
        result = StepResult(
            index=index[2],
            kept=True,
            distance_m=float(gaps[1]),
            pose=np.eye(4),
            T_world_cam=self.T_world_cam,
            buffer_size=len(self.buffer),
        )
        seconds = {"prepare": time.perf_counter() - start}
        if self.config.adapt:
            result.pose = self._adapt(result, seconds)
        else:
            result.pose = self._predict_pose(self._history[1].tensor, self._history[2].tensor)
        result.buffer_size = len(self.buffer)
        seconds["total"] = time.perf_counter() - start
        result.seconds = seconds
        return result

    @property
    def micro_batch_size(self) -> int | None:
        """Samples per forward/backward pass (``config.micro_batch_size`` with ``"auto"``
        resolved for this learner's device; ``None``: the whole batch)."""
        size = self.config.micro_batch_size
        if size == "auto":
            pixels = self.nets.config.height * self.nets.config.width
            return 1 if self.device.type == "cpu" and pixels >= AUTO_MICRO_BATCH_PIXELS else None
        return size

    def _autocast(self) -> contextlib.AbstractContextManager[None]:
        """Mixed precision for network forward passes (never around a loss)."""
        return autocast(self.config.precision, self.device)

    @torch.no_grad()
    def _predict_pose(self, earlier: Tensor, later: Tensor) -> np.ndarray:
        with self._autocast():
            axis_angle, translation = self.nets.pose(earlier[None], later[None])
        return _pose_to_matrix(axis_angle[0], translation[0])

    def _current_batch(self) -> TripletBatch:
        previous, centre, current = self._history
        images = torch.stack([previous.tensor, centre.tensor, current.tensor], 0)[None]
        return TripletBatch(
            images=images,
            intrinsics=torch.from_numpy(centre.intrinsics).float()[None].to(self.device),
            distances_m=torch.tensor(
                [[centre.distance_m, current.distance_m]], dtype=torch.float32, device=self.device
            ),
        )

    def _replay_batch(self, samples: list[ReplaySample]) -> TripletBatch:
        images = torch.stack(
            [
                torch.from_numpy(np.array(s.images)).permute(0, 3, 1, 2).float() / 255
                for s in samples
            ],
            0,
        ).to(self.device)
        intrinsics = torch.stack(
            [torch.from_numpy(np.asarray(s.intrinsics, dtype=np.float32)) for s in samples]
        )
        distances = torch.stack(
            [torch.from_numpy(np.asarray(s.distances_m, dtype=np.float32)) for s in samples]
        )
        augmented = (
            jitter_colours(images.cpu(), self.generator).to(self.device)
            if (self.config.jitter_replay)
            else None
        )
        return TripletBatch(
            images=images,
            intrinsics=intrinsics.to(self.device),
            distances_m=distances.to(self.device),
            augmented=augmented,
        )

    def _adapt(self, result: StepResult, seconds: dict[str, float]) -> np.ndarray:
        """Buffer update, batch, ``c`` cycles; returns the output pose ``T_t_{t−1}``."""
        cfg = self.config
        t0 = time.perf_counter()
        current = self._current_batch()
        key = f"{self.sequence_name}/{self._history[1].index}"
        result.key = key
        # The current triplet's centre through the frozen depth encoder: the buffer feature,
        # and (optimised path) the batch's first row of encoder features.
        with torch.no_grad(), self._autocast():
            current_depth_features = self.nets.depth_encoder(current.images[:, 1])
        samples: list[ReplaySample] = []
        if cfg.uses_replay:
            feature = buffer_feature(current_depth_features[-1].float())[0].cpu().numpy()
            added, evicted = self.buffer.offer(
                ReplaySample(
                    key=key,
                    images=np.stack([k.image for k in self._history], 0),
                    intrinsics=self._history[1].intrinsics,
                    distances_m=np.array(
                        [self._history[1].distance_m, self._history[2].distance_m]
                    ),
                    feature=feature.astype(np.float32),
                    meta={"sequence": self.sequence_name, "frame": self._history[1].index},
                )
            )
            result.added, result.evicted = added, evicted
            result.max_similarity = self.buffer.last_max_similarity
            draw = self.buffer.sample(cfg.batch_size - 1, exclude=key)
            samples = draw.samples
            result.replay_samples = len(samples)
            result.replay_short = draw.short
        batch = (
            TripletBatch.collate(
                [
                    dataclasses.replace(current, augmented=current.images),
                    self._replay_batch(samples),
                ]
            )
            if samples
            else current
        )
        seconds["buffer"] = time.perf_counter() - t0
        # One tie-noise draw per frame, shared by both paths.
        noise_state = self.generator.get_state()
        if cfg.straightforward:
            pose = self._cycles_straightforward(batch, noise_state, result, seconds)
        else:
            pose = self._cycles_optimised(
                batch, current_depth_features, noise_state, result, seconds
            )
        return pose

    # ------------------------------------------------------------------ the two paths
    def _pairs(self, images: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, 3, 3, H, W)`` → the PoseNet inputs ``(2B, 3, H, W)`` earlier and later:
        rows ``0..B−1`` the pairs (t−2, t−1), rows ``B..2B−1`` the pairs (t−1, t)."""
        first = torch.cat([images[:, 0], images[:, 1]], 0)
        second = torch.cat([images[:, 1], images[:, 2]], 0)
        return first, second

    @staticmethod
    def _split_pose(value: Tensor, b: int) -> Tensor:
        """``(2B, 3)`` → ``(B, 2, 3)`` (pair 0 = (t−2, t−1), pair 1 = (t−1, t))."""
        return value.reshape(2, b, 3).transpose(0, 1)

    def _cycles_optimised(
        self,
        batch: TripletBatch,
        current_depth_features: list[Tensor],
        noise_state: Tensor,
        result: StepResult,
        seconds: dict[str, float],
    ) -> np.ndarray:
        t0 = time.perf_counter()
        b = batch.batch_size
        net_images = batch.network_images
        with torch.no_grad():
            with self._autocast():
                if b > 1:
                    replay_features = self.nets.depth_encoder(net_images[1:, 1])
                    depth_features = [
                        torch.cat([c, r], 0)
                        for c, r in zip(current_depth_features, replay_features, strict=True)
                    ]
                else:
                    depth_features = current_depth_features
                first, second = self._pairs(net_images)
                pose_feature = self.nets.pose_encoder(torch.cat([first, second], 1))[-1]
            context = prepare_loss_context(
                batch, self.config.loss, self.generator, depth_outputs=self.depth_outputs
            )
        seconds["encode"] = time.perf_counter() - t0
        t1 = time.perf_counter()

        def forward(rows: slice) -> tuple[list[Tensor], Tensor, Tensor]:
            k = rows.stop - rows.start
            pairs = torch.cat([pose_feature[rows], pose_feature[b + rows.start : b + rows.stop]], 0)
            with self._autocast():
                disparities = self.nets.depth_decoder([f[rows] for f in depth_features])
                axis_angle, translation = self.nets.pose_decoder(pairs)
            return (
                disparities,
                self._split_pose(axis_angle[:, 0], k),
                self._split_pose(translation[:, 0], k),
            )

        step = self.micro_batch_size or b
        chunks = [slice(start, min(start + step, b)) for start in range(0, b, step)]
        pose = self._run_cycles(batch, forward, context, result, chunks=chunks)
        if self.config.pose_from == "after_update":
            with torch.no_grad(), self._autocast():
                axis_angle, translation = self.nets.pose_decoder(pose_feature)
            pose = _pose_to_matrix(
                self._split_pose(axis_angle[:, 0], b)[0, 1],
                self._split_pose(translation[:, 0], b)[0, 1],
            )
        seconds["cycles"] = time.perf_counter() - t1
        del noise_state
        return pose

    def _cycles_straightforward(
        self,
        batch: TripletBatch,
        noise_state: Tensor,
        result: StepResult,
        seconds: dict[str, float],
    ) -> np.ndarray:
        t1 = time.perf_counter()
        b = batch.batch_size
        contexts: list[Any] = []

        def forward(rows: slice) -> tuple[list[Tensor], Tensor, Tensor]:
            del rows  # always the whole batch
            net_images = batch.network_images
            # Everything again: both encoders (the current centre first, as the buffer update
            # needs it alone, then the replay centres), the loss context.
            with self._autocast():
                parts = [self.nets.depth_encoder(net_images[:1, 1])]
                if b > 1:
                    parts.append(self.nets.depth_encoder(net_images[1:, 1]))
                features = [torch.cat(maps, 0) for maps in zip(*parts, strict=True)]
                disparities = self.nets.depth_decoder(features)
                first, second = self._pairs(net_images)
                axis_angle, translation = self.nets.pose(first, second)
            self.generator.set_state(noise_state)
            contexts.append(
                prepare_loss_context(
                    batch,
                    self.config.loss,
                    self.generator,
                    depth_outputs=self.depth_outputs,
                    fused=False,
                )
            )
            return disparities, self._split_pose(axis_angle, b), self._split_pose(translation, b)

        pose = self._run_cycles(batch, forward, None, result, contexts)
        if self.config.pose_from == "after_update":
            first, second = self._pairs(batch.network_images)
            with torch.no_grad(), self._autocast():
                axis_angle, translation = self.nets.pose(first, second)
            pose = _pose_to_matrix(
                self._split_pose(axis_angle, b)[0, 1], self._split_pose(translation, b)[0, 1]
            )
        seconds["encode"] = 0.0
        seconds["cycles"] = time.perf_counter() - t1
        return pose

    def _run_cycles(
        self,
        batch: TripletBatch,
        forward: Any,
        context: Any,
        result: StepResult,
        contexts: list[Any] | None = None,
        chunks: list[slice] | None = None,
    ) -> np.ndarray:
        """``c`` cycles of forward, loss, backward, step; returns the last forward's pose of the
        current pair (t−1, t). ``forward(rows)`` gives the networks' outputs for the samples
        ``rows``; ``chunks``: the slices of the batch that pass forward and backward one after
        the other (gradients accumulated, the current triplet in the first)."""
        pose = np.full((4, 4), np.nan)
        b = batch.batch_size
        chunks = chunks or [slice(0, b)]
        weights = torch.full((b,), 1.0 / b, dtype=batch.images.dtype, device=batch.images.device)
        for cycle in range(self.config.update_cycles):
            self.optimizer.zero_grad(set_to_none=True)
            total_value, finite = 0.0, True
            for rows in chunks:
                disparities, axis_angle, translation = forward(rows)
                whole = rows.start == 0 and rows.stop == b
                ctx = context if contexts is None else contexts[-1]
                terms: LossTerms = self_supervised_loss(
                    batch if whole else batch.rows(rows),
                    disparities,
                    axis_angle,
                    translation,
                    self.config.loss,
                    depth_outputs=self.depth_outputs,
                    context=ctx if whole or ctx is None else ctx.rows(rows),
                    sample_weights=weights[rows],
                    fused=not self.config.straightforward,
                    compiled=self.config.compile_loss and not self.config.straightforward,
                    native=self.config.native_loss,
                )
                total = terms.total
                total_value += float(total.detach())
                if rows.start == 0:  # the current triplet
                    pose = _pose_to_matrix(axis_angle[0, 1].detach(), translation[0, 1].detach())
                    result.losses = {
                        "photometric": float(terms.photometric[0].detach()),
                        "smoothness": float(terms.smoothness[0].detach()),
                        "velocity": float(terms.velocity[0].detach()),
                    }
                if not torch.isfinite(total):
                    finite = False
                    break
                if self.scaler is None:
                    total.backward()
                else:  # fp16: scale the loss so small gradients do not underflow
                    self.scaler.scale(total).backward()
            result.losses = {"loss": total_value, **result.losses}
            if cycle == 0:
                result.first_loss = total_value
            if not finite:
                self.optimizer.zero_grad(set_to_none=True)
                self._skip_update(result)
                continue
            if self.scaler is not None:
                self.scaler.unscale_(self.optimizer)
            grads = [p.grad for p in self.parameters if p.grad is not None]
            if grads and not all(bool(torch.isfinite(g).all()) for g in grads):
                self.optimizer.zero_grad(set_to_none=True)
                if self.scaler is not None:
                    self.scaler.update()  # an fp16 overflow: the next cycle uses a lower scale
                self._skip_update(result)
                continue
            if self.scaler is None:
                self.optimizer.step()
            else:
                self.scaler.step(self.optimizer)
                self.scaler.update()
            self.updates += 1
        result.adapted = self.config.update_cycles > 0
        if self.config.update_cycles == 0:
            first, current = self._history[-2].tensor, self._history[-1].tensor
            pose = self._predict_pose(first, current)
        return pose

    def _skip_update(self, result: StepResult) -> None:
        result.nonfinite_updates += 1
        self.nonfinite_updates += 1

    # ------------------------------------------------------------------ state
    STATE_FILE = "learner.pt"
    BUFFER_DIR = "buffer"
    STATE_VERSION = 2

    @property
    def history(self) -> list[tuple[int, float]]:
        """The kept frames of the current triplet history, oldest first: ``(frame index, IMU
        distance from the previous kept frame in metres)``."""
        return [(k.index, k.distance_m) for k in self._history]

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this learner is, except the replay
        buffer (which persists itself, see :meth:`save`) and the encoders (which never change):
        configuration, decoder weights, optimiser, random state, the gate (carried-over distance
        and the last frame's IMU samples), the triplet history (images at network resolution),
        the trajectory pose and the counters."""
        return {
            "version": self.STATE_VERSION,
            "config": self.config.to_dict(),
            "depth_decoder": self.nets.depth_decoder.state_dict(),
            "pose_decoder": self.nets.pose_decoder.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "sequence_name": self.sequence_name,
            "gate": self.gate.state(),
            "history": [
                {
                    "index": k.index,
                    "image": k.image,
                    "intrinsics": k.intrinsics,
                    "distance_m": k.distance_m,
                }
                for k in self._history
            ],
            "T_world_cam": self._T_world_cam,
            "frames_seen": self.frames_seen,
            "updates": self.updates,
            "nonfinite_updates": self.nonfinite_updates,
            "grad_scaler": None if self.scaler is None else self.scaler.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any], previous_frame: Frame | None = None) -> None:
        """Restore :meth:`state_dict`. ``previous_frame`` is only read for states written by
        covio 0.x before the gate saved its last frame (version 1): the last frame the gate
        saw, needed to continue such a sequence mid-way."""
        self.nets.depth_decoder.load_state_dict(state["depth_decoder"])
        self.nets.pose_decoder.load_state_dict(state["pose_decoder"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        self.sequence_name = state["sequence_name"]
        self.gate = DistanceGate(self.config.min_distance_m)
        if "gate" in state:
            self.gate.load_state(state["gate"])
        elif previous_frame is not None:
            self.gate.restore(previous_frame, float(state["gate_since_kept_m"]))
        self._history = [
            _Kept(
                int(h["index"]),
                np.asarray(h["image"]),
                image_to_tensor(np.asarray(h["image"])).to(self.device),
                np.asarray(h["intrinsics"]),
                float(h["distance_m"]),
            )
            for h in state["history"]
        ]
        self._T_world_cam = np.asarray(state["T_world_cam"], dtype=np.float64)
        self.frames_seen = int(state["frames_seen"])
        self.updates = int(state["updates"])
        self.nonfinite_updates = int(state["nonfinite_updates"])
        if self.scaler is not None and state.get("grad_scaler") is not None:
            self.scaler.load_state_dict(state["grad_scaler"])

    def save(self, directory: str | Path) -> Path:
        """Write the learner's whole state to ``directory`` (created):

        * ``buffer/``: the replay buffer (:meth:`covio.replay.ReplayBuffer.save`), written
          beside the old one and swapped in by renames;
        * ``learner.pt``: :meth:`state_dict` (``torch.save``), written atomically, last.

        :meth:`load` continues from it exactly (same losses, poses and buffer decisions as a
        learner that never stopped). For crash safety over many saves, write each into a fresh
        directory and switch to it atomically (as :class:`covio.runs.AdaptRun` does).
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        target = directory / self.BUFFER_DIR
        fresh = directory / f".{self.BUFFER_DIR}.new-{os.getpid()}"
        stale = directory / f".{self.BUFFER_DIR}.old-{os.getpid()}"
        for leftover in (fresh, stale):
            if leftover.exists():
                shutil.rmtree(leftover)
        self.buffer.save(fresh)
        if target.exists():
            target.rename(stale)
        fresh.rename(target)
        if stale.exists():
            shutil.rmtree(stale)
        data = io.BytesIO()
        torch.save(self.state_dict(), data)
        atomic_write_bytes(directory / self.STATE_FILE, data.getvalue())
        return directory

    @classmethod
    def load(
        cls,
        directory: str | Path,
        networks: Networks,
        *,
        config: OnlineConfig | None = None,
        device: str | torch.device | None = None,
        previous_frame: Frame | None = None,
    ) -> Learner:
        """A learner continuing from :meth:`save`'s ``directory``.

        Args:
            directory: written by :meth:`save`.
            networks: the source networks the saved learner started from (its encoders; the
                decoders are replaced by the saved ones).
            config: the learner's settings (default: the saved ones). Settings that change
                the numbers on resume are the caller's choice (``covio adapt`` refuses a
                resume with other settings).
            device: where it runs (may differ from where it was saved).
            previous_frame: only for version-1 states (see :meth:`load_state_dict`).
        """
        directory = Path(directory)
        path = directory / cls.STATE_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no saved learner state")
        state = torch.load(path, map_location="cpu", weights_only=False)
        if config is None:
            config = OnlineConfig.from_dict(state["config"])
        buffer = None
        if (directory / cls.BUFFER_DIR).is_dir():
            buffer = ReplayBuffer.load(directory / cls.BUFFER_DIR, attach=False)
        learner = cls(networks, config, buffer, device=device)
        learner.load_state_dict(state, previous_frame)
        return learner
