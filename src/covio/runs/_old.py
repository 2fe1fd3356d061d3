"""Continual state across deployments: ``covio adapt`` as a library (resumable runs).

A run adapts one set of networks online over several sequences in order, carrying the decoder
weights, the Adam state and the replay buffer from one sequence to the next.

Run directory layout (every file written atomically)::

    RUN/
      run.json                  checkpoint, learner configuration and the sequence specs: a
                                re-run must name the same ones (it then resumes)
      state/current.json        names the live state generation, the sequence being run, the
                                next frame and the finished sequences
      state/gen-NNNNNN/         learner.pt (decoders, optimiser, random state, gate, triplet
                                history, trajectory and log so far) and buffer/ (the replay
                                buffer, see covio.replay)
      NN_<name>/                per finished sequence (NN its position in the run):
        trajectory_kitti.txt    the estimate (T_world_cam per frame, anchored at the ground
        trajectory_tum.txt      truth's first pose when there is one), KITTI and TUM formats
        gt_kitti.txt, gt_tum.txt  ground truth where the source has it
        log.csv                 per frame: losses, seconds, buffer size, added/evicted, skipped
        metrics.json            KITTI t_err/r_err (with the run's segment lengths), frames,
                                seconds per frame, buffer size, updates
        weights/                covio checkpoint of the networks after this sequence
        buffer/                 the replay buffer after this sequence

A state generation is committed by writing it completely, then replacing ``current.json``
(atomic rename), then deleting older generations, so killing the process at any moment leaves
a state to resume from; it is written every ``save_every`` frames and after each sequence. A
resumed run gives the same numbers as an uninterrupted one (all random state is saved).

Sequence specs (``covio adapt SEQ ...``):

* ``synth:DOMAIN[:seed=S][:frames=N]`` a built-in synthetic domain (default seed 0, 200
  frames), rendered at the networks' resolution;
* any path that :func:`covio.data.open_source` reads (KITTI, EuRoC, folder, bag, Cityscapes,
  RobotCar), resized to the networks' resolution; a path holding several sequences (a KITTI
  root) adds all of them in order.
"""

from __future__ import annotations

import dataclasses
import io
import json
import re
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.data.frame import Sequence
from covio.evaluation.errors import EvaluationError
from covio.evaluation.kitti import DEFAULT_LENGTHS_M, KittiSummary, kitti_errors
from covio.evaluation.rundir import RUN_FILE, write_run_sequence
from covio.evaluation.trajectory import Trajectory
from covio.io import atomic_write_bytes, atomic_write_text
from covio.models.bundle import Networks
from covio.models.checkpoint import load_checkpoint, save_checkpoint
from covio.online import Learner, OnlineConfig, StepResult
from covio.replay import ReplayBuffer

__all__ = [
    "AdaptRun",
    "SequenceOutcome",
    "SequenceSpec",
    "errors_of",
    "open_sequences",
    "parse_synthetic_spec",
    "run_learner_on",
]

STATE_DIR = "state"
CURRENT_FILE = "current.json"


@dataclass(frozen=True)
class SequenceSpec:
    """A parsed ``synth:`` spec."""

    domain: str
    seed: int = 0
    frames: int = 200

    @property
    def name(self) -> str:
        return f"{self.domain}_s{self.seed}"


def parse_synthetic_spec(spec: str) -> SequenceSpec:
    """``synth:DOMAIN[:seed=S][:frames=N]`` → :class:`SequenceSpec` (ValueError if malformed)."""
    parts = spec.split(":")
    if parts[0] != "synth" or len(parts) < 2 or not parts[1]:
        raise ValueError(f"{spec!r}: expected synth:DOMAIN[:seed=S][:frames=N]")
    values: dict[str, int] = {}
    for part in parts[2:]:
        key, sep, value = part.partition("=")
        if not sep or key not in ("seed", "frames") or not value.lstrip("-").isdigit():
            raise ValueError(f"{spec!r}: bad option {part!r} (seed=S or frames=N)")
        values[key] = int(value)
    return SequenceSpec(parts[1], **values)


