"""What the live view (covio.viewer.LiveView) costs the learner and the predictor.

The shipped model, default learner settings, the synthetic ``synth:sunny_city`` sequence,
one torch thread:

* synchronous learner (``covio adapt``'s loop, :func:`covio.runs.sequence.step_frames`):
  seconds per frame with no viewer, a viewer with no client (it then runs no depth pass and
  builds no message), a viewer with a stalled client (connected, subscribed to everything,
  never reads) and a viewer recording MCAP. A run without the view comes before and after
  every run with it (none A none B none C none A ...), and each run with the view is compared
  with the mean of its two neighbours: drift on a shared machine cancels to first order. The
  overhead is the median of these paired ratios over the repeats; the poses of every run are
  compared with the first (they must be identical);
* asynchronous run (``covio run --async``, :class:`covio.runs.RealtimeRun` at 10 Hz): the
  predictor's latency p50 / p95 and the learner's adapted fraction without a viewer, with a
  viewer and no client, and with a viewer recording MCAP (every message built, the depth pass
  at its budget), paired the same way;
* the run thread's cost of one ``on_frame`` call, the view thread's own time per frame, and
  the host's steal time over the benchmark (``top``'s ``st``: how quiet the machine was).

    flock /tmp/covio-heavy.lock .venv/bin/python benchmarks/viewer_overhead.py \
        [--frames 20] [--repeats 3] [--out benchmarks/results/viewer_overhead.json]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.models.checkpoint import load_checkpoint
from covio.online import Learner, OnlineConfig
from covio.runs import RealtimeRun, SequenceRecord
from covio.runs.sequence import FrameEvent, step_frames
from covio.specs import open_sequences
from covio.viewer import LiveView


def stalled_client(port: int) -> socket.socket:
    """Connect, subscribe to every channel, never read again (the socket's buffers fill)."""
    import base64
    import struct

    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n"
        ).encode()
    )
    data = b""
    channels: list[int] = []
    while len(channels) < 6:  # read the handshake, serverInfo and the advertisements
        data += sock.recv(65536)
        if b"\r\n\r\n" in data and not channels:
            data = data.split(b"\r\n\r\n", 1)[1]
        while len(data) >= 2:
            length, offset = data[1] & 0x7F, 2
            if length == 126:
                (length,), offset = struct.unpack(">H", data[2:4]), 4
            elif length == 127:
                (length,), offset = struct.unpack(">Q", data[2:10]), 10
            if len(data) < offset + length:
                break
            payload, data = data[offset : offset + length], data[offset + length :]
            message = json.loads(payload) if payload[:1] == b"{" else {}
            if message.get("op") == "advertise":
                channels += [c["id"] for c in message["channels"]]
    body = json.dumps(
        {
            "op": "subscribe",
            "subscriptions": [{"id": i + 1, "channelId": c} for i, c in enumerate(channels)],
        }
    ).encode()
    mask = os.urandom(4)
    header = bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(body))
    sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    return sock


CONDITIONS = ("no_client", "stalled", "mcap")
ASYNC_CONDITIONS = ("viewer", "mcap")  # viewer: no client


def _cpu_times() -> list[int]:
    with open("/proc/stat") as f:
        return [int(v) for v in f.readline().split()[1:]]


def _steal_percent(before: list[int], after: list[int]) -> float | None:
    """The host's steal time over the benchmark, % of all CPU time (``top``'s ``st``)."""
    delta = [b - a for a, b in zip(before, after, strict=True)]
    return 100.0 * delta[7] / sum(delta) if len(delta) > 7 and sum(delta) else None


