"""Asynchronous CoVIO: a real-time predictor beside a background learner process.

* :mod:`covio.realtime.channel`: tear-free weight transfer (versioned double buffer in shared
  memory).
* :mod:`covio.realtime.predictor`: PoseNet on every frame with the latest published weights.
* :mod:`covio.realtime.learner`: the synchronous learner's step in a spawned process, fed the
  newest frame from a one-frame mailbox (frames that arrive while it is busy are skipped and
  counted; their IMU still counts for its distance gate).
* :mod:`covio.realtime.stream`: ``push`` / ``get``, the API a ROS node or camera driver wraps.
* :mod:`covio.realtime.playback`: replay a recorded sequence at its real (or a given) rate.
"""

from covio.realtime.channel import ChannelSpec, TornReadError, WeightChannel, WeightLayout
from covio.realtime.learner import (
    LearnerProcess,
    LearnerReport,
    LearnerSettings,
    load_networks,
    merge_imu,
    save_networks,
)
from covio.realtime.predictor import PoseEstimate, Predictor
from covio.realtime.stream import RealtimeConfig, RealtimeOdometry

__all__ = [
    "ChannelSpec",
    "LearnerProcess",
    "LearnerReport",
    "LearnerSettings",
    "PoseEstimate",
    "Predictor",
    "RealtimeConfig",
    "RealtimeOdometry",
    "TornReadError",
    "WeightChannel",
    "WeightLayout",
    "load_networks",
    "merge_imu",
    "save_networks",
]
