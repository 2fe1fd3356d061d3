"""The live view: a run's frames to a Foxglove WebSocket server and/or an MCAP file.

:class:`LiveView` is a :class:`covio.runs.sequence.RunObserver`. The run's thread only appends
the frame's :class:`~covio.runs.sequence.FrameEvent` to a bounded queue (microseconds; when the
queue is full the oldest frame is dropped and counted); one background thread does the rest:
the depth pass, colourising, building and logging the messages. The Foxglove server never
waits for a client either (each client has its own bounded backlog, oldest data dropped), so a
stalled or absent client, or a slow depth pass, never blocks the learner or the predictor.

Depth: the view runs its own copy of DepthNet on the CPU (the frozen encoder copied once, the
decoder's weights refreshed from the run every ``depth_refresh_every`` depth passes: the
synchronous learner's networks, or the asynchronous run's latest published decoder). The pass
keeps to ``depth_budget`` of the wall time (after a pass of ``d`` seconds the next waits
``d / depth_budget − d``): at the default 2 % (a 43 ms pass at 192×64 is followed by ~2 s
without one) the synchronous learner (≈1 s/frame at 192×64, one thread) gets a depth image
about every other frame, the 10 Hz asynchronous run about every twentieth, so the view does
not take the CPU (and the interpreter lock) the predictor and the learner need: at 5 % the
learner measured 3–5 % slower with a client or an MCAP file (``benchmarks/viewer_overhead.py``).
With nobody watching (no MCAP file, no client subscribed to the depth topic) there is no
depth pass at all. A refresh may land
between two of the learner's parameter updates (it is only looked at); the run's own networks
are never written.

Topics (``log_time`` and header stamps are the wall clock when the view published the frame,
so Foxglove's live clock and its transforms agree; the frame's own time is in ``/covio/stats``):

======================================  ======================  ==================================
``/covio/camera/image``                 foxglove.RawImage       the frame (rgb8, network size)
``/covio/depth/image``                  foxglove.RawImage       colourised disparity (magma)
``/covio/transforms``                   foxglove.FrameTransforms  ``map`` → ``world`` (z-up axes)
                                                                and ``world`` → ``camera``
``/covio/trajectory/estimate``          foxglove.PosesInFrame   poses so far (``world``)
``/covio/trajectory/ground_truth``      foxglove.PosesInFrame   ground truth, its first frame moved
                                                                onto the estimate's origin
``/covio/stats``                        JSON covio.FrameStats   losses, latency, weights version,
                                                                buffer size, frames dropped
======================================  ======================  ==================================

``world`` is the sequence's first camera (KITTI axes: x right, y down, z forward); each new
sequence restarts the trajectories.
"""

from __future__ import annotations

import collections
import copy
import json
import logging
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from covio.errors import CovioError
from covio.runs.sequence import FrameEvent
from covio.viewer.convert import (
    R_MAP_WORLD,
    STATS_SCHEMA,
    colourise_disparity,
    matrix_to_quaternion,
    stats_message,
)

if TYPE_CHECKING:
    from torch import Tensor, nn

    from covio.models.bundle import Networks

__all__ = ["DEFAULT_PORT", "TOPICS", "LiveView"]

log = logging.getLogger("covio.viewer")

DEFAULT_PORT = 8765
TOPIC_IMAGE = "/covio/camera/image"
TOPIC_DEPTH = "/covio/depth/image"
TOPIC_TRANSFORMS = "/covio/transforms"
TOPIC_ESTIMATE = "/covio/trajectory/estimate"
TOPIC_GROUND_TRUTH = "/covio/trajectory/ground_truth"
TOPIC_STATS = "/covio/stats"
TOPICS = (
    TOPIC_IMAGE,
    TOPIC_DEPTH,
    TOPIC_TRANSFORMS,
    TOPIC_ESTIMATE,
    TOPIC_GROUND_TRUTH,
    TOPIC_STATS,
)


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise CovioError(
            "the live view needs the Foxglove SDK: pip install 'covio[robot]' (foxglove-sdk)"
        ) from None
    return foxglove


