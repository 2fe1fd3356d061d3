"""Source-domain pretraining of DepthNet and PoseNet, and the evaluation helpers it reports.

Run directory layout (everything written atomically)::

    RUN/
      config.json              the PretrainConfig of the run
      log.csv                  one row per step: epoch, step, losses, lr, seconds
      checkpoints/epoch_NNN/   a covio checkpoint after each epoch (see covio.models.checkpoint)
      training_state.pt        weights, optimizer, scheduler, epoch and every RNG state of the
                               last finished epoch: what ``resume=True`` continues from

The loop runs unchanged under ``torchrun --nproc_per_node N``: with ``WORLD_SIZE > 1`` it joins a
process group (gloo on CPU, nccl on GPU), wraps the networks in DistributedDataParallel and
gives each rank a disjoint share of every epoch's shuffled triplets. Rank 0 alone writes files.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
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
from covio.batch import TripletBatch, flip_horizontally, jitter_colours
from covio.data.frame import Frame
from covio.data.frame import Sequence as FrameSequence
from covio.data.gating import gate_sequence
from covio.data.iterate import iter_frames
from covio.data.resize import resize_frame
from covio.geometry import pose_vector_to_matrix
from covio.io import atomic_write_bytes, atomic_write_text
from covio.losses import LossConfig, LossTerms, self_supervised_loss, velocity_loss
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import SHIPPED_NAME, load_checkpoint, save_checkpoint

__all__ = [
    "PretrainConfig",
    "TripletDataset",
    "TripletForward",
    "depth_metrics",
    "evaluate",
    "pose_errors",
    "pretrain",
]

LOG_FIELDS = [
    "epoch",
    "step",
    "loss",
    "photometric",
    "smoothness",
    "velocity",
    "still",
    "lr",
    "seconds",
]


@dataclass(frozen=True)
class PretrainConfig:
    """Settings of a pretraining run (defaults: the paper's optimiser and losses).

    Attributes:
        domains, frames, seeds: synthetic source sequences, one per (domain, seed), of
            ``frames`` frames each (used when no sequences are passed to :func:`pretrain`).
        height, width, backbone, scales, min_depth_m, max_depth_m: the networks to train
            (:class:`~covio.models.bundle.ModelConfig`, built by :meth:`model_config`; the loss
            takes its scales and depth range from the networks).
        epochs, batch_size: per process; the global batch is ``batch_size × WORLD_SIZE``.
        learning_rate, lr_step_epochs, lr_gamma: Adam with a StepLR schedule.
        min_distance_m: frames closer than this by the IMU are skipped when forming triplets.
        jitter_probability: chance that a sample is colour-jittered (networks see the jittered
            images, losses the originals); ``flip_probability``: chance of a horizontal flip.
        max_steps_per_epoch: cap on steps per epoch (``None``: the whole data set).
        seed: seeds weights, shuffling and augmentation.
        imagenet_weights: optional local torchvision weights file for the encoders.
        initial_depth_m, initial_forward_m: start the disparity heads at this depth and the pose
            head at this forward motion (:meth:`~covio.models.bundle.Networks.initialise_heads`;
            covio's default). ``None`` for both: PyTorch's default initialisation, as the
            reference implementation (from random weights it does not learn; see the README).
        precision: ``"fp32"`` (default), ``"bf16"`` or ``"fp16"`` (CUDA, gradient scaling)
            autocast of the networks' forward passes; the loss, the optimiser and its master
            weights stay float32 (:mod:`covio.accel`).
        channels_last: networks and inputs in channels-last memory order (faster on the CPU).
        compile_loss: the loss's SSIM kernels through ``torch.compile``
            (:func:`covio.losses.self_supervised_loss`).
        native_loss: the photometric SSIM + L1 and per-pixel minimum in covio's C kernel
            (:mod:`covio.native`; default; float32 on the CPU, else the torch kernels).
        loss: the loss's weights and settings.
        randomisation: domain randomisation preset (:mod:`covio.synth.randomise`: ``none``,
            ``photometric``, ``full``, ``full-layout``; ``None`` = ``none``, today's training
            bit for bit). Its
            image part is applied to the source images of every training triplet before
            everything else (so the loss compares, and the networks see, randomised images;
            colour jitter and flips come on top): one draw of exposure, gamma, white balance,
            blur, vignetting and greyscale per triplet — the three frames come from one
            camera — and sensor noise drawn per frame. Its camera part (``full``) draws the
            camera height, pitch and field of view of each synthetic source sequence from its
            seed (:func:`synthetic_sequences`), its layout part (``full-layout``) the scale of
            the sequence's street across (road width, setbacks). The draws come from the run's
            seeded generator: deterministic, and resumed runs continue them.
        init_from: start from this checkpoint's weights (any :func:`load_checkpoint` path, a
            ``.covz`` file or ``shipped``) instead of random or ImageNet weights: a fine-tuning
            stage, e.g. at a higher resolution (the networks are fully convolutional; its
            backbone and scales must match). ``initial_depth_m`` / ``initial_forward_m`` then do
            nothing (the heads are trained already).
        strides: train on triplets of every ``s``-th kept frame for each ``s`` here
            (``(1,)``: consecutive kept frames only, the paper's). Wider strides show PoseNet
            larger motions between its two images, with the IMU distances summed for the
            velocity loss: a network that outputs the mean speed whatever it sees (what the
            first shipped model's PoseNet did, see ``benchmarks/posenet_motion.py``) fits them
            worse. Measured from that model with ``(1, 2, 3)``: after 400 steps at
            320×96 its PoseNet did not yet respond to motion (correlation of ‖t‖ with the
            truth 0.11); after 2000 steps at 192×64 it began to (0.49 on sunny_city, 0.21 on
            the KITTI excerpt).
        pose_warmup_steps: before the first epoch, this many steps of PoseNet alone on the
            velocity loss (the IMU distances, no images compared; :func:`pose_warmup`);
            default 500, covio's; ``0``: none, the paper's schedule. The joint loss has a poor
            optimum in which PoseNet outputs the mean speed whatever it sees and DepthNet
            scales each image's depth to match (photometrically consistent; the velocity loss
            pays only the speed's spread): the first shipped model sat in it. Measured from
            that model at 192×64 (``benchmarks/posenet_motion.py``: correlation of ‖t‖ with
            the truth on sunny_city / night_city / forest_road / the KITTI excerpt): 300 joint
            steps left it there (0.39 / 0.08 / −0.14 / −0.01); 300 warm-up steps before the
            same 300 joint steps took PoseNet out of it (0.67 / 0.51 / 0.71 / 0.83).
        still_pairs: in every joint step PoseNet also sees each centre frame paired with
            itself (a vehicle standing still): ``λ · mean ‖t_still‖`` over the batch is added
            to the triplet loss (the two moving pairs share their λ, averaged; the ``still``
            column of ``log.csv``, 0 when off; the warm-up's still pairs, kept through the
            joint training). The still pairs go through the pose encoder in the same batch as
            the moving ones (its batch-norm statistics include them, as in the warm-up). Off
            by default (the paper's loss); the shipped model is trained with it. The 0.2 m
            keyframe rule leaves no standing vehicle in the joint training: the 192×64 model
            that shipped before, whose still pairs were only in its warm-up, reads 0.6–0.9 m
            for a frame paired with itself (``benchmarks/posenet_motion.py``).
    """

    domains: tuple[str, ...] = ("sunny_city",)
    frames: int = 200
    seeds: tuple[int, ...] = (0,)
    height: int = 96
    width: int = 320
    backbone: str = "resnet18"
    scales: tuple[int, ...] = (0, 1, 2, 3)
    min_depth_m: float = 0.1
    max_depth_m: float | None = None
    epochs: int = 20
    batch_size: int = 4
    learning_rate: float = 1e-4
    lr_step_epochs: int = 15
    lr_gamma: float = 0.1
    min_distance_m: float = 0.2
    jitter_probability: float = 0.5
    flip_probability: float = 0.0
    max_steps_per_epoch: int | None = None
    seed: int = 0
    imagenet_weights: str | None = None
    initial_depth_m: float | None = 10.0
    initial_forward_m: float | None = 0.5
    precision: Precision = "fp32"
    channels_last: bool = True
    compile_loss: bool = False
    native_loss: bool = True
    loss: LossConfig = field(default_factory=LossConfig)
    randomisation: str | None = None
    init_from: str | None = None
    strides: tuple[int, ...] = (1,)
    pose_warmup_steps: int = 500
    still_pairs: bool = False

    def __post_init__(self) -> None:
        check_precision_name(self.precision)
        if self.randomisation is not None:
            from covio.synth.randomise import preset

            preset(self.randomisation)  # an unknown name fails here, not mid-run

    def model_config(self) -> ModelConfig:
        """The architecture of the networks this run trains (and saves in its checkpoints)."""
        return ModelConfig(
            backbone=self.backbone,
            height=self.height,
            width=self.width,
            scales=self.scales,
            min_depth_m=self.min_depth_m,
            max_depth_m=self.max_depth_m,
        )

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PretrainConfig:
        """From :meth:`to_dict` output read back from JSON. Configurations written before the
        architecture left the loss settings keep ``scales``, ``min_depth_m`` and
        ``max_depth_m`` under ``loss``: they defined the trained networks, so they move here."""
        data = dict(data)
        loss_data = dict(data.pop("loss", {}))
        for key in ("scales", "min_depth_m", "max_depth_m"):
            if key in loss_data:
                data.setdefault(key, loss_data.pop(key))
        loss = LossConfig.from_dict(loss_data)
        for key in ("domains", "seeds", "scales", "strides"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data, loss=loss)


# ---------------------------------------------------------------- data
@dataclass
class _Triplet:
    frames: tuple[Frame, Frame, Frame]
    distances_m: tuple[float, float]


class TripletDataset:
    """All gated triplets of some sequences, resized to network resolution and held in memory.

    Frames are kept when the IMU says they are ``min_distance_m`` from the previous kept frame
    (:func:`covio.data.gating.gate_sequence`); each run of three consecutive kept frames is a
    triplet, with the carried-over distances. ``strides`` other than 1 add the triplets of
    every ``s``-th kept frame, ``(k − s, k, k + s)``, their distances the sums of the ``s``
    steps between (see :attr:`PretrainConfig.strides`). ``dataset[i]`` is a
    :class:`TripletBatch` of one.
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
    ) -> None:
        if not strides or any(int(s) < 1 for s in strides):
            raise ValueError(f"strides must be integers >= 1, got {list(strides)}")
        self.triplets: list[_Triplet] = []
        self.bad_frames: list[tuple[str, int, str]] = []
        for seq in sequences:
            skipped: list[tuple[int, str]] = []
            frames = iter_frames(seq, skip_bad_frames=skip_bad_frames, skipped=skipped)
            kept = [
                (resize_frame(frame, height, width), distance)
                for _, frame, distance in gate_sequence((f for _, f in frames), min_distance_m)
            ]
            self.bad_frames += [(seq.name, index, message) for index, message in skipped]
            for stride in strides:
                for k in range(stride, len(kept) - stride):
                    before = sum(kept[j][1] for j in range(k - stride + 1, k + 1))
                    after = sum(kept[j][1] for j in range(k + 1, k + stride + 1))
                    self.triplets.append(
                        _Triplet(
                            (kept[k - stride][0], kept[k][0], kept[k + stride][0]),
                            (before, after),
                        )
                    )
        if not self.triplets:
            raise ValueError("no triplets: sequences too short or the vehicle did not move")
        self.height, self.width = height, width
        self._cache: dict[int, TripletBatch] = {}

    def __len__(self) -> int:
        return len(self.triplets)

    def __getitem__(self, index: int) -> TripletBatch:
        if index not in self._cache:
            t = self.triplets[index]
            self._cache[index] = TripletBatch.from_frames(
                *t.frames, height=self.height, width=self.width, distances_m=t.distances_m
            )
        return self._cache[index]

    def batch(self, indices: Sequence[int]) -> TripletBatch:
        return TripletBatch.collate([self[i] for i in indices])


def _load_initial_weights(nets: Networks, path: str) -> None:
    """``nets`` takes the weights of the checkpoint ``path`` (same backbone and scales)."""
    source = load_checkpoint(path)
    mine, theirs = nets.config, source.config
    if (mine.backbone, mine.scales) != (theirs.backbone, theirs.scales):
        raise ValueError(
            f"init_from {path}: backbone {theirs.backbone} scales {list(theirs.scales)}, but "
            f"this run trains backbone {mine.backbone} scales {list(mine.scales)}"
        )
    nets.load_state_dict(source.state_dict())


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
        )
        for d in config.domains
        for s in config.seeds
    ]


# ---------------------------------------------------------------- the model step
class TripletForward(nn.Module):
    """``forward(images (B, 3, 3, H, W))`` → disparities of the centre frames, the pose
    parameters ``(B, 2, 3)`` of the pairs (previous, centre) and (centre, next), and the
    translation ``(B, 1, 3)`` of the pair (centre, centre) (``still_pairs``; else ``None``).

    A module with a ``forward`` so that DistributedDataParallel can wrap it; all pose pairs go
    through the pose encoder in one call.
    """

    def __init__(self, nets: Networks, still_pairs: bool = False) -> None:
        super().__init__()
        self.nets = nets
        self.still_pairs = still_pairs

    def forward(self, images: Tensor) -> tuple[list[Tensor], Tensor, Tensor, Tensor | None]:
        b = images.shape[0]
        disps = self.nets.disparities(images[:, 1])
        first = [images[:, 0], images[:, 1]] + ([images[:, 1]] if self.still_pairs else [])
        second = [images[:, 1], images[:, 2]] + ([images[:, 1]] if self.still_pairs else [])
        axis_angle, translation = self.nets.pose(torch.cat(first, 0), torch.cat(second, 0))
        pairs = len(first)
        axis_angle = axis_angle.reshape(pairs, b, 3).transpose(0, 1)
        translation = translation.reshape(pairs, b, 3).transpose(0, 1)
        still = translation[:, 2:] if self.still_pairs else None
        return disps, axis_angle[:, :2], translation[:, :2], still


def _randomise(
    batch: TripletBatch, config: PretrainConfig, generator: torch.Generator
) -> TripletBatch:
    """The preset's image randomisation on ``batch.images``: per triplet one draw of the
    parameters (one camera), the noise per frame. Untouched (and ``generator`` too) when off."""
    from covio.synth.randomise import apply_image_params, draw_image_params, preset

    image_config = preset(config.randomisation).image if config.randomisation else None
    if image_config is None or not image_config.enabled:
        return batch
    seed = int(torch.randint(0, 2**62, (1,), generator=generator))
    rng = np.random.default_rng(seed)
    as_bytes = (batch.images.detach().cpu() * 255.0).round().clamp(0, 255).to(torch.uint8)
    array = as_bytes.permute(0, 1, 3, 4, 2).numpy()  # (B, 3, H, W, 3)
    out = np.empty_like(array)
    for b in range(array.shape[0]):
        params = draw_image_params(image_config, rng)
        for k in range(3):
            out[b, k] = apply_image_params(array[b, k], params, rng)
    images = torch.from_numpy(out).permute(0, 1, 4, 2, 3).to(batch.images.dtype) / 255.0
    return dataclasses.replace(batch, images=images.to(batch.images.device).contiguous())


def _augment(
    batch: TripletBatch, config: PretrainConfig, generator: torch.Generator
) -> TripletBatch:
    batch = _randomise(batch, config, generator)
    if config.flip_probability > 0:
        flips = torch.rand(batch.batch_size, generator=generator) < config.flip_probability
        if flips.any():
            parts = [
                flip_horizontally(batch_i) if f else dataclasses.replace(batch_i, poses=None)
                for batch_i, f in zip(_split(batch), flips.tolist(), strict=True)
            ]
            batch = TripletBatch.collate(parts)
    augmented = jitter_colours(batch.images, generator, probability=config.jitter_probability)
    return dataclasses.replace(batch, augmented=augmented)


def _split(batch: TripletBatch) -> Iterator[TripletBatch]:
    for i in range(batch.batch_size):
        parts: dict[str, Any] = {}
        for f in dataclasses.fields(batch):
            value = getattr(batch, f.name)
            parts[f.name] = None if value is None else value[i : i + 1]
        yield TripletBatch(**parts)


# ---------------------------------------------------------------- distributed helpers
def _world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _init_distributed() -> bool:
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return False
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    dist.init_process_group(backend)
    return True


def _rng_state(generator: torch.Generator) -> dict[str, Any]:
    return {
        "generator": generator.get_state(),
        "torch": torch.get_rng_state(),
    }


def _set_rng_state(generator: torch.Generator, state: dict[str, Any]) -> None:
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch"])


# ---------------------------------------------------------------- the loop
def pretrain(
    config: PretrainConfig,
    run_dir: str | Path,
    *,
    sequences: Sequence[FrameSequence] | None = None,
    resume: bool = False,
    progress: bool = True,
    device: str | torch.device | None = None,
    skip_bad_frames: bool = False,
    on_step: Callable[[int, LossTerms], None] | None = None,
) -> Networks:
    """Pretrain all four networks on the source sequences; returns the trained networks.

    Args:
        config: the run's settings (stored as ``RUN/config.json``).
        run_dir: the run directory (layout in the module docstring).
        sequences: any covio sequences; default: the synthetic ones of ``config``.
        resume: continue from ``RUN/training_state.pt`` exactly (weights, optimizer,
            scheduler, epoch, RNG); the stored config must equal ``config``.
        progress: show a tqdm progress bar (rank 0).
        skip_bad_frames: leave out frames of ``sequences`` that cannot be decoded
            (:class:`TripletDataset`) instead of stopping at the first.
        device: ``"auto"``/``None`` (default): CUDA (local rank) when available, else CPU;
            or ``"cpu"``, ``"cuda"``, ``"cuda:N"``.
        on_step: called after every optimiser step with the global step and the loss terms.
    """
    started_dist = _init_distributed()
    rank, world = _world()
    run_dir = Path(run_dir)
    if device is None or device == "auto":
        if torch.cuda.is_available():
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        else:
            device = torch.device("cpu")
    device = resolve_device(device)
    check_precision(config.precision, device)
    try:
        torch.manual_seed(config.seed)
        nets = Networks(config.model_config(), config.imagenet_weights)
        # "shipped" names whatever ships today: the checkpoints record which file it was.
        start_record: dict[str, Any] = {}
        if config.init_from is not None:
            _load_initial_weights(nets, config.init_from)
            if config.init_from == SHIPPED_NAME:
                from covio.pretrained import SHIPPED

                start_record = {"init_from_file": SHIPPED}
        else:
            nets.initialise_heads(config.initial_depth_m, config.initial_forward_m)
        nets = set_memory_format(nets.to(device), config.channels_last)
        dataset = TripletDataset(
            sequences if sequences is not None else synthetic_sequences(config),
            config.height,
            config.width,
            config.min_distance_m,
            skip_bad_frames=skip_bad_frames,
            strides=config.strides,
        )
        params = [p for p in nets.parameters() if p.requires_grad]
        optimizer = torch.optim.Adam(params, lr=config.learning_rate)
        scaler = grad_scaler(config.precision, device)
        scheduler = torch.optim.lr_scheduler.StepLR(
            optimizer, config.lr_step_epochs, config.lr_gamma
        )
        generator = torch.Generator().manual_seed(config.seed * 1000 + rank)
        start_epoch = 0
        state_file = run_dir / "training_state.pt"
        if resume and state_file.exists():
            # Through from_dict: settings added since the run was made read as their defaults.
            stored = PretrainConfig.from_dict(
                json.loads((run_dir / "config.json").read_text())
            ).to_dict()
            ours = config.to_dict()
            # epochs may grow; the loss kernels change only the speed and the float rounding
            free = {"epochs", "native_loss", "compile_loss"}
            if {k: v for k, v in stored.items() if k not in free} != {
                k: v for k, v in ours.items() if k not in free
            }:
                raise ValueError(
                    f"{run_dir}: resume with a different configuration (only epochs and the "
                    "loss kernels may change)"
                )
            if rank == 0:
                atomic_write_text(run_dir / "config.json", json.dumps(ours, indent=2))
            state = torch.load(state_file, map_location="cpu", weights_only=False)
            nets.load_state_dict(state["networks"])
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            start_epoch = int(state["epoch"])
            _set_rng_state(generator, state["rng"][rank])
        elif rank == 0:
            run_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(run_dir / "config.json", json.dumps(config.to_dict(), indent=2))
        if rank == 0:
            _trim_log(run_dir / "log.csv", start_epoch)
        if start_epoch == 0 and config.pose_warmup_steps > 0:
            rows = pose_warmup(
                nets, dataset, config, generator, device, progress=progress and rank == 0
            )
            if rank == 0:
                atomic_write_text(
                    run_dir / "pose_warmup.csv", _csv_text(rows, ["step", "velocity", "seconds"])
                )
        model: nn.Module = TripletForward(nets, config.still_pairs)
        if world > 1:
            model = nn.parallel.DistributedDataParallel(
                model, device_ids=[device.index] if device.type == "cuda" else None
            )
        writer = _tensorboard(run_dir) if rank == 0 else None
        steps_per_epoch = len(dataset) // (config.batch_size * world)
        if config.max_steps_per_epoch is not None:
            steps_per_epoch = min(steps_per_epoch, config.max_steps_per_epoch)
        if steps_per_epoch < 1:
            raise ValueError(
                f"{len(dataset)} triplets are fewer than one global batch of "
                f"{config.batch_size * world}"
            )
        for epoch in range(start_epoch, config.epochs):
            _train_epoch(
                model,
                nets,
                dataset,
                optimizer,
                config,
                generator,
                epoch,
                steps_per_epoch,
                rank,
                world,
                device,
                run_dir,
                progress,
                writer,
                on_step,
                scaler,
            )
            scheduler.step()
            if world > 1:
                # DDP syncs gradients, and buffers only at the start of each forward: make the
                # batch-norm statistics of the last step identical everywhere (rank 0's).
                for buffer_tensor in nets.buffers():
                    dist.broadcast(buffer_tensor, 0)
            rngs = _gather_rng(generator, world)
            if rank == 0:
                save_checkpoint(
                    nets,
                    run_dir / "checkpoints" / f"epoch_{epoch + 1:03d}",
                    metadata={
                        "epoch": epoch + 1,
                        "pretrain": config.to_dict(),
                        **start_record,
                    },
                )
                buffer = io.BytesIO()
                torch.save(
                    {
                        "networks": nets.state_dict(),
                        "optimizer": optimizer.state_dict(),
                        "scheduler": scheduler.state_dict(),
                        "epoch": epoch + 1,
                        "rng": rngs,
                    },
                    buffer,
                )
                atomic_write_bytes(state_file, buffer.getvalue())
            if world > 1:
                dist.barrier()
        if writer is not None:
            writer.close()
        return nets.eval()
    finally:
        if started_dist:
            dist.destroy_process_group()


def _gather_rng(generator: torch.Generator, world: int) -> list[dict[str, Any]]:
    mine = _rng_state(generator)
    if world == 1:
        return [mine]
    gathered: list[Any] = [None] * world
    dist.all_gather_object(gathered, mine)
    return gathered


def pose_warmup(
    nets: Networks,
    dataset: TripletDataset,
    config: PretrainConfig,
    generator: torch.Generator,
    device: torch.device,
    *,
    progress: bool = False,
) -> list[dict[str, float]]:
    """``config.pose_warmup_steps`` steps of PoseNet alone on the velocity loss; returns the log.

    Each step draws ``batch_size`` triplets (uniformly, from ``generator``), augments them as
    the joint training does, and fits ‖t‖ of PoseNet to the IMU distances of the pairs
    (previous, centre) and (centre, next) and to 0 for the centre frame with itself (a vehicle
    standing still: the same supervision, the speed the IMU reports). Its own Adam at
    ``config.learning_rate`` (the joint training's optimiser starts afterwards, untouched);
    DepthNet is not used. Under DistributedDataParallel every rank warms up on the same
    triplets (one draw seed) with its own augmentation, before the networks are wrapped: the
    wrapping broadcasts rank 0's weights, so every rank starts the joint training from the
    same ones.
    """
    from tqdm import tqdm

    params = [
        p
        for p in list(nets.pose_encoder.parameters()) + list(nets.pose_decoder.parameters())
        if p.requires_grad
    ]
    optimizer = torch.optim.Adam(params, lr=config.learning_rate)
    draws = torch.Generator().manual_seed(config.seed * 7919 + 1)
    nets.train()
    rows = []
    for step in tqdm(range(config.pose_warmup_steps), desc="pose warm-up", disable=not progress):
        t0 = time.perf_counter()
        indices = torch.randint(0, len(dataset), (config.batch_size,), generator=draws).tolist()
        batch = _augment(dataset.batch(indices), config, generator).to(device)
        images = batch.network_images
        first = torch.cat([images[:, 0], images[:, 1], images[:, 1]], 0)
        second = torch.cat([images[:, 1], images[:, 2], images[:, 1]], 0)
        with autocast(config.precision, device):
            _, translation = nets.pose(first, second)
        b = images.shape[0]
        translation = translation.float().reshape(3, b, 3).transpose(0, 1)  # (B, 3 pairs, 3)
        distances = torch.cat([batch.distances_m, torch.zeros_like(batch.distances_m[:, :1])], 1)
        loss = velocity_loss(translation, distances).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        rows.append(
            {"step": step + 1, "velocity": loss.item(), "seconds": time.perf_counter() - t0}
        )
    return rows


def _train_epoch(
    model: nn.Module,
    nets: Networks,
    dataset: TripletDataset,
    optimizer: torch.optim.Optimizer,
    config: PretrainConfig,
    generator: torch.Generator,
    epoch: int,
    steps: int,
    rank: int,
    world: int,
    device: torch.device,
    run_dir: Path,
    progress: bool,
    writer: Any,
    on_step: Callable[[int, LossTerms], None] | None,
    scaler: torch.amp.GradScaler | None = None,
) -> None:
    from tqdm import tqdm

    model.train()
    # Same permutation on every rank (seeded by epoch), then a disjoint share per rank.
    order = torch.randperm(
        len(dataset), generator=torch.Generator().manual_seed(config.seed * 100003 + epoch)
    ).tolist()
    share = order[rank::world]
    bar = tqdm(
        total=steps,
        desc=f"epoch {epoch + 1}/{config.epochs}",
        disable=not progress or rank != 0,
        leave=False,
    )
    running: dict[str, float] = {}
    rows = []
    for step in range(steps):
        t0 = time.perf_counter()
        indices = share[step * config.batch_size : (step + 1) * config.batch_size]
        batch = _augment(dataset.batch(indices), config, generator).to(device)
        with autocast(config.precision, device):
            disps, axis_angle, translation, still = model(batch.network_images)
        terms = self_supervised_loss(
            batch,
            disps,
            axis_angle,
            translation,
            config.loss,
            depth_outputs=nets.config.depth_outputs,
            generator=generator,
            compiled=config.compile_loss,
            native=config.native_loss,
        )
        total = terms.total
        still_loss = torch.zeros(())
        if still is not None:  # a standing vehicle: the IMU reads 0
            standing = torch.zeros(still.shape[:2], device=still.device)
            still_loss = velocity_loss(still.float(), standing).mean()
            total = total + config.loss.velocity_weight * still_loss
        optimizer.zero_grad(set_to_none=True)
        if scaler is None:
            total.backward()
            optimizer.step()
        else:  # fp16: scaled loss; the scaler skips a step whose gradients overflowed
            scaler.scale(total).backward()
            scaler.step(optimizer)
            scaler.update()
        seconds = time.perf_counter() - t0
        global_step = epoch * steps + step + 1
        values = {
            "loss": total.item(),
            "photometric": terms.photometric.mean().item(),
            "smoothness": terms.smoothness.mean().item(),
            "velocity": terms.velocity.mean().item(),
            "still": still_loss.item(),
        }
        for k, v in values.items():
            running[k] = v if k not in running else 0.9 * running[k] + 0.1 * v
        rows.append(
            {
                "epoch": epoch + 1,
                "step": global_step,
                **values,
                "lr": optimizer.param_groups[0]["lr"],
                "seconds": seconds,
            }
        )
        if writer is not None:
            for k, v in values.items():
                writer.add_scalar(f"train/{k}", v, global_step)
        bar.set_postfix({k: f"{v:.4f}" for k, v in running.items()})
        bar.update(1)
        if on_step is not None:
            on_step(global_step, terms)
    bar.close()
    if rank == 0:
        _append_log(run_dir / "log.csv", rows)
    del nets


def _csv_text(rows: list[dict[str, Any]], fields: list[str], header: bool = True) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fields)
    if header:
        writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def _append_log(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rows after those of ``path`` (which :func:`_trim_log` put under today's header)."""
    existing = path.read_text() if path.exists() else ""
    atomic_write_text(path, existing + _csv_text(rows, LOG_FIELDS, header=not existing))


def _trim_log(path: Path, epochs_done: int) -> None:
    """Drop log rows of epochs after ``epochs_done`` (a run stopped mid-epoch), and write the
    rest under today's header (a column added since the log was written stays empty there)."""
    if not path.exists():
        return
    with open(path, newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if int(r["epoch"]) <= epochs_done]
    out = io.StringIO()
    writer = csv.DictWriter(out, LOG_FIELDS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, out.getvalue())


def _tensorboard(run_dir: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional
        return None
    return SummaryWriter(str(run_dir / "tensorboard"))


# ---------------------------------------------------------------- evaluation
def depth_metrics(
    pred_m: Tensor,
    gt_m: Tensor,
    *,
    median_scaling: bool = True,
    min_depth_m: float = 1e-3,
    max_depth_m: float = 80.0,
) -> dict[str, float]:
    """AbsRel, SqRel, RMSE (metres) and δ<1.25 over pixels with ground truth in range.

    Args:
        pred_m, gt_m: ``(B, 1, H, W)`` depths; ``gt_m == 0`` marks unknown pixels.
        median_scaling: scale each image's prediction by ``median(gt) / median(pred)`` first.
        min_depth_m, max_depth_m: evaluated range; predictions are clamped to it.

    Returns:
        ``{"abs_rel", "sq_rel", "rmse", "delta_1_25"}``, pixel-averaged per image, then averaged
        over images (Monodepth2's protocol).
    """
    if pred_m.shape != gt_m.shape:
        raise ValueError(f"pred_m {tuple(pred_m.shape)} and gt_m {tuple(gt_m.shape)} differ")
    sums = {"abs_rel": 0.0, "sq_rel": 0.0, "rmse": 0.0, "delta_1_25": 0.0}
    count = 0
    for pred, gt in zip(
        pred_m.reshape(pred_m.shape[0], -1), gt_m.reshape(gt_m.shape[0], -1), strict=True
    ):
        valid = (gt > min_depth_m) & (gt < max_depth_m)
        if not valid.any():
            continue
        p, g = pred[valid].double(), gt[valid].double()
        if median_scaling:
            p = p * (g.median() / p.median())
        p = p.clamp(min_depth_m, max_depth_m)
        ratio = torch.maximum(p / g, g / p)
        sums["abs_rel"] += ((p - g).abs() / g).mean().item()
        sums["sq_rel"] += ((p - g) ** 2 / g).mean().item()
        sums["rmse"] += math.sqrt(((p - g) ** 2).mean().item())
        sums["delta_1_25"] += (ratio < 1.25).double().mean().item()
        count += 1
    if count == 0:
        raise ValueError("no pixel with ground truth in range")
    return {k: v / count for k, v in sums.items()}


def pose_errors(pred_T: Tensor, gt_T: Tensor) -> dict[str, float]:
    """Frame-to-frame pose error between relative transforms.

    Args:
        pred_T, gt_T: ``(N, 4, 4)`` relative poses of consecutive frames (same convention).

    Returns:
        ``{"translation_m", "rotation_deg", "translation_norm_corr"}``: mean ‖t_pred − t_gt‖,
        mean rotation angle of ``R_predᵀ R_gt`` (no scale alignment: the velocity loss makes
        the scale metric), and the Pearson correlation of ‖t_pred‖ with ‖t_gt‖ over the pairs
        (NaN when either is constant): near 0 for a PoseNet that outputs one speed whatever it
        sees, 1 for one that measures the motion up to a gain.
    """
    dt = (pred_T[:, :3, 3] - gt_T[:, :3, 3]).norm(dim=1)
    R = pred_T[:, :3, :3].transpose(1, 2) @ gt_T[:, :3, :3]
    cos = ((R.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)
    norms = torch.stack([pred_T[:, :3, 3].norm(dim=1), gt_T[:, :3, 3].norm(dim=1)]).double()
    centred = norms - norms.mean(dim=1, keepdim=True)
    spread = centred.norm(dim=1)
    corr = (centred[0] @ centred[1]) / (spread[0] * spread[1]) if bool((spread > 0).all()) else None
    return {
        "translation_m": dt.mean().item(),
        "rotation_deg": torch.rad2deg(torch.arccos(cos)).mean().item(),
        "translation_norm_corr": float("nan") if corr is None else corr.item(),
    }


@torch.no_grad()
def evaluate(
    nets: Networks,
    dataset: TripletDataset,
    loss_config: LossConfig | None = None,
    batch_size: int = 4,
    max_triplets: int | None = None,
) -> dict[str, float]:
    """Depth metrics (with and without median scaling), pose errors and the photometric loss of
    ``nets`` on a triplet data set with ground truth (eval mode, no augmentation).

    Pose: PoseNet on each (centre, next) pair against the ground truth ``T_next_centre``
    (:func:`pose_errors`), and ``pose_still_translation_m``: the mean ‖t‖ PoseNet gives a frame
    paired with itself (0 for a network that measures motion). The loss (default settings
    unless ``loss_config``) uses the networks' scales and depth range.
    """
    loss_config = loss_config or LossConfig()
    was_training = nets.training
    nets.eval()
    device = next(nets.parameters()).device
    forward = TripletForward(nets)
    n = len(dataset) if max_triplets is None else min(len(dataset), max_triplets)
    preds, gts, pose_pred, pose_gt, photometric, still = [], [], [], [], [], []
    generator = torch.Generator().manual_seed(0)
    for start in range(0, n, batch_size):
        batch = dataset.batch(range(start, min(n, start + batch_size))).to(device)
        disps, axis_angle, translation, _ = forward(batch.images)
        terms = self_supervised_loss(
            batch,
            disps,
            axis_angle,
            translation,
            loss_config,
            depth_outputs=nets.config.depth_outputs,
            generator=generator,
        )
        photometric.append(terms.photometric.cpu())
        centre = batch.images[:, 1]
        still.append(nets.pose(centre, centre)[1].float().norm(dim=1).cpu())
        if batch.depth_m is not None:
            preds.append(nets.depth(disps[0]).cpu())
            gts.append(batch.depth_m.cpu())
        if batch.poses is not None:
            poses = batch.poses.double()
            pose_gt.append((torch.linalg.inv(poses[:, 2]) @ poses[:, 1]).cpu())
            pose_pred.append(
                pose_vector_to_matrix(axis_angle[:, 1], translation[:, 1]).double().cpu()
            )
    nets.train(was_training)
    out = {
        "photometric": torch.cat(photometric).mean().item(),
        "pose_still_translation_m": torch.cat(still).mean().item(),
    }
    if preds:
        pred, gt = torch.cat(preds), torch.cat(gts)
        for k, v in depth_metrics(pred, gt, median_scaling=True).items():
            out[f"{k}_median"] = v
        for k, v in depth_metrics(pred, gt, median_scaling=False).items():
            out[k] = v
    if pose_pred:
        for k, v in pose_errors(torch.cat(pose_pred), torch.cat(pose_gt)).items():
            out[f"pose_{k}"] = v
    return out
