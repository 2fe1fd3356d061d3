"""The real-time predictor: PoseNet only, the latest published pose-decoder weights, every frame.

It never waits for the learner: before each frame it compares the channel's version with its own
(one shared-memory load) and, when a newer one is published, copies the pose decoder's slice of
it into its own decoder — between two frames, never during one. The encoders are frozen during
adaptation, so only the decoder travels.

With ``gyro_rotation`` (``OnlineConfig.gyro = "rotation"``, beyond the paper) each kept frame's
pose takes its rotation from the gyro integrated since the previous kept frame and its length
from the IMU distance, PoseNet's translation giving only the direction: what the synchronous
:class:`covio.online.Learner` does with the same setting
(:func:`covio.inertial.with_gyro_rotation`).

With ``backend="onnxruntime"`` (``"auto"`` picks it on the CPU in float32 where ONNX Runtime is
installed; ``auto`` is the CLI's default) PoseNet's frozen encoder runs as an ONNX graph in ONNX
Runtime (:class:`covio.export.pose_encoder.OnnxPoseEncoder`, exported once into covio's cache
folder) and the pose decoder, the part that learns, stays in PyTorch: the same poses to float32
rounding; on the project's 2-core CPUs 0.88× PyTorch's p95 beside the learner
(``benchmarks/predictor_backend.py``). With ``backend="onnxruntime-int8"`` the graph is also
quantised to int8 (calibrated on covio's built-in synthetic domains, cached likewise): 0.47×
PyTorch's p95 there, its poses within the quantisation's error of PyTorch's
(``benchmarks/predictor_int8.py``; not the default: one drive's r_err moved 15 %).
"""

from __future__ import annotations

import os
import threading
import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch
from torch import Tensor, nn

from covio.accel import Precision, autocast, check_precision, resolve_device, set_memory_format
from covio.batch import image_to_tensor
from covio.data.frame import Frame
from covio.data.gating import DistanceGate
from covio.data.resize import resize_frame
from covio.geometry import pose_vector_to_matrix
from covio.inertial import RotationIntegrator, imu_output_pose
from covio.models.bundle import Networks
from covio.realtime.channel import WeightChannel

if TYPE_CHECKING:
    from covio.export.pose_encoder import OnnxPoseEncoder

__all__ = ["PREDICTOR_BACKENDS", "PoseEstimate", "Predictor", "PredictorBackend"]

POSE_PREFIX = "pose_decoder."
PredictorBackend = Literal["torch", "onnxruntime", "onnxruntime-int8", "auto"]
PREDICTOR_BACKENDS: tuple[str, ...] = ("torch", "onnxruntime", "onnxruntime-int8", "auto")


@dataclass(frozen=True)
class PoseEstimate:
    """The predictor's answer for one frame.

    Attributes:
        index: running frame number (0 = the first frame pushed).
        timestamp_s: the frame's timestamp (seconds, as pushed).
        pose: ``(4, 4)`` float64 ``T_t_{t−1}``: maps points from the previous frame's camera into
            this one's (identity for the first frame and for frames the distance gate skips).
        T_world_cam: ``(4, 4)`` float64 pose of this frame; the first frame is the world origin.
        weights_version: version of the pose-decoder weights used (0 = the initial ones).
        kept: the frame passed the predictor's distance gate (``False``: no network pass, no
            motion assumed).
        latency_s: wall time from the call to the pose (resize, weight swap, PoseNet).
    """

    index: int
    timestamp_s: float
    pose: np.ndarray
    T_world_cam: np.ndarray
    weights_version: int
    kept: bool
    latency_s: float


