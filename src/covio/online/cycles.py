"""The ``c`` update cycles of one frame's batch, in two engines that give the same numbers.

Each cycle: forward, full self-supervised loss (:func:`covio.losses.self_supervised_loss`),
backward, one Adam step of the decoders. A non-finite loss or gradient skips that update
(weights and optimiser state unchanged; counted in :attr:`StepResult.nonfinite_updates`).

* :meth:`UpdateCycles.optimised` (default): the encoders are frozen, so their features of the
  batch are computed once per frame and the decoders alone run in every cycle; the loss terms
  that do not depend on the networks (identity reprojection with its tie noise, target pyramid,
  rays) are computed once per frame (:func:`covio.losses.prepare_loss_context`); the batch may
  pass in micro-batches (gradients accumulated).
* :meth:`UpdateCycles.straightforward` (``OnlineConfig(straightforward=True)``): the reference
  workload, everything recomputed in every cycle (full networks, loss context, the loss's
  reference formulation). The tie noise is one draw per frame in both.

PoseNet sees every pair of the batch at once: rows ``0..B−1`` the pairs (t−2, t−1), rows
``B..2B−1`` the pairs (t−1, t) (:func:`covio.batch.pose_pair_inputs`).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn

from covio.accel import autocast
from covio.batch import TripletBatch, pose_pair_inputs, split_pose_pairs
from covio.geometry import pose_vector_to_matrix
from covio.losses import LossTerms, prepare_loss_context
from covio.models.bundle import Networks
from covio.online.config import OnlineConfig
from covio.online.result import StepResult

__all__ = ["UpdateCycles", "pose_to_matrix", "predict_pose", "sample_weights"]

# ``forward(rows)``: the networks' disparities, axis-angle ``(k, 2, 3)`` and translation
# ``(k, 2, 3)`` of the batch's samples ``rows`` (k of them).
Forward = Callable[[slice], tuple[list[Tensor], Tensor, Tensor]]


def pose_to_matrix(axis_angle: Tensor, translation: Tensor) -> np.ndarray:
    """``(3,)`` radians, ``(3,)`` metres → ``(4, 4)`` float64 ``[R | t]``."""
    T = pose_vector_to_matrix(axis_angle[None].double(), translation[None].double())[0]
    return T.detach().cpu().numpy()


@torch.no_grad()
def predict_pose(
    nets: Networks, earlier: Tensor, later: Tensor, config: OnlineConfig, device: torch.device
) -> np.ndarray:
    """PoseNet's ``(4, 4)`` ``T_later_earlier`` of two ``(3, H, W)`` images (no gradients)."""
    with autocast(config.precision, device):
        axis_angle, translation = nets.pose(earlier[None], later[None])
    return pose_to_matrix(axis_angle[0], translation[0])


def sample_weights(b: int, current_weight: float | None) -> Tensor:
    """``(b,)`` the loss weights of a batch's samples, row 0 the current triplet: ``1/b`` each
    (``current_weight=None``, the paper's), else ``current_weight`` for row 0 and the rest
    shared equally by the other rows (all of it to row 0 when ``b = 1``)."""
    if current_weight is None or b == 1:
        return torch.full((b,), 1.0 / b, dtype=torch.float64)
    rest = (1.0 - current_weight) / (b - 1)
    return torch.tensor([current_weight] + [rest] * (b - 1), dtype=torch.float64)


def _loss_function() -> Any:
    # Looked up on the package when called: ``covio.online.self_supervised_loss`` is the name
    # tests replace to inject a non-finite loss (tests/test_online.py).
    import covio.online

    return covio.online.self_supervised_loss