class _Subscriptions:
    """The server's listener: how many clients follow each topic (see
    :meth:`LiveView.subscribers`)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.counts: collections.Counter[str] = collections.Counter()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.counts[channel.topic] += 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.counts[channel.topic] -= 1


class _DepthView:
    """The view's own DepthNet (CPU, float32, eval) for one set of networks."""

    def __init__(self, networks: Networks) -> None:
        import torch

        self.source = networks
        self.config = networks.config
        self.encoder: nn.Module = copy.deepcopy(networks.depth_encoder).cpu().float().eval()
        self.decoder: nn.Module = copy.deepcopy(networks.depth_decoder).cpu().float().eval()
        self.encoder.to(memory_format=torch.contiguous_format)
        self.decoder.to(memory_format=torch.contiguous_format)

    def refresh(self, state: Mapping[str, Tensor]) -> None:
        self.decoder.load_state_dict(dict(state), strict=False)

    def disparity(self, image: np.ndarray) -> np.ndarray:
        """``(H, W, 3)`` uint8 → ``(h, w)`` float32 disparity at the network's resolution."""
        import torch
        import torch.nn.functional as F

        x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float() / 255.0
        size = (self.config.height, self.config.width)
        if tuple(x.shape[-2:]) != size:
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        with torch.inference_mode():
            disparities = self.decoder(self.encoder(x))
        finest = max(disparities, key=lambda d: d.shape[-1])
        return finest[0, 0].numpy()


