"""The training loop: :func:`pretrain` builds the networks, the data and the optimiser, resumes
or starts the run, warms PoseNet up, then trains epoch by epoch (:func:`_train_epoch`), saving a
checkpoint and the run state after each."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn

from covio.accel import autocast, check_precision, grad_scaler, resolve_device, set_memory_format
from covio.data.frame import Sequence as FrameSequence
from covio.io import atomic_write_text
from covio.losses import LossTerms, self_supervised_loss, velocity_loss
from covio.models.bundle import Networks
from covio.models.checkpoint import SHIPPED_NAME, load_checkpoint, save_checkpoint
from covio.models.state_dicts import CheckpointError
from covio.pretrain.config import PretrainConfig
from covio.pretrain.data import TripletDataset, balanced_order, synthetic_sequences
from covio.pretrain.distributed import (
    broadcast_buffers,
    gather_objects,
    init_distributed,
    rank_and_world,
    wrap,
)
from covio.pretrain.forward import TripletForward, augment
from covio.pretrain.log import WARMUP_FIELDS, append_log, csv_text, tensorboard, trim_log
from covio.pretrain.state import (
    STATE_FILE,
    check_resume_config,
    load_training_state,
    rng_state,
    save_training_state,
    set_rng_state,
    write_config,
)
from covio.pretrain.warmup import pose_warmup

__all__ = ["pretrain"]

OnStep = Callable[[int, LossTerms], None]


def pretrain(
    config: PretrainConfig,
    run_dir: str | Path,
    *,
    sequences: Sequence[FrameSequence] | None = None,
    resume: bool = False,
    progress: bool = True,
    device: str | torch.device | None = None,
    skip_bad_frames: bool = False,
    on_step: OnStep | None = None,
    trust_state: bool = False,
) -> Networks:
    """Pretrain all four networks on the source sequences; returns the trained networks.

    Args:
        config: the run's settings (stored as ``RUN/config.json``).
        run_dir: the run directory (layout in :mod:`covio.pretrain`).
        sequences: any covio sequences; default: the synthetic ones of ``config``.
        resume: continue from ``RUN/training_state.pt`` exactly (weights, optimizer,
            scheduler, epoch, RNG); the stored config must equal ``config``.
        progress: show a tqdm progress bar (rank 0).
        skip_bad_frames: leave out frames of ``sequences`` that cannot be decoded
            (:class:`TripletDataset`) instead of stopping at the first.
        device: ``"auto"``/``None`` (default): CUDA (local rank) when available, else CPU;
            or ``"cpu"``, ``"cuda"``, ``"cuda:N"``.
        on_step: called after every optimiser step with the global step and the loss terms.
        trust_state: with ``resume``, also load a ``training_state.pt`` that holds objects
            other than tensors and plain containers, running the code it names (a warning
            says so); without it such a file is a :class:`~covio.pretrain.state.
            PretrainStateError` (:mod:`covio.pretrain.state`). Not part of ``config``.
    """
    started_dist = init_distributed()
    rank, world = rank_and_world()
    run_dir = Path(run_dir)
    device = _training_device(device)
    check_precision(config.precision, device)
    try:
        torch.manual_seed(config.seed)
        nets, start_record = _initial_networks(config, device)
        dataset = TripletDataset(
            sequences if sequences is not None else synthetic_sequences(config),
            config.height,
            config.width,
            config.min_distance_m,
            skip_bad_frames=skip_bad_frames,
            strides=config.strides,
            gyro=config.loss.rotation_weight > 0,
        )
        params = [p for p in nets.parameters() if p.requires_grad]
        optimizer = torch.optim.Adam(params, lr=config.learning_rate)
        scheduler = torch.optim.lr_scheduler.StepLR(
            optimizer, config.lr_step_epochs, config.lr_gamma
        )
        run = _Run(
            nets=nets,
            dataset=dataset,
            optimizer=optimizer,
            scheduler=scheduler,
            scaler=grad_scaler(config.precision, device),
            config=config,
            generator=torch.Generator().manual_seed(config.seed * 1000 + rank),
            rank=rank,
            world=world,
            device=device,
            run_dir=run_dir,
            progress=progress,
            on_step=on_step,
            start_record=start_record,
        )
        start_epoch = _start_or_resume(run, resume=resume, trust_state=trust_state)
        if start_epoch == 0 and config.pose_warmup_steps > 0:
            _warm_up(run)  # before DDP wraps the networks
        _train(run, start_epoch)
        return nets.eval()
    finally:
        if started_dist:
            dist.destroy_process_group()


@dataclass
class _Run:
    """What the steps of a run share: the networks, the data, the optimiser with its schedule
    (and fp16's gradient scaler), the seeded generator of shuffling, augmentation and loss
    noise, this process's rank among ``world`` and its device, and the outputs (run
    directory, progress bar, ``on_step``, what the checkpoints record of the start)."""

    nets: Networks
    dataset: TripletDataset
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.StepLR
    scaler: torch.amp.GradScaler | None
    config: PretrainConfig
    generator: torch.Generator
    rank: int
    world: int
    device: torch.device
    run_dir: Path
    progress: bool
    on_step: OnStep | None
    start_record: dict[str, Any]


def _training_device(device: str | torch.device | None) -> torch.device:
    """``auto``/``None``: this process's CUDA device (``LOCAL_RANK``) when there is one, else
    the CPU; anything else through :func:`covio.accel.resolve_device`."""
    if device is None or device == "auto":
        if torch.cuda.is_available():
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        else:
            device = torch.device("cpu")
    return resolve_device(device)


def _initial_networks(
    config: PretrainConfig, device: torch.device
) -> tuple[Networks, dict[str, Any]]:
    """The networks to train, on ``device``, from ``config.init_from``'s weights or from
    covio's head initialisation; and what the checkpoints record of the start (``shipped``
    names whatever ships today, so they record which file that was)."""
    nets = Networks(config.model_config(), config.imagenet_weights)
    start_record: dict[str, Any] = {}
    if config.init_from is not None:
        _load_initial_weights(nets, config.init_from)
        if config.init_from == SHIPPED_NAME:
            from covio.pretrained import SHIPPED

            start_record = {"init_from_file": SHIPPED}
    else:
        nets.initialise_heads(config.initial_depth_m, config.initial_forward_m)
    return set_memory_format(nets.to(device), config.channels_last), start_record


def _load_initial_weights(nets: Networks, path: str) -> None:
    """``nets`` takes the weights of the checkpoint ``path`` (same backbone and scales)."""
    source = load_checkpoint(path)
    mine, theirs = nets.config, source.config
    if (mine.backbone, mine.scales) != (theirs.backbone, theirs.scales):
        raise CheckpointError(
            f"init_from {path}: backbone {theirs.backbone} scales {list(theirs.scales)}, but "
            f"this run trains backbone {mine.backbone} scales {list(mine.scales)}"
        )
    nets.load_state_dict(source.state_dict())


def _start_or_resume(run: _Run, *, resume: bool, trust_state: bool) -> int:
    """The first epoch to train: 0 for a new run (``config.json`` written), else the stored
    epoch, with the networks, optimiser, scheduler and generator restored from the run state.
    The log keeps only the rows of finished epochs."""
    start_epoch = 0
    state_file = run.run_dir / STATE_FILE
    if resume and state_file.exists():
        check_resume_config(run.run_dir, run.config)
        state = load_training_state(state_file, trust_state=trust_state)
        if run.rank == 0:
            write_config(run.run_dir, run.config)
        run.nets.load_state_dict(state["networks"])
        run.optimizer.load_state_dict(state["optimizer"])
        run.scheduler.load_state_dict(state["scheduler"])
        start_epoch = int(state["epoch"])
        set_rng_state(run.generator, state["rng"][run.rank])
    elif run.rank == 0:
        run.run_dir.mkdir(parents=True, exist_ok=True)
        write_config(run.run_dir, run.config)
    if run.rank == 0:
        trim_log(run.run_dir / "log.csv", start_epoch)
    return start_epoch


def _warm_up(run: _Run) -> None:
    """:func:`pose_warmup` (before DDP wraps the networks), logged in ``pose_warmup.csv``."""
    rows = pose_warmup(
        run.nets,
        run.dataset,
        run.config,
        run.generator,
        run.device,
        progress=run.progress and run.rank == 0,
    )
    if run.rank == 0:
        atomic_write_text(run.run_dir / "pose_warmup.csv", csv_text(rows, WARMUP_FIELDS))


def _steps_per_epoch(triplets: int, config: PretrainConfig, world: int) -> int:
    """Global batches per epoch (capped by ``max_steps_per_epoch``); ValueError for none."""
    steps = triplets // (config.batch_size * world)
    if config.max_steps_per_epoch is not None:
        steps = min(steps, config.max_steps_per_epoch)
    if steps < 1:
        raise ValueError(
            f"{triplets} triplets are fewer than one global batch of {config.batch_size * world}"
        )
    return steps


def _train(run: _Run, start_epoch: int) -> None:
    """The epochs from ``start_epoch`` on, each followed by a checkpoint and the run state."""
    model = wrap(TripletForward(run.nets, run.config.still_pairs), run.world, run.device)
    writer = tensorboard(run.run_dir) if run.rank == 0 else None
    steps = _steps_per_epoch(len(run.dataset), run.config, run.world)
    for epoch in range(start_epoch, run.config.epochs):
        _train_epoch(run, model, epoch, steps, writer)
        run.scheduler.step()
        broadcast_buffers(run.nets, run.world)  # the last step's batch-norm statistics: rank 0's
        _save_epoch(run, epoch + 1)
    if writer is not None:
        writer.close()


def _save_epoch(run: _Run, epochs_done: int) -> None:
    """After an epoch: the checkpoint ``checkpoints/epoch_NNN`` and the run state (rank 0, with
    every rank's RNG state); every rank waits until they are written."""
    rngs = gather_objects(rng_state(run.generator), run.world)
    if run.rank == 0:
        save_checkpoint(
            run.nets,
            run.run_dir / "checkpoints" / f"epoch_{epochs_done:03d}",
            metadata={"epoch": epochs_done, "pretrain": run.config.to_dict(), **run.start_record},
        )
        save_training_state(
            run.run_dir / STATE_FILE,
            networks=run.nets.state_dict(),
            optimizer=run.optimizer.state_dict(),
            scheduler=run.scheduler.state_dict(),
            epoch=epochs_done,
            rngs=rngs,
        )
    if run.world > 1:
        dist.barrier()


def _train_epoch(run: _Run, model: nn.Module, epoch: int, steps: int, writer: Any) -> None:
    """One epoch of ``steps`` optimiser steps of ``model`` (the networks' forward pass, wrapped
    in DistributedDataParallel under torchrun); its rows go to ``log.csv`` and ``writer``."""
    from tqdm import tqdm

    config = run.config
    model.train()
    # Same order on every rank (seeded by epoch), then a disjoint share per rank.
    if config.balance == "motion":
        order = balanced_order(
            run.dataset.motion_bins,
            len(run.dataset),
            config.seed * 100003 + epoch,
            config.balance_strength,
        )
    else:
        order = torch.randperm(
            len(run.dataset), generator=torch.Generator().manual_seed(config.seed * 100003 + epoch)
        ).tolist()
    share = order[run.rank :: run.world]
    bar = tqdm(
        total=steps,
        desc=f"epoch {epoch + 1}/{config.epochs}",
        disable=not run.progress or run.rank != 0,
        leave=False,
    )
    running: dict[str, float] = {}
    rows = []
    for step in range(steps):
        t0 = time.perf_counter()
        indices = share[step * config.batch_size : (step + 1) * config.batch_size]
        terms, total, still_loss = _train_step(run, model, indices)
        seconds = time.perf_counter() - t0
        global_step = epoch * steps + step + 1
        values = {
            "loss": total.item(),
            "photometric": terms.photometric.mean().item(),
            "smoothness": terms.smoothness.mean().item(),
            "velocity": terms.velocity.mean().item(),
            "rotation": 0.0 if terms.rotation is None else terms.rotation.mean().item(),
            "still": still_loss.item(),
        }
        for k, v in values.items():
            running[k] = v if k not in running else 0.9 * running[k] + 0.1 * v
        rows.append(
            {
                "epoch": epoch + 1,
                "step": global_step,
                **values,
                "lr": run.optimizer.param_groups[0]["lr"],
                "seconds": seconds,
            }
        )
        if writer is not None:
            for k, v in values.items():
                writer.add_scalar(f"train/{k}", v, global_step)
        bar.set_postfix({k: f"{v:.4f}" for k, v in running.items()})
        bar.update(1)
        if run.on_step is not None:
            run.on_step(global_step, terms)
    bar.close()
    if run.rank == 0:
        append_log(run.run_dir / "log.csv", rows)


def _train_step(
    run: _Run, model: nn.Module, indices: list[int]
) -> tuple[LossTerms, Tensor, Tensor]:
    """One optimiser step on the triplets ``indices``; returns the loss terms, the total loss
    (with the still pairs' term) and the still pairs' term alone (0 without them)."""
    config = run.config
    batch = augment(run.dataset.batch(indices), config, run.generator).to(run.device)
    with autocast(config.precision, run.device):
        disps, axis_angle, translation, still = model(batch.network_images)
    terms = self_supervised_loss(
        batch,
        disps,
        axis_angle,
        translation,
        config.loss,
        depth_outputs=run.nets.config.depth_outputs,
        generator=run.generator,
        compiled=config.compile_loss,
        native=config.native_loss,
    )
    total = terms.total
    still_loss = torch.zeros(())
    if still is not None:  # a standing vehicle: the IMU reads 0
        standing = torch.zeros(still.shape[:2], device=still.device)
        still_loss = velocity_loss(still.float(), standing).mean()
        total = total + config.loss.velocity_weight * still_loss
    run.optimizer.zero_grad(set_to_none=True)
    if run.scaler is None:
        total.backward()
        run.optimizer.step()
    else:  # fp16: scaled loss; the scaler skips a step whose gradients overflowed
        run.scaler.scale(total).backward()
        run.scaler.step(run.optimizer)
        run.scaler.update()
    return terms, total, still_loss
