"""The typed batch of frame triplets that networks and losses consume.

A triplet is three frames in temporal order, ``previous`` (t−2), ``centre`` (t−1) and ``next``
(t), after the minimum-distance gate; the centre is the target view that the two others are
warped into. Images are float RGB in ``[0, 1]`` at network resolution.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from covio.data.frame import DataError, Frame
from covio.data.gating import imu_distance_m
from covio.data.resize import resize_frame

__all__ = [
    "TripletBatch",
    "flip_horizontally",
    "image_to_tensor",
    "jitter_colours",
    "pose_pair_inputs",
    "split_pose_pairs",
]

PREVIOUS, CENTRE, NEXT = 0, 1, 2


def image_to_tensor(image: np.ndarray) -> Tensor:
    """``(H, W, 3)`` uint8 RGB → ``(3, H, W)`` float32 in ``[0, 1]``."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image: expected uint8 (H, W, 3), got {image.dtype} {image.shape}")
    return torch.from_numpy(np.array(image)).permute(2, 0, 1).float().div_(255.0)


@dataclass
class TripletBatch:
    """A batch of ``B`` triplets.

    Attributes:
        images: ``(B, 3, 3, H, W)`` float RGB in ``[0, 1]``; axis 1 is the frame
            (0 previous t−2, 1 centre t−1 = target, 2 next t). The losses compare these.
        intrinsics: ``(B, 3, 3)`` pixels, for ``H × W``.
        distances_m: ``(B, 2)`` IMU distances driven, metres: ``[previous→centre, centre→next]``.
        augmented: optional ``(B, 3, 3, H, W)`` colour-jittered (and otherwise like ``images``)
            copies that the networks see; ``None`` means the networks see ``images``.
        mask: optional ``(B, 1, H, W)`` bool for the centre frame, ``True`` where a pixel may be
            used for learning (``False`` e.g. on dynamic objects).
        depth_m: optional ``(B, 1, H, W)`` ground-truth depth of the centre frame, metres,
            ``0`` where unknown (evaluation only).
        poses: optional ``(B, 3, 4, 4)`` ground-truth ``T_world_cam`` of the three frames.
        rotations: optional ``(B, 2, 3)`` the gyro's rotation of each pair (previous→centre,
            centre→next) integrated over its interval, axis-angle in radians, PoseNet's
            convention (the rotation of ``T_later_earlier``); NaN where a pair has no reading.
            The gyro rotation loss's targets (:func:`covio.losses.rotation_loss`).
    """

    images: Tensor
    intrinsics: Tensor
    distances_m: Tensor
    augmented: Tensor | None = None
    mask: Tensor | None = None
    depth_m: Tensor | None = None
    poses: Tensor | None = None
    rotations: Tensor | None = None

    def __post_init__(self) -> None:
        im = self.images
        if im.ndim != 5 or im.shape[1:3] != (3, 3):
            raise ValueError(f"images: expected (B, 3, 3, H, W), got {tuple(im.shape)}")
        b, h, w = im.shape[0], im.shape[3], im.shape[4]
        expected = {
            "intrinsics": (b, 3, 3),
            "distances_m": (b, 2),
            "augmented": tuple(im.shape),
            "mask": (b, 1, h, w),
            "depth_m": (b, 1, h, w),
            "poses": (b, 3, 4, 4),
            "rotations": (b, 2, 3),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is not None and tuple(value.shape) != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {tuple(value.shape)}")
        if self.mask is not None and self.mask.dtype != torch.bool:
            raise ValueError(f"mask: expected dtype bool, got {self.mask.dtype}")

    @property
    def batch_size(self) -> int:
        return int(self.images.shape[0])

    @property
    def height(self) -> int:
        return int(self.images.shape[3])

    @property
    def width(self) -> int:
        return int(self.images.shape[4])

    @property
    def target(self) -> Tensor:
        """``(B, 3, H, W)`` the centre images (un-augmented)."""
        return self.images[:, CENTRE]

    @property
    def network_images(self) -> Tensor:
        """``(B, 3, 3, H, W)`` what the networks see: ``augmented`` if set, else ``images``."""
        return self.images if self.augmented is None else self.augmented

    def to(self, device: torch.device | str) -> TripletBatch:
        """A copy with every tensor on ``device``."""
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name).to(device)
                for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None
            },
        )

    def resized(self, height: int, width: int) -> TripletBatch:
        """The batch at ``height × width``: images (and ``augmented``) resampled with
        antialiased bilinear interpolation (``align_corners=False``), intrinsics scaled for
        pixel centres (:func:`covio.data.resize.scale_intrinsics`), ``mask`` by nearest
        neighbour; ``depth_m`` is dropped (evaluation only), the rest kept."""
        if (height, width) == (self.height, self.width):
            return self
        import torch.nn.functional as F

        def images(x: Tensor) -> Tensor:
            b = x.shape[0]
            flat = x.reshape(b * 3, 3, self.height, self.width)
            out = F.interpolate(
                flat, size=(height, width), mode="bilinear", align_corners=False, antialias=True
            )
            return out.reshape(b, 3, 3, height, width).clamp_(0.0, 1.0)

        sx, sy = width / self.width, height / self.height
        K = self.intrinsics.clone()
        K[:, 0, 0] *= sx
        K[:, 0, 1] *= sx
        K[:, 1, 1] *= sy
        K[:, 0, 2] = (K[:, 0, 2] + 0.5) * sx - 0.5
        K[:, 1, 2] = (K[:, 1, 2] + 0.5) * sy - 0.5
        mask = None
        if self.mask is not None:
            mask = F.interpolate(self.mask.float(), size=(height, width), mode="nearest") > 0.5
        return dataclasses.replace(
            self,
            images=images(self.images),
            intrinsics=K,
            augmented=None if self.augmented is None else images(self.augmented),
            mask=mask,
            depth_m=None,
        )

    def rows(self, rows: slice) -> TripletBatch:
        """The samples ``rows`` (a slice along ``B``) of every tensor."""
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name)[rows]
                for f in dataclasses.fields(self)
                if getattr(self, f.name) is not None
            },
        )

    @staticmethod
    def collate(items: Sequence[TripletBatch]) -> TripletBatch:
        """Concatenate batches along B (optional fields must be present in all or none, except
        ``rotations``: where some batches have them, the others' pairs are NaN, no reading)."""
        if not items:
            raise ValueError("collate: no batches given")
        fields: dict[str, Tensor | None] = {}
        for f in dataclasses.fields(TripletBatch):
            values = [getattr(item, f.name) for item in items]
            present = [v is not None for v in values]
            if f.name == "rotations" and any(present):
                like = next(v for v in values if v is not None)
                values = [
                    v
                    if v is not None
                    else torch.full((item.batch_size, 2, 3), math.nan, dtype=like.dtype).to(
                        like.device
                    )
                    for v, item in zip(values, items, strict=True)
                ]
                present = [True] * len(values)
            if any(present) and not all(present):
                raise ValueError(f"collate: field {f.name!r} is set in some batches only")
            fields[f.name] = torch.cat(values, 0) if all(present) else None
        return TripletBatch(**fields)  # type: ignore[arg-type]

    @staticmethod
    def from_frames(
        previous: Frame,
        centre: Frame,
        next_frame: Frame,
        *,
        height: int,
        width: int,
        distances_m: tuple[float, float] | None = None,
        rotations: np.ndarray | None = None,
    ) -> TripletBatch:
        """A batch of one triplet from three covio frames, resized to ``height × width``.

        ``distances_m`` defaults to the IMU distances between the given frames
        (:func:`~covio.data.gating.imu_distance_m`), right only for consecutive frames; pass
        the gate's carried-over distances when frames were skipped in between. ``rotations``
        ``(2, 3)``: the gyro's (see :attr:`rotations`), none by default. Ground-truth
        depth and poses are included when all three frames have them; the mask is the centre's.
        """
        frames = [resize_frame(f, height, width) for f in (previous, centre, next_frame)]
        if distances_m is None:
            distances_m = (imu_distance_m(previous, centre), imu_distance_m(centre, next_frame))
        if len(distances_m) != 2 or not all(np.isfinite(d) and d >= 0 for d in distances_m):
            raise DataError(
                f"expected two finite distances >= 0, got {distances_m}", field="distances_m"
            )
        images = torch.stack([image_to_tensor(f.image) for f in frames], 0)[None]
        # All three frames share the camera; the centre's intrinsics define the target view.
        intrinsics = torch.from_numpy(frames[CENTRE].intrinsics).float()[None]
        mask = depth = poses = None
        if frames[CENTRE].mask is not None:
            mask = torch.from_numpy(np.array(frames[CENTRE].mask))[None, None]
        if frames[CENTRE].depth is not None:
            depth = torch.from_numpy(np.array(frames[CENTRE].depth, np.float32))[None, None]
        if all(f.pose is not None for f in frames):
            stacked = np.stack([np.asarray(f.pose) for f in frames])
            poses = torch.from_numpy(stacked).float()[None]
        gyro = None
        if rotations is not None:
            gyro = torch.from_numpy(np.asarray(rotations, dtype=np.float32).reshape(2, 3))[None]
        return TripletBatch(
            images=images,
            intrinsics=intrinsics,
            distances_m=torch.tensor([distances_m], dtype=torch.float32),
            mask=mask,
            depth_m=depth,
            poses=poses,
            rotations=gyro,
        )


