"""Tables over seeds: mean ± standard deviation of each cell, in Markdown, JSON, PNG and HTML.

An experiment (:mod:`covio.runs.experiment`) runs every variant (a row: e.g. ``covio``,
``b = 3``, ``fifo N = 25``) once per seed; each run gives one number per column (e.g. t_err on
a domain while learning it). :class:`SeedTable` holds those numbers, ``values[seed, row,
column]`` (NaN where a run had no value, e.g. no full segment), and summarises each cell as the
mean and the sample standard deviation (``ddof = 1``) over the seeds that have a value.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from covio.evaluation.errors import EvaluationError
from covio.io import atomic_write_bytes, atomic_write_text

__all__ = ["SeedTable", "experiment_page", "provenance_line"]


def provenance_line(record: dict[str, Any]) -> str:
    """One line naming the model (file and SHA-256), the commits, the machines and the dates of
    an experiment's provenance record (see :func:`covio.runs.experiment.collect_tables`)."""
    models = record.get("models") or []
    model = ", ".join(
        f"{m.get('file') or m.get('folder')} (sha256 {m.get('sha256')})" for m in models
    )
    commits = ", ".join(
        f"{c['commit']}{' (uncommitted changes)' if c.get('dirty') else ''}"
        for c in record.get("commits") or []
    )
    machines = ", ".join(record.get("machines") or [])
    dates = record.get("dates") or []
    span = " to ".join(dict.fromkeys([dates[0], dates[-1]])) if dates else "unknown"
    text = (
        f"Made by model {model or 'unknown'}; commit {commits or 'unknown'}; "
        f"on {machines or 'unknown'}; {span}"
    )
    missing = record.get("jobs_without_provenance", 0)
    return text + (f"; {missing} job(s) ran before provenance was recorded" if missing else "")


