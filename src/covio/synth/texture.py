"""Procedural, band-limited textures: hashed value noise and its fractal sums.

Everything is a pure function of surface coordinates in metres and an integer seed, so a
surface point has the same colour from every viewpoint (what makes photometric matching well
posed). ``footprint_m`` is the size of a pixel on the surface; octaves finer than about two
pixels fade to their mean, a cheap form of mip-mapping that keeps far surfaces from aliasing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_coverage", "fbm", "value_noise"]

_M32 = np.int64(0xFFFFFFFF)


def _hash(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    h = np.bitwise_and(
        ix * np.int64(374761393) + iy * np.int64(668265263) + np.int64(seed) * np.int64(2246822519),
        _M32,
    )
    h = np.bitwise_and((h ^ (h >> np.int64(13))) * np.int64(1274126177), _M32)
    h = h ^ (h >> np.int64(16))
    return (h & np.int64(0xFFFFFF)).astype(np.float32) * np.float32(1.0 / 0xFFFFFF)


def value_noise(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1] with one lattice cell per unit of ``x`` and ``y``."""
    xf = np.floor(x)
    yf = np.floor(y)
    tx = (x - xf).astype(np.float32)
    ty = (y - yf).astype(np.float32)
    ix = xf.astype(np.int64)
    iy = yf.astype(np.int64)
    tx = tx * tx * (3 - 2 * tx)
    ty = ty * ty * (3 - 2 * ty)
    v00 = _hash(ix, iy, seed)
    v10 = _hash(ix + 1, iy, seed)
    v01 = _hash(ix, iy + 1, seed)
    v11 = _hash(ix + 1, iy + 1, seed)
    top = v00 + (v10 - v00) * tx
    bottom = v01 + (v11 - v01) * tx
    return top + (bottom - top) * ty


def fbm(
    x: np.ndarray,
    y: np.ndarray,
    *,
    scale_m: float,
    octaves: int,
    seed: int,
    footprint_m: np.ndarray | None = None,
    gain: float = 0.5,
) -> np.ndarray:
    """Fractal value noise in about [0, 1]: ``octaves`` layers, the first with cells of
    ``scale_m`` metres, each next one twice as fine and ``gain`` times as strong."""
    total = np.zeros(np.shape(x), dtype=np.float32)
    weight_sum = 0.0
    amplitude = 1.0
    frequency = 1.0 / scale_m
    for octave in range(octaves):
        layer = value_noise(x * frequency, y * frequency, seed + 7919 * octave)
        if footprint_m is not None:
            cycles_per_pixel = footprint_m * frequency
            fade = np.clip((0.5 - cycles_per_pixel) * 4.0, 0.0, 1.0).astype(np.float32)
            layer = 0.5 + (layer - 0.5) * fade
        total += np.float32(amplitude) * layer
        weight_sum += amplitude
        amplitude *= gain
        frequency *= 2.0
    return total / np.float32(weight_sum)


def box_coverage(coord: np.ndarray, low: float, high: float, footprint: np.ndarray) -> np.ndarray:
    """Fraction of a pixel of width ``footprint`` centred at ``coord`` that lies in
    ``[low, high]``: an anti-aliased stripe."""
    half = np.maximum(footprint, 1e-6) * 0.5
    overlap = np.minimum(coord + half, high) - np.maximum(coord - half, low)
    return np.clip(overlap / (2 * half), 0.0, 1.0).astype(np.float32)
