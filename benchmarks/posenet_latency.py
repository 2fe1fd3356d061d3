"""PoseNet single-pair latency: torch fp32, torch bf16 and ONNX Runtime, 1 and 2 threads.

PoseNet is the asynchronous predictor's network (one pair of frames per camera frame), so its
latency bounds the frame rate a deployment keeps up with. For each resolution (320×96 and
640×192, ResNet-18, the timings do not depend on the weights) and thread count:

* ``torch_fp32``: eval mode, float32, contiguous memory, ``torch.no_grad``;
* ``torch_bf16``: :func:`covio.accel.autocast` ``bf16`` with channels-last parameters
  (:func:`covio.accel.set_memory_format`), the fast path the predictor can take;
* ``onnxruntime``: the :func:`covio.export.onnx.export_onnx` file, CPU execution provider,
  ``intra_op_num_threads`` = threads, sequential execution.

Each case runs ``--warmup`` untimed calls, then ``--iterations`` timed ones (batch 1); p50 and
p95 of the wall time per call in milliseconds. Writes ``benchmarks/results/posenet_latency.json``
and prints it. Run it alone on the machine (``flock /tmp/covio-heavy.lock``): timings under
contention mean nothing.

    python benchmarks/posenet_latency.py [--iterations 50] [--output FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.accel import autocast, set_memory_format
from covio.export.onnx import OnnxNetworks, export_onnx
from covio.models import ModelConfig, Networks

RESOLUTIONS = ((320, 96), (640, 192))
THREADS = (1, 2)
DEFAULT_OUTPUT = Path(__file__).parent / "results" / "posenet_latency.json"


def _percentiles(times_s: list[float]) -> dict[str, float]:
    ms = np.asarray(times_s) * 1e3
    return {
        "p50_ms": round(float(np.percentile(ms, 50)), 3),
        "p95_ms": round(float(np.percentile(ms, 95)), 3),
        "mean_ms": round(float(ms.mean()), 3),
    }


def _time(call: Any, warmup: int, iterations: int) -> dict[str, float]:
    for _ in range(warmup):
        call()
    times = []
    for _ in range(iterations):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return _percentiles(times)


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _cpu_flags() -> list[str]:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                return sorted(f for f in flags if f in {"avx512_bf16", "amx_bf16", "avx512f"})
    except OSError:
        pass
    return []


def run(iterations: int, warmup: int) -> dict[str, Any]:
    results: list[dict[str, Any]] = []
    for width, height in RESOLUTIONS:
        torch.manual_seed(0)
        nets = Networks(ModelConfig(height=height, width=width)).eval()
        a = torch.rand(1, 3, height, width)
        b = torch.rand(1, 3, height, width)
        fast = set_memory_format(Networks(ModelConfig(height=height, width=width)).eval(), True)
        fast.load_state_dict(nets.state_dict())
        with tempfile.TemporaryDirectory() as tmp:
            export_onnx(nets, tmp, check=True)
            for threads in THREADS:
                torch.set_num_threads(threads)
                onnx_nets = OnnxNetworks(tmp, threads=threads)
                a_np, b_np = a.numpy(), b.numpy()

                def torch_fp32(nets: Networks = nets, a: Any = a, b: Any = b) -> None:
                    with torch.no_grad():
                        nets.pose(a, b)

                def torch_bf16(fast: Networks = fast, a: Any = a, b: Any = b) -> None:
                    with torch.no_grad(), autocast("bf16", "cpu"):
                        fast.pose(a, b)

                def onnxruntime(
                    onnx_nets: OnnxNetworks = onnx_nets, a_np: Any = a_np, b_np: Any = b_np
                ) -> None:
                    onnx_nets.pose(a_np, b_np)

                for name, call in (
                    ("torch_fp32", torch_fp32),
                    ("torch_bf16", torch_bf16),
                    ("onnxruntime", onnxruntime),
                ):
                    stats = _time(call, warmup, iterations)
                    row = {"resolution": f"{width}x{height}", "threads": threads, "backend": name}
                    results.append({**row, **stats})
                    print(json.dumps(results[-1]), flush=True)
    import onnxruntime as ort

    return {
        "benchmark": "PoseNet (ResNet-18, two frames) single-pair latency, batch 1, CPU",
        "machine": {
            "cpu": _cpu_name(),
            "cpu_flags": _cpu_flags(),
            "cores_visible": os.cpu_count(),
        },
        "versions": {"torch": torch.__version__, "onnxruntime": ort.__version__},
        "iterations": iterations,
        "warmup": warmup,
        "results": results,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=50)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT)
    args = parser.parse_args()
    report = run(args.iterations, args.warmup)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(report, indent=2) + "\n"
    args.output.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
