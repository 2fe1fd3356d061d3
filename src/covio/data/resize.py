"""Resizing and cropping frames to network resolution, with the intrinsics adjusted."""

from __future__ import annotations

import dataclasses

import numpy as np
from PIL import Image

from covio.data.frame import DataError, Frame

__all__ = ["crop_frame", "crop_intrinsics", "resize_frame", "scale_intrinsics"]


def scale_intrinsics(
    intrinsics: np.ndarray,
    from_hw: tuple[int, int],
    to_hw: tuple[int, int],
    *,
    pixel_centers: bool = True,
) -> np.ndarray:
    """Intrinsics of an image resized from ``from_hw = (H, W)`` to ``to_hw = (h, w)``.

    With ``pixel_centers=True`` (the default, exact for resampling that aligns pixel areas, as
    PIL and ``torch.nn.functional.interpolate(align_corners=False)`` do) a pixel coordinate maps
    as ``u' = (u + 0.5) * w / W - 0.5``, so ``cx' = (cx + 0.5) * sx - 0.5``. With
    ``pixel_centers=False`` the principal point is simply scaled, ``cx' = cx * sx``, which is
    what Monodepth2 and CL-SLAM do (normalised intrinsics times the new size).
    """
    (H, W), (h, w) = from_hw, to_hw
    if min(H, W, h, w) <= 0:
        raise ValueError(f"image sizes must be positive, got {from_hw} -> {to_hw}")
    sx, sy = w / W, h / H
    K = np.array(intrinsics, dtype=np.float64, copy=True)
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    if pixel_centers:
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    else:
        K[0, 2] *= sx
        K[1, 2] *= sy
    return K


def crop_intrinsics(intrinsics: np.ndarray, top: int, left: int) -> np.ndarray:
    """Intrinsics after cropping ``top`` rows and ``left`` columns off the image."""
    K = np.array(intrinsics, dtype=np.float64, copy=True)
    K[0, 2] -= left
    K[1, 2] -= top
    return K


def crop_frame(frame: Frame, top: int, left: int, height: int, width: int) -> Frame:
    """Crop a frame to the window ``[top:top+height, left:left+width]``."""
    if top < 0 or left < 0 or top + height > frame.height or left + width > frame.width:
        raise DataError(
            f"crop window top={top} left={left} {width}x{height} does not fit the "
            f"{frame.width}x{frame.height} image",
            field="image",
        )
    rows, cols = slice(top, top + height), slice(left, left + width)
    return dataclasses.replace(
        frame,
        image=np.ascontiguousarray(frame.image[rows, cols]),
        intrinsics=crop_intrinsics(frame.intrinsics, top, left),
        depth=None if frame.depth is None else np.ascontiguousarray(frame.depth[rows, cols]),
        mask=None if frame.mask is None else np.ascontiguousarray(frame.mask[rows, cols]),
    )


def resize_frame(frame: Frame, height: int, width: int, *, pixel_centers: bool = True) -> Frame:
    """Resize a frame to ``height × width``: the image with area-aware bilinear filtering, the
    depth and mask with nearest neighbour (never blending depths across edges), and the
    intrinsics with :func:`scale_intrinsics`."""
    if (frame.height, frame.width) == (height, width):
        return frame
    image = np.asarray(
        Image.fromarray(frame.image).resize((width, height), Image.Resampling.BILINEAR)
    )
    depth = mask = None
    if frame.depth is not None:
        depth = np.asarray(
            Image.fromarray(frame.depth.astype(np.float32)).resize(
                (width, height), Image.Resampling.NEAREST
            )
        )
    if frame.mask is not None:
        mask = np.asarray(
            Image.fromarray(frame.mask).resize((width, height), Image.Resampling.NEAREST)
        ).astype(bool)
    K = scale_intrinsics(
        frame.intrinsics, (frame.height, frame.width), (height, width), pixel_centers=pixel_centers
    )
    return dataclasses.replace(frame, image=image, intrinsics=K, depth=depth, mask=mask)
