"""What the ONNX Runtime predictor costs the first time: exporting PoseNet's encoder.

``covio run --async`` and ``covio ros2 node`` with ``--predictor-backend onnxruntime`` (or
``auto`` where ONNX Runtime can run) export the shipped model's pose encoder once into covio's
cache folder (:class:`covio.export.pose_encoder.OnnxPoseEncoder`) and load it from there after.
For ``--repeats`` fresh, empty cache folders this times, in this process:

* ``first_s``: the constructor with an empty cache (the export, the graph's load and the check
  against PyTorch), and ``export_s`` the export alone (its ``export_seconds``);
* ``cached_s``: the constructor again with the file in the cache (load and check only).

The first repeat also pays for importing the exporter (``torch.onnx``, onnxscript), as a user's
first run does. Writes ``benchmarks/results/onnx_export.json`` (with the provenance: model
hash, commit, CPU, date) and prints it. Run it alone on the machine: timings under contention
mean nothing.

    python benchmarks/onnx_export.py [--repeats 3] [--threads 1] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from covio.io import atomic_write_text
from covio.provenance import provenance

RESULTS = Path(__file__).resolve().parent / "results" / "onnx_export.json"


def time_export(networks: Any, threads: int) -> dict[str, float]:
    """One export into an empty cache folder, then one load from it: wall seconds."""
    from covio.export.pose_encoder import OnnxPoseEncoder

    height, width = networks.config.height, networks.config.width
    with tempfile.TemporaryDirectory(prefix="covio-onnx-") as cache:
        start = time.perf_counter()
        first = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=threads, cache=cache)
        first_s = time.perf_counter() - start
        if not first.exported:
            raise RuntimeError(f"{cache}: the encoder was not exported into an empty folder")
        start = time.perf_counter()
        cached = OnnxPoseEncoder(networks.pose_encoder, height, width, threads=threads, cache=cache)
        cached_s = time.perf_counter() - start
        if cached.exported:
            raise RuntimeError(f"{cache}: the second constructor exported again")
        return {
            "first_s": round(first_s, 3),
            "export_s": round(first.export_seconds, 3),
            "cached_s": round(cached_s, 3),
            "graph_bytes": first.path.stat().st_size,
        }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch and ONNX Runtime threads")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    from covio.export.pose_encoder import unavailable_reason
    from covio.models.checkpoint import load_checkpoint

    reason = unavailable_reason()
    if reason is not None:
        print(f"onnx_export: the ONNX Runtime predictor needs {reason}", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    networks = load_checkpoint("shipped")
    runs = []
    for repeat in range(args.repeats):
        runs.append(time_export(networks, args.threads))
        print(f"repeat {repeat + 1}: {runs[-1]}", file=sys.stderr)
    results = {
        "provenance": provenance("shipped"),
        "settings": {
            "resolution": [networks.config.height, networks.config.width],
            "threads": args.threads,
            "repeats": args.repeats,
        },
        "runs": runs,
        "first_s_range": [min(r["first_s"] for r in runs), max(r["first_s"] for r in runs)],
        "cached_s_range": [min(r["cached_s"] for r in runs), max(r["cached_s"] for r in runs)],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
