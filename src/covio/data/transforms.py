"""Sequence wrappers: crop and resize to the network resolution, and index subsets.

Each wrapper is itself a :class:`~covio.data.frame.Sequence`, so it can be gated, wrapped again
and handed to every consumer of frames. Intrinsics follow every crop and resize
(:func:`covio.data.resize.crop_frame`, :func:`covio.data.resize.resize_frame`).
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as AbcSequence

import numpy as np

from covio.data.frame import DataError, Frame, Sequence
from covio.data.resize import crop_frame, resize_frame

__all__ = ["CropWindow", "Cropped", "Resized", "Subset", "bottom_crop", "crop_to_aspect"]

CropWindow = tuple[int, int, int, int]
"""``(top, left, height, width)`` in pixels of the source image."""

CropSpec = CropWindow | Callable[[int, int], CropWindow]


def bottom_crop(fraction: float) -> Callable[[int, int], CropWindow]:
    """A crop removing the bottom ``fraction`` of the rows (e.g. 0.25: the ego car's bonnet)."""
    if not 0 <= fraction < 1:
        raise ValueError(f"fraction must be in [0, 1), got {fraction}")

    def window(height: int, width: int) -> CropWindow:
        return 0, 0, max(1, round(height * (1 - fraction))), width

    return window


def crop_to_aspect(height: int, width: int) -> Callable[[int, int], CropWindow]:
    """A central crop to the aspect ratio ``width / height`` (so a resize does not stretch)."""
    target = width / height

    def window(h: int, w: int) -> CropWindow:
        if w / h > target:
            new_w = max(1, round(h * target))
            return 0, (w - new_w) // 2, h, new_w
        new_h = max(1, round(w / target))
        return (h - new_h) // 2, 0, new_h, w

    return window


def _window(crop: CropSpec, frame: Frame) -> CropWindow:
    return crop(frame.height, frame.width) if callable(crop) else crop


class _Wrapper(Sequence):
    def __init__(self, base: Sequence, name: str | None = None) -> None:
        self.base = base
        super().__init__(name or base.name, base.domain)

    @property
    def timestamps_s(self) -> np.ndarray:
        return self.base.timestamps_s

    def __getattr__(self, item: str) -> object:
        # Source-specific attributes (poses, skipped, metadata, ...) pass through.
        if item == "base":
            raise AttributeError(item)
        return getattr(self.base, item)


class Cropped(_Wrapper):
    """Crop every frame to ``crop`` (a window or a function of the image size)."""

    def __init__(self, base: Sequence, crop: CropSpec) -> None:
        self.crop = crop
        super().__init__(base)

    def _load(self, index: int) -> Frame:
        frame = self.base[index]
        return crop_frame(frame, *_window(self.crop, frame))


class Resized(_Wrapper):
    """Frames of ``base`` optionally cropped, then resized to ``height × width`` pixels.

    Args:
        base: the source sequence.
        height, width: output size in pixels (CoVIO: 192 × 640).
        crop: optional ``(top, left, height, width)`` window, or a function of the source image
            size returning one (:func:`bottom_crop`, :func:`crop_to_aspect`), applied first.
        pixel_centers: intrinsics convention, see :func:`covio.data.resize.scale_intrinsics`.
    """

    def __init__(
        self,
        base: Sequence,
        height: int,
        width: int,
        *,
        crop: CropSpec | None = None,
        pixel_centers: bool = True,
    ) -> None:
        if height <= 0 or width <= 0:
            raise ValueError(f"height and width must be positive, got {height}x{width}")
        self.height = int(height)
        self.width = int(width)
        self.crop = crop
        self.pixel_centers = pixel_centers
        super().__init__(base)

    def _load(self, index: int) -> Frame:
        frame = self.base[index]
        if self.crop is not None:
            frame = crop_frame(frame, *_window(self.crop, frame))
        return resize_frame(frame, self.height, self.width, pixel_centers=self.pixel_centers)


class Subset(_Wrapper):
    """The frames of ``base`` at ``indices`` (increasing), e.g. a time window."""

    def __init__(
        self, base: Sequence, indices: AbcSequence[int] | np.ndarray, name: str | None = None
    ) -> None:
        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1 or (idx.size and (idx.min() < 0 or idx.max() >= len(base))):
            raise DataError(f"indices out of range 0..{len(base) - 1}", source=base.name)
        self.indices = idx
        self._times = np.asarray(base.timestamps_s)[idx]
        super().__init__(base, name)

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    def _load(self, index: int) -> Frame:
        return self.base[int(self.indices[index])]
