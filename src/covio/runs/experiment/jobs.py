"""Running an experiment: one job (:func:`run_job`: adapt online, then the final model frozen on
the earlier sequences; or one transfer matrix), the jobs of one or several experiments in one
pool of processes (:func:`run_experiments`), and the shell commands for a scheduler."""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from covio.evaluation.rundir import read_json_object
from covio.evaluation.tables import SeedTable
from covio.io import atomic_write_text, check_or_write_json
from covio.runs.experiment.collect import collect_tables
from covio.runs.experiment.layout import DONE_FILE, SPEC_FILE, job_dir, job_done
from covio.runs.experiment.spec import ExperimentSpec, Job, SpecError

__all__ = ["job_commands", "run_experiment", "run_experiments", "run_job"]


def run_job(job: Job, out: str | Path, *, progress: bool = False) -> Path:
    """Run (or resume, or skip when done) one job; returns its directory."""
    import torch

    from covio.runs.adapt import AdaptRun, learner_metrics
    from covio.runs.record import sequence_metrics, write_sequence_folder
    from covio.runs.sequence import run_learner_on
    from covio.runs.transfer import transfer_matrix

    directory = job_dir(Path(out), job)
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
        final.consolidate()  # with a generalizer, the model a deployment hands on
        frozen = Learner(
            final.nets, dataclasses.replace(job.online, adapt=False), experts=final.experts
        )
        opened = run.open(final.nets.config.height, final.nets.config.width)
        for folder, (name, sequence) in zip(folders[:-1], opened[:-1], strict=True):
            record = run_learner_on(frozen, sequence, name)
            extra = {**learner_metrics(final), "frozen_after_all": True}  # the final model's
            if frozen.expert_used is not None:  # ``experts``: which deployment's weights ran
                extra["expert"], extra["expert_similarity"] = frozen.expert_used
            metrics = sequence_metrics(record, job.lengths_m, extra)
            write_sequence_folder(directory / "after", folder.name, record, metrics)
    done = {**job.to_dict(), "provenance": _provenance(job.checkpoint)}
    atomic_write_text(directory / DONE_FILE, json.dumps(done, indent=2) + "\n")
    if job.kind != "transfer":
        _drop_resume_state(directory, folders)
    return directory


def _provenance(checkpoint: str) -> dict[str, Any]:
    """:func:`covio.provenance.provenance` of the job's model (without the model where the
    checkpoint is not a file or folder that can be hashed)."""
    from covio.provenance import provenance

    try:
        return provenance(checkpoint)
    except OSError:
        return provenance()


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
    path = out / SPEC_FILE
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
                raise SpecError(f"no job named {unknown}; jobs: {sorted(names)}")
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