def jitter_colours(
    images: Tensor,
    generator: torch.Generator,
    *,
    brightness: float = 0.2,
    contrast: float = 0.2,
    saturation: float = 0.2,
    hue: float = 0.1,
    probability: float = 1.0,
) -> Tensor:
    """Colour jitter, one draw per sample shared by its frames.

    Brightness, contrast and saturation factors from ``U(1 − x, 1 + x)``, hue shift from
    ``U(−hue, hue)``, applied in a random order; a sample is jittered with ``probability``
    (else left unchanged). All randomness comes from ``generator`` (on the CPU).

    Args:
        images: ``(B, F, 3, H, W)`` in ``[0, 1]`` (F frames per sample).

    Returns:
        ``(B, F, 3, H, W)`` jittered copies, clamped to ``[0, 1]``.
    """
    from torchvision.transforms.v2 import functional as TF

    if images.ndim != 5 or images.shape[2] != 3:
        raise ValueError(f"images: expected (B, F, 3, H, W), got {tuple(images.shape)}")
    out = []
    for sample in images:
        u = torch.rand(5, generator=generator)
        order = torch.randperm(4, generator=generator).tolist()
        if u[4].item() >= probability:
            out.append(sample.clone())
            continue
        x = sample
        for op in order:
            if op == 0:
                x = TF.adjust_brightness(x, 1 - brightness + 2 * brightness * u[0].item())
            elif op == 1:
                x = TF.adjust_contrast(x, 1 - contrast + 2 * contrast * u[1].item())
            elif op == 2:
                x = TF.adjust_saturation(x, 1 - saturation + 2 * saturation * u[2].item())
            else:
                x = TF.adjust_hue(x, -hue + 2 * hue * u[3].item())
        out.append(x.clamp(0, 1))
    return torch.stack(out, 0)