class UpdateCycles:
    """One frame's ``c`` update cycles (see the module docstring).

    Args:
        nets: the networks (the decoders learn).
        config: the learner's settings (``update_cycles``, ``pose_from``, loss, precision).
        optimizer: the decoders' Adam; ``parameters``: the ones it steps.
        scaler: the fp16 gradient scaler, or ``None``.
        generator: the tie noise's random generator (its state is set per frame).
        device: where the networks run.
        micro_batch_size: samples per forward/backward pass (``None``: the whole batch).
        anchors: with ``config.source_decay > 0``, the weights each of ``parameters`` decays
            towards after every optimiser step (the source model's).
        generalizer: with ``config.generalizer_rate > 0``, the slow copy of ``parameters``
            that moves towards them after every optimiser step (after the decay).

    :attr:`updates` counts the optimiser steps taken (skipped ones are counted in the step's
    :class:`StepResult`).
    """

    def __init__(
        self,
        nets: Networks,
        config: OnlineConfig,
        optimizer: torch.optim.Optimizer,
        scaler: torch.amp.GradScaler | None,
        parameters: list[nn.Parameter],
        generator: torch.Generator,
        device: torch.device,
        micro_batch_size: int | None,
        anchors: list[Tensor] | None = None,
        generalizer: list[Tensor] | None = None,
    ) -> None:
        if config.source_decay > 0 and anchors is None:
            raise ValueError("source_decay > 0 needs the anchors (the source weights)")
        if config.generalizer_rate > 0 and generalizer is None:
            raise ValueError("generalizer_rate > 0 needs the generalizer's weights")
        self.anchors = anchors if config.source_decay > 0 else None
        self.generalizer = generalizer if config.generalizer_rate > 0 else None
        self.nets = nets
        self.config = config
        self.optimizer = optimizer
        self.scaler = scaler
        self.parameters = parameters
        self.generator = generator
        self.device = device
        self.micro_batch_size = micro_batch_size
        self.depth_outputs = nets.config.depth_outputs
        self.updates = 0

    def _autocast(self) -> contextlib.AbstractContextManager[None]:
        """Mixed precision for network forward passes (never around a loss)."""
        return autocast(self.config.precision, self.device)

    def optimised(
        self,
        batch: TripletBatch,
        current_depth_features: list[Tensor],
        noise_state: Tensor,
        result: StepResult,
        seconds: dict[str, float],
        current_pair: tuple[Tensor, Tensor],
        current_pose_features: Tensor | None = None,
    ) -> np.ndarray:
        """The cycles with the frozen encoders run once; returns the output pose ``(4, 4)``
        ``T_t_{t−1}``.

        Args:
            batch: the update batch (row 0 the current triplet).
            current_depth_features: DepthNet-encoder maps of row 0's centre image (computed
                for the buffer feature already).
            noise_state: the generator's state for this frame's tie noise.
            result: gets the losses, the first loss and the skipped updates.
            seconds: gets ``encode`` and ``cycles`` (wall time in seconds).
            current_pair: ``(3, H, W)`` images ``t−1``, ``t`` (the pose with ``c = 0``).
            current_pose_features: ``(k, 2, C, h, w)`` PoseNet-encoder maps of the first
                ``k`` rows' pairs ``(t−2, t−1)``, ``(t−1, t)``, given (the real-time
                predictor's, for the current triplet and the earlier ones that
                :meth:`covio.online.Learner.adapt_triplet` takes): only the other rows' pairs
                are encoded here.
        """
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
                pose_feature = self._pose_features(net_images, current_pose_features)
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
                split_pose_pairs(axis_angle[:, 0], k),
                split_pose_pairs(translation[:, 0], k),
            )

        step = self.micro_batch_size or b
        chunks = [slice(start, min(start + step, b)) for start in range(0, b, step)]
        pose = self._run(batch, forward, context, result, current_pair, chunks=chunks)
        if self.config.pose_from == "after_update":
            with torch.no_grad(), self._autocast():
                axis_angle, translation = self.nets.pose_decoder(pose_feature)
            pose = pose_to_matrix(
                split_pose_pairs(axis_angle[:, 0], b)[0, 1],
                split_pose_pairs(translation[:, 0], b)[0, 1],
            )
        seconds["cycles"] = time.perf_counter() - t1
        del noise_state
        return pose

    def _pose_features(self, net_images: Tensor, given: Tensor | None) -> Tensor:
        """PoseNet-encoder maps of every pair of the batch, pair-major as
        :func:`covio.batch.pose_pair_inputs` orders them; the first ``k`` rows' from ``given``
        ``(k, 2, C, h, w)`` where set (then only the other rows run through the encoder)."""
        if given is None:
            first, second = pose_pair_inputs(net_images)
            return self.nets.pose_encoder(torch.cat([first, second], 1))[-1]
        b, k = net_images.shape[0], given.shape[0]
        if b == k:
            return torch.cat([given[:, 0], given[:, 1]], 0)
        first, second = pose_pair_inputs(net_images[k:])
        rest = self.nets.pose_encoder(torch.cat([first, second], 1))[-1]
        given = given.to(rest.dtype)
        return torch.cat([given[:, 0], rest[: b - k], given[:, 1], rest[b - k :]], 0)

    def straightforward(
        self,
        batch: TripletBatch,
        noise_state: Tensor,
        result: StepResult,
        seconds: dict[str, float],
        current_pair: tuple[Tensor, Tensor],
    ) -> np.ndarray:
        """The cycles with everything recomputed each time (arguments as
        :meth:`optimised`); the same numbers up to float rounding."""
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
                first, second = pose_pair_inputs(net_images)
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
            return disparities, split_pose_pairs(axis_angle, b), split_pose_pairs(translation, b)

        pose = self._run(batch, forward, None, result, current_pair, contexts)
        if self.config.pose_from == "after_update":
            first, second = pose_pair_inputs(batch.network_images)
            with torch.no_grad(), self._autocast():
                axis_angle, translation = self.nets.pose(first, second)
            pose = pose_to_matrix(
                split_pose_pairs(axis_angle, b)[0, 1], split_pose_pairs(translation, b)[0, 1]
            )
        seconds["encode"] = 0.0
        seconds["cycles"] = time.perf_counter() - t1
        return pose

    def _run(
        self,
        batch: TripletBatch,
        forward: Forward,
        context: Any,
        result: StepResult,
        current_pair: tuple[Tensor, Tensor],
        contexts: list[Any] | None = None,
        chunks: list[slice] | None = None,
    ) -> np.ndarray:
        """``c`` cycles of forward, loss, backward, step; returns the last forward's pose of the
        current pair (t−1, t). ``forward(rows)`` gives the networks' outputs for the samples
        ``rows``; ``chunks``: the slices of the batch that pass forward and backward one after
        the other (gradients accumulated, the current triplet in the first)."""
        loss_function = _loss_function()
        pose = np.full((4, 4), np.nan)
        b = batch.batch_size
        chunks = chunks or [slice(0, b)]
        weights = sample_weights(b, self.config.current_share).to(
            dtype=batch.images.dtype, device=batch.images.device
        )
        for cycle in range(self.config.update_cycles):
            self.optimizer.zero_grad(set_to_none=True)
            total_value, finite = 0.0, True
            for rows in chunks:
                disparities, axis_angle, translation = forward(rows)
                whole = rows.start == 0 and rows.stop == b
                ctx = context if contexts is None else contexts[-1]
                terms: LossTerms = loss_function(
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
                    pose = pose_to_matrix(axis_angle[0, 1].detach(), translation[0, 1].detach())
                    result.losses = {
                        "photometric": float(terms.photometric[0].detach()),
                        "smoothness": float(terms.smoothness[0].detach()),
                        "velocity": float(terms.velocity[0].detach()),
                    }
                    if self.config.gyro_loss and terms.rotation is not None:
                        result.losses["rotation"] = float(terms.rotation[0].detach())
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
                result.nonfinite_updates += 1
                continue
            if self.scaler is not None:
                self.scaler.unscale_(self.optimizer)
            grads = [p.grad for p in self.parameters if p.grad is not None]
            if grads and not _all_finite(grads):
                self.optimizer.zero_grad(set_to_none=True)
                if self.scaler is not None:
                    self.scaler.update()  # an fp16 overflow: the next cycle uses a lower scale
                result.nonfinite_updates += 1
                continue
            if self.scaler is None:
                self.optimizer.step()
            else:
                self.scaler.step(self.optimizer)
                self.scaler.update()
            if self.anchors is not None:  # decoupled decay towards the source weights
                with torch.no_grad():
                    params = cast(list[Tensor], self.parameters)
                    torch._foreach_lerp_(params, self.anchors, self.config.source_decay)
            if self.generalizer is not None:  # the slow generalizer follows the fast weights
                with torch.no_grad():
                    params = cast(list[Tensor], self.parameters)
                    torch._foreach_lerp_(self.generalizer, params, self.config.generalizer_rate)
            self.updates += 1
        result.adapted = self.config.update_cycles > 0
        if self.config.update_cycles == 0:
            pose = predict_pose(self.nets, *current_pair, self.config, self.device)
        return pose


def _all_finite(tensors: list[Tensor]) -> bool:
    """Whether every element of ``tensors`` is finite, from one sum per tensor (a NaN or an
    infinity makes its sum non-finite): one read of each gradient and one host sync, where a
    per-tensor ``isfinite().all()`` costs about 20 times as much (measured on the shipped
    model's decoders, 4.5 M gradients: 0.9 against 19 ms per update on one thread). A gradient
    whose float32 sum overflows (beyond 3.4e38) also counts as non-finite: a divergent step
    either way."""
    sums = torch.stack([t.sum() for t in tensors])
    return bool(torch.isfinite(sums).all())
