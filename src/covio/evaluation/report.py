"""``covio report RUN_DIR``: one self-contained HTML page of a run, viewable offline.

Reads the run directory layout of :mod:`covio.evaluation.rundir` (per sequence
``trajectory_kitti.txt`` or ``trajectory_tum.txt``, optional ``gt_*.txt``, ``metrics.json``,
``log.csv``; optional ``run.json`` and ``transfer.json`` at the top) and writes
``RUN_DIR/report.html`` with:

* the run description (``run.json``) as a table;
* a summary table: per sequence frames, path length, t_err (%), r_err (deg/100 m), segments,
  ATE and RPE; and the pooled KITTI mean over all sequences that have segments;
* per sequence: the top view of estimate and ground truth, t_err/r_err by segment length, the
  per-frame loss and buffer size from ``log.csv``, the learner's own ``metrics.json``, and,
  where the folder holds the learner's ``buffer/``, the replay buffer: a gallery of the kept
  triplets' centre frames (source sequence and frame), a histogram of their pairwise
  similarities and one of each offered triplet's max similarity (``log.csv`` column
  ``max_similarity``) against θ (:mod:`covio.evaluation.buffer`);
* the transfer matrix (table and heat map) when ``transfer.json`` is present.

Images are PNGs embedded as base64 data URIs; the page needs no other file and no network.
A sequence too short for any segment is shown with that note instead of a number.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from covio.evaluation.buffer import buffer_section
from covio.evaluation.continual import TransferMatrix
from covio.evaluation.errors import EvaluationError
from covio.evaluation.formats import read_trajectory
from covio.evaluation.kitti import DEFAULT_LENGTHS_M, KittiSummary, Precision
from covio.evaluation.metrics import TrajectoryMetrics, evaluate_run, pool_kitti
from covio.evaluation.plots import (
    Plane,
    errors_by_length_figure,
    figure_png,
    run_curves_figure,
    trajectory_figure,
    transfer_heatmap_figure,
)
from covio.evaluation.rundir import (
    RUN_FILE,
    TRANSFER_FILE,
    RunSequence,
    find_run_sequences,
    read_json_object,
    read_log,
)
from covio.evaluation.trajectory import Alignment
from covio.io import atomic_write_text

__all__ = ["REPORT_FILE", "render_report"]

REPORT_FILE = "report.html"

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 0.8em 0; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #eee; }
img { max-width: 100%; display: block; margin: 0.5em 0; }
.note { color: #a40; }
code { background: #f4f4f4; padding: 0 0.2em; }
"""


