"""The paper's experiments as one command (``covio experiment``): jobs, seeds and tables.

An experiment spec (a YAML file, or a built-in one: :func:`builtin_specs`) names a source
checkpoint, target sequences in order, seeds, shared learner settings and *variants* (the
table's rows). Every variant runs once per seed as an independent, resumable *job*:

* ``continual`` tables (the paper's Tables 2–5): a job adapts online over the sequences in
  order (a :class:`~covio.runs.AdaptRun` directory), then evaluates its final model, frozen,
  on every earlier sequence (``after/``). Columns: each sequence's t_err while learning it,
  each earlier sequence's t_err after the last one, AQ and RQ (below), and the r_err likewise.
* ``transfer`` tables (Table 1): a job is one transfer matrix
  (:func:`~covio.runs.transfer_matrix`); the table holds its cells and the forward and
  backward transfer (:meth:`covio.evaluation.TransferMatrix.transfer`).

A seed ``s`` is the learner's seed and shifts the rendering seed of every ``synth:`` sequence
by ``100 · s`` (``synth:night_city:seed=1`` runs with seed ``1 + 100 s``), so seeds differ in
both. AQ and RQ follow :mod:`covio.evaluation.continual`: AQ over the online errors of every
sequence; RQ with "with intermediate" = the error on sequence ``k`` after the last sequence
and "without" = its online error while it was learnt.

Layout of ``OUT``::

    experiment.json         the spec as resolved (a re-run must resolve to the same)
    jobs/<job>/             one job: the AdaptRun directory (run.json, NN_<name>/ ...) plus
                            after/NN_<name>/ and done.json (transfer jobs: the transfer
                            matrix's files). Once done, a job keeps only its final learner
                            (the last NN_<name>/learner.pt) and drops the resume state
                            (state/) and the other sequences' learner.pt: ~50 MB each.
    tables/<name>.md|json|png   the table (mean ± std over the seeds)
    report.html             every table on one page

Jobs are independent: a killed experiment continues where it stopped (finished jobs are not
run again, an unfinished AdaptRun resumes), ``jobs=N`` runs N at once (separate processes, one
torch thread each), and :func:`job_commands` gives one shell command per job for a scheduler
(each runs ``covio experiment SPEC --out OUT --job NAME``; ``--tables-only`` collects).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import string
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from covio.evaluation.continual import TransferMatrix, adaptation_quality, retention_quality
from covio.evaluation.rundir import read_json_object
from covio.evaluation.tables import SeedTable, experiment_page
from covio.io import atomic_write_text, check_or_write_json
from covio.online import OnlineConfig

__all__ = [
    "BUILTIN_DIR",
    "ExperimentSpec",
    "Job",
    "builtin_specs",
    "collect_tables",
    "job_commands",
    "load_experiments",
    "load_spec",
    "run_experiment",
    "run_experiments",
    "run_job",
]

BUILTIN_DIR = Path(__file__).parent / "experiments"
TableKind = Literal["continual", "transfer"]
MODES = ("covio", "no-replay", "only-source")
DONE_FILE = "done.json"


# ---------------------------------------------------------------- the spec
@dataclass(frozen=True)
class Variant:
    """One row of the table: a name, a mode and learner settings over the spec's."""

    name: str
    mode: str = "covio"
    learner: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ExperimentSpec:
    """A parsed experiment spec (see the module docstring and ``covio experiment --help``)."""

    name: str
    table: TableKind
    checkpoint: str
    sequences: tuple[str, ...]
    seeds: tuple[int, ...]
    variants: tuple[Variant, ...]
    learner: Mapping[str, Any] = field(default_factory=dict)
    lengths_m: tuple[float, ...] = (10.0, 20.0, 30.0, 40.0)
    description: str = ""
    source_format: str | None = None
    source_options: Mapping[str, Any] = field(default_factory=dict)
    threads: int = 1
    source: str = "<spec>"

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.pop("source")
        return json.loads(json.dumps(data))

    def jobs(self) -> list[Job]:
        """Every (variant, seed) job, seeds inner."""
        jobs = []
        for variant in self.variants:
            config = online_config(variant, self.learner, self.source)
            for seed in self.seeds:
                jobs.append(
                    Job(
                        name=_safe(f"{variant.name}__s{seed}"),
                        variant=variant.name,
                        seed=seed,
                        kind=self.table,
                        checkpoint=self.checkpoint,
                        sequences=tuple(shift_seed(s, seed) for s in self.sequences),
                        online=dataclasses.replace(config, seed=seed),
                        lengths_m=self.lengths_m,
                        source_format=self.source_format,
                        source_options=dict(self.source_options),
                        threads=self.threads,
                    )
                )
        return jobs