def open_sequences(
    spec: str,
    height: int,
    width: int,
    format: str | None = None,
    source_options: Mapping[str, Any] | None = None,
) -> list[tuple[str, Sequence]]:
    """The ``(name, sequence)`` pairs a spec names, at ``height × width`` (see module doc)."""
    if spec.startswith("synth:"):
        from covio.synth import SyntheticSequence

        parsed = parse_synthetic_spec(spec)
        return [
            (
                parsed.name,
                SyntheticSequence(parsed.domain, parsed.frames, height, width, parsed.seed),
            )
        ]
    from covio.data.sources import open_source

    opened = open_source(spec, format, height=height, width=width, **dict(source_options or {}))
    sequences = opened if isinstance(opened, list) else [opened]
    return [(re.sub(r"[^A-Za-z0-9_.-]+", "_", s.name), s) for s in sequences]


# ---------------------------------------------------------------- one sequence
@dataclass
class SequenceOutcome:
    """The result of running a learner over one sequence.

    Attributes:
        name: the sequence name.
        estimate: ``T_world_cam`` per frame (anchored at the ground truth's first pose if any).
        ground_truth: the sequence's ground truth, or ``None``.
        rows: the per-frame log rows (:meth:`covio.online.StepResult.log_row`).
        seconds: wall time of the whole sequence.
    """

    name: str
    estimate: Trajectory
    ground_truth: Trajectory | None
    rows: list[dict[str, float]]
    seconds: float

    def errors(self, lengths_m: tuple[float, ...] = DEFAULT_LENGTHS_M) -> KittiSummary | None:
        """KITTI errors against the ground truth (``None`` without ground truth or segments)."""
        return errors_of(self.ground_truth, self.estimate, lengths_m)

    def log_columns(self) -> dict[str, np.ndarray]:
        return {
            c: np.array([r[c] for r in self.rows], dtype=np.float64) for c in StepResult.LOG_COLUMNS
        }

    def write(self, run_dir: Path, folder: str, metrics: Mapping[str, object]) -> Path:
        """Write trajectories (KITTI and TUM), ground truth, log and metrics into
        ``run_dir/folder``."""
        write_run_sequence(
            run_dir, folder, self.estimate, self.ground_truth, "kitti", metrics, self.log_columns()
        )
        return write_run_sequence(run_dir, folder, self.estimate, self.ground_truth, "tum")


def errors_of(
    ground_truth: Trajectory | None, estimate: Trajectory, lengths_m: tuple[float, ...]
) -> KittiSummary | None:
    """KITTI t_err/r_err, or ``None`` without ground truth or without a full segment."""
    if ground_truth is None:
        return None
    try:
        return kitti_errors(ground_truth, estimate, lengths_m).overall
    except EvaluationError:
        return None


def _ground_truth(sequence: Sequence) -> np.ndarray | None:
    poses = getattr(sequence, "poses", None)
    if isinstance(poses, np.ndarray) and poses.shape == (len(sequence), 4, 4):
        return poses.astype(np.float64)
    return None


def _outcome(
    name: str,
    sequence: Sequence,
    poses: list[np.ndarray],
    timestamps: list[float],
    rows: list[dict[str, float]],
    seconds: float,
    gt_poses: list[np.ndarray | None],
) -> SequenceOutcome:
    estimate = np.stack(poses)
    gt = None
    if gt_poses and all(p is not None for p in gt_poses):
        gt = np.stack([np.asarray(p, dtype=np.float64) for p in gt_poses])
        estimate = gt[0] @ estimate  # anchor: the estimate starts at the ground truth's pose
    stamps = np.asarray(timestamps, dtype=np.float64)
    return SequenceOutcome(
        name,
        Trajectory(estimate, stamps),
        None if gt is None else Trajectory(gt, stamps),
        rows,
        seconds,
    )


