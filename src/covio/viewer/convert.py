"""Pure conversions for the live view (numpy only, no Foxglove): colourised depth, rotation
matrices as quaternions, the fixed axes change to Foxglove's z-up world, the numbers message."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from covio.runs.sequence import FrameEvent

__all__ = [
    "R_MAP_WORLD",
    "colourise_disparity",
    "matrix_to_quaternion",
    "stats_message",
]

# covio's world is the first camera's frame (KITTI camera axes: x right, y down, z forward);
# Foxglove's 3-D panel is z-up. "map" is that z-up frame: x forward, y left, z up.
R_MAP_WORLD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@lru_cache(maxsize=1)
def _magma() -> np.ndarray:
    """``(256, 3)`` uint8: matplotlib's perceptually uniform ``magma`` colour map."""
    import matplotlib

    colours = matplotlib.colormaps["magma"](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.round(colours * 255).astype(np.uint8)


def colourise_disparity(disparity: np.ndarray, percentile: float = 95.0) -> np.ndarray:
    """``(H, W)`` disparity (any positive scale) → ``(H, W, 3)`` uint8 RGB, ``magma``: near is
    bright. Normalised per image from its minimum to its ``percentile`` (Monodepth2's view),
    so that a few very near pixels do not wash the rest out; non-finite values are black."""
    d = np.asarray(disparity, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"disparity: expected (H, W), got shape {d.shape}")
    finite = np.isfinite(d)
    if not finite.any():
        return np.zeros((*d.shape, 3), dtype=np.uint8)
    low = float(d[finite].min())
    high = float(np.percentile(d[finite], percentile))
    scale = 255.0 / (high - low) if high > low else 0.0
    index = np.clip((np.where(finite, d, low) - low) * scale, 0, 255).astype(np.uint8)
    out = _magma()[index]
    out[~finite] = 0
    return out


def matrix_to_quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """``(3, 3)`` rotation → unit quaternion ``(x, y, z, w)`` (Shepperd's method: the largest
    of the four candidates' denominators, so it stays accurate for every rotation)."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"R: expected (3, 3), got shape {m.shape}")
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > max(m[0, 0], m[1, 1], m[2, 2]):
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] >= m[1, 1] and m[0, 0] >= m[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] >= m[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + m[1, 1] - m[0, 0] - m[2, 2], 0.0))
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 + m[2, 2] - m[0, 0] - m[1, 1], 0.0))
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0:  # one of the two equivalent signs, for stable plots
        norm = -norm
    return x / norm, y / norm, z / norm, w / norm


def _number(value: float | int | None) -> float | None:
    """JSON has no NaN: missing and non-finite numbers are ``null``."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


STATS_SCHEMA: dict[str, object] = {
    "title": "covio.FrameStats",
    "type": "object",
    "properties": {
        "sequence": {"type": "string"},
        "frame": {"type": "integer", "description": "index in the source"},
        "timestamp_s": {"type": "number", "description": "the frame's own timestamp"},
        "kept": {"type": "boolean"},
        "adapted": {"type": "boolean"},
        "loss": {"type": ["number", "null"]},
        "photometric": {"type": ["number", "null"]},
        "smoothness": {"type": ["number", "null"]},
        "velocity": {"type": ["number", "null"]},
        "latency_s": {"type": ["number", "null"], "description": "predictor (async)"},
        "step_s": {"type": ["number", "null"], "description": "learner step (sync)"},
        "weights_version": {"type": ["integer", "null"]},
        "buffer_size": {"type": ["integer", "null"]},
        "viewer_dropped": {"type": "integer", "description": "frames the view left out"},
    },
}


def stats_message(event: FrameEvent, dropped: int = 0) -> dict[str, object]:
    """The ``/covio/stats`` JSON message of one frame (:data:`STATS_SCHEMA`)."""
    losses = event.losses
    return {
        "sequence": event.sequence,
        "frame": int(event.index),
        "timestamp_s": float(event.timestamp_s),
        "kept": bool(event.kept),
        "adapted": bool(event.adapted),
        "loss": _number(losses.get("loss")),
        "photometric": _number(losses.get("photometric")),
        "smoothness": _number(losses.get("smoothness")),
        "velocity": _number(losses.get("velocity")),
        "latency_s": _number(event.latency_s),
        "step_s": _number(event.step_s),
        "weights_version": event.weights_version,
        "buffer_size": event.buffer_size,
        "viewer_dropped": int(dropped),
    }