@dataclass(frozen=True)
class Job:
    """One run of an experiment (a variant with a seed)."""

    name: str
    variant: str
    seed: int
    kind: TableKind
    checkpoint: str
    sequences: tuple[str, ...]
    online: OnlineConfig
    lengths_m: tuple[float, ...]
    source_format: str | None = None
    source_options: Mapping[str, Any] = field(default_factory=dict)
    threads: int = 1

    def to_dict(self) -> dict[str, Any]:
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        data["online"] = self.online.to_dict()
        data["sequences"] = list(self.sequences)
        data["lengths_m"] = list(self.lengths_m)
        data["source_options"] = dict(self.source_options)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Job:
        values = dict(data)
        values["online"] = OnlineConfig.from_dict(values["online"])
        values["sequences"] = tuple(values["sequences"])
        values["lengths_m"] = tuple(values["lengths_m"])
        return cls(**values)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", name)


def shift_seed(spec: str, seed: int) -> str:
    """A ``synth:`` spec with its rendering seed shifted by ``100 · seed`` (others as given)."""
    if not spec.startswith("synth:"):
        return spec
    from covio.specs import parse_synthetic_spec

    parsed = parse_synthetic_spec(spec)
    return f"synth:{parsed.domain}:seed={parsed.seed + 100 * seed}:frames={parsed.frames}"


def online_config(variant: Variant, shared: Mapping[str, Any], source: str) -> OnlineConfig:
    """The variant's :class:`OnlineConfig`: defaults, then the spec's ``learner``, then the
    variant's (nested ``replay`` merged), then its mode (``no-replay``: b = 1;
    ``only-source``: no adaptation)."""
    merged: dict[str, Any] = json.loads(json.dumps(dict(shared)))
    for key, value in dict(variant.learner).items():
        if key == "replay" and isinstance(value, Mapping):
            merged["replay"] = {**merged.get("replay", {}), **value}
        else:
            merged[key] = value
    if variant.mode not in MODES:
        raise ValueError(f"{source}: variant {variant.name!r}: mode must be one of {MODES}")
    if variant.mode == "no-replay":
        merged["batch_size"] = 1
    if variant.mode == "only-source":
        merged["adapt"] = False
    try:
        return OnlineConfig.from_dict(merged)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: variant {variant.name!r}: learner settings: {exc}") from None


def builtin_specs() -> dict[str, Path]:
    """Built-in spec name → file (``covio experiment --list``)."""
    return {path.stem: path for path in sorted(BUILTIN_DIR.glob("*.yaml"))}


def _expand(value: Any, source: str) -> Any:
    """``${VAR}`` in strings from the environment (an unset variable is an error)."""
    if isinstance(value, str) and "$" in value:
        try:
            return string.Template(value).substitute(os.environ)
        except KeyError as exc:
            raise ValueError(
                f"{source}: {value!r} needs the environment variable {exc.args[0]} "
                "(e.g. the root of your KITTI or RobotCar copy)"
            ) from None
    if isinstance(value, list):
        return [_expand(v, source) for v in value]
    if isinstance(value, dict):
        return {k: _expand(v, source) for k, v in value.items()}
    return value


def _read_yaml(spec: str | Path) -> tuple[str, dict[str, Any]]:
    path = Path(spec)
    if not path.is_file():
        builtin = builtin_specs()
        if str(spec) not in builtin:
            raise ValueError(
                f"{spec}: no such spec file or built-in spec (built-in: {', '.join(builtin)})"
            )
        path = builtin[str(spec)]
    source = str(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{source}: invalid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a mapping at the top level")
    return source, data


def _with_frames(sequence: str, frames: int) -> str:
    if not sequence.startswith("synth:"):
        return sequence
    from covio.specs import parse_synthetic_spec

    parsed = parse_synthetic_spec(sequence)
    return f"synth:{parsed.domain}:seed={parsed.seed}:frames={frames}"


def _apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any], source: str) -> None:
    unknown = sorted(set(overrides) - {"frames", "seeds", "learner", "lengths_m"})
    if unknown:
        raise ValueError(f"{source}: unknown override(s) {unknown}")
    if overrides.get("frames") is not None:
        data["sequences"] = [
            _with_frames(str(s), int(overrides["frames"])) for s in data["sequences"]
        ]
    if overrides.get("seeds") is not None:
        data["seeds"] = list(overrides["seeds"])
    if overrides.get("lengths_m") is not None:
        data["lengths_m"] = list(overrides["lengths_m"])
    if overrides.get("learner"):
        data["learner"] = {**dict(data.get("learner") or {}), **dict(overrides["learner"])}


