"""Latency of the ROS 2 node: image in → Odometry out, at 10 Hz, 320×96, beside the learner.

The node (``covio ros2 node``, the shipped model, the learner on with its default settings: the
real-time ones of ``covio.realtime.defaults``, or the paper's b = 3, c = 5 with
``--paper-settings``; one torch thread) runs as its own process; this script renders a synthetic
drive (``synth:sunny_city`` at the shipped model's 320×96), publishes it at ``--rate-hz`` with
each image stamped with the wall time at which it is sent
(:func:`covio.ros2.play.publish_frames`, ``stamp="now"``) and subscribes ``/covio/odometry``:
the latency of a frame is the wall time at which its Odometry arrives minus its image's stamp
(DDS both ways, decoding, pairing, PoseNet, the learner's gate and mailbox; all on this machine,
loopback DDS). The node's own figure (image callback → Odometry published) comes from its status
topic. The first ``--warmup`` frames are left out of the percentiles.

Each of ``--backends`` (default: ``torch`` and ``onnxruntime``; also ``onnxruntime-int8`` and
``auto``: what runs the predictor's PoseNet encoder, ``covio ros2 node --predictor-backend``)
gets ``--repeats`` sessions, interleaved (torch, onnxruntime, torch, ...) so that a change in
the machine's load falls on all; the pooled latencies of a backend's sessions give its
percentiles, and each backend's p50 and p95 over PyTorch's are taken within this run only. The
ONNX graphs are exported (or found in covio's cache) before the first session, so no session
waits for an export.

Writes benchmarks/results/ros2_latency.json (with :func:`covio.provenance.provenance`) and
prints it:

    .venv/bin/python benchmarks/ros2_latency.py [--frames 250] [--rate-hz 10] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from covio.io import write_json
from covio.provenance import provenance
from covio.realtime.defaults import REALTIME_LEARNER, SPLIT_CPUS
from ros2_session import node_session  # this folder's module

RESULTS = Path(__file__).parent / "results" / "ros2_latency.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=250)
    parser.add_argument("--rate-hz", type=float, default=10.0)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--domain", default="sunny_city")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument(
        "--paper-settings", action="store_true", help="the node's learner with b = 3, c = 5"
    )
    parser.add_argument(
        "--backends",
        nargs="+",
        choices=["torch", "onnxruntime", "onnxruntime-int8", "auto"],
        default=["torch", "onnxruntime"],
    )
    parser.add_argument("--repeats", type=int, default=2, help="sessions per backend")
    args = parser.parse_args()

    from covio.models.checkpoint import load_checkpoint, save_checkpoint
    from covio.ros2.dds import configure_dds
    from covio.ros2.play import open_play_sequence

    networks = load_checkpoint("shipped")
    height, width = networks.config.height, networks.config.width
    sequence = open_play_sequence(f"synth:{args.domain}:frames={args.frames}", height, width)
    began = time.perf_counter()
    frames = [sequence[i] for i in range(len(sequence))]
    print(f"rendered {len(frames)} frames in {time.perf_counter() - began:.1f} s", file=sys.stderr)

    for int8 in {b == "onnxruntime-int8" for b in args.backends if b != "torch"}:
        from covio.export.pose_encoder import OnnxPoseEncoder

        # made before the sessions, so that none pays for the export (or the quantisation)
        encoder = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=1, int8=int8)
        print(f"ONNX graph: {encoder.path} (made now: {encoder.exported})", file=sys.stderr)

    domain = random.Random(os.getpid()).randint(100, 199)
    configure_dds(domain_id=domain)
    import rclpy

    rclpy.init(args=["bench"])
    sessions: dict[str, list[dict]] = {backend: [] for backend in args.backends}
    try:
        with tempfile.TemporaryDirectory(prefix="covio-ros2-bench-") as tmp:
            checkpoint = save_checkpoint(networks, Path(tmp) / "nets")
            for repeat in range(args.repeats):
                for backend in args.backends:
                    print(f"session {repeat + 1}: {backend}", file=sys.stderr)
                    sessions[backend].append(
                        _session(args, frames, checkpoint, domain, backend, Path(tmp))
                    )
    finally:
        rclpy.shutdown()
    runs = {backend: _pooled(found) for backend, found in sessions.items()}
    results: dict = {
        "provenance": provenance("shipped"),
        "settings": {
            "frames": len(frames),
            "rate_hz": args.rate_hz,
            "resolution": [height, width],
            "warmup_frames_left_out": args.warmup,
            "learner": "on ("
            + (
                "b=3, c=5 (--paper-settings)"
                if args.paper_settings
                else f"the real-time defaults {REALTIME_LEARNER}"
            )
            + ", 1 thread, publish every step)",
            "dds": "loopback UDP + shared memory (covio.ros2.dds)",
            "node_threads": "OMP_NUM_THREADS=1",
            "split_cpus": SPLIT_CPUS,
            "sessions_per_backend": args.repeats,
            "order": "interleaved: " + ", ".join(args.backends) + " per repeat",
        },
        "backends": runs,
    }
    for backend in (b for b in runs if b != "torch" and "torch" in runs):
        results[f"{backend}_over_torch"] = {
            key: runs[backend][key] / runs["torch"][key]
            for key in ("latency_p50_s", "latency_p95_s")
            if runs[backend].get(key) and runs["torch"].get(key)
        }
    print(write_json(args.out, results))  # creates the folder
    return 0


def _pooled(sessions: list[dict]) -> dict:
    """One backend's sessions: latencies pooled into percentiles, each session's status kept."""
    values = np.concatenate([np.asarray(s["latencies_s"]) for s in sessions])
    return {
        "sessions": len(sessions),
        "frames_sent": sum(s["frames_sent"] for s in sessions),
        "late_sends": sum(s["late_sends"] for s in sessions),
        "odometry_received": sum(s["odometry_received"] for s in sessions),
        "odometry_missing_after_warmup": sum(s["missing"] for s in sessions),
        "latency_p50_s": float(np.percentile(values, 50)) if values.size else None,
        "latency_p95_s": float(np.percentile(values, 95)) if values.size else None,
        "latency_max_s": float(values.max()) if values.size else None,
        "node_latency_p50_s_per_session": [s["status"].get("latency_p50_s") for s in sessions],
        "node_latency_p95_s_per_session": [s["status"].get("latency_p95_s") for s in sessions],
        "per_session_p95_s": [
            float(np.percentile(s["latencies_s"], 95)) if s["latencies_s"] else None
            for s in sessions
        ],
        "node_status": [s["status"] for s in sessions],
    }


def _session(
    args: argparse.Namespace,
    frames: list,
    checkpoint: Path,
    domain: int,
    backend: str,
    tmp: Path,
) -> dict:
    """One node process with ``backend``: publish the frames, gather the Odometry arrivals."""
    from covio.ros2.convert import stamp_ns

    node_args = ["--checkpoint", str(checkpoint), "--status-hz", "2"]
    node_args += ["--predictor-backend", backend]
    if args.paper_settings:
        node_args += ["--paper-settings"]
    summary, arrivals, final = node_session(
        node_args,
        frames,
        domain=domain,
        rate_hz=args.rate_hz,
        log_path=tmp / f"node-{backend}.log",
        settle_s=1.0,
        record=lambda msg: time.time(),
    )
    if final.get("predictor_backend") != backend:
        raise RuntimeError(f"the node ran {final.get('predictor_backend')!r}, not {backend!r}")
    assert summary.image_stamps_s is not None
    latencies = []
    missing = 0
    for stamp in summary.image_stamps_s[args.warmup :]:
        arrived = arrivals.get(stamp_ns(stamp))
        if arrived is None:
            missing += 1
        else:
            latencies.append(arrived - stamp)
    return {
        "frames_sent": summary.frames,
        "late_sends": summary.late_frames,
        "odometry_received": len(arrivals),
        "missing": missing,
        "latencies_s": latencies,
        "status": final,
    }


if __name__ == "__main__":
    sys.exit(main())