@dataclass(frozen=True, eq=False)
class SeedTable:
    """Numbers of ``rows`` × ``columns`` over ``seeds``.

    Attributes:
        name: the table's name (file stem).
        title: one line saying what it shows.
        rows, columns: labels.
        seeds: the seeds, in the order of ``values``' first axis.
        values: ``(len(seeds), len(rows), len(columns))`` float64, NaN where missing.
        units: one line on the units (e.g. ``t_err in %, r_err in deg/100 m``).
        lower_is_better: per column, for the reader (``None``: neither).
        provenance: where the numbers came from (an experiment's: the model file's hash, the
            commits, machines and dates of its jobs; :func:`covio.provenance.provenance`),
            written into the JSON and as the Markdown's last line; ``None``: not known.
        digits: decimals of the Markdown and HTML cells (the JSON keeps every digit).
    """

    name: str
    title: str
    rows: tuple[str, ...]
    columns: tuple[str, ...]
    seeds: tuple[int, ...]
    values: np.ndarray
    units: str = ""
    lower_is_better: tuple[bool | None, ...] | None = None
    provenance: dict[str, Any] | None = None
    digits: int = 2

    def __post_init__(self) -> None:
        values = np.asarray(self.values, dtype=np.float64)
        shape = (len(self.seeds), len(self.rows), len(self.columns))
        if values.shape != shape:
            raise EvaluationError(f"table {self.name!r}: values {values.shape}, expected {shape}")
        object.__setattr__(self, "values", values)

    @property
    def counts(self) -> np.ndarray:
        """``(rows, columns)`` seeds with a value."""
        return np.sum(np.isfinite(self.values), axis=0)

    @property
    def mean(self) -> np.ndarray:
        """``(rows, columns)`` mean over the seeds with a value (NaN where none)."""
        with np.errstate(invalid="ignore"):
            total = np.nansum(self.values, axis=0)
            return np.where(self.counts > 0, total / np.maximum(self.counts, 1), np.nan)

    @property
    def std(self) -> np.ndarray:
        """``(rows, columns)`` sample standard deviation (``ddof = 1``; NaN under 2 values)."""
        counts = self.counts
        deviation = np.where(np.isfinite(self.values), self.values - self.mean, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            variance = np.sum(deviation**2, axis=0) / (counts - 1)
        return np.where(counts >= 2, np.sqrt(variance), np.nan)

    # ------------------------------------------------------------------ formats
    def cell_text(self, row: int, column: int) -> str:
        digits = self.digits
        mean, std, count = self.mean[row, column], self.std[row, column], self.counts[row, column]
        if count == 0:
            return "–"
        text = f"{mean:.{digits}f}" if math.isnan(std) else f"{mean:.{digits}f} ± {std:.{digits}f}"
        if count < len(self.seeds):
            text += f" ({count}/{len(self.seeds)})"
        return text

    def to_markdown(self) -> str:
        seeds = ", ".join(str(s) for s in self.seeds)
        lines = [
            f"**{self.title}** — mean ± standard deviation over seeds {seeds}"
            + (f"; {self.units}" if self.units else ""),
            "",
            "| | " + " | ".join(self.columns) + " |",
            "|---|" + "---:|" * len(self.columns),
        ]
        for r, row in enumerate(self.rows):
            cells = [self.cell_text(r, c) for c in range(len(self.columns))]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        if self.provenance is not None:
            lines += ["", provenance_line(self.provenance)]
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict[str, object]:
        def plain(array: np.ndarray) -> list:
            return [[None if not math.isfinite(v) else float(v) for v in row] for row in array]

        return {
            "name": self.name,
            "title": self.title,
            "units": self.units,
            "digits": self.digits,
            "rows": list(self.rows),
            "columns": list(self.columns),
            "seeds": list(self.seeds),
            "mean": plain(self.mean),
            "std": plain(self.std),
            "counts": self.counts.astype(int).tolist(),
            "values": [plain(v) for v in self.values],
            "lower_is_better": None if self.lower_is_better is None else list(self.lower_is_better),
            **({} if self.provenance is None else {"provenance": self.provenance}),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SeedTable:
        values = np.array(
            [
                [[np.nan if v is None else v for v in row] for row in seed]
                for seed in data["values"]
            ],
            dtype=np.float64,
        )
        better = data.get("lower_is_better")
        return cls(
            name=str(data["name"]),
            title=str(data["title"]),
            rows=tuple(data["rows"]),
            columns=tuple(data["columns"]),
            seeds=tuple(int(s) for s in data["seeds"]),
            values=values,
            units=str(data.get("units", "")),
            lower_is_better=None if better is None else tuple(better),
            provenance=data.get("provenance"),
            digits=int(data.get("digits", 2)),
        )

    def figure_png(self) -> bytes:
        """A grouped bar chart: one group per column, one bar per row, error bars = std."""
        from covio.evaluation.plots import _figure, figure_png

        n_rows, n_cols = len(self.rows), len(self.columns)
        figure = _figure(max(4.0, 1.1 * n_cols + 2.0), 3.2)
        axes = figure.add_subplot(1, 1, 1)
        width = 0.8 / max(n_rows, 1)
        x = np.arange(n_cols)
        mean, std = self.mean, np.nan_to_num(self.std)
        for r, row in enumerate(self.rows):
            axes.bar(
                x + (r - (n_rows - 1) / 2) * width,
                np.nan_to_num(mean[r]),
                width,
                yerr=std[r],
                capsize=2,
                label=row,
            )
        axes.set_xticks(x, self.columns, rotation=20, ha="right", fontsize=8)
        axes.set_title(self.title, fontsize=9)
        if self.units:
            axes.set_ylabel(self.units, fontsize=8)
        axes.legend(fontsize=7, ncols=min(n_rows, 4))
        return figure_png(figure)

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """``<name>.md``, ``<name>.json``, ``<name>.png`` in ``out_dir`` (atomically)."""
        out = Path(out_dir)
        paths = {
            kind: out / f"{self.name}.{ext}"
            for kind, ext in (("markdown", "md"), ("json", "json"), ("png", "png"))
        }
        atomic_write_text(paths["markdown"], self.to_markdown())
        atomic_write_text(paths["json"], json.dumps(self.to_dict(), indent=2) + "\n")
        atomic_write_bytes(paths["png"], self.figure_png())
        return paths

    def to_html(self) -> str:
        header = "".join(f"<th>{html.escape(c)}</th>" for c in self.columns)
        body = []
        for r, row in enumerate(self.rows):
            cells = "".join(
                f"<td>{html.escape(self.cell_text(r, c))}</td>" for c in range(len(self.columns))
            )
            body.append(f"<tr><th>{html.escape(row)}</th>{cells}</tr>")
        png = base64.b64encode(self.figure_png()).decode()
        seeds = ", ".join(str(s) for s in self.seeds)
        return (
            f"<h2>{html.escape(self.title)}</h2>"
            f"<p>mean ± standard deviation over seeds {seeds}"
            f"{'; ' + html.escape(self.units) if self.units else ''}</p>"
            f"<table><tr><th></th>{header}</tr>{''.join(body)}</table>"
            f'<p><img alt="{html.escape(self.name)}" src="data:image/png;base64,{png}"></p>'
        )


def experiment_page(
    title: str, description: Sequence[tuple[str, str]], tables: Sequence[SeedTable]
) -> str:
    """One HTML page: a description table (key, value) and every table with its chart."""
    rows = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in description
    )
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;"
        "padding:3px 8px;font-size:13px;text-align:right}th{background:#f4f4f4}"
        "img{max-width:100%}"
    )
    parts = "".join(table.to_html() for table in tables)
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body><h1>{html.escape(title)}</h1>"
        f"<table>{rows}</table>{parts}</body></html>\n"
    )
