"""The replay buffer of a sequence folder in the report: a gallery and two histograms.

A sequence folder of a run holds the learner's replay buffer after that sequence in
``buffer/`` (:meth:`covio.online.Learner.save`). It is read with :func:`covio.replay.read_buffer`
(numpy and PIL, no network), and shown as

* a gallery: the centre frame of each kept triplet, with its source sequence and frame;
* a histogram of the pairwise similarities of the kept samples (the buffer's rule: the cosine
  of the features for ``"paper"``, the centred cosine for ``"centred"``);
* a histogram of each offered triplet's maximum similarity to the buffer (the ``log.csv``
  column ``max_similarity``), with the threshold θ drawn: offers at or right of it were
  rejected.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from covio.evaluation.plots import figure_png
from covio.replay import (
    BufferSummary,
    ReplayBuffer,
    pairwise_values,
    read_buffer,
    summarise_buffer,
)

__all__ = ["BUFFER_DIR", "buffer_section", "similarity_histograms_figure"]

BUFFER_DIR = "buffer"
_GALLERY_STYLE = (
    "display:flex;flex-wrap:wrap;gap:6px;margin:0.5em 0;font-size:0.8em;text-align:center"
)


def _png_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _array_png(image: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(out, format="PNG")
    return out.getvalue()


def similarity_histograms_figure(
    pairwise: np.ndarray, offered: np.ndarray | None, threshold: float, rule: str
) -> Figure:
    """Left: the pairwise similarities of the kept samples; right (when ``offered`` is given):
    each offered triplet's maximum similarity to the buffer, with ``threshold`` drawn."""
    panels = 1 if offered is None else 2
    figure = Figure(figsize=(4.6 * panels, 2.8), dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, panels, squeeze=False)[0]
    label = "cosine similarity" if rule == "paper" else f"{rule} cosine similarity"
    values = np.asarray(pairwise, dtype=np.float64)
    axes[0].hist(values, bins=30, color="tab:blue")
    axes[0].set_title(f"kept samples: {values.size} pairs")
    axes[0].set_xlabel(label)
    axes[0].set_ylabel("pairs")
    if offered is not None:
        offered = np.asarray(offered, dtype=np.float64)
        admitted = int(np.sum(offered < threshold))
        axes[1].hist(offered, bins=30, color="tab:gray")
        axes[1].axvline(threshold, color="tab:red", linewidth=1.5, label=f"θ = {threshold:g}")
        axes[1].set_title(f"offers: {admitted} of {offered.size} below θ")
        axes[1].set_xlabel(f"max {label} to the buffer")
        axes[1].set_ylabel("offered triplets")
        axes[1].legend(loc="upper left")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return figure


def _gallery(buffer: ReplayBuffer, summary: BufferSummary) -> str:
    cells = []
    for sample, row in zip(buffer.samples(), summary.samples, strict=True):
        caption = f"{row['sequence']} / frame {row['frame']}"
        nearest = row["nearest"]
        title = caption if not np.isfinite(nearest) else f"{caption}, nearest {nearest:.3f}"
        cells.append(
            "<figure style='margin:0'>"
            f'<img alt="{html.escape(title)}" '
            f'src="{_png_uri(_array_png(sample.images[1]))}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    return f"<div class='buffer-gallery' style='{_GALLERY_STYLE}'>{''.join(cells)}</div>"


def _counts_line(summary: BufferSummary) -> str:
    counters = summary.counters

    def count(name: str) -> str:
        value = counters[name]
        return "unknown" if value is None else str(value)

    capacity = "unlimited" if summary.config.max_size is None else str(summary.config.max_size)
    return (
        f"<p>{summary.size} of {capacity} samples kept (rule <code>"
        f"{html.escape(summary.config.similarity_rule)}</code>, θ = "
        f"{summary.config.threshold:g}); offers {count('offers')}, admitted "
        f"{count('admitted')}, rejected by θ {count('rejected')}, evicted {count('evicted')}."
        "</p>"
    )


def buffer_section(directory: str | Path, log: Mapping[str, np.ndarray] | None = None) -> str:
    """HTML of the replay buffer saved in ``directory/buffer`` ("" when there is none).

    ``log``: the sequence's per-frame log (:func:`covio.evaluation.rundir.read_log`); its
    ``max_similarity`` column (NaN where nothing was offered or the buffer was empty) feeds
    the histogram of offers. A buffer that cannot be read is shown as a note.
    """
    path = Path(directory) / BUFFER_DIR
    if not (path / "index.json").is_file():
        return ""
    parts = ["<h3>Replay buffer after this sequence</h3>"]
    try:
        buffer = read_buffer(path)
    except (ValueError, OSError) as exc:
        return parts[0] + f"<p class='note'>{html.escape(str(exc))}</p>"
    summary = summarise_buffer(buffer, path)
    parts.append(_counts_line(summary))
    if len(buffer):
        parts.append(_gallery(buffer, summary))
    offered = None
    if log is not None and "max_similarity" in log:
        values = np.asarray(log["max_similarity"], dtype=np.float64)
        offered = values[np.isfinite(values)]
    pairwise = pairwise_values(buffer.selector.rule_similarity_matrix())
    if pairwise.size or (offered is not None and offered.size):
        figure = similarity_histograms_figure(
            pairwise, offered, summary.config.threshold, summary.config.similarity_rule
        )
        alt = "histograms of the pairwise similarities and the offered max similarity"
        parts.append(f'<img alt="{alt}" src="{_png_uri(figure_png(figure))}">')
    if offered is None:
        parts.append("<p class='note'>log.csv has no max_similarity column (an older run).</p>")
    return "".join(parts)
