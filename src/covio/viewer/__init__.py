"""The live view of a run (Foxglove WebSocket server, MCAP recording): :class:`LiveView`
observes :class:`covio.runs.AdaptRun` / :class:`covio.runs.RealtimeRun` frame by frame
(:class:`covio.runs.sequence.RunObserver`) without slowing them down. Needs the Foxglove SDK
(``covio[robot]``), imported when a view is made."""

from covio.viewer.convert import colourise_disparity, matrix_to_quaternion, stats_message
from covio.viewer.live import DEFAULT_PORT, TOPICS, LiveView

__all__ = [
    "DEFAULT_PORT",
    "TOPICS",
    "LiveView",
    "colourise_disparity",
    "matrix_to_quaternion",
    "stats_message",
]