class Predictor:
    """PoseNet on every frame with the latest published weights.

    Args:
        networks: only ``pose_encoder`` and ``pose_decoder`` are used (kept by reference; the
            decoder's weights are overwritten by published versions).
        channel: the weight channel to follow (``None``: fixed weights, version 0).
        prefix: the pose decoder's key prefix in the channel's layout.
        min_distance_m: IMU distance gate as in the learner (frames closer than this to the last
            kept frame get no network pass and an identity motion; 0 disables the gate).
        device: where PoseNet runs (``"auto"``, ``"cpu"``, ``"cuda:N"``).
        precision: ``"fp32"``, ``"bf16"`` or ``"fp16"`` (CUDA) autocast of PoseNet (the pose is
            composed in float64 either way), see :mod:`covio.accel`.
        channels_last: PoseNet in channels-last memory order (faster on the CPU).
        gyro_rotation: each kept frame's rotation from the integrated gyro, its length from the
            IMU distance (module docstring); every frame then needs gyro samples
            (:class:`covio.data.DataError` naming ``imu.angular_velocity_radps`` where one has
            none).
        imu_length: each kept frame's translation re-scaled to the IMU distance, PoseNet's
            rotation and direction kept (``OnlineConfig.pose_length = "imu"``).
        backend: what runs PoseNet's encoder: ``"torch"`` (default), ``"onnxruntime"`` (CPU,
            ``fp32`` only; a :class:`ValueError` otherwise, and
            :class:`covio.export.onnx.OnnxExportError` where ONNX Runtime is missing or the
            export fails), ``"onnxruntime-int8"`` (the same graph quantised to int8, the same
            conditions and errors; its features are the float32 encoder's to about 4 %) or
            ``"auto"`` (float32 ONNX Runtime where it can run, with one warning where its
            export fails, else PyTorch). :attr:`backend` says which one runs.
        threads: ONNX Runtime's threads (``None``: ``torch.get_num_threads()``).
        cpus: pin every thread that calls :meth:`predict` to these CPUs (``()``: leave them;
            :meth:`release_cpus` gives each its earlier CPUs back).

    Attributes:
        backend: ``"torch"``, ``"onnxruntime"`` or ``"onnxruntime-int8"``, the one running.
        backend_note: why ``"auto"`` chose PyTorch (``None`` otherwise).
        last_pair_feature: ``(earlier index, features)`` of the last network pass: the frozen
            encoder's last map ``(C, H/32, W/32)`` float32 of the pair (the previous kept frame,
            the latest one), which the asynchronous learner takes instead of encoding the same
            pair again (:meth:`covio.realtime.LearnerProcess.offer`); ``None`` before the first
            pair and for a frame without a network pass.
    """

    def __init__(
        self,
        networks: Networks,
        channel: WeightChannel | None = None,
        *,
        prefix: str = POSE_PREFIX,
        min_distance_m: float = 0.2,
        device: str | torch.device = "cpu",
        precision: Precision = "fp32",
        channels_last: bool = True,
        gyro_rotation: bool = False,
        imu_length: bool = False,
        backend: PredictorBackend = "torch",
        threads: int | None = None,
        cpus: tuple[int, ...] = (),
    ) -> None:
        if backend not in PREDICTOR_BACKENDS:
            raise ValueError(f"backend: one of {PREDICTOR_BACKENDS}, got {backend!r}")
        self.gyro_rotation = bool(gyro_rotation)
        self.imu_length = bool(imu_length)
        self.device = resolve_device(device)
        check_precision(precision, self.device)
        self.precision = precision
        self.pose_encoder: nn.Module = set_memory_format(
            networks.pose_encoder.to(self.device).eval(), channels_last
        )
        self.pose_decoder: nn.Module = set_memory_format(
            networks.pose_decoder.to(self.device).eval(), channels_last
        )
        self.height, self.width = networks.config.height, networks.config.width
        self.onnx_encoder: OnnxPoseEncoder | None = None
        self.backend, self.backend_note = self._choose_backend(backend, threads)
        self.channel = channel
        self.prefix = prefix
        self.min_distance_m = float(min_distance_m)
        self.cpus = tuple(cpus)
        self._pinned: dict[int, set[int]] = {}  # native thread id → its CPUs before pinning
        self.weights_version = 0
        self.swaps = 0
        self._targets: list[tuple[Tensor, int, int]] = []
        self._flat: np.ndarray | None = None
        if channel is not None:
            params = self.pose_decoder.state_dict(keep_vars=True)
            start, stop = channel.layout.span(prefix)
            for name, _, a, b in channel.layout.entries():
                if name.startswith(prefix):
                    key = name[len(prefix) :]
                    if key not in params:
                        raise KeyError(f"channel tensor {name!r} has no match in the pose decoder")
                    self._targets.append((params[key], a - start, b - start))
            self._flat = np.empty(stop - start, dtype=np.float32)
        self.reset()

    def _choose_backend(
        self, backend: PredictorBackend, threads: int | None
    ) -> tuple[str, str | None]:
        if backend == "torch":
            return "torch", None
        from covio.export.onnx import OnnxExportError
        from covio.export.pose_encoder import OnnxPoseEncoder, unavailable_reason

        int8 = backend == "onnxruntime-int8"
        why = None
        if self.device.type != "cpu":
            why = f"ONNX Runtime runs the predictor on the CPU only (device {self.device})"
        elif self.precision != "fp32":
            why = f"ONNX Runtime runs the predictor in fp32 only (precision {self.precision})"
        else:
            why = unavailable_reason(int8)
        if why is not None:
            if backend != "auto":
                raise ValueError(f"backend {backend!r}: {why}")
            return "torch", why
        try:
            self.onnx_encoder = OnnxPoseEncoder(
                self.pose_encoder, self.height, self.width, threads=threads, int8=int8
            )
        except OnnxExportError as exc:
            if backend != "auto":
                raise
            warnings.warn(f"predictor: PyTorch instead of ONNX Runtime ({exc})", stacklevel=3)
            return "torch", str(exc)
        return ("onnxruntime-int8" if int8 else "onnxruntime"), None

    def reset(self) -> None:
        """Start a new trajectory (the weights stay)."""
        self.gate = DistanceGate(self.min_distance_m)
        self.rotations = RotationIntegrator() if self.gyro_rotation else None
        self._previous: Tensor | None = None
        self._previous_index = -1
        self.last_pair_feature: tuple[int, Tensor] | None = None
        self._T_world_cam = np.eye(4)
        self.frames = 0

    @torch.no_grad()
    def refresh_weights(self) -> bool:
        """Swap in the newest published pose-decoder weights if there are newer ones."""
        if self.channel is None or self.channel.version <= self.weights_version:
            return False
        assert self._flat is not None
        version, flat = self.channel.read(self.prefix, out=self._flat)
        source = torch.from_numpy(flat)
        for target, a, b in self._targets:
            target.copy_(source[a:b].view_as(target))
        self.weights_version = version
        self.swaps += 1
        return True

    @torch.no_grad()
    def relative_pose(self, earlier: Tensor, later: Tensor) -> np.ndarray:
        """``(3, H, W)`` images in ``[0, 1]`` at network resolution → ``(4, 4)`` float64
        ``T_later_earlier``."""
        return self._relative_pose(earlier, later)[0]

    def _relative_pose(self, earlier: Tensor, later: Tensor) -> tuple[np.ndarray, Tensor]:
        """:meth:`relative_pose` and the encoder's last map ``(C, h, w)`` of the pair."""
        pair = torch.cat([earlier, later], 0)[None].to(self.device)
        with autocast(self.precision, self.device):
            if self.onnx_encoder is not None:
                features = self.onnx_encoder(pair)
            else:
                features = self.pose_encoder(pair)[-1]
            axis_angle, translation = self.pose_decoder(features)
        T = pose_vector_to_matrix(axis_angle[:, 0].double(), translation[:, 0].double())[0]
        return T.cpu().numpy(), features[0]

    def _pin_this_thread(self) -> None:
        thread = threading.get_native_id()
        if thread not in self._pinned:
            self._pinned[thread] = os.sched_getaffinity(0)
            os.sched_setaffinity(0, self.cpus)  # 0: the calling thread

    def release_cpus(self) -> None:
        """Give every thread that :meth:`predict` pinned its earlier CPUs back (a thread that
        has ended is skipped)."""
        for thread, cpus in self._pinned.items():
            try:
                os.sched_setaffinity(thread, cpus)
            except (ProcessLookupError, OSError):
                pass
        self._pinned.clear()

    def predict(self, frame: Frame) -> PoseEstimate:
        """The pose of ``frame`` relative to the previous one (frames in temporal order)."""
        start = time.perf_counter()
        if self.cpus:
            self._pin_this_thread()
        self.refresh_weights()
        index = self.frames
        self.frames += 1
        decision = self.gate.offer(frame)
        if self.rotations is not None:
            self.rotations.offer(frame)
        pose = np.eye(4)
        self.last_pair_feature = None
        if decision.keep:
            rotation = None if self.rotations is None else self.rotations.take()
            small = resize_frame(frame, self.height, self.width)
            current = image_to_tensor(np.ascontiguousarray(small.image))
            if self._previous is not None:
                with torch.no_grad():
                    pose, feature = self._relative_pose(self._previous, current)
                self.last_pair_feature = (self._previous_index, feature)
                if not np.all(np.isfinite(pose)):
                    pose = np.eye(4)
                pose = imu_output_pose(pose, rotation, decision.distance_m, self.imu_length)
            self._previous = current
            self._previous_index = index
            self._T_world_cam = self._T_world_cam @ np.linalg.inv(pose)
        return PoseEstimate(
            index=index,
            timestamp_s=float(frame.timestamp_s),
            pose=pose,
            T_world_cam=self._T_world_cam.copy(),
            weights_version=self.weights_version,
            kept=decision.keep,
            latency_s=time.perf_counter() - start,
        )