def flip_horizontally(batch: TripletBatch) -> TripletBatch:
    """Mirror every image (and mask, depth) left-right and adjust ``cx``; drops ``poses``
    (a mirrored world has no rigid ground truth in the original frame); the gyro's rotations
    are mirrored too (a rotation vector under the reflection ``x → −x``: ``(x, −y, −z)``)."""
    K = batch.intrinsics.clone()
    K[:, 0, 2] = (batch.width - 1) - K[:, 0, 2]
    flip = lambda t: None if t is None else t.flip(-1)  # noqa: E731
    return TripletBatch(
        images=batch.images.flip(-1),
        intrinsics=K,
        distances_m=batch.distances_m,
        augmented=flip(batch.augmented),
        mask=flip(batch.mask),
        depth_m=flip(batch.depth_m),
        poses=None,
        rotations=None
        if batch.rotations is None
        else batch.rotations * batch.rotations.new_tensor([1.0, -1.0, -1.0]),
    )


def pose_pair_inputs(images: Tensor, still: bool = False) -> tuple[Tensor, Tensor]:
    """The PoseNet inputs of a batch of triplets, every pair of every sample in one batch.

    Args:
        images: ``(B, 3, 3, H, W)``: per sample the frames t−2, t−1, t (axis 1).
        still: also the pair (t−1, t−1), the centre frame with itself (a vehicle standing
            still).

    Returns:
        ``(earlier, later)``, each ``(P·B, C, H, W)`` with ``P = 2`` (``3`` with ``still``),
        pair-major: rows ``p·B .. p·B + B − 1`` hold pair ``p`` of every sample, the pairs
        (t−2, t−1), (t−1, t) and (t−1, t−1). :func:`split_pose_pairs` takes PoseNet's outputs
        back to ``(B, P, 3)``.
    """
    if images.ndim != 5 or images.shape[1] != 3:
        raise ValueError(f"images: expected (B, 3, 3, H, W), got {tuple(images.shape)}")
    earlier = [images[:, PREVIOUS], images[:, CENTRE]] + ([images[:, CENTRE]] if still else [])
    later = [images[:, CENTRE], images[:, NEXT]] + ([images[:, CENTRE]] if still else [])
    return torch.cat(earlier, 0), torch.cat(later, 0)


def split_pose_pairs(value: Tensor, batch_size: int) -> Tensor:
    """PoseNet's per-pair outputs for :func:`pose_pair_inputs` back per sample.

    Args:
        value: ``(P·B, 3)`` axis-angle (radians) or translation (metres), pair-major.
        batch_size: ``B``.

    Returns:
        ``(B, P, 3)``: ``[:, p]`` is pair ``p`` of each sample (a view, not a copy).
    """
    if batch_size < 1 or value.ndim != 2 or value.shape[1] != 3 or value.shape[0] % batch_size:
        raise ValueError(
            f"value: expected (P·{batch_size}, 3) for batch_size {batch_size}, "
            f"got {tuple(value.shape)}"
        )
    return value.reshape(value.shape[0] // batch_size, batch_size, 3).transpose(0, 1)