def load_experiments(
    spec: str | Path, overrides: Mapping[str, Any] | None = None
) -> list[ExperimentSpec]:
    """The experiments a spec names: one, or a suite's (``suite: [names]`` with its own
    ``overrides``). ``overrides`` (``frames``: synthetic frames per sequence, ``seeds``,
    ``lengths_m``, ``learner`` settings) apply on top, e.g. from the command line."""
    source, data = _read_yaml(spec)
    if "suite" in data:
        extra = sorted(set(data) - {"suite", "name", "overrides", "description"})
        if extra:
            raise ValueError(f"{source}: a suite takes suite, name, overrides; got {extra}")
        merged = dict(data.get("overrides") or {})
        for key, value in dict(overrides or {}).items():
            if key == "learner":
                merged["learner"] = {**merged.get("learner", {}), **value}
            elif value is not None:
                merged[key] = value
        return [load_spec(name, merged) for name in data["suite"]]
    return [load_spec(spec, overrides)]


def load_spec(spec: str | Path, overrides: Mapping[str, Any] | None = None) -> ExperimentSpec:
    """One experiment: a YAML file or the name of a built-in spec (see
    :func:`load_experiments` for ``overrides``); ValueError naming the file and field."""
    source, data = _read_yaml(spec)
    if "suite" in data:
        raise ValueError(f"{source}: a suite of experiments (use load_experiments)")
    data = _expand(data, source)
    for key in ("sequences", "seeds"):
        if key not in data:
            raise ValueError(f"{source}: missing field {key!r}")
    _apply_overrides(data, dict(overrides or {}), source)
    known = {f.name for f in dataclasses.fields(ExperimentSpec)} - {"source"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{source}: unknown field(s) {unknown}; fields: {sorted(known)}")
    for key in ("name", "table", "sequences", "seeds", "variants"):
        if key not in data:
            raise ValueError(f"{source}: missing field {key!r}")
    if data["table"] not in ("continual", "transfer"):
        raise ValueError(
            f"{source}: table must be 'continual' or 'transfer', got {data['table']!r}"
        )
    variants = []
    for index, entry in enumerate(data["variants"]):
        if not isinstance(entry, dict) or "name" not in entry:
            raise ValueError(f"{source}: variants[{index}] must be a mapping with a 'name'")
        extra = sorted(set(entry) - {"name", "mode", "learner"})
        if extra:
            raise ValueError(f"{source}: variants[{index}]: unknown field(s) {extra}")
        variants.append(
            Variant(
                str(entry["name"]), entry.get("mode", "covio"), dict(entry.get("learner") or {})
            )
        )
    if len({v.name for v in variants}) != len(variants):
        raise ValueError(f"{source}: variant names must be unique")
    seeds = tuple(int(s) for s in data["seeds"])
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"{source}: seeds must be a non-empty list of distinct integers")
    sequences = tuple(str(s) for s in data["sequences"])
    if not sequences or (data["table"] == "continual" and len(sequences) < 1):
        raise ValueError(f"{source}: sequences must not be empty")
    spec_obj = ExperimentSpec(
        name=str(data["name"]),
        table=data["table"],
        checkpoint=str(data.get("checkpoint", "shipped")),
        sequences=sequences,
        seeds=seeds,
        variants=tuple(variants),
        learner=dict(data.get("learner") or {}),
        lengths_m=tuple(float(x) for x in data.get("lengths_m", (10, 20, 30, 40))),
        description=str(data.get("description", "")),
        source_format=data.get("source_format"),
        source_options=dict(data.get("source_options") or {}),
        threads=int(data.get("threads", 1)),
        source=source,
    )
    spec_obj.jobs()  # every variant's settings are checked here
    return spec_obj


# ---------------------------------------------------------------- one job
def _job_dir(out: Path, job: Job) -> Path:
    return out / "jobs" / job.name


def job_done(out: str | Path, job: Job) -> bool:
    return (_job_dir(Path(out), job) / DONE_FILE).is_file()


