"""The transfer matrix of the paper's Table 1 (``covio transfer``) with the online learner."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from covio.data.frame import Sequence
from covio.evaluation.continual import TransferMatrix, build_transfer_matrix
from covio.evaluation.errors import EvaluationError
from covio.evaluation.kitti import DEFAULT_LENGTHS_M
from covio.models.checkpoint import load_checkpoint
from covio.online import Learner, OnlineConfig
from covio.runs.adapt import learner_metrics
from covio.runs.record import SequenceRecord, sequence_metrics, write_sequence_folder
from covio.runs.sequence import run_learner_on
from covio.specs import open_sequences

__all__ = ["transfer_matrix"]


def transfer_matrix(
    checkpoint: str | Path,
    specs: list[str],
    config: OnlineConfig,
    out_dir: str | Path,
    *,
    lengths_m: tuple[float, ...] = DEFAULT_LENGTHS_M,
    format: str | None = None,
    source_options: Mapping[str, Any] | None = None,
    skip_bad_frames: bool = False,
    progress: bool = False,
    device: str | torch.device | None = None,
) -> TransferMatrix:
    """The paper's Table 1 with this learner (:func:`covio.evaluation.build_transfer_matrix`).

    ``adapt(name)``: the learner (weights, optimiser and buffer carried along) adapts online on
    the sequence; its online errors fill the cell and the run is written to
    ``out_dir/NN_adapt_<name>`` (the sequence-folder layout of :mod:`covio.runs`).
    With a generalizer (``config.generalizer_rate``) each adaptation ends by handing it on
    (:func:`covio.runs.sequence.run_learner_on`). ``evaluate(name)``: the current weights, frozen
    (only-source mode), on the sequence. Writes
    ``out_dir/transfer.{md,json,png}`` and returns the matrix.
    """
    out = Path(out_dir)
    nets = load_checkpoint(checkpoint)
    opened: dict[str, Sequence] = dict(
        open_sequences(specs, nets.config.height, nets.config.width, format, source_options)
    )
    learner = Learner(nets, config, device=device)
    frozen = Learner(  # with ``experts``, it chooses among the learner's per sequence
        nets, dataclasses.replace(config, adapt=False), device=device, experts=learner.experts
    )
    steps = [0]

    def errors(record: SequenceRecord, metrics: Mapping[str, Any]) -> tuple[float, float]:
        if metrics.get("t_err_percent") is None:
            raise EvaluationError(f"{record.name}: no ground truth or no segment of {lengths_m} m")
        return float(metrics["t_err_percent"]), float(metrics["r_err_deg_per_100m"])

    def run(on: Learner, name: str) -> tuple[SequenceRecord, dict[str, Any]]:
        record = run_learner_on(
            on, opened[name], name, skip_bad_frames=skip_bad_frames, progress=progress
        )
        return record, sequence_metrics(record, lengths_m, learner_metrics(on, record))

    def adapt(name: str) -> tuple[float, float]:
        record, metrics = run(learner, name)
        write_sequence_folder(out, f"{steps[0]:02d}_adapt_{name}", record, metrics)
        steps[0] += 1
        return errors(record, metrics)

    def evaluate(name: str) -> tuple[float, float]:
        return errors(*run(frozen, name))

    matrix = build_transfer_matrix(list(opened), adapt, evaluate)
    matrix.save(out)
    return matrix