def _image(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _number(value: object, digits: int = 4) -> str:
    if isinstance(value, bool) or value is None:
        return html.escape(str(value))
    if isinstance(value, int | float | np.floating | np.integer):
        return (
            f"{float(value):.{digits}g}" if isinstance(value, float | np.floating) else str(value)
        )
    return html.escape(str(value))


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _key_values(data: Mapping[str, object], prefix: str = "") -> list[list[str]]:
    """Flatten nested objects to ``a.b`` keys; lists are shown as JSON."""
    rows: list[list[str]] = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            rows.extend(_key_values(value, f"{name}."))
        elif isinstance(value, list):
            rows.append([html.escape(name), html.escape(json.dumps(value)[:300])])
        else:
            rows.append([html.escape(name), _number(value, 6)])
    return rows


def _kitti_cells(summary: KittiSummary | None, note: str | None) -> list[str]:
    if summary is None:
        return ['<span class="note">no segment</span>', "–", "0"]
    return [
        f"{summary.t_err_percent:.4f}",
        f"{summary.r_err_deg_per_100m:.4f}",
        str(summary.segments),
    ]


def _summary_section(
    sequences: Sequence[RunSequence], results: Mapping[str, TrajectoryMetrics]
) -> str:
    header = [
        "sequence", "frames", "length [m]", "t_err [%]", "r_err [deg/100 m]", "segments",
        "ATE [m]", "RPE trans [m]", "RPE rot [deg]",
    ]  # fmt: skip
    rows, notes = [], []
    for sequence in sequences:
        name = html.escape(sequence.name)
        metrics = results.get(sequence.name)
        if metrics is None:
            rows.append([name, *['<span class="note">no ground truth</span>'], *["–"] * 7])
            continue
        overall = metrics.kitti.overall if metrics.kitti is not None else None
        if metrics.kitti_note:
            notes.append(f"<li>{name}: {html.escape(metrics.kitti_note)}</li>")
        rows.append(
            [
                name,
                str(metrics.frames),
                f"{metrics.path_length_m:.1f}",
                *_kitti_cells(overall, metrics.kitti_note),
                f"{metrics.ate.rmse_m:.4f}",
                f"{metrics.rpe.translation_rmse_m:.4f}",
                f"{metrics.rpe.rotation_rmse_deg:.4f}",
            ]
        )
    all_sequences = pool_kitti(results)
    if all_sequences is not None and len(results) > 1:
        summary = all_sequences.overall
        rows.append(["<b>all (pooled)</b>", "", "", *_kitti_cells(summary, None), "", "", ""])
    alignment = next(iter(results.values())).ate.alignment if results else "se3"
    text = (
        "<h2>Summary</h2>"
        f"<p>KITTI errors as the official devkit (segments of "
        f"{', '.join(f'{x:g}' for x in _lengths(results))} m, every 10 frames, unaligned); "
        f"ATE and RPE (RMSE, frame pairs 1 apart) after <code>{alignment}</code> alignment.</p>"
        + _table(header, rows)
    )
    if notes:
        text += "<ul class='note'>" + "".join(notes) + "</ul>"
    return text


def _lengths(results: Mapping[str, TrajectoryMetrics]) -> tuple[float, ...]:
    pooled = pool_kitti(results)
    return pooled.lengths_m if pooled is not None else DEFAULT_LENGTHS_M


def _sequence_section(sequence: RunSequence, metrics: TrajectoryMetrics | None) -> str:
    parts = [f"<h2>Sequence {html.escape(sequence.name)}</h2>"]
    estimate = read_trajectory(sequence.estimate, sequence.format)
    ground_truth = (
        read_trajectory(sequence.ground_truth, sequence.format)
        if sequence.ground_truth is not None
        else None
    )
    plane: Plane = "xz" if sequence.format == "kitti" else "xy"
    figure = trajectory_figure(
        ground_truth, {"estimate": estimate}, plane=plane, title=f"{sequence.name}: top view"
    )
    parts.append(_image(figure_png(figure), f"{sequence.name} trajectory"))
    if metrics is not None and metrics.kitti is not None:
        figure = errors_by_length_figure({sequence.name: metrics.kitti}, title="errors by length")
        parts.append(_image(figure_png(figure), f"{sequence.name} errors by segment length"))
        per_length = metrics.kitti.per_length()
        parts.append(
            _table(
                ["length [m]", "t_err [%]", "r_err [deg/100 m]", "segments"],
                [
                    [f"{length:g}", *_kitti_cells(summary, None)]
                    for length, summary in per_length.items()
                ],
            )
        )
    log = read_log(sequence.log) if sequence.log is not None else None
    if log is not None:
        if "loss" in log or "buffer_size" in log:
            figure = run_curves_figure(
                log["frame"], log.get("loss"), log.get("buffer_size"), title="per-frame log"
            )
            parts.append(_image(figure_png(figure), f"{sequence.name} loss and buffer size"))
    if sequence.metrics is not None:
        recorded = read_json_object(sequence.metrics)
        parts.append("<h3>Recorded by the learner</h3>")
        parts.append(_table(["metric", "value"], _key_values(recorded)))
    parts.append(buffer_section(sequence.directory, log))
    return "".join(parts)


def _transfer_section(path: Path) -> str:
    matrix = TransferMatrix.load(path)
    adapted = set(matrix.adapted_cells)
    rows = []
    for row, name in enumerate(matrix.sequences):
        cells = [html.escape(name)]
        for column in range(len(matrix.columns)):
            t, r = matrix.cell(row, column)
            text = "–" if np.isnan(t) else f"{t:.2f} / {r:.2f}"
            cells.append(f"<b>{text}</b>" if (row, column) in adapted else text)
        rows.append(cells)
    return (
        "<h2>Transfer matrix</h2><p>t_err [%] / r_err [deg/100 m]; bold: the online adaptation "
        "result.</p>"
        + _table(["sequence", *matrix.columns], rows)
        + _image(figure_png(transfer_heatmap_figure(matrix)), "transfer matrix heat map")
    )


def render_report(
    run_dir: str | Path,
    out_path: str | Path | None = None,
    lengths_m: Sequence[float] | None = None,
    alignment: Alignment = "se3",
    precision: Precision = "devkit",
) -> Path:
    """Write the HTML report of ``run_dir`` to ``out_path`` (default ``RUN_DIR/report.html``).

    ``lengths_m``: KITTI segment lengths in metres; ``None``: those the run recorded for each
    sequence (see :func:`covio.evaluation.metrics.evaluate_run`). The numbers come from
    :mod:`covio.evaluation.metrics`; this module only renders them.
    """
    run_dir = Path(run_dir)
    sequences = find_run_sequences(run_dir)
    results = evaluate_run(sequences, lengths_m, alignment, precision)
    title = f"covio run {run_dir.resolve().name}"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    if (run_dir / RUN_FILE).is_file():
        parts.append("<h2>Run</h2>")
        parts.append(_table(["key", "value"], _key_values(read_json_object(run_dir / RUN_FILE))))
    parts.append(_summary_section(sequences, results))
    if (run_dir / TRANSFER_FILE).is_file():
        parts.append(_transfer_section(run_dir / TRANSFER_FILE))
    for sequence in sequences:
        parts.append(_sequence_section(sequence, results.get(sequence.name)))
    parts.append("</body></html>\n")
    out = Path(out_path) if out_path is not None else run_dir / REPORT_FILE
    if out.suffix.lower() not in (".html", ".htm"):
        raise EvaluationError("the report is HTML: give a path ending in .html", source=out)
    atomic_write_text(out, "\n".join(parts))
    return out