def run_job(job: Job, out: str | Path, *, progress: bool = False) -> Path:
    """Run (or resume, or skip when done) one job; returns its directory."""
    import torch

    from covio.runs.adapt import AdaptRun, learner_metrics
    from covio.runs.record import sequence_metrics, write_sequence_folder
    from covio.runs.sequence import run_learner_on
    from covio.runs.transfer import transfer_matrix

    directory = _job_dir(Path(out), job)
    if (directory / DONE_FILE).is_file():
        return directory
    torch.set_num_threads(job.threads)
    if job.kind == "transfer":
        transfer_matrix(
            job.checkpoint,
            list(job.sequences),
            job.online,
            directory,
            lengths_m=job.lengths_m,
            format=job.source_format,
            source_options=job.source_options,
        )
    else:
        run = AdaptRun(
            directory,
            job.checkpoint,
            list(job.sequences),
            job.online,
            lengths_m=job.lengths_m,
            save_weights=False,
            format=job.source_format,
            source_options=job.source_options,
            description={"experiment_job": job.name},
        )
        folders = run.run(progress=progress)
        from covio.models.checkpoint import load_checkpoint
        from covio.online import Learner

        # The final model, frozen, on every earlier sequence.
        final = Learner.load(folders[-1], load_checkpoint(job.checkpoint))
        frozen = Learner(final.nets, dataclasses.replace(job.online, adapt=False))
        opened = run.open(final.nets.config.height, final.nets.config.width)
        for folder, (name, sequence) in zip(folders[:-1], opened[:-1], strict=True):
            record = run_learner_on(frozen, sequence, name)
            extra = {**learner_metrics(final), "frozen_after_all": True}  # the final model's
            metrics = sequence_metrics(record, job.lengths_m, extra)
            write_sequence_folder(directory / "after", folder.name, record, metrics)
    atomic_write_text(directory / DONE_FILE, json.dumps(job.to_dict(), indent=2) + "\n")
    if job.kind != "transfer":
        _drop_resume_state(directory, folders)
    return directory


def _drop_resume_state(directory: Path, folders: Sequence[Path]) -> None:
    """A finished job needs no resume state: remove ``state/`` and the learners of all but the
    last sequence (the final model stays), ~50 MB each at the shipped size; the buffers,
    trajectories, logs and metrics stay. Called after ``done.json`` is written, so a kill in
    between leaves a finished job with a little more on disk, never a broken one."""
    from covio.online import Learner
    from covio.runs.adapt import STATE_DIR

    shutil.rmtree(directory / STATE_DIR, ignore_errors=True)
    for folder in folders[:-1]:
        (folder / Learner.STATE_FILE).unlink(missing_ok=True)


def _run_job_worker(job_data: dict[str, Any], out: str) -> str:
    """Entry point of a worker process (spawned)."""
    from covio.accel import tune_allocator

    tune_allocator()
    return str(run_job(Job.from_dict(job_data), out))


# ---------------------------------------------------------------- the experiment
def _check_or_write(out: Path, spec: ExperimentSpec) -> None:
    path = out / "experiment.json"
    check_or_write_json(
        path,
        spec.to_dict(),
        read_json_object(path) if path.is_file() else None,
        f"{out}: holds an experiment with a different",
        "; use the same spec to continue it, or a new --out",
    )


def run_experiment(
    spec: ExperimentSpec,
    out: str | Path,
    *,
    jobs: int = 1,
    only: Sequence[str] | None = None,
    on_job: Callable[[Job, str], None] | None = None,
) -> list[SeedTable] | None:
    """Run the jobs that are not done yet (``only``: just those names), ``jobs`` at once, then
    write the tables (all jobs done) and return them (``None`` while jobs are missing)."""

    def each(_: ExperimentSpec, job: Job, status: str) -> None:
        if on_job is not None:
            on_job(job, status)

    return run_experiments([(spec, out, only)], jobs=jobs, on_job=each)[0]


def run_experiments(
    experiments: Sequence[tuple[ExperimentSpec, str | Path, Sequence[str] | None]],
    *,
    jobs: int = 1,
    on_job: Callable[[ExperimentSpec, Job, str], None] | None = None,
) -> list[list[SeedTable] | None]:
    """:func:`run_experiment` for several experiments (a suite) at once: ``(spec, out, only)``
    each; their jobs share one pool of ``jobs`` processes, so that no worker idles at the end of
    one experiment while another has jobs left. Returns each experiment's tables (or ``None``)."""
    todo: list[tuple[ExperimentSpec, Path, Job]] = []
    for spec, out, only in experiments:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        _check_or_write(out, spec)
        selected = spec.jobs()
        if only is not None:
            names = {job.name for job in selected}
            unknown = sorted(set(only) - names)
            if unknown:
                raise ValueError(f"no job named {unknown}; jobs: {sorted(names)}")
            selected = [job for job in selected if job.name in set(only)]
        for job in selected:
            if not job_done(out, job):
                todo.append((spec, out, job))
            elif on_job is not None:
                on_job(spec, job, "done before")
    if jobs <= 1:
        for spec, out, job in todo:
            run_job(job, out)
            if on_job is not None:
                on_job(spec, job, "done")
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {
                pool.submit(_run_job_worker, job.to_dict(), str(out)): (spec, job)
                for spec, out, job in todo
            }
            for future in as_completed(futures):
                future.result()
                if on_job is not None:
                    on_job(*futures[future], "done")
    return [
        collect_tables(spec, out) if all(job_done(out, j) for j in spec.jobs()) else None
        for spec, out, _ in experiments
    ]


