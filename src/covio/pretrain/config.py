"""The settings of a pretraining run (:class:`PretrainConfig`), stored as ``RUN/config.json``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from covio.accel import Precision, check_precision_name
from covio.losses import LossConfig
from covio.models.bundle import ModelConfig

BALANCES = ("none", "motion")

__all__ = ["PretrainConfig"]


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
            ``photometric``, ``full``, ``full-layout``, ``full-look``; ``None`` = ``none``,
            today's training bit for bit). Its
            image part is applied to the source images of every training triplet before
            everything else (so the loss compares, and the networks see, randomised images;
            colour jitter and flips come on top): one draw of exposure, gamma, white balance,
            blur, vignetting and greyscale per triplet — the three frames come from one
            camera — and sensor noise drawn per frame. Its camera part (``full``) draws the
            camera height, pitch and field of view of each synthetic source sequence from its
            seed (:func:`synthetic_sequences`), its layout part (``full-layout``) the scale of
            the sequence's street across (road width, setbacks), its look part (``full-look``)
            the sequence's materials, light, sky and roadside objects. The draws come from the run's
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
        drives: drive presets (:mod:`covio.synth.drives`) of the synthetic sequences: the
            ``i``-th seed of every domain is driven as ``drives[i % len(drives)]``, so that every
            domain is driven at every speed and through every kind of turn when there are at
            least as many seeds as drives (a domain's look then tells nothing about its motion).
            ``()``: each domain's own drive (default).
        balance: how each epoch orders the triplets: ``"none"`` (default, the paper's: a
            shuffle of all of them) or ``"motion"``: drawn so that every occupied motion bin is
            equally likely (:func:`covio.pretrain.data.balanced_order`; bins of metres per pair
            at 0.3 / 0.8 / 1.5 / 2.5 and of degrees of turn per pair at 0.3 / 1 / 2.5, the turn
            from the gyro where the source has one, else from its ground-truth poses), as many
            draws as triplets. Uniform drawing leaves sharp turns and creeping a few per cent of
            the steps; balanced, each bin gets its share, its triplets repeated within the epoch
            where it has few.
        balance_strength: with ``balance="motion"``, how far the draw leans from the shuffle's
            share of each bin to an equal one: a bin drawn with probability proportional to
            ``n_b ** (1 − balance_strength)`` (``n_b`` its triplets): 1 (default) every bin
            equally likely, 0.5 square-root balanced (a common bin keeps more of its share),
            0 as a shuffle would draw them.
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
    drives: tuple[str, ...] = ()
    balance: str = "none"
    balance_strength: float = 1.0

    def __post_init__(self) -> None:
        check_precision_name(self.precision)
        d = self.min_distance_m
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d < float("inf"):
            raise ValueError(f"min_distance_m must be a finite number >= 0, got {d!r}")
        if self.balance not in BALANCES:
            raise ValueError(f"balance: one of {BALANCES}, got {self.balance!r}")
        if not 0.0 <= self.balance_strength <= 1.0:
            raise ValueError(f"balance_strength must be in [0, 1], got {self.balance_strength}")
        if self.balance_strength != 1.0 and self.balance != "motion":
            raise ValueError("balance_strength applies only with balance='motion'")
        if self.drives:
            from covio.synth import load_drive

            for drive in self.drives:
                load_drive(drive)  # an unknown name fails here, not mid-run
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
        for key in ("domains", "seeds", "scales", "strides", "drives"):
            if key in data:
                data[key] = tuple(data[key])
        return cls(**data, loss=loss)
