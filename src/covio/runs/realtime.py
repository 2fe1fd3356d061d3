"""Asynchronous runs (``covio run --async``): sequences replayed on schedule through the
real-time predictor beside the background learner, written in the layout of :mod:`covio.runs`.

Per sequence: its frames are loaded first (so reading them does not eat into the schedule),
pushed at their recorded rate or ``rate_hz`` (:func:`covio.realtime.playback.play`), the
learner is stopped with its state saved into the sequence folder (``learner.pt``, ``buffer/``,
:meth:`covio.online.Learner.save`) and the next sequence's learner starts from it. The sequence
folder gets what :func:`~covio.runs.write_sequence_folder` writes, with the playback's per-frame
log (:data:`covio.realtime.playback.LOG_COLUMNS`) and its metrics
(:meth:`~covio.realtime.playback.PlaybackResult.metrics`: latency, the learner's update steps
offered / taken / skipped / adapted). Not resumable: a real-time replay cannot be continued
mid-way with the same timing.

With an ``observer`` (e.g. :class:`covio.viewer.LiveView`) each pushed frame is shown to it
right after its pose (:class:`~covio.runs.sequence.FrameEvent`: the predictor's pose, latency
and weights version, the learner's latest report's losses and buffer size); the depth
decoder it reads is the latest published one (the weight channel, tear-free).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from covio.data.frame import DataError, Frame, Sequence
from covio.data.iterate import iter_frames
from covio.evaluation.kitti import DEFAULT_LENGTHS_M
from covio.models.bundle import Networks
from covio.models.checkpoint import save_checkpoint
from covio.online import OnlineConfig
from covio.realtime.playback import PlaybackResult
from covio.runs.record import SequenceRecord, sequence_metrics, write_sequence_folder
from covio.runs.sequence import FrameEvent, RunObserver

if TYPE_CHECKING:
    from torch import Tensor

    from covio.realtime import RealtimeConfig, RealtimeOdometry
    from covio.realtime.predictor import PoseEstimate, PredictorBackend

__all__ = ["RealtimeRun", "playback_record"]

_INDEX_COLUMNS = ("learner_triplet_0", "learner_triplet_1", "learner_triplet_2")


def playback_record(
    result: PlaybackResult, name: str, frames: list[Frame], indices: list[int]
) -> SequenceRecord:
    """A replay as a :class:`SequenceRecord`: the predictor's poses, the frames' timestamps and
    ground truth, and the playback log with frame numbers mapped to ``indices`` (the played
    frames' indices in their source)."""
    if len(frames) != len(result.estimates) or len(indices) != len(frames):
        raise ValueError(
            f"{name}: {len(result.estimates)} estimates for {len(frames)} frames / "
            f"{len(indices)} indices"
        )
    log = result.log()
    lookup = np.asarray(indices, dtype=np.float64)
    log["frame"] = lookup.copy()
    for column in _INDEX_COLUMNS:
        values = log[column]
        known = np.isfinite(values)
        values[known] = lookup[values[known].astype(np.int64)]
    record = SequenceRecord(name, seconds=result.wall_s)
    names = list(log)
    for position, (estimate, frame) in enumerate(zip(result.estimates, frames, strict=True)):
        row = {column: float(log[column][position]) for column in names}
        record.add(indices[position], estimate.T_world_cam, frame.timestamp_s, row, frame.pose)
    return record


def _observed_odometry(
    networks: Networks,
    config: RealtimeConfig,
    observer: RunObserver,
    name: str,
    indices: list[int],
) -> RealtimeOdometry:
    """A :class:`~covio.realtime.RealtimeOdometry` whose ``push_frame`` shows each frame to
    ``observer`` after its pose (so the predictor's latency does not include it)."""
    from covio.realtime import RealtimeOdometry

    class ObservedOdometry(RealtimeOdometry):
        def push_frame(self, frame: Frame) -> PoseEstimate:
            estimate = super().push_frame(frame)
            reports = self.learner.reports if self.learner is not None else []
            report = reports[-1] if reports else None
            observer.on_frame(
                FrameEvent(
                    sequence=name,
                    index=indices[estimate.index],
                    timestamp_s=estimate.timestamp_s,
                    image=frame.image,
                    T_world_cam=estimate.T_world_cam,
                    ground_truth=frame.pose,
                    kept=estimate.kept,
                    adapted=report is not None and report.adapted,
                    losses={} if report is None else report.losses,
                    buffer_size=None if report is None else report.buffer_size,
                    weights_version=estimate.weights_version,
                    latency_s=estimate.latency_s,
                )
            )
            return estimate

    return ObservedOdometry(networks, config)


def _published_depth_decoder(odometry: RealtimeOdometry) -> Mapping[str, Tensor]:
    """The latest published depth decoder (the networks' own when none is published)."""
    channel = odometry.channel
    prefix = "depth_decoder."
    if channel is None or not any(n.startswith(prefix) for n in channel.layout.names):
        return odometry.networks.depth_decoder.state_dict()
    _, state = channel.read_state(prefix)
    return {key[len(prefix) :]: value for key, value in state.items()}


@dataclass
class RealtimeRun:
    """An asynchronous run over sequences in order (the learner's state carried along).

    Attributes:
        run_dir: where the sequence folders go.
        networks: the source networks (the predictor's; the learner loads a copy).
        sequences: ``(name, sequence)`` in order (:func:`covio.specs.open_sequences`).
        online: the learner's settings.
        rate_hz: replay rate; ``None``: the recorded timestamps.
        publish_every: publish the decoders after every this many adapted steps.
        learner_threads: torch threads of the learner process.
        learner_device, predictor_device: where each runs.
        predictor_backend: what runs the predictor's PoseNet encoder
            (:class:`covio.realtime.Predictor`; each sequence's metrics name the one that ran).
        share_pose_features: the learner takes the predictor's PoseNet-encoder maps
            (:attr:`covio.realtime.RealtimeConfig.share_pose_features`).
        catch_up: up to this many skipped triplets join the learner's next step
            (:attr:`covio.realtime.LearnerSettings.catch_up`).
        split_cpus: the predictor and the learner on CPUs of their own
            (:attr:`covio.realtime.RealtimeConfig.split_cpus`; each sequence's metrics say
            what was pinned, ``cpu_split``).
        drain_s: after the last frame, wait up to this long for the learner's step.
        learner_delay_s: extra sleep per learner step (to slow it down in tests).
        lengths_m: KITTI segment lengths of the metrics.
        save_weights: write ``weights/`` (the published decoders) per sequence.
        skip_bad_frames: leave out frames that cannot be decoded.
        observer: sees every pushed frame (module docstring); the numbers are the same
            without one.
    """

    run_dir: Path
    networks: Networks
    sequences: list[tuple[str, Sequence]]
    online: OnlineConfig
    rate_hz: float | None = None
    publish_every: int = 1
    learner_threads: int = 1
    learner_device: str = "cpu"
    predictor_device: str = "cpu"
    predictor_backend: PredictorBackend = "torch"
    share_pose_features: bool = True
    catch_up: int = 0
    split_cpus: bool = False
    drain_s: float = 0.0
    learner_delay_s: float = 0.0
    lengths_m: tuple[float, ...] = DEFAULT_LENGTHS_M
    save_weights: bool = True
    skip_bad_frames: bool = False
    observer: RunObserver | None = None

    def run(
        self,
        on_sequence: Callable[[str, dict[str, Any]], None] | None = None,
        on_warning: Callable[[str], None] | None = None,
    ) -> list[Path]:
        """Run every sequence; returns the sequence folders. ``on_sequence(folder, metrics)``
        after each; ``on_warning(message)`` when the learner died during a sequence."""
        from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
        from covio.realtime.playback import play

        self.run_dir.mkdir(parents=True, exist_ok=True)
        state: Path | None = None
        folders = []
        for position, (name, sequence) in enumerate(self.sequences):
            folder = f"{position:02d}_{name}"
            began = time.perf_counter()
            bad: list[tuple[int, str]] = []
            loaded = list(iter_frames(sequence, skip_bad_frames=self.skip_bad_frames, skipped=bad))
            if not loaded:
                raise DataError("no frame could be read", source=name)
            indices = [index for index, _ in loaded]
            frames = [frame for _, frame in loaded]
            load_s = time.perf_counter() - began
            settings = LearnerSettings(
                online=self.online,
                publish_every=self.publish_every,
                num_threads=self.learner_threads,
                sequence_name=name,
                extra_delay_s=self.learner_delay_s,
                device=self.learner_device,
                catch_up=self.catch_up,
            )
            config = RealtimeConfig(
                learner=settings,
                adapt=self.online.adapt,
                predictor_device=self.predictor_device,
                predictor_backend=self.predictor_backend,
                share_pose_features=self.share_pose_features,
                split_cpus=self.split_cpus,
            )
            observer = self.observer
            if observer is None:
                odometry = RealtimeOdometry(self.networks, config)
            else:
                odometry = _observed_odometry(self.networks, config, observer, name, indices)
            directory = self.run_dir / folder
            odometry.start(state_path=state)
            assert odometry.predictor is not None
            predictor_backend = odometry.predictor.backend
            try:
                if observer is not None:
                    observer.begin_sequence(
                        name, self.networks, functools.partial(_published_depth_decoder, odometry)
                    )
                try:
                    result = play(odometry, frames, rate_hz=self.rate_hz, drain_s=self.drain_s)
                finally:
                    if observer is not None:
                        observer.end_sequence()  # before the channel closes
            finally:
                odometry.stop(save_to=directory if self.online.adapt else None)
            # The step in flight at the end reports during stop(); the triplet left waiting
            # is skipped.
            result.reports, result.skipped = odometry.learner_reports, odometry.skipped_steps
            record = playback_record(result, name, frames, indices)
            record.bad_frames = bad
            extra: dict[str, Any] = {
                "mode": "async",
                "predictor_backend": predictor_backend,
                "cpu_split": odometry.cpu_split,
                "load_s": load_s,
                **result.metrics(),
                "frames": len(record),
            }
            metrics = sequence_metrics(record, self.lengths_m, extra)
            write_sequence_folder(self.run_dir, folder, record, metrics)
            if self.save_weights:
                save_checkpoint(
                    self.networks,
                    directory / "weights",
                    metadata={"run": str(self.run_dir), "after_sequence": folder},
                )
            if result.learner_status == "dead" and on_warning is not None:
                on_warning(f"{folder}: the learner died: {result.learner_error}")
            if (directory / "learner.pt").is_file():
                state = directory
            folders.append(directory)
            if on_sequence is not None:
                on_sequence(folder, metrics)
        return folders
