"""The asynchronous learner's default settings: what keeps up in real time on a robot's CPU.

The paper's ``c = 5`` update cycles on ``b = 3`` triplets at the network resolution cost one to
two seconds per step on a 2-core CPU at 320×96, so at 10 Hz the learner adapts a few per cent
of the triplets. ``benchmarks/realtime_frontier.py`` runs asynchronous CoVIO across the
settings that trade the learner's cost for learning and picks, by a rule fixed before the sweep,
the one :data:`REALTIME_LEARNER` holds; ``covio run --async`` and ``covio ros2 node`` use it
unless ``--paper-settings`` (or an explicit ``--update-cycles``, ``--batch-size``,
``--frozen-depth-stages``, ``--train-height/--train-width``) says otherwise. Measured numbers:
docs/realtime-and-robot.md.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from covio.online import OnlineConfig
from covio.precisions import Precision

__all__ = [
    "BF16_ACCURACY_HOLDS",
    "PAPER_LEARNER",
    "REALTIME_LEARNER",
    "SPLIT_CPUS",
    "realtime_online_config",
    "realtime_precision",
]

PAPER_LEARNER: dict[str, Any] = {"update_cycles": 5, "batch_size": 3, "frozen_depth_stages": 0}
# benchmarks/results/realtime_frontier.json (2026-12-23, commit c04e2b2, AMD EPYC Zen 2, 2 cores,
# no AMX; the shipped model at 320×96, 10 Hz, one run per drive and setting, the learner taking
# the predictor's PoseNet-encoder maps): the one setting that adapted at least half the
# triplets on every drive (53–64 %, 0.15–0.18 s per step) is one update cycle on the current
# triplet alone with the depth decoder's four lowest-resolution stages kept at their source
# weights (only its full-resolution stage, the disparity heads and the pose decoder learn); its
# mean t_err over the four drives, 35.2 %, is also the lowest of the thirteen settings (38.2 %
# with the whole decoder learning at 34–45 % adapted, 45.8 % for the paper's c = 5, b = 3 at
# 3–6 %, 61.5 % for only-source). b = 1: no replay samples in the batch.
REALTIME_LEARNER: dict[str, Any] = {"update_cycles": 1, "batch_size": 1, "frozen_depth_stages": 4}


# Whether the predictor and the learner get CPUs of their own by default
# (:attr:`covio.realtime.RealtimeConfig.split_cpus`, ``--split-cpus``), by the rule of
# benchmarks/realtime_affinity.py: benchmarks/results/realtime_affinity.json (2026-12-24,
# commit 8b0709b, AMD EPYC Zen 2, 2 cores; 3 × 140 timed frames per case, interleaved): with
# the PyTorch predictor the pooled p95 beside the learner fell 67.6 → 63.8 ms (0.94×) and the
# adapted fraction did not fall (0.69 → 0.70), so the split is on. The gain is smaller than the
# spread between runs (per-run p95 54–75 ms without, 50–78 with), and with the ONNX Runtime
# predictor the p95 rose 46.0 → 53.3 ms in the same run (not judged by the rule).
SPLIT_CPUS: bool = True


def realtime_online_config(config: OnlineConfig, *, paper: bool = False) -> OnlineConfig:
    """``config`` with the asynchronous defaults (or the paper's settings with ``paper``)."""
    return dataclasses.replace(config, **(PAPER_LEARNER if paper else REALTIME_LEARNER))


# benchmarks/results/realtime_precision.json (2026-12-23, commit fda7db4, AMD EPYC Zen 2 without
# AMX, so bf16 emulated: numerics only): bfloat16 kept the real-time default learner's (run
# synchronously, every kept triplet adapted) and only-source's t_err within 10 % or 0.5 points
# of float32's on all four drives (the rule in benchmarks/realtime_precision.py; the largest
# gap 0.42 points, 4.7 %, on the highway drive). None would mean: not measured.
BF16_ACCURACY_HOLDS: bool | None = True


def realtime_precision(
    device_type: str,
    amx_bf16: bool | None = None,
    accuracy_holds: bool | None = None,
    predictor_backend: str = "torch",
) -> tuple[Precision, str]:
    """The asynchronous learner's (and its predictor's) precision where none is given, and why:
    ``"bf16"`` on a CPU with AMX-BF16 matrix units where bfloat16 passed the accuracy check
    (:data:`BF16_ACCURACY_HOLDS`), else ``"fp32"`` (on a CPU without AMX bf16 is emulated and
    several times slower; on CUDA fp32 is the paper's). ``amx_bf16``: whether the CPU has the
    units (default: read from ``/proc/cpuinfo``, :func:`covio.provenance.cpu_description`);
    ``accuracy_holds``: default :data:`BF16_ACCURACY_HOLDS`; ``predictor_backend``: what runs
    the predictor's encoder (``"onnxruntime"`` and ``"onnxruntime-int8"`` take float32 input
    only, so fp32 then)."""
    if device_type != "cpu":
        return "fp32", f"fp32 on {device_type} (the paper's)"
    if predictor_backend in ("onnxruntime", "onnxruntime-int8"):
        return "fp32", f"fp32: the ONNX Runtime predictor ({predictor_backend}) runs fp32 only"
    if amx_bf16 is None:
        from covio.provenance import cpu_description

        amx_bf16 = bool(cpu_description()["amx_bf16"])
    if not amx_bf16:
        return "fp32", "fp32: this CPU has no AMX-BF16 units (bf16 would be emulated, slower)"
    holds = BF16_ACCURACY_HOLDS if accuracy_holds is None else accuracy_holds
    if not holds:
        checked = "failed" if holds is False else "has not been run for"
        return "fp32", (
            f"fp32: this CPU has AMX-BF16 units, but bf16's accuracy check {checked} the "
            "shipped model (benchmarks/realtime_precision.py)"
        )
    return "bf16", "bf16: this CPU has AMX-BF16 units and bf16 passed the accuracy check"
