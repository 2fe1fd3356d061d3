"""Writing synthetic sequences to disk and drawing contact sheets of them."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from tqdm import tqdm

from covio.data.frame import Frame, Sequence
from covio.data.kitti import write_kitti_sequence
from covio.io import atomic_write
from covio.synth.world import SyntheticSequence

__all__ = ["colorize_depth", "contact_sheet", "write_synthetic"]


class _WithProgress(Sequence):
    """A view of a sequence whose iteration shows a progress bar (rendering is the slow part)."""

    def __init__(self, inner: Sequence, enabled: bool) -> None:
        self.inner, self.enabled = inner, enabled
        super().__init__(inner.name, inner.domain)

    @property
    def timestamps_s(self) -> np.ndarray:
        return self.inner.timestamps_s

    def _load(self, index: int) -> Frame:
        return self.inner[index]

    def __iter__(self) -> Iterator[Frame]:
        bar = tqdm(
            total=len(self), desc=f"render {self.name}", unit="frame", disable=not self.enabled
        )
        with bar:
            for i in range(len(self)):
                yield self[i]
                bar.update()


def write_synthetic(
    seq: SyntheticSequence, out: str | Path, sequence_id: str = "00", progress: bool = True
) -> Path:
    """Render ``seq`` into the KITTI layout under ``out`` (see :mod:`covio.data.kitti`), with
    ground-truth depth, the full-rate IMU CSV and a ``covio.yaml`` that reproduces it."""
    return write_kitti_sequence(
        _WithProgress(seq, progress), out, sequence_id, imu=seq.imu_stream, metadata=seq.metadata()
    )


def colorize_depth(depth: np.ndarray, max_depth_m: float = 80.0) -> np.ndarray:
    """``(H, W)`` metres → ``(H, W, 3)`` uint8: near is bright yellow, far is dark purple,
    unknown (0) is black. Uses inverse depth, like disparity maps."""
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-3), 0.0)
    x = np.clip(inv / (1.0 / 1.5), 0.0, 1.0) ** 0.5
    x = np.where(depth > max_depth_m * 10, 0.0, x)
    stops = np.array([[0.05, 0.03, 0.2], [0.45, 0.1, 0.55], [0.9, 0.35, 0.25], [1.0, 0.95, 0.35]])
    pos = x * (len(stops) - 1)
    i = np.clip(np.floor(pos).astype(int), 0, len(stops) - 2)
    f = (pos - i)[..., None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    rgb[depth <= 0] = 0.0
    return (rgb * 255).astype(np.uint8)


def contact_sheet(
    sequences: Iterable[SyntheticSequence], path: str | Path, columns: int = 4
) -> Path:
    """One row per sequence: ``columns`` frames spread over it and the depth of the middle one,
    labelled with the domain name. Written atomically as PNG."""
    rows = []
    for seq in sequences:
        picks = np.linspace(0, len(seq) - 1, columns).round().astype(int)
        frames = [seq[int(k)] for k in picks]
        middle = seq[int(picks[len(picks) // 2])]
        tiles = [f.image for f in frames]
        assert middle.depth is not None
        tiles.append(colorize_depth(middle.depth))
        row = Image.fromarray(np.concatenate(tiles, axis=1))
        draw = ImageDraw.Draw(row)
        label = f"{seq.domain}  (seed {seq.seed}, frames {', '.join(map(str, picks))} | depth)"
        draw.rectangle((0, 0, 8 + 6 * len(label), 14), fill=(0, 0, 0))
        draw.text((4, 2), label, fill=(255, 255, 255))
        rows.append(np.asarray(row))
    sheet = Image.fromarray(np.concatenate(rows, axis=0))
    path = Path(path)
    atomic_write(path, lambda tmp: sheet.save(tmp, format="PNG"))
    return path