def sync_run(nets: Any, sequence: Any, name: str, view: LiveView | None) -> tuple[float, Any]:
    learner = Learner(copy.deepcopy(nets), OnlineConfig())
    learner.begin_sequence(name)
    record = step_frames(learner, sequence, SequenceRecord(name), observer=view)
    return record.seconds / len(record), np.stack(record.poses)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--async-frames", type=int, default=60)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/viewer_overhead.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    nets = load_checkpoint("shipped")
    H, W = nets.config.height, nets.config.width
    spec = f"synth:sunny_city:frames={args.frames}"
    [(name, sequence)] = open_sequences([spec], H, W, None, {})
    sync: dict[str, list[float]] = {k: [] for k in ("none", *CONDITIONS)}
    paired: dict[str, list[float]] = {k: [] for k in CONDITIONS}
    identical: dict[str, bool] = {}
    view_busy: list[float] = []
    reference = None
    depth_share = None
    steal_before = _cpu_times()
    # A run without the view before and after every run with it: each condition is compared
    # with the mean of its two neighbours (drift on a shared machine cancels to first order).
    schedule = [c for _ in range(args.repeats) for pair in CONDITIONS for c in ("none", pair)]
    schedule.append("none")
    times: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for run, condition in enumerate(schedule):
            view: LiveView | None = None
            client = None
            if condition == "no_client":
                view = LiveView(port=0)
            elif condition == "stalled":
                view = LiveView(port=0)
                client = stalled_client(view.port or 0)
                time.sleep(0.5)
            elif condition == "mcap":
                view = LiveView(port=None, mcap_path=Path(tmp) / f"run{run}.mcap")
            seconds, poses = sync_run(nets, sequence, name, view)
            if view is not None:
                view.close()
                view_busy.append(view.busy_s / max(view.published, 1))
            if client is not None:
                client.close()
            if reference is None:
                reference = poses
            identical[condition] = identical.get(condition, True) and bool(
                np.array_equal(poses, reference)
            )
            sync[condition].append(seconds)
            times.append(seconds)
            print(f"sync run {run} {condition}: {seconds:.3f} s/frame", flush=True)
        for run, condition in enumerate(schedule):
            if condition != "none":
                neighbours = 0.5 * (times[run - 1] + times[run + 1])
                paired[condition].append(100.0 * (times[run] / neighbours - 1.0))

        # the run thread's cost of one on_frame call (queue full: drops included)
        event = FrameEvent(name, 0, 0.0, np.zeros((H, W, 3), np.uint8), np.eye(4))
        with LiveView(port=0, queue_size=4, depth_every=0) as view:
            began = time.perf_counter()
            for _ in range(2000):
                view.on_frame(event)
            on_frame_s = (time.perf_counter() - began) / 2000

        asynchronous: dict[str, dict[str, list[float]]] = {
            k: {"latency_p50_s": [], "latency_p95_s": [], "learner_adapted_fraction": []}
            for k in ("none", *ASYNC_CONDITIONS)
        }
        async_spec = f"synth:sunny_city:frames={args.async_frames}"
        async_schedule = [
            c for _ in range(args.repeats) for pair in ASYNC_CONDITIONS for c in ("none", pair)
        ] + ["none"]
        p50: list[float] = []
        for repeat, condition in enumerate(async_schedule):
            async_view = None
            if condition == "viewer":
                async_view = LiveView(port=0)
            elif condition == "mcap":
                async_view = LiveView(port=None, mcap_path=Path(tmp) / f"async{repeat}.mcap")
            metrics: dict[str, Any] = {}

            def keep(_folder: str, m: dict[str, Any], out: dict[str, Any] = metrics) -> None:
                out.update(m)

            RealtimeRun(
                run_dir=Path(tmp) / f"async-{condition}-{repeat}",
                networks=copy.deepcopy(nets),
                sequences=open_sequences([async_spec], H, W, None, {}),
                online=OnlineConfig(),
                rate_hz=10.0,
                save_weights=False,
                lengths_m=(10.0,),
                observer=async_view,
            ).run(on_sequence=keep)
            if async_view is not None:
                async_view.close()
                depth_share = async_view.depth_images / max(async_view.published, 1)
            for key, values in asynchronous[condition].items():
                values.append(float(metrics[key]))
            p50.append(float(metrics["latency_p50_s"]))
            print(
                f"async {condition} run {repeat}: latency p50 "
                f"{1e3 * metrics['latency_p50_s']:.1f} ms p95 "
                f"{1e3 * metrics['latency_p95_s']:.1f} ms, adapted "
                f"{metrics['learner_adapted_fraction']:.2f}",
                flush=True,
            )
        async_paired: dict[str, list[float]] = {
            condition: [
                100.0 * (p50[k] / (0.5 * (p50[k - 1] + p50[k + 1])) - 1.0)
                for k, c in enumerate(async_schedule)
                if c == condition
            ]
            for condition in ASYNC_CONDITIONS
        }
    steal_percent = _steal_percent(steal_before, _cpu_times())

    def summary(values: list[float]) -> dict[str, float]:
        return {"median": float(np.median(values)), "min": min(values), "max": max(values)}

    base = float(np.median(sync["none"]))
    result = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "torch_threads": 1,
        },
        "settings": {
            "model": f"shipped (ResNet-18, {W}x{H})",
            "sequence": spec,
            "online": OnlineConfig().to_dict(),
            "repeats": args.repeats,
            "async_sequence": async_spec,
            "async_rate_hz": 10.0,
        },
        "sync_seconds_per_frame": {k: summary(v) for k, v in sync.items()},
        "sync_overhead_percent": {k: float(np.median(v)) for k, v in paired.items()},
        "sync_overhead_percent_per_repeat": paired,
        "sync_overhead_percent_unpaired": {
            k: 100.0 * (float(np.median(v)) / base - 1.0) for k, v in sync.items() if k != "none"
        },
        "host_steal_percent": steal_percent,
        "sync_poses_identical": identical,
        "async": {k: {m: summary(v) for m, v in per.items()} for k, per in asynchronous.items()},
        "async_latency_p50_overhead_percent": {
            k: float(np.median(v)) for k, v in async_paired.items()
        },
        "async_latency_p50_overhead_percent_per_repeat": async_paired,
        "on_frame_call_s": on_frame_s,
        "view_thread_seconds_per_frame": float(np.median(view_busy)) if view_busy else None,
        "async_depth_images_per_frame": depth_share,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
