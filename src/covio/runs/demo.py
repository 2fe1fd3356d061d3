"""The demo experiment (``covio demo``): a source model on two synthetic target domains in
sequence, without and with online adaptation, and what each final model retains.

The source model runs on the target domains one after the other, once per mode:

* ``only-source``: no adaptation;
* ``no-replay``: online adaptation of the current frame only (b = 1, c update cycles);
* ``covio``: online adaptation with replay (b = 3, c update cycles): by default the
  synchronous learner's default that retains (:mod:`covio.online.defaults`: N = 25 centred
  reservoir, current share 3/4, a slow generalizer, the deployments as experts); with
  ``DemoSettings.paper_settings`` the paper's CoVIO (the diversity buffer, N = 100).

Every mode gives each pose the IMU's distance as its length by default (the paper's PoseNet
length with ``paper_settings``), so that the modes compare like with like.

The adapting modes carry their weights, optimiser and buffer from the first domain to the
second. Afterwards each final model is evaluated, frozen, on the first domain again
(retention; with experts, the frozen model takes the expert whose look is nearest, as the
experiments' after-all rows do). Errors are the KITTI t_err (%) and r_err (deg/100 m) over
short segments (:data:`LENGTHS_M`). Writes ``OUT/results.md``, ``OUT/results.json``,
``OUT/trajectory_<domain>.png`` and a run directory per mode under ``OUT/runs/<mode>/`` in the
layout of :mod:`covio.runs` (``covio report OUT/runs/covio`` renders one; the retention run is
``NN_<first domain>_after_all``).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from covio.accel import Precision
from covio.data.frame import FrameList
from covio.io import atomic_write_text
from covio.models.bundle import Networks
from covio.online import Learner, OnlineConfig
from covio.online.defaults import retention_online_config
from covio.provenance import provenance
from covio.runs.adapt import learner_metrics
from covio.runs.record import SequenceRecord, sequence_metrics, write_sequence_folder
from covio.runs.sequence import run_learner_on

__all__ = ["LENGTHS_M", "MODES", "DemoSettings", "demo_configs", "run_demo"]

MODES = ("only-source", "no-replay", "covio")
LENGTHS_M = (10.0, 20.0, 30.0, 40.0)


@dataclass(frozen=True)
class DemoSettings:
    """What the demo runs (defaults: ``covio demo``'s).

    Attributes:
        domains: the target domains, in order (the first is also the retention test).
        frames: frames per domain (rendered at the model's resolution, 10 Hz).
        seed: rendering seed of the first domain (+1 for each next one).
        update_cycles: ``c`` of the adapting modes.
        modes: which of :data:`MODES` to run.
        precision: of the networks' passes (see :mod:`covio.accel`).
        paper_settings: the paper's learner and pose length instead of
            :mod:`covio.online.defaults`'.
    """

    domains: tuple[str, ...] = ("night_city", "forest_road")
    frames: int = 80
    seed: int = 1
    update_cycles: int = 5
    modes: tuple[str, ...] = MODES
    precision: Precision = "fp32"
    lengths_m: tuple[float, ...] = field(default=LENGTHS_M)
    paper_settings: bool = False

    def __post_init__(self) -> None:
        unknown = sorted(set(self.modes) - set(MODES))
        if unknown:
            raise ValueError(f"modes: unknown {unknown}; choose from {list(MODES)}")
        if len(self.domains) < 1:
            raise ValueError("domains: at least one target domain")
        if self.frames < 3:
            raise ValueError(f"frames must be >= 3, got {self.frames}")


def demo_configs(settings: DemoSettings) -> dict[str, OnlineConfig]:
    """The learner settings of each mode."""
    precision, cycles = settings.precision, settings.update_cycles
    configs = {
        "only-source": OnlineConfig(adapt=False, precision=precision),
        "no-replay": OnlineConfig(batch_size=1, update_cycles=cycles, precision=precision),
        "covio": OnlineConfig(batch_size=3, update_cycles=cycles, precision=precision),
    }
    if settings.paper_settings:
        return configs
    return {mode: retention_online_config(config, mode) for mode, config in configs.items()}


def _cell(metrics: dict[str, Any]) -> list[float] | None:
    t, r = metrics.get("t_err_percent"), metrics.get("r_err_deg_per_100m")
    return None if t is None or r is None else [float(t), float(r)]


def _table(results: dict[str, dict[str, Any]], columns: list[str]) -> str:
    lines = [
        "| mode | " + " | ".join(f"{c} t_err % / r_err °/100m" for c in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for mode, rows in results.items():
        cells = []
        for c in columns:
            value = rows.get(c)
            cells.append(f"{value[0]:.2f} / {value[1]:.2f}" if isinstance(value, list) else "n/a")
        lines.append(f"| {mode} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_demo(
    source: Networks,
    out: str | Path,
    settings: DemoSettings = DemoSettings(),
    *,
    source_name: str = "source",
    model_file: str | Path | None = None,
    device: str | torch.device | None = None,
    progress: bool = False,
    on_mode: Callable[[str, float], None] | None = None,
) -> dict[str, Any]:
    """Run the demo (module docstring) and write its outputs under ``out``; returns the
    summary that ``results.json`` holds (``results[mode][column] = [t_err, r_err]``, ``None``
    without a segment), with :func:`covio.provenance.provenance` of ``model_file`` (the
    model's file or folder, or ``"shipped"``) under ``"provenance"``. ``on_mode(mode,
    seconds)`` after each mode."""
    from covio.evaluation.plots import save_figure, trajectory_figure
    from covio.synth import SyntheticSequence

    out = Path(out)
    start = time.perf_counter()
    stamp = provenance(model_file)  # the code as it was when the run started
    h, w = source.config.height, source.config.width
    targets = []
    for offset, domain in enumerate(settings.domains):
        seq = SyntheticSequence(domain, settings.frames, h, w, settings.seed + offset)
        frames = FrameList(list(seq), name=f"{domain}_s{settings.seed + offset}", domain=domain)
        targets.append((frames.name, frames))
    configs = demo_configs(settings)
    lengths = settings.lengths_m
    first_name, first_frames = targets[0]
    retention = f"{first_name} after all"
    results: dict[str, dict[str, Any]] = {}
    records: dict[str, dict[str, SequenceRecord]] = {}
    for mode in settings.modes:
        t0 = time.perf_counter()
        learner = Learner(copy.deepcopy(source), configs[mode], device=device)
        records[mode] = {}
        rows: dict[str, Any] = {}
        run_dir = out / "runs" / mode
        for index, (name, frames) in enumerate(targets):
            record = run_learner_on(learner, frames, name, progress=progress)
            records[mode][name] = record
            metrics = sequence_metrics(
                record,
                lengths,
                {"mode": mode, "position": index, **learner_metrics(learner, record)},
            )
            write_sequence_folder(run_dir, f"{index:02d}_{name}", record, metrics)
            rows[name] = _cell(metrics)
        # Retention: the final model, frozen, on the first domain again.
        frozen_config = dataclasses.replace(configs[mode], adapt=False)
        frozen = Learner(learner.nets, frozen_config, device=device, experts=learner.experts)
        again = run_learner_on(frozen, first_frames, first_name)
        metrics = sequence_metrics(again, lengths, {"mode": mode, "retention": True})
        write_sequence_folder(run_dir, f"{len(targets):02d}_{first_name}_after_all", again, metrics)
        rows[retention] = _cell(metrics)
        rows["seconds"] = time.perf_counter() - t0
        results[mode] = rows
        if on_mode is not None:
            on_mode(mode, rows["seconds"])

    columns = [name for name, _ in targets] + [retention]
    table = _table(results, columns)
    for name, frames in targets:
        by_mode = {mode: records[mode][name].trajectories() for mode in records}
        ground_truth = next(iter(by_mode.values()))[1]
        figure = trajectory_figure(
            ground_truth,
            {mode: estimate for mode, (estimate, _) in by_mode.items()},
            title=f"{name} ({len(frames)} frames)",
        )
        save_figure(figure, out / f"trajectory_{name}.png")
    summary = {
        "model": source_name,
        "resolution": [w, h],
        "frames_per_domain": settings.frames,
        "lengths_m": list(lengths),
        "results": results,
        "table": table,
        "seconds": time.perf_counter() - start,
        "provenance": stamp,
    }
    atomic_write_text(out / "results.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out / "results.md", table + "\n")
    return summary
