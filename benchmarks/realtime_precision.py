"""Does bfloat16 keep the real-time learner's accuracy? The check behind the asynchronous
learner's precision choice (issue "Real time on a robot's CPU": bf16 where the CPU has AMX-BF16
units *and the accuracy check holds*, fp32 elsewhere).

On the four drives of ``benchmarks/realtime_frontier.py`` (the two shared KITTI excerpts, speed
from the ground-truth poses, skipped where ``../shared`` is absent; ``forest_road`` as the
``intersection`` preset and ``snowy_road`` as ``highway``, seed 78, 100 frames) it runs, with
the shipped model (or ``--checkpoint``), in float32 and in bfloat16 autocast:

* only-source (PoseNet alone: what the real-time predictor computes), and
* the real-time default learner (``covio.realtime.defaults.REALTIME_LEARNER``: one update cycle,
  ``b = 1``, the depth decoder's four low-resolution stages frozen) run *synchronously*, every
  kept triplet adapted, so that the comparison is of numerics alone, not of how many steps a
  learner of one precision or the other kept up with (that depends on the CPU: bf16 is fast
  with AMX and emulated, several times slower, without).

**The rule, fixed before the first run**: the check holds where, for both modes and on every
drive, bf16's t_err (10–50 m segments) is within 10 % or 0.5 points (whichever is larger) of
fp32's (the criterion the previous model met, ``archive/online_learning_precision.json``).
Only then does the asynchronous learner choose bf16 on a CPU with AMX-BF16
(:func:`covio.realtime.defaults.realtime_precision`). The timings written beside the errors are
this machine's (bf16 is emulated where the CPU has no AMX-BF16; ``cpu`` in the provenance says
which).

Writes ``benchmarks/results/realtime_precision.json`` (``--out``) and prints it:

    .venv/bin/python benchmarks/realtime_precision.py [--checkpoint CKPT] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from covio.io import atomic_write_text
from covio.online import Learner, OnlineConfig
from covio.provenance import provenance
from covio.realtime.defaults import REALTIME_LEARNER

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "realtime_precision.json"
PRECISIONS = ("fp32", "bf16")
MODES: dict[str, dict[str, Any]] = {
    "only-source": {"adapt": False},
    "real-time default learner (synchronous)": dict(REALTIME_LEARNER),
}


def _frontier() -> Any:
    """benchmarks/realtime_frontier.py (its drives and helpers), imported from beside."""
    sys.path.insert(0, str(HERE))
    import realtime_frontier

    return realtime_frontier


def holds(fp32: float | None, bf16: float | None) -> bool:
    """The rule's test for one drive and mode: within 10 % or 0.5 points of fp32's t_err."""
    if fp32 is None or bf16 is None:
        return False
    return abs(bf16 - fp32) <= max(0.1 * fp32, 0.5)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default="shipped")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    from covio.models.checkpoint import load_checkpoint

    frontier = _frontier()
    nets = load_checkpoint(args.checkpoint).eval()
    drives = frontier.drives(nets.config.height, nets.config.width)
    results: dict[str, dict[str, Any]] = {}
    for drive, frames in drives.items():
        results[drive] = {}
        for mode, values in MODES.items():
            row: dict[str, Any] = {}
            for precision in PRECISIONS:
                config = dataclasses.replace(OnlineConfig(), **values, precision=precision)
                learner = Learner(frontier._copy(nets), config, device="cpu")
                learner.begin_sequence(drive)
                start = time.perf_counter()
                steps = [learner.step(f, i) for i, f in enumerate(frames)]
                seconds = time.perf_counter() - start
                poses = np.stack([r.T_world_cam for r in steps])
                row[precision] = {
                    **frontier._errors(frames, poses),
                    "seconds": round(seconds, 1),
                    "adapted_steps": sum(r.adapted for r in steps),
                }
            row["holds"] = holds(row["fp32"]["t_err_percent"], row["bf16"]["t_err_percent"])
            results[drive][mode] = row
            print(drive, mode, json.dumps(row), flush=True)
    every = all(row["holds"] for rows in results.values() for row in rows.values())
    out = {
        "what": "t_err % / r_err deg/100 m (10-50 m) in fp32 and bf16 autocast: only-source and "
        "the real-time default learner run synchronously; the rule of the module docstring",
        "settings": {"real-time default learner": REALTIME_LEARNER},
        "results": results,
        "check_holds": bool(results) and every,
        "provenance": provenance(args.checkpoint),
    }
    atomic_write_text(args.out, json.dumps(out, indent=2) + "\n")
    print(json.dumps({"check_holds": out["check_holds"]}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
