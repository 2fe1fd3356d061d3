"""One session of ``covio ros2 node`` for the ROS 2 benchmarks (not a benchmark itself).

:func:`node_session` starts the node as its own process (one torch thread), a listener of its
``/covio/odometry`` and ``/covio/status`` in this process, waits until the node publishes,
plays the frames at a rate with :func:`covio.ros2.play.publish_frames` (stamped with the wall
time of sending), lets the last answers arrive, and stops the node with SIGINT, as a user's
Ctrl-C. ``rclpy.init`` and the DDS set-up (:func:`covio.ros2.dds.configure_dds`) are the
caller's. Used by ``benchmarks/ros2_latency.py`` and ``benchmarks/ros2_spread.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def node_session(
    node_args: list[str],
    frames: list,
    *,
    domain: int,
    rate_hz: float,
    log_path: Path,
    settle_s: float,
    record: Callable[[Any], Any],
    name: str = "covio_bench",
) -> tuple[Any, dict[tuple[int, int], Any], dict[str, Any]]:
    """``covio ros2 node NODE_ARGS --domain-id DOMAIN`` fed ``frames``; returns the player's
    summary, ``record(message)`` of every Odometry by its stamp ``(sec, nanosec)``, and the
    node's last status (``{}`` if none came). The node's output goes to ``log_path``; a node
    that does not come up within 300 s raises ``RuntimeError`` with its log."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from covio.ros2.play import PlaySettings, publish_frames

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "covio.ros2", "ros2", "node", *node_args]
    command += ["--domain-id", str(domain)]
    process = subprocess.Popen(
        command, stdout=log_path.open("wb"), stderr=subprocess.STDOUT, env=env
    )
    listener = rclpy.create_node(f"{name}_listener")
    received: dict[tuple[int, int], Any] = {}
    statuses: list[dict] = []

    def on_odometry(msg: Any) -> None:
        received[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = record(msg)

    listener.create_subscription(Odometry, "/covio/odometry", on_odometry, 100)
    listener.create_subscription(
        String, "/covio/status", lambda m: statuses.append(json.loads(m.data)), 100
    )
    executor = SingleThreadedExecutor()
    executor.add_node(listener)
    threading.Thread(target=executor.spin, daemon=True).start()
    player = rclpy.create_node(f"{name}_player")
    try:
        deadline = time.monotonic() + 300
        while listener.count_publishers("/covio/odometry") == 0:
            if time.monotonic() > deadline or process.poll() is not None:
                raise RuntimeError(f"the node did not come up:\n{log_path.read_text()}")
            time.sleep(0.1)
        settings = PlaySettings(rate_hz=rate_hz, stamp="now", wait_s=120, linger_s=3)
        summary = publish_frames(player, frames, settings)
        time.sleep(settle_s)
        final = statuses[-1] if statuses else {}
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(120)
        executor.shutdown()
        player.destroy_node()
        listener.destroy_node()
    return summary, received, final
