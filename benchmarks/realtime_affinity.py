"""The real-time predictor's latency beside the learner with and without CPUs of their own
(issue 28: p95 ≤ 50 ms beside the learner at 10 Hz, 320×96).

With ``split_cpus`` (:attr:`covio.realtime.RealtimeConfig.split_cpus`, ``--split-cpus on``)
the learner process runs on the last CPU of this process's set and the predictor's thread on
the others; without it the operating system places both, and on a 2-core machine the
learner's step then lands on the predictor's core now and then. This script runs
:class:`covio.realtime.RealtimeOdometry` on a synthetic drive (the shipped model at its 320×96)
replayed at ``--rate-hz`` beside the learner with ``covio run --async``'s defaults (the
real-time settings of :mod:`covio.realtime.defaults`, one thread each), for each predictor
backend (``torch``, ``onnxruntime``) with the split off and on, interleaved per repeat (off
torch, off onnxruntime, on torch, on onnxruntime, …), so that a change of the machine's load
falls on all four; ratios are taken within this run only. The latency of a frame is
:attr:`covio.realtime.PoseEstimate.latency_s`; frames the gate skips and the first
``--warmup`` are left out.

The rule for the default, fixed here before the first run of this script (an exploratory run
of the same comparison, 2 × 140 frames, PyTorch predictor, gave p95 58.3 → 50.5 ms; it is not
counted): :data:`covio.realtime.defaults.SPLIT_CPUS` becomes ``True`` only if, with the
default predictor backend (PyTorch), the pooled p95 beside the learner with the split is below
the one without it **and** the pooled fraction of kept triplets the learner adapted is not
lower by more than 0.05; otherwise it stays ``False``. ONNX Runtime's rows are reported, not
judged.

Writes benchmarks/results/realtime_affinity.json (with :func:`covio.provenance.provenance`) and
prints it:

    .venv/bin/python benchmarks/realtime_affinity.py [--frames 150] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from covio.io import write_json
from covio.provenance import provenance
from predictor_backend import (  # this folder's script
    add_latency_arguments,
    latency_settings,
    latency_summary,
    predictor_run,
    shipped_drive,
)

RESULTS = Path(__file__).parent / "results" / "realtime_affinity.json"
BACKENDS = ("torch", "onnxruntime")
SPLITS = (False, True)
MAX_ADAPTED_DROP = 0.05


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_latency_arguments(parser, repeats=3, out=RESULTS)
    args = parser.parse_args()
    if len(os.sched_getaffinity(0)) < 2:
        print("realtime_affinity: needs at least two CPUs to split", file=sys.stderr)
        return 2
    networks, frames = shipped_drive(args)
    found: dict[str, dict[str, list[dict]]] = {b: {"off": [], "on": []} for b in BACKENDS}
    for repeat in range(args.repeats):
        for split in SPLITS:
            for backend in BACKENDS:
                case = "on" if split else "off"
                print(f"repeat {repeat + 1}: {backend} split {case}", file=sys.stderr)
                found[backend][case].append(
                    predictor_run(networks, frames, backend, True, args.rate_hz, split)
                )
    table = {
        b: {case: latency_summary(runs, args.warmup) for case, runs in cases.items()}
        for b, cases in found.items()
    }
    ratios = {
        b: {
            key: round(table[b]["on"][key] / table[b]["off"][key], 3)
            for key in ("p50_ms", "p95_ms")
        }
        for b in BACKENDS
    }
    judged = table["torch"]
    adapted_drop = judged["off"]["adapted_fraction_mean"] - judged["on"]["adapted_fraction_mean"]
    split_default = bool(
        judged["on"]["p95_ms"] < judged["off"]["p95_ms"] and adapted_drop <= MAX_ADAPTED_DROP
    )
    results = {
        "provenance": provenance("shipped"),
        "settings": {
            **latency_settings(args, networks),
            "order": "interleaved per repeat: split off, then on; torch, onnxruntime",
            "rule": "split_cpus becomes the default iff, with the PyTorch predictor, the pooled "
            "p95 beside the learner is lower with the split and the mean adapted fraction is "
            f"not lower by more than {MAX_ADAPTED_DROP}",
        },
        "backends": table,
        "on_over_off": ratios,
        "torch_adapted_fraction_drop": round(adapted_drop, 4),
        "split_cpus_default": split_default,
    }
    print(write_json(args.out, results))  # creates the folder
    return 0


if __name__ == "__main__":
    sys.exit(main())
