"""Lens undistortion by remapping (numpy only, no OpenCV).

Two distortion models, the ones the supported formats carry:

* ``"radtan"`` (radial-tangential, EuRoC's ``radial-tangential``, ROS' ``plumb_bob``):
  coefficients ``(k1, k2, p1, p2[, k3])``. A normalised point ``(x, y)``, ``r² = x² + y²``, is
  distorted to ``x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`` and
  ``y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y``.
* ``"equidistant"`` (Kannala-Brandt / Kalibr's ``equidistant``, TUM-VI): coefficients
  ``(k1, k2, k3, k4)``; ``θ = atan(r)``, ``θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``, and the
  point is scaled by ``θd / r``.

An :class:`Undistorter` precomputes, for every pixel of the undistorted output image, where it
comes from in the distorted input (a lookup table), then resamples bilinearly. Output pixels
whose source falls outside the input are black and marked invalid in :attr:`Undistorter.valid`.
The same class resamples with any given lookup table (Oxford RobotCar ships one per camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from covio.data.frame import DataError, validate_intrinsics

__all__ = ["DISTORTION_MODELS", "Distortion", "Undistorter", "distort_normalized"]

DISTORTION_MODELS = ("radtan", "equidistant")
_ALIASES = {
    "radtan": "radtan",
    "radial-tangential": "radtan",
    "plumb_bob": "radtan",
    "equidistant": "equidistant",
    "equi": "equidistant",
    "fisheye": "equidistant",
}


@dataclass(frozen=True)
class Distortion:
    """A lens distortion model and its coefficients (see the module docstring)."""

    model: str
    coefficients: tuple[float, ...]

    def __post_init__(self) -> None:
        model = _ALIASES.get(str(self.model).lower())
        if model is None:
            raise DataError(
                f"unsupported distortion model {self.model!r} (supported: {sorted(_ALIASES)})",
                field="distortion_model",
            )
        coeffs = tuple(float(c) for c in self.coefficients)
        allowed = (4, 5) if model == "radtan" else (4,)
        if len(coeffs) not in allowed:
            raise DataError(
                f"{model} needs {' or '.join(map(str, allowed))} coefficients, got {len(coeffs)}",
                field="distortion_coefficients",
            )
        if not all(np.isfinite(coeffs)):
            raise DataError("non-finite coefficient", field="distortion_coefficients")
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "coefficients", coeffs)

    @property
    def is_identity(self) -> bool:
        return all(c == 0 for c in self.coefficients)


def distort_normalized(
    x: np.ndarray, y: np.ndarray, distortion: Distortion
) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``distortion`` to normalised image coordinates (``x = X/Z``, ``y = Y/Z``)."""
    c = distortion.coefficients
    if distortion.model == "radtan":
        k1, k2, p1, p2 = c[:4]
        k3 = c[4] if len(c) > 4 else 0.0
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd, yd
    k1, k2, k3, k4 = c
    r = np.sqrt(x * x + y * y)
    theta = np.arctan(r)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    scale = np.where(r > 1e-12, theta_d / np.maximum(r, 1e-12), 1.0)
    return x * scale, y * scale


class Undistorter:
    """Resample images through a fixed lookup table (undistortion, or any remap).

    Args:
        source_x, source_y: ``(h, w)`` float arrays: for each output pixel, the column and row
            (pixels, pixel centres at integers) to sample in the ``(H, W)`` input.
        input_hw: ``(H, W)`` of the input images.
        intrinsics: ``(3, 3)`` pinhole matrix of the *output* images.
    """

    def __init__(
        self,
        source_x: np.ndarray,
        source_y: np.ndarray,
        input_hw: tuple[int, int],
        intrinsics: np.ndarray,
    ) -> None:
        source_x = np.asarray(source_x, dtype=np.float64)
        source_y = np.asarray(source_y, dtype=np.float64)
        if source_x.shape != source_y.shape or source_x.ndim != 2:
            raise ValueError(
                f"source maps must be equal 2-D shapes, got {source_x.shape}, {source_y.shape}"
            )
        H, W = input_hw
        self.input_hw = (int(H), int(W))
        self.output_hw = (int(source_x.shape[0]), int(source_x.shape[1]))
        self.intrinsics = validate_intrinsics(intrinsics, self.output_hw)
        valid = (
            (source_x >= -0.5) & (source_x <= W - 0.5) & (source_y >= -0.5) & (source_y <= H - 0.5)
        )
        x = np.clip(source_x, 0, W - 1)
        y = np.clip(source_y, 0, H - 1)
        x0 = np.minimum(np.floor(x).astype(np.int64), W - 2 if W > 1 else 0)
        y0 = np.minimum(np.floor(y).astype(np.int64), H - 2 if H > 1 else 0)
        fx = (x - x0).astype(np.float32)
        fy = (y - y0).astype(np.float32)
        x1 = np.minimum(x0 + 1, W - 1)
        y1 = np.minimum(y0 + 1, H - 1)
        flat = [(y0 * W + x0), (y0 * W + x1), (y1 * W + x0), (y1 * W + x1)]
        weights = [(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]
        self._index = np.stack([f.reshape(-1) for f in flat])
        self._weight = np.stack([w.reshape(-1) for w in weights]) * valid.reshape(1, -1)
        self.valid = valid

    @classmethod
    def from_distortion(
        cls,
        intrinsics: np.ndarray,
        distortion: Distortion,
        image_hw: tuple[int, int],
        new_intrinsics: np.ndarray | None = None,
    ) -> Undistorter:
        """Undistort ``(H, W)`` images of a camera with ``intrinsics`` and ``distortion``.

        The output has the same size and, unless ``new_intrinsics`` is given, the same pinhole
        matrix as the input camera.
        """
        K = validate_intrinsics(intrinsics, image_hw)
        K_new = K if new_intrinsics is None else validate_intrinsics(new_intrinsics, image_hw)
        H, W = image_hw
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        y = (v - K_new[1, 2]) / K_new[1, 1]
        x = (u - K_new[0, 2] - K_new[0, 1] * y) / K_new[0, 0]
        xd, yd = distort_normalized(x, y, distortion)
        source_x = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        source_y = K[1, 1] * yd + K[1, 2]
        return cls(source_x, source_y, image_hw, K_new)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Resample ``image`` ``(H, W)`` or ``(H, W, C)`` (any numeric dtype, kept)."""
        if image.shape[:2] != self.input_hw:
            raise DataError(
                f"image is {image.shape[1]}x{image.shape[0]}, the camera model expects "
                f"{self.input_hw[1]}x{self.input_hw[0]}",
                field="image",
            )
        channels = image.shape[2] if image.ndim == 3 else 1
        flat = image.reshape(-1, channels).astype(np.float32, copy=False)
        out = np.zeros((self._index.shape[1], channels), dtype=np.float32)
        for k in range(4):
            out += self._weight[k][:, None] * flat[self._index[k]]
        if np.issubdtype(image.dtype, np.integer):
            info = np.iinfo(image.dtype)
            out = np.clip(np.rint(out), info.min, info.max)
        shape = self.output_hw + ((channels,) if image.ndim == 3 else ())
        return out.astype(image.dtype).reshape(shape)


def undistort_or_pass(
    undistorter: Undistorter | None, image: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(image, mask)``: the undistorted image and its valid-pixel mask, or the image as it is
    and no mask when the source carries no distortion (``undistorter`` is ``None``)."""
    if undistorter is None:
        return image, None
    return undistorter(image), undistorter.valid