def run_learner_on(
    learner: Learner,
    sequence: Sequence,
    name: str,
    *,
    progress: bool = False,
    on_step: Callable[[StepResult], None] | None = None,
) -> SequenceOutcome:
    """Run ``learner`` over a whole sequence from its start (no resumable state)."""
    from tqdm import tqdm

    learner.begin_sequence(name)
    poses, stamps, rows, gts = [], [], [], []
    start = time.perf_counter()
    bar = tqdm(total=len(sequence), desc=name, disable=not progress, leave=False)
    for index in range(len(sequence)):
        frame = sequence[index]
        result = learner.step(frame, index)
        poses.append(result.T_world_cam)
        stamps.append(frame.timestamp_s)
        gts.append(frame.pose)
        rows.append(result.log_row())
        bar.update(1)
        if result.adapted:
            bar.set_postfix(loss=f"{result.losses['loss']:.4f}", buffer=result.buffer_size)
        if on_step is not None:
            on_step(result)
    bar.close()
    return _outcome(name, sequence, poses, stamps, rows, time.perf_counter() - start, gts)


# ---------------------------------------------------------------- resumable runs
class AdaptRun:
    """A resumable ``covio adapt`` run (layout in the module docstring).

    Args:
        run_dir: the run directory (created).
        checkpoint: the source model (any format :func:`covio.models.load_checkpoint` reads).
        specs: sequence specs, in order.
        config: the learner's settings.
        device: where the learner runs (``"auto"``, ``"cpu"``, ``"cuda:N"``; default: the
            CPU). Not part of the run's description: a run may resume on another device.
        save_every: commit the state every this many frames (and after each sequence).
        lengths_m: KITTI segment lengths of the metrics (short sequences need short ones).
        save_weights: write ``weights/`` per sequence.
        format, source_options: passed to :func:`open_sequences` for path specs.
    """

    def __init__(
        self,
        run_dir: str | Path,
        checkpoint: str | Path,
        specs: list[str],
        config: OnlineConfig | None = None,
        *,
        device: str | torch.device | None = None,
        save_every: int = 25,
        lengths_m: tuple[float, ...] = DEFAULT_LENGTHS_M,
        save_weights: bool = True,
        format: str | None = None,
        source_options: Mapping[str, Any] | None = None,
    ) -> None:
        if not specs:
            raise ValueError("no sequence given")
        if save_every < 1:
            raise ValueError(f"save_every must be >= 1, got {save_every}")
        self.run_dir = Path(run_dir)
        self.checkpoint = Path(checkpoint)
        self.specs = list(specs)
        self.config = config if config is not None else OnlineConfig()
        self.device = device
        self.save_every = save_every
        self.lengths_m = tuple(float(x) for x in lengths_m)
        self.save_weights = save_weights
        self.format = format
        self.source_options = dict(source_options or {})

    # --- the run description ------------------------------------------------------------------
    def description(self) -> dict[str, Any]:
        return {
            "checkpoint": str(self.checkpoint),
            "sequences": self.specs,
            "online": self.config.to_dict(),
            "lengths_m": list(self.lengths_m),
            "format": self.format,
            "source_options": self.source_options,
        }

    def _check_or_write_description(self) -> None:
        path = self.run_dir / RUN_FILE
        ours = json.loads(json.dumps(self.description()))
        if path.is_file():
            stored = json.loads(path.read_text())
            if stored != ours:
                changed = sorted(k for k in set(stored) | set(ours) if stored.get(k) != ours.get(k))
                raise ValueError(
                    f"{self.run_dir}: holds a run with a different {', '.join(changed)}; "
                    "re-run the same command to resume, or use a new run directory"
                )
        else:
            atomic_write_text(path, json.dumps(ours, indent=2) + "\n")

    # --- state --------------------------------------------------------------------------------
    def _current(self) -> dict[str, Any] | None:
        path = self.run_dir / STATE_DIR / CURRENT_FILE
        return json.loads(path.read_text()) if path.is_file() else None

    def _commit(
        self,
        learner: Learner,
        sequence_index: int,
        next_frame: int,
        partial: dict[str, Any] | None,
        finished: list[str],
    ) -> None:
        state_dir = self.run_dir / STATE_DIR
        current = self._current()
        generation = 0 if current is None else int(current["generation"]) + 1
        gen_dir = state_dir / f"gen-{generation:06d}"
        if gen_dir.exists():
            shutil.rmtree(gen_dir)
        learner.buffer.save(gen_dir / "buffer")
        data = io.BytesIO()
        torch.save({"learner": learner.state_dict(), "partial": partial}, data)
        atomic_write_bytes(gen_dir / "learner.pt", data.getvalue())
        atomic_write_text(
            state_dir / CURRENT_FILE,
            json.dumps(
                {
                    "generation": generation,
                    "sequence": sequence_index,
                    "next_frame": next_frame,
                    "finished": finished,
                },
                indent=2,
            )
            + "\n",
        )
        for old in state_dir.glob("gen-*"):
            if old != gen_dir:
                shutil.rmtree(old, ignore_errors=True)

    # --- running ------------------------------------------------------------------------------
    def run(
        self,
        *,
        progress: bool = True,
        on_sequence: Callable[[str, SequenceOutcome], None] | None = None,
    ) -> list[Path]:
        """Run (or resume) every sequence; returns the sequence folders (finished ones too)."""
        from tqdm import tqdm

        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._check_or_write_description()
        nets: Networks = load_checkpoint(self.checkpoint)
        h, w = nets.config.height, nets.config.width
        opened: list[tuple[str, Sequence]] = []
        for spec in self.specs:
            opened.extend(open_sequences(spec, h, w, self.format, self.source_options))
        folders = [f"{i:02d}_{name}" for i, (name, _) in enumerate(opened)]
        current = self._current()
        buffer = None
        partial: dict[str, Any] | None = None
        start_sequence, next_frame, finished = 0, 0, []
        stored: dict[str, Any] | None = None
        if current is not None:
            gen_dir = self.run_dir / STATE_DIR / f"gen-{int(current['generation']):06d}"
            buffer = ReplayBuffer.load(gen_dir / "buffer", attach=False)
            stored = torch.load(gen_dir / "learner.pt", map_location="cpu", weights_only=False)
            start_sequence = int(current["sequence"])
            next_frame = int(current["next_frame"])
            finished = list(current["finished"])
            partial = stored["partial"]
        learner = Learner(nets, self.config, buffer, device=self.device)
        if stored is not None:
            previous = None
            if next_frame > 0 and start_sequence < len(opened):
                previous = opened[start_sequence][1][next_frame - 1]
            learner.load_state_dict(stored["learner"], previous)
        for index in range(start_sequence, len(opened)):
            name, sequence = opened[index]
            if index != start_sequence or partial is None or next_frame == 0:
                learner.begin_sequence(name)
                partial = {"poses": [], "stamps": [], "rows": [], "gt": [], "seconds": 0.0}
                next_frame = 0
            bar = tqdm(
                total=len(sequence),
                initial=next_frame,
                desc=name,
                disable=not progress,
                dynamic_ncols=True,
            )
            running = None
            chunk_start = time.perf_counter()
            for frame_index in range(next_frame, len(sequence)):
                frame = sequence[frame_index]
                result = learner.step(frame, frame_index)
                partial["poses"].append(result.T_world_cam)
                partial["stamps"].append(frame.timestamp_s)
                partial["rows"].append(result.log_row())
                partial["gt"].append(frame.pose)
                if result.adapted:
                    loss = result.losses["loss"]
                    running = loss if running is None else 0.9 * running + 0.1 * loss
                bar.update(1)
                bar.set_postfix(
                    loss="-" if running is None else f"{running:.4f}",
                    buffer=len(learner.buffer),
                )
                done = frame_index + 1
                if done % self.save_every == 0 and done < len(sequence):
                    partial["seconds"] += time.perf_counter() - chunk_start
                    chunk_start = time.perf_counter()
                    self._commit(learner, index, done, partial, finished)
            bar.close()
            partial["seconds"] += time.perf_counter() - chunk_start
            outcome = _outcome(
                name,
                sequence,
                partial["poses"],
                partial["stamps"],
                partial["rows"],
                partial["seconds"],
                partial["gt"],
            )
            self._write_sequence(learner, outcome, folders[index], index)
            finished.append(folders[index])
            partial = None
            self._commit(learner, index + 1, 0, None, finished)
            if on_sequence is not None:
                on_sequence(folders[index], outcome)
        return [self.run_dir / f for f in folders]

    def _write_sequence(
        self, learner: Learner, outcome: SequenceOutcome, folder: str, index: int
    ) -> None:
        rows = outcome.rows
        kept = [r for r in rows if r["kept"]]
        summary = outcome.errors(self.lengths_m)
        metrics: dict[str, object] = {
            "sequence": outcome.name,
            "position": index,
            "frames": len(rows),
            "kept_frames": len(kept),
            "adapted_frames": int(sum(r["adapted"] for r in rows)),
            "seconds": outcome.seconds,
            "seconds_per_frame": outcome.seconds / max(len(rows), 1),
            "buffer_size": len(learner.buffer),
            "optimizer_updates": learner.updates,
            "nonfinite_updates": learner.nonfinite_updates,
            "lengths_m": list(self.lengths_m),
        }
        if summary is not None:
            metrics.update(dataclasses.asdict(summary))
        directory = outcome.write(self.run_dir, folder, metrics)
        if self.save_weights:
            save_checkpoint(
                learner.nets,
                directory / "weights",
                metadata={"run": str(self.run_dir), "after_sequence": folder},
            )
        buffer_dir = directory / "buffer"
        if buffer_dir.exists():
            shutil.rmtree(buffer_dir)
        learner.buffer.save(buffer_dir)


