"""The tables of a finished experiment, from its jobs' files: ``tables/<name>.{md,json,png}``
(mean ± std over the seeds, one per metric family) and ``report.html``."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from covio.evaluation.continual import TransferMatrix, adaptation_quality, retention_quality
from covio.evaluation.rundir import read_json_object
from covio.evaluation.tables import SeedTable, experiment_page, provenance_line
from covio.io import atomic_write_text
from covio.provenance import machine_text
from covio.runs.experiment.layout import DONE_FILE, job_dir, job_done
from covio.runs.experiment.spec import ExperimentSpec, SpecError

__all__ = ["collect_tables", "experiment_provenance", "return_pairs", "sequence_labels"]


def _metrics(folder: Path) -> dict[str, Any]:
    return read_json_object(folder / "metrics.json")


def _number(metrics: Mapping[str, Any], key: str) -> float:
    value = metrics.get(key)
    return float(value) if isinstance(value, (int, float)) else float("nan")


def _sequence_folders(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.is_dir() and re.match(r"\d\d_", p.name))


def _scale(folder: Path) -> float:
    """:func:`covio.runs.record.scale_ratio` of a sequence folder's ``metrics.json``, else of
    its trajectory files (runs written before the metric); NaN without a ground truth."""
    from covio.evaluation.formats import read_kitti
    from covio.runs.record import scale_ratio

    value = _metrics(folder).get("scale_ratio")
    if isinstance(value, (int, float)):
        return float(value)
    estimate, gt = folder / "trajectory_kitti.txt", folder / "gt_kitti.txt"
    if not (estimate.is_file() and gt.is_file()):
        return float("nan")
    ratio = scale_ratio(read_kitti(estimate).poses, read_kitti(gt).poses)
    return float("nan") if ratio is None else ratio


def _domains(spec: ExperimentSpec) -> list[str]:
    """The domain of each ``synth:`` sequence, the folder name of each path, unnumbered."""
    from covio.specs import parse_synthetic_spec, safe_name

    return [
        parse_synthetic_spec(sequence).domain
        if sequence.startswith("synth:")
        else safe_name(Path(sequence).name or sequence)
        for sequence in spec.sequences
    ]


def _numbered(labels: list[str]) -> list[str]:
    """``labels`` with ``" (k)"`` after each one that repeats (its k-th meeting)."""
    return [
        f"{label} ({labels[: k + 1].count(label)})" if labels.count(label) > 1 else label
        for k, label in enumerate(labels)
    ]


def sequence_labels(spec: ExperimentSpec) -> list[str]:
    """Column labels of the spec's sequences, the same for every seed: the domain of a
    ``synth:`` spec, the folder name of a path (numbered where they repeat)."""
    return _numbered(_domains(spec))


def return_pairs(domains: list[str]) -> list[tuple[int, int]]:
    """``(first, again)`` index pairs of the sequences that meet a domain again after another
    domain was learned in between (``domains``: one label per sequence, unnumbered; a
    ``synth:`` domain with another seed is the same domain): each later meeting is paired with
    the domain's first one. A domain met twice in a row, with nothing in between, is no
    return."""
    pairs = []
    for again, domain in enumerate(domains):
        first = domains.index(domain)
        if first < again and any(other != domain for other in domains[first + 1 : again]):
            pairs.append((first, again))
    return pairs


def _continual_cells(spec: ExperimentSpec, directory: Path) -> tuple[list[str], list[float]]:
    """Column labels and the values of one continual job."""
    online = [_metrics(f) for f in _sequence_folders(directory)]
    after_dir = directory / "after"
    after = [_metrics(f) for f in _sequence_folders(after_dir)] if after_dir.is_dir() else []
    domains = _domains(spec)
    if len(domains) != len(online):  # a path spec that holds several sequences (a KITTI root)
        domains = [str(m["sequence"]) for m in online]
    names = _numbered(domains)
    columns: list[str] = []
    values: list[float] = []
    for key, unit in (("t_err_percent", "t_err"), ("r_err_deg_per_100m", "r_err")):
        for name, metrics in zip(names, online, strict=True):
            columns.append(f"{unit} {name} (online)")
            values.append(_number(metrics, key))
        for name, metrics in zip(names, after, strict=False):
            columns.append(f"{unit} {name} (after all)")
            values.append(_number(metrics, key))
    online_folders = _sequence_folders(directory)
    after_folders = _sequence_folders(after_dir) if after_dir.is_dir() else []
    for label, folders in (("online", online_folders), ("after all", after_folders)):
        for name, folder in zip(names, folders, strict=False):
            columns.append(f"scale {name} ({label})")
            values.append(_scale(folder))
    t_online = [_number(m, "t_err_percent") for m in online]
    r_online = [_number(m, "r_err_deg_per_100m") for m in online]
    aq = (float("nan"), float("nan"))
    if all(np.isfinite(t_online + r_online)):
        aq = adaptation_quality(t_online, r_online)
    rq = (float("nan"), float("nan"))
    with_ = [(_number(m, "t_err_percent"), _number(m, "r_err_deg_per_100m")) for m in after]
    without = list(zip(t_online, r_online, strict=True))[: len(after)]
    if with_ and np.all(np.isfinite(with_)) and np.all(np.isfinite(without)):
        rq = retention_quality(with_, without)
    columns += ["AQ_trans", "AQ_rot", "RQ_trans", "RQ_rot"]
    values += [*aq, *rq]
    returns = return_pairs(domains)
    if returns:  # a domain met again, still learning, after another one
        rq_return = (float("nan"), float("nan"))
        first = [(t_online[i], r_online[i]) for i, _ in returns]
        again = [(t_online[j], r_online[j]) for _, j in returns]
        if np.all(np.isfinite(first)) and np.all(np.isfinite(again)):
            rq_return = retention_quality(again, first)
        columns += ["RQ_trans (return)", "RQ_rot (return)"]
        values += [*rq_return]
    buffer_columns, buffer_values = _buffer_cells(names, online)
    return columns + buffer_columns, values + buffer_values


def _buffer_cells(names: list[str], online: list[dict[str, Any]]) -> tuple[list[str], list[float]]:
    """The replay buffer over each sequence (:func:`covio.runs.learner_metrics`): the frame
    it first held N (NaN: never), the offers admitted and the samples evicted during the
    sequence, the share of the replay draws from other sequences, and what it holds at the end
    (size, and the share from earlier sequences). NaN where a run has none of them (written
    before they were recorded)."""
    columns: list[str] = []
    values: list[float] = []
    before = {"admitted": 0.0, "evicted": 0.0}
    for name, metrics in zip(names, online, strict=True):
        counters = metrics.get("buffer_counters") or {}
        full_at = metrics.get("buffer_full_at_frame")
        other = metrics.get("replay_other_fraction")
        size = _number(metrics, "buffer_size")
        sources = metrics.get("buffer_sources")
        earlier = float("nan")
        if isinstance(sources, dict) and size > 0:
            earlier = 100.0 * (size - float(sources.get(str(metrics.get("sequence")), 0))) / size
        cells = {"full at frame": float(full_at) if full_at is not None else float("nan")}
        for key in ("admitted", "evicted"):
            total = counters.get(key)
            cells[key] = float(total) - before[key] if isinstance(total, int) else float("nan")
            before[key] = float(total) if isinstance(total, int) else before[key]
        cells["replay from others %"] = 100.0 * other if other is not None else float("nan")
        cells["size at end"] = size
        cells["held from earlier %"] = earlier
        for key, value in cells.items():
            columns.append(f"buffer {name}: {key}")
            values.append(value)
    return columns, values


def _transfer_cells(spec: ExperimentSpec, directory: Path) -> tuple[list[str], list[float]]:
    matrix = TransferMatrix.load(directory / "transfer.json")
    labels = sequence_labels(spec)
    if len(labels) != len(matrix.sequences):
        labels = list(matrix.sequences)
    steps = ["only source", *(f"after {label}" for label in labels)]
    columns, values = [], []
    for row, sequence in enumerate(labels):
        for column, step in enumerate(steps):
            columns.append(f"t_err {sequence} ({step})")
            values.append(float(matrix.t_err_percent[row, column]))
    for key, value in matrix.transfer().items():
        columns.append(key.upper().replace("_T_ERR", " t_err").replace("_R_ERR", " r_err"))
        values.append(value)
    return columns, values


def experiment_provenance(spec: ExperimentSpec, out: Path) -> dict[str, Any]:
    """What made an experiment's numbers, from its jobs' ``done.json``: the distinct models
    (file and SHA-256), commits (with their ``dirty`` flag), machines (CPU model, AMX or not,
    host), the first and last job's dates, and how many jobs finished before covio recorded
    it."""
    models: dict[str, dict[str, Any]] = {}
    commits: dict[str, dict[str, Any]] = {}
    machines: list[str] = []
    dates: list[str] = []
    missing = 0
    for job in spec.jobs():
        record = read_json_object(job_dir(out, job) / DONE_FILE).get("provenance")
        if not isinstance(record, dict):
            missing += 1
            continue
        model = record.get("model")
        if isinstance(model, dict):
            key = json.dumps(model.get("sha256"), sort_keys=True)
            models.setdefault(key, {k: model.get(k) for k in ("file", "folder", "sha256")})
        code = record.get("code") or {}
        commit = f"{code.get('commit')}|{code.get('dirty')}"
        commits.setdefault(commit, {"commit": code.get("commit"), "dirty": code.get("dirty")})
        machine = record.get("machine") or {}
        text = machine_text(machine)
        if text not in machines:
            machines.append(text)
        if isinstance(record.get("date"), str):
            dates.append(record["date"])
    return {
        "models": list(models.values()),
        "commits": list(commits.values()),
        "machines": machines,
        "dates": sorted(dates)[:1] + sorted(dates)[-1:] if dates else [],
        "jobs_without_provenance": missing,
    }


def collect_tables(spec: ExperimentSpec, out: str | Path) -> list[SeedTable]:
    """Build the tables from the jobs' files (every job must be done) and write them:
    ``tables/<name>.{md,json,png}`` (one per metric family) and ``report.html``."""
    out = Path(out)
    jobs = spec.jobs()
    missing = [job.name for job in jobs if not job_done(out, job)]
    if missing:
        raise SpecError(f"{out}: {len(missing)} job(s) not done yet: {', '.join(missing[:5])}")
    rows = tuple(v.name for v in spec.variants)
    cells: dict[tuple[str, int], dict[str, float]] = {}
    order: list[str] = []
    for job in jobs:
        directory = job_dir(out, job)
        if job.kind == "transfer":
            columns, values = _transfer_cells(spec, directory)
        else:
            columns, values = _continual_cells(spec, directory)
        cells[(job.variant, job.seed)] = dict(zip(columns, values, strict=True))
        order += [c for c in columns if c not in order]
    groups: dict[str, list[str]] = {}
    for column in order:
        family = column.split(" ")[0]
        key = {
            "t_err": "t_err",
            "r_err": "r_err",
            "FWT": "transfer",
            "BWT": "transfer",
            "buffer": "buffer",
            "scale": "scale",
        }.get(family, "quality")
        groups.setdefault(key, []).append(column)
    units = {
        "t_err": "t_err in %",
        "r_err": "r_err in deg/100 m",
        "quality": "AQ: 1 − mean online error / (100 % or 180°); RQ: mean (online error − "
        "error after all, frozen) over the earlier domains, and RQ (return): mean (online error "
        "the first time − online error on a return after another domain), both / (100 % or "
        "180°); RQ ≥ 0: after all, or on the return, at most the online error of the first "
        "time",
        "transfer": "percentage points (t_err) / deg per 100 m (r_err); positive is good",
        "scale": "the estimated path's length over the true one's (1: the right scale)",
        "buffer": "frame index (full at), samples (admitted, evicted during the sequence; size "
        "at its end), % of the replay draws (from other sequences) and of the samples held "
        "(from earlier sequences)",
    }
    made_by = experiment_provenance(spec, out)
    tables = []
    for key, columns in groups.items():
        table_values = np.full((len(spec.seeds), len(rows), len(columns)), np.nan)
        for s, seed in enumerate(spec.seeds):
            for r, row in enumerate(rows):
                job_cells = cells[(row, seed)]
                for c, column in enumerate(columns):
                    table_values[s, r, c] = job_cells.get(column, np.nan)
        tables.append(
            SeedTable(
                name=f"{spec.name}_{key}",
                title=f"{spec.name}: {key}",
                rows=rows,
                columns=tuple(columns),
                seeds=spec.seeds,
                values=table_values,
                units=units[key],
                provenance=made_by,
                digits=4 if key == "quality" else 2,  # AQ and RQ: errors / 100 % or 180°
            )
        )
    for table in tables:
        table.save(out / "tables")
    description = [
        ("spec", spec.source),
        ("description", spec.description),
        ("checkpoint", spec.checkpoint),
        ("sequences", ", ".join(spec.sequences)),
        ("seeds", ", ".join(str(s) for s in spec.seeds)),
        ("segment lengths (m)", ", ".join(f"{x:g}" for x in spec.lengths_m)),
        ("learner", json.dumps(dict(spec.learner))),
        ("made by", provenance_line(made_by)),
    ]
    atomic_write_text(out / "report.html", experiment_page(spec.name, description, tables))
    return tables
