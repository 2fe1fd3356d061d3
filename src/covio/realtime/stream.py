"""The stream API: asynchronous CoVIO behind ``push`` / ``get``, for a ROS node or camera driver.

>>> odo = RealtimeOdometry("checkpoint/", intrinsics=K)          # doctest: +SKIP
>>> with odo:                                                     # doctest: +SKIP
...     estimate = odo.push(image, timestamp_s, imu)              # pose of this frame, now
...     estimate = odo.get()                                      # or from another thread

``push`` runs the predictor in the caller's thread (resize once, weight swap if a newer version
is published, PoseNet) and the learner's distance gate; a kept frame that completes a triplet of
consecutive kept frames puts that triplet in the learner's mailbox without waiting; the learner
runs in its own process. ``get`` returns the estimates in push order.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from covio.accel import Precision
from covio.data.frame import Frame, Imu
from covio.data.resize import resize_frame
from covio.models.bundle import Networks
from covio.models.checkpoint import load_checkpoint, save_checkpoint
from covio.realtime.channel import WeightChannel, WeightLayout
from covio.realtime.learner import (
    LearnerProcess,
    LearnerReport,
    LearnerSettings,
)
from covio.realtime.predictor import (
    PREDICTOR_BACKENDS,
    PoseEstimate,
    Predictor,
    PredictorBackend,
)

__all__ = ["RealtimeConfig", "RealtimeOdometry"]

log = logging.getLogger("covio.realtime")


@dataclass(frozen=True)
class RealtimeConfig:
    """Settings of the asynchronous variant.

    Attributes:
        learner: the learner process's settings (online config, ``K``, threads, ...).
        adapt: run the learner (``False``: predictor only, the source model).
        publish_parts: networks whose weights the learner publishes; the predictor reads
            ``pose_decoder``, a restarted learner continues from all of them.
        predictor_min_distance_m: the predictor's distance gate (``None``: the learner's
            ``min_distance_m``; 0: a network pass for every frame).
        max_pending_estimates: estimates kept for :meth:`RealtimeOdometry.get` (oldest dropped).
        predictor_device: where the predictor's PoseNet runs (the learner's device is
            ``learner.device``; the two may differ).
        predictor_precision: the predictor's precision (``None``: the learner's,
            ``learner.online.precision``).
        predictor_backend: what runs the predictor's PoseNet encoder (``"torch"``,
            ``"onnxruntime"``, ``"auto"``; :class:`covio.realtime.Predictor`).
        share_pose_features: hand the learner the predictor's PoseNet-encoder maps of each
            kept pair, so that its step encodes only the replay samples' pairs (the encoders
            are frozen: the same step up to float rounding, about a fifth cheaper at ``b = 1``);
            ``False``: the learner encodes every pair itself, as before. Pairs are shared only
            where the predictor's gate kept the same frames as the learner's.
        split_cpus: beyond the paper: give the learner process the last
            ``learner.num_threads`` CPUs of this process's set and pin the predictor's thread
            (the one calling :meth:`RealtimeOdometry.push_frame`) to the others, so that the
            two never share a core (:attr:`RealtimeOdometry.cpu_split` says what was done;
            fewer CPUs than ``learner.num_threads + 1``: nothing is pinned). Given
            ``learner.cpus`` win for the learner.
    """

    learner: LearnerSettings = field(default_factory=LearnerSettings)
    adapt: bool = True
    publish_parts: tuple[str, ...] = ("pose_decoder", "depth_decoder")
    predictor_min_distance_m: float | None = None
    max_pending_estimates: int = 1000
    predictor_device: str = "cpu"
    predictor_precision: Precision | None = None
    predictor_backend: PredictorBackend = "torch"
    share_pose_features: bool = True
    split_cpus: bool = False

    def __post_init__(self) -> None:
        if self.predictor_backend not in PREDICTOR_BACKENDS:
            raise ValueError(
                f"predictor_backend: one of {PREDICTOR_BACKENDS}, got {self.predictor_backend!r}"
            )
        if "pose_decoder" not in self.publish_parts:
            raise ValueError("publish_parts must include 'pose_decoder' (the predictor needs it)")
        unknown = set(self.publish_parts) - set(Networks.PARTS)
        if unknown:
            raise ValueError(f"publish_parts: unknown {sorted(unknown)}; parts: {Networks.PARTS}")
        online = self.learner.online
        if online.baseline is not None:
            raise ValueError(
                "the real-time predictor runs PoseNet; the baselines run in the synchronous "
                f"learner only (got baseline={online.baseline!r})"
            )


class RealtimeOdometry:
    """Predictor in this process, learner in a child process, weights through shared memory.

    Args:
        networks: the starting networks, or a checkpoint directory (any supported format).
        config: see :class:`RealtimeConfig`.
        intrinsics: ``(3, 3)`` pixels, for images as pushed, used when :meth:`push` gets none.
    """

    def __init__(
        self,
        networks: Networks | str | Path,
        config: RealtimeConfig = RealtimeConfig(),
        intrinsics: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self._tmpdir: Path | None = None
        if isinstance(networks, Networks):
            self._source: str | Path | None = None
            self.networks = networks
        else:
            self._source = Path(networks)
            self.networks = load_checkpoint(networks)
        self.height, self.width = self.networks.config.height, self.networks.config.width
        self.intrinsics = None if intrinsics is None else np.asarray(intrinsics, dtype=np.float64)
        self.channel: WeightChannel | None = None
        self.predictor: Predictor | None = None
        self.learner: LearnerProcess | None = None
        self.cpu_split: dict[str, object] = {"split": False, "why": "split_cpus off"}
        self._estimates: collections.deque[PoseEstimate] = collections.deque(
            maxlen=config.max_pending_estimates
        )
        self._cond = threading.Condition()
        self._reported_death = False

    # ------------------------------------------------------------------ life cycle
    def start(self, state_path: str | Path | None = None) -> RealtimeOdometry:
        """Create the weight channel and the predictor, spawn the learner (waits until loaded).

        ``state_path``: a learner state saved by :meth:`stop` (``save_to``) to continue from
        (optimiser, replay buffer; its decoders replace the networks').
        """
        if self.channel is not None:
            raise RuntimeError("already started")
        state = self.networks.state_dict()
        prefixes = tuple(f"{part}." for part in self.config.publish_parts)
        decoders = {k: v for k, v in state.items() if k.startswith(prefixes)}
        self.channel = WeightChannel.create(WeightLayout.from_state_dict(decoders), decoders)
        min_distance = self.config.predictor_min_distance_m
        if min_distance is None:
            min_distance = self.config.learner.online.min_distance_m
        online = self.config.learner.online
        learner_settings, predictor_cpus = self._split_cpus()
        self.predictor = Predictor(
            self.networks,
            self.channel,
            min_distance_m=min_distance,
            device=self.config.predictor_device,
            precision=self.config.predictor_precision or online.precision,
            channels_last=online.channels_last,
            gyro_rotation=online.gyro_rotation,
            imu_length=online.pose_length == "imu",
            backend=self.config.predictor_backend,
            cpus=predictor_cpus,
        )
        if self.config.adapt:
            source = self._source
            if source is None:
                self._tmpdir = Path(tempfile.mkdtemp(prefix="covio-realtime-"))
                source = save_checkpoint(self.networks, self._tmpdir / "networks")
            self.learner = LearnerProcess(source, self.channel, learner_settings)
            try:
                self.learner.start(state_path)
            except BaseException:
                self.stop()
                raise
        return self

    def _split_cpus(self) -> tuple[LearnerSettings, tuple[int, ...]]:
        """The learner's settings and the predictor's CPUs under ``config.split_cpus``."""
        settings = self.config.learner
        if not self.config.split_cpus:
            return settings, ()
        if not self.config.adapt:
            self.cpu_split = {"split": False, "why": "no learner"}
            return settings, ()
        own = sorted(os.sched_getaffinity(0))
        learner_cpus = tuple(settings.cpus) or tuple(own[-settings.num_threads :])
        predictor_cpus = tuple(c for c in own if c not in learner_cpus)
        if len(own) <= settings.num_threads or not predictor_cpus:
            self.cpu_split = {
                "split": False,
                "why": f"{len(own)} CPU(s) for a learner of {settings.num_threads} thread(s) "
                "and the predictor",
            }
            return settings, ()
        self.cpu_split = {
            "split": True,
            "predictor_cpus": list(predictor_cpus),
            "learner_cpus": list(learner_cpus),
        }
        return dataclasses.replace(settings, cpus=learner_cpus), predictor_cpus

    def stop(self, timeout_s: float = 10.0, save_to: str | Path | None = None) -> None:
        """Stop the learner (its state and buffer into ``save_to`` when given), release the
        shared memory and temporary files. Idempotent; the predictor's weights stay usable."""
        if self.learner is not None:
            self.learner.stop(timeout_s, save_to=save_to)
        if self.predictor is not None:
            self.predictor.channel = None  # keep the last weights, drop the block
            self.predictor.release_cpus()
        if self.channel is not None:
            # The networks keep the last published decoders (e.g. to save them).
            _, published = self.channel.read_state()
            self.networks.load_state_dict(published, strict=False)
            self.channel.close()
            self.channel = None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __enter__(self) -> RealtimeOdometry:
        if self.channel is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def restart_learner(self) -> None:
        """Start a new learner after a crash, from the last published weights."""
        if self.learner is None:
            raise RuntimeError("no learner (not started, or adapt=False)")
        self.learner.restart()
        self._reported_death = False

    @property
    def learner_status(self) -> str:
        """``"running"``, ``"starting"``, ``"dead"``, ``"stopped"`` or ``"disabled"``."""
        return "disabled" if self.learner is None else self.learner.status

    @property
    def learner_error(self) -> str | None:
        """The last learner failure (traceback, or how it exited), if any."""
        if self.learner is None or not self.learner.errors:
            return None
        return self.learner.errors[-1]

    @property
    def weights_version(self) -> int:
        return 0 if self.predictor is None else self.predictor.weights_version

    @property
    def learner_reports(self) -> list[LearnerReport]:
        return [] if self.learner is None else list(self.learner.reports)

    @property
    def skipped_steps(self) -> int:
        """Update steps (triplets) the learner never trained on (replaced in its mailbox by a
        newer one, or left there at the stop)."""
        return 0 if self.learner is None else self.learner.skipped

    @property
    def learner_triplets(self) -> int:
        """Update steps offered: kept frames that completed a triplet of consecutive kept
        frames (the learner's gate runs here, on every frame)."""
        return 0 if self.learner is None else self.learner.triplets

    @property
    def learner_kept_distances_m(self) -> dict[int, float]:
        """Frames the learner's gate kept: index → IMU distance from the previous kept frame."""
        return {} if self.learner is None else dict(self.learner.kept_distances_m)

    # ------------------------------------------------------------------ frames
    def push(
        self,
        image: np.ndarray,
        timestamp_s: float,
        imu: Imu,
        intrinsics: np.ndarray | None = None,
    ) -> PoseEstimate:
        """One camera frame: ``image`` ``(H, W, 3)`` uint8 RGB, its time (s), the IMU samples
        since the previous frame, ``intrinsics`` ``(3, 3)`` for this image (default: the
        constructor's). Returns the estimate (also queued for :meth:`get`)."""
        K = self.intrinsics if intrinsics is None else intrinsics
        if K is None:
            raise ValueError("push: no intrinsics (give them here or to the constructor)")
        return self.push_frame(Frame(np.asarray(image), float(timestamp_s), K, imu))

    def push_frame(self, frame: Frame) -> PoseEstimate:
        """:meth:`push` for a :class:`Frame` (ground truth, if any, is ignored)."""
        if self.predictor is None:
            raise RuntimeError("push before start()")
        small = resize_frame(
            Frame(frame.image, frame.timestamp_s, frame.intrinsics, frame.imu),
            self.height,
            self.width,
        )
        estimate = self.predictor.predict(small)
        if self.learner is not None:
            shared = self.predictor.last_pair_feature if self.config.share_pose_features else None
            self.learner.offer(small, estimate.index, shared)
            if self.learner.status == "dead" and not self._reported_death:
                self._reported_death = True
                log.error(
                    "covio learner died (exit code %s); predicting on weights version %d: %s",
                    self.learner.exitcode,
                    estimate.weights_version,
                    self.learner_error,
                )
        with self._cond:
            self._estimates.append(estimate)
            self._cond.notify_all()
        return estimate

    def get(self, timeout_s: float | None = 0.0) -> PoseEstimate | None:
        """The oldest estimate not yet taken; waits up to ``timeout_s`` (``None``: forever)
        for one, then returns ``None``."""
        with self._cond:
            if not self._estimates and timeout_s != 0.0:
                self._cond.wait_for(lambda: bool(self._estimates), timeout_s)
            return self._estimates.popleft() if self._estimates else None