# ---------------------------------------------------------------- transfer matrix
def transfer_matrix(
    checkpoint: str | Path,
    specs: list[str],
    config: OnlineConfig,
    out_dir: str | Path,
    *,
    lengths_m: tuple[float, ...] = DEFAULT_LENGTHS_M,
    format: str | None = None,
    source_options: Mapping[str, Any] | None = None,
    progress: bool = False,
    device: str | torch.device | None = None,
) -> Any:
    """The paper's Table 1 with this learner
    (:func:`covio.evaluation.continual.build_transfer_matrix`).

    ``adapt(name)``: the learner (weights, optimiser and buffer carried along) adapts online on
    the sequence; its online errors fill the cell and the run is written to
    ``out_dir/NN_adapt_<name>``. ``evaluate(name)``: the current weights, frozen (only-source
    mode), on the sequence. Writes ``out_dir/transfer.{md,json,png}`` and returns the
    :class:`~covio.evaluation.continual.TransferMatrix`.
    """
    from covio.evaluation.continual import build_transfer_matrix

    out = Path(out_dir)
    nets = load_checkpoint(checkpoint)
    h, w = nets.config.height, nets.config.width
    opened: dict[str, Sequence] = {}
    for spec in specs:
        for name, seq in open_sequences(spec, h, w, format, source_options):
            opened[name] = seq
    learner = Learner(nets, config, device=device)
    frozen = Learner(nets, dataclasses.replace(config, adapt=False), device=device)
    steps = [0]

    def summary(outcome: SequenceOutcome) -> tuple[float, float]:
        errors = outcome.errors(lengths_m)
        if errors is None:
            raise ValueError(f"{outcome.name}: no ground truth or no segment of {lengths_m} m")
        return errors.t_err_percent, errors.r_err_deg_per_100m

    def adapt(name: str) -> tuple[float, float]:
        outcome = run_learner_on(learner, opened[name], name, progress=progress)
        outcome.write(out, f"{steps[0]:02d}_adapt_{name}", {"sequence": name})
        steps[0] += 1
        return summary(outcome)

    def evaluate(name: str) -> tuple[float, float]:
        return summary(run_learner_on(frozen, opened[name], name, progress=progress))

    matrix = build_transfer_matrix(list(opened), adapt, evaluate)
    matrix.save(out)
    return matrix