class LiveView:
    """Streams a run to Foxglove (module docstring): a WebSocket server on ``host:port``
    and/or an MCAP recording of the same messages.

    Args:
        port: the server's port (0: any free one, see :attr:`port`; ``None``: no server).
        mcap_path: record to this MCAP file (replaced if it exists; ``None``: no recording).
        host: the server's address (default: this machine only).
        queue_size: frames waiting for the view's thread; when full the oldest is dropped.
        depth_every: a depth image for at most every this many frames (0: none).
        depth_budget: the fraction of wall time the depth pass may take (``None``: no limit,
            every ``depth_every``-th frame gets one).
        depth_refresh_every: refresh the view's depth decoder from the run every this many
            depth passes (and at each sequence's first).
        message_backlog_size: messages the server holds per client before it drops the oldest.

    Use it as a context manager, or call :meth:`close` (it publishes the frames still queued,
    finishes the MCAP file and stops the server).
    """

    def __init__(
        self,
        port: int | None = DEFAULT_PORT,
        mcap_path: str | Path | None = None,
        *,
        host: str = "127.0.0.1",
        queue_size: int = 16,
        depth_every: int = 1,
        depth_budget: float | None = 0.02,
        depth_refresh_every: int = 10,
        message_backlog_size: int = 256,
    ) -> None:
        if port is None and mcap_path is None:
            raise ValueError("LiveView: give a port, an MCAP path or both")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        if depth_every < 0 or depth_refresh_every < 1:
            raise ValueError("depth_every must be >= 0 and depth_refresh_every >= 1")
        fox = _foxglove()
        from foxglove.channels import (
            FrameTransformsChannel,
            PosesInFrameChannel,
            RawImageChannel,
        )

        if depth_budget is not None and not 0 < depth_budget <= 1:
            raise ValueError(f"depth_budget must be in (0, 1], got {depth_budget}")
        self.depth_every = depth_every
        self.depth_budget = depth_budget
        self._next_depth_s = 0.0
        self.depth_images = 0
        self.depth_refresh_every = depth_refresh_every
        self.context = fox.Context()
        self.server: Any = None
        self.mcap: Any = None
        self.mcap_path = None if mcap_path is None else Path(mcap_path)
        self._subscriptions = _Subscriptions()
        try:
            if port is not None:
                self.server = fox.start_server(
                    name="covio",
                    host=host,
                    port=port,
                    context=self.context,
                    server_listener=self._subscriptions,
                    message_backlog_size=message_backlog_size,
                )
            if self.mcap_path is not None:
                self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
                self.mcap = fox.open_mcap(
                    self.mcap_path, allow_overwrite=True, context=self.context
                )
        except Exception as exc:  # the SDK's errors: port in use, unwritable file, ...
            self._stop_sinks()
            where = f"port {port}" if self.mcap is None and port is not None else self.mcap_path
            raise CovioError(f"live view: cannot open {where}: {exc}") from None
        ctx = self.context
        self._image = RawImageChannel(TOPIC_IMAGE, context=ctx)
        self._depth = RawImageChannel(TOPIC_DEPTH, context=ctx)
        self._transforms = FrameTransformsChannel(TOPIC_TRANSFORMS, context=ctx)
        self._estimate = PosesInFrameChannel(TOPIC_ESTIMATE, context=ctx)
        self._ground_truth = PosesInFrameChannel(TOPIC_GROUND_TRUTH, context=ctx)
        self._stats = fox.Channel(TOPIC_STATS, schema=STATS_SCHEMA, context=ctx)

        self._queue: collections.deque[tuple[int, FrameEvent]] = collections.deque(
            maxlen=queue_size
        )
        self._cond = threading.Condition()
        self._closing = False
        self._generation = 0
        self._source_lock = threading.Lock()
        self._networks: Networks | None = None
        self._decoder_state: Callable[[], Mapping[str, Tensor]] | None = None
        self.dropped = 0
        self.published = 0
        self.busy_s = 0.0  # the view's thread's time on frames (depth pass, messages)
        self.errors: list[str] = []
        # state of the view's thread
        self._depth_view: _DepthView | None = None
        self._shown_generation = -1
        self._since_refresh = 0
        self._estimate_poses: list[Any] = []
        self._truth_poses: list[Any] = []
        self._truth_origin: np.ndarray | None = None
        self._thread = threading.Thread(target=self._loop, name="covio-viewer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the run's side
    @property
    def port(self) -> int | None:
        """The server's port (``None`` without a server)."""
        return None if self.server is None else int(self.server.port)

    def subscribers(self, topic: str) -> int:
        """WebSocket clients subscribed to ``topic`` now."""
        with self._subscriptions.lock:
            return self._subscriptions.counts[topic]

    def begin_sequence(
        self,
        name: str,
        networks: Networks,
        decoder_state: Callable[[], Mapping[str, Tensor]],
    ) -> None:
        with self._source_lock:
            self._networks, self._decoder_state = networks, decoder_state
        with self._cond:
            self._generation += 1

    def on_frame(self, event: FrameEvent) -> None:
        """Queue one frame (never waits; drops the oldest queued frame when full)."""
        with self._cond:
            if self._closing:
                return
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1
            self._queue.append((self._generation, event))
            self._cond.notify()

    publish_frame = on_frame

    def end_sequence(self) -> None:
        """The run's networks may go away: the queued frames keep the last decoder weights."""
        with self._source_lock:
            self._decoder_state = None

    def close(self, timeout_s: float = 30.0) -> None:
        """Publish what is queued (up to ``timeout_s``), finish the MCAP file, stop the server.
        Idempotent."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("covio viewer: still publishing after %.0f s; closing anyway", timeout_s)
        self._stop_sinks()
        if self.dropped:
            log.info("covio viewer: %d frames dropped (the view fell behind)", self.dropped)

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _stop_sinks(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
            self.mcap = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    # ------------------------------------------------------------------ the view's thread
    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                generation, event = self._queue.popleft()
            began = time.perf_counter()
            try:
                self._publish(generation, event)
            except Exception as exc:  # a broken view must not stop the run
                if len(self.errors) < 10:
                    log.warning("covio viewer: frame %d not shown: %r", event.index, exc)
                self.errors.append(repr(exc))
            self.busy_s += time.perf_counter() - began

    def _refresh_depth(self, force: bool) -> None:
        self._since_refresh += 1
        if not force and self._since_refresh < self.depth_refresh_every:
            return
        with self._source_lock:
            networks, state = self._networks, self._decoder_state
            if networks is None:
                return
            if self._depth_view is None or self._depth_view.source is not networks:
                self._depth_view = _DepthView(networks)
            if state is not None:
                self._depth_view.refresh(state())
        self._since_refresh = 0

    def _publish(self, generation: int, event: FrameEvent) -> None:
        from foxglove.messages import (
            FrameTransform,
            FrameTransforms,
            Pose,
            PosesInFrame,
            Quaternion,
            RawImage,
            Timestamp,
            Vector3,
        )

        new_sequence = generation != self._shown_generation
        if new_sequence:
            self._shown_generation = generation
            self._estimate_poses, self._truth_poses, self._truth_origin = [], [], None
        now_ns = time.time_ns()
        stamp = Timestamp(now_ns // 1_000_000_000, now_ns % 1_000_000_000)

        def pose(T: np.ndarray) -> Any:
            x, y, z, w = matrix_to_quaternion(T[:3, :3])
            return Pose(
                position=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                orientation=Quaternion(x=x, y=y, z=z, w=w),
            )

        def transform(parent: str, child: str, T: np.ndarray) -> Any:
            x, y, z, w = matrix_to_quaternion(T[:3, :3])
            return FrameTransform(
                timestamp=stamp,
                parent_frame_id=parent,
                child_frame_id=child,
                translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                rotation=Quaternion(x=x, y=y, z=z, w=w),
            )

        def raw(rgb: np.ndarray) -> Any:
            rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
            h, w = rgb.shape[:2]
            return RawImage(
                timestamp=stamp,
                frame_id="camera",
                width=w,
                height=h,
                encoding="rgb8",
                step=3 * w,
                data=rgb.tobytes(),
            )

        wanted = self._wanted
        T = np.asarray(event.T_world_cam, dtype=np.float64)
        map_world = np.eye(4)
        map_world[:3, :3] = R_MAP_WORLD
        if wanted(TOPIC_IMAGE):
            self._image.log(raw(event.image), log_time=now_ns)
        due = time.perf_counter() >= self._next_depth_s or new_sequence
        if self.depth_every and self.published % self.depth_every == 0 and due:
            self._refresh_depth(force=new_sequence)
            if self._depth_view is not None and wanted(TOPIC_DEPTH):
                began = time.perf_counter()
                disparity = self._depth_view.disparity(event.image)
                self._depth.log(raw(colourise_disparity(disparity)), log_time=now_ns)
                self.depth_images += 1
                if self.depth_budget is not None:
                    took = time.perf_counter() - began
                    self._next_depth_s = began + took / self.depth_budget
        if wanted(TOPIC_TRANSFORMS):
            self._transforms.log(
                FrameTransforms(
                    transforms=[
                        transform("map", "world", map_world),
                        transform("world", "camera", T),
                    ]
                ),
                log_time=now_ns,
            )
        # The trajectories grow even when nobody watches: a client that connects later sees
        # them whole.
        self._estimate_poses.append(pose(T))
        if wanted(TOPIC_ESTIMATE):
            self._estimate.log(
                PosesInFrame(timestamp=stamp, frame_id="world", poses=self._estimate_poses),
                log_time=now_ns,
            )
        if event.ground_truth is not None:
            truth = np.asarray(event.ground_truth, dtype=np.float64)
            if self._truth_origin is None:
                self._truth_origin = np.linalg.inv(truth)
            self._truth_poses.append(pose(self._truth_origin @ truth))
            if wanted(TOPIC_GROUND_TRUTH):
                self._ground_truth.log(
                    PosesInFrame(timestamp=stamp, frame_id="world", poses=self._truth_poses),
                    log_time=now_ns,
                )
        if wanted(TOPIC_STATS):
            self._stats.log(json.dumps(stats_message(event, self.dropped)), log_time=now_ns)
        self.published += 1

    def _wanted(self, topic: str) -> bool:
        """Whether a message on ``topic`` goes anywhere: an MCAP file records everything, the
        server only what a client subscribed to (so with nobody watching, the view neither
        runs its depth pass nor builds messages)."""
        return self.mcap is not None or self.subscribers(topic) > 0