def job_commands(spec_argument: str, out: str | Path, spec: ExperimentSpec) -> list[str]:
    """One shell command per job (for a scheduler); then ``--tables-only`` collects."""
    import shlex

    return [
        f"covio experiment {shlex.quote(spec_argument)} --out {shlex.quote(str(out))} "
        f"--job {shlex.quote(job.name)}"
        for job in spec.jobs()
    ]


# ---------------------------------------------------------------- tables
def _metrics(folder: Path) -> dict[str, Any]:
    return read_json_object(folder / "metrics.json")


def _number(metrics: Mapping[str, Any], key: str) -> float:
    value = metrics.get(key)
    return float(value) if isinstance(value, (int, float)) else float("nan")


def _sequence_folders(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.is_dir() and re.match(r"\d\d_", p.name))


def sequence_labels(spec: ExperimentSpec) -> list[str]:
    """Column labels of the spec's sequences, the same for every seed: the domain of a
    ``synth:`` spec, the folder name of a path (numbered where they repeat)."""
    from covio.specs import parse_synthetic_spec, safe_name

    labels = []
    for sequence in spec.sequences:
        if sequence.startswith("synth:"):
            labels.append(parse_synthetic_spec(sequence).domain)
        else:
            labels.append(safe_name(Path(sequence).name or sequence))
    return [
        f"{label} ({labels[: k + 1].count(label)})" if labels.count(label) > 1 else label
        for k, label in enumerate(labels)
    ]


def _continual_cells(spec: ExperimentSpec, directory: Path) -> tuple[list[str], list[float]]:
    """Column labels and the values of one continual job."""
    online = [_metrics(f) for f in _sequence_folders(directory)]
    after_dir = directory / "after"
    after = [_metrics(f) for f in _sequence_folders(after_dir)] if after_dir.is_dir() else []
    names = sequence_labels(spec)
    if len(names) != len(online):  # a path spec that holds several sequences (a KITTI root)
        names = [str(m["sequence"]) for m in online]
    columns: list[str] = []
    values: list[float] = []
    for key, unit in (("t_err_percent", "t_err"), ("r_err_deg_per_100m", "r_err")):
        for name, metrics in zip(names, online, strict=True):
            columns.append(f"{unit} {name} (online)")
            values.append(_number(metrics, key))
        for name, metrics in zip(names, after, strict=False):
            columns.append(f"{unit} {name} (after all)")
            values.append(_number(metrics, key))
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


def collect_tables(spec: ExperimentSpec, out: str | Path) -> list[SeedTable]:
    """Build the tables from the jobs' files (every job must be done) and write them:
    ``tables/<name>.{md,json,png}`` (one per metric family) and ``report.html``."""
    out = Path(out)
    jobs = spec.jobs()
    missing = [job.name for job in jobs if not job_done(out, job)]
    if missing:
        raise ValueError(f"{out}: {len(missing)} job(s) not done yet: {', '.join(missing[:5])}")
    rows = tuple(v.name for v in spec.variants)
    cells: dict[tuple[str, int], dict[str, float]] = {}
    order: list[str] = []
    for job in jobs:
        directory = _job_dir(out, job)
        if job.kind == "transfer":
            columns, values = _transfer_cells(spec, directory)
        else:
            columns, values = _continual_cells(spec, directory)
        cells[(job.variant, job.seed)] = dict(zip(columns, values, strict=True))
        order += [c for c in columns if c not in order]
    groups: dict[str, list[str]] = {}
    for column in order:
        family = column.split(" ")[0]
        key = {"t_err": "t_err", "r_err": "r_err", "FWT": "transfer", "BWT": "transfer"}.get(
            family, "quality"
        )
        groups.setdefault(key, []).append(column)
    units = {
        "t_err": "t_err in %",
        "r_err": "r_err in deg/100 m",
        "quality": "AQ, RQ: 1 − mean error / (100 % or 180°); RQ > 0: no forgetting",
        "transfer": "percentage points (t_err) / deg per 100 m (r_err); positive is good",
    }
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
    ]
    atomic_write_text(out / "report.html", experiment_page(spec.name, description, tables))
    return tables
