"""The asynchronous learner with and without the predictor's PoseNet-encoder features (issue 28:
a cheaper step; ≥ 50 % of the kept triplets adapted at 10 Hz, 320×96, on a 2-core CPU).

The predictor encodes every kept pair (previous kept frame, this one) with PoseNet's frozen
encoder; the learner's triplet (t−2, t−1, t) needs the same two pairs. With
``RealtimeConfig(share_pose_features=True)`` the main process hands the learner the predictor's
maps and its step encodes only the replay samples' pairs (:mod:`covio.realtime.learner`); with
``False`` the learner encodes both pairs again, as before.

Per drive of ``benchmarks/realtime_frontier.py`` (the two shared KITTI excerpts where
``../shared`` is there, the forest_road intersection and snowy_road highway stress drives) and
per learner setting (default: the real-time default ``c1 b1`` and ``c1 b2``), asynchronous
CoVIO at 10 Hz with sharing off and on, ``--repeats`` times, interleaved (off, on, off, on, …)
so that a change of the machine's load falls on both. Written per run: t_err % / r_err °/100 m
(10–50 m), the adapted fraction, the learner's seconds per adapted step, the fraction of
steps that took shared features, the predictor's latency p50 / p95 (ms). The summary gives per
setting the mean over drives and repeats of each, and the ratio on / off of the seconds per
step (both from this run).

Writes benchmarks/results/shared_features.json (with :func:`covio.provenance.provenance`) and
prints it. Run it alone on the machine:

    .venv/bin/python benchmarks/shared_features.py [--repeats 2] [--settings "c1 b1"]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import atomic_write_text
from covio.online import OnlineConfig
from covio.provenance import provenance
from covio.realtime import LearnerSettings, RealtimeConfig, RealtimeOdometry
from covio.realtime.playback import play

HERE = Path(__file__).resolve().parent


def _frontier() -> Any:
    """benchmarks/realtime_frontier.py (its drives and error helpers), loaded from beside."""
    path = HERE / "realtime_frontier.py"
    spec = importlib.util.spec_from_file_location("realtime_frontier", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


frontier = _frontier()
RATE_HZ, SETTINGS = frontier.RATE_HZ, frontier.SETTINGS
RESULTS = HERE / "results" / "shared_features.json"
DEFAULT_SETTINGS = ("c1 b1", "c1 b2")


def run(nets: Any, frames: list, online: OnlineConfig, name: str, share: bool) -> dict[str, Any]:
    settings = LearnerSettings(online=online, publish_every=1, num_threads=1, sequence_name=name)
    config = RealtimeConfig(learner=settings, share_pose_features=share)
    odometry = RealtimeOdometry(frontier._copy(nets), config).start()
    try:
        result = play(odometry, frames, rate_hz=RATE_HZ)
    finally:
        odometry.stop()
    metrics = result.metrics()
    adapted = [r for r in odometry.learner_reports if r.adapted]
    return {
        **frontier._errors(frames, result.poses),
        **frontier._latency([e.latency_s for e in result.estimates[1:]]),
        "adapted_fraction": round(float(metrics["learner_adapted_fraction"] or 0), 3),
        "adapted_steps": len(adapted),
        "triplets": metrics["learner_triplets"],
        "learner_seconds_per_step": round(float(np.mean([r.seconds for r in adapted])), 4)
        if adapted
        else None,
        "shared_fraction": round(sum(r.shared_pose_features for r in adapted) / len(adapted), 3)
        if adapted
        else None,
    }


def _mean(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return round(float(np.mean(values)), 4) if values else None


def summary(results: dict[str, dict[str, dict[str, list[dict]]]]) -> dict[str, Any]:
    """Per setting and sharing: means over drives and repeats; min adapted fraction per drive."""
    out: dict[str, Any] = {}
    settings = {s for drive in results.values() for s in drive}
    for setting in sorted(settings):
        row: dict[str, Any] = {}
        for share in ("off", "on"):
            runs = [r for drive in results.values() for r in drive[setting][share]]
            per_drive = {d: _mean(results[d][setting][share], "adapted_fraction") for d in results}
            row[share] = {
                key: _mean(runs, key)
                for key in (
                    "t_err_percent",
                    "r_err_deg_per_100m",
                    "adapted_fraction",
                    "learner_seconds_per_step",
                    "latency_p50_ms",
                    "latency_p95_ms",
                    "shared_fraction",
                )
            }
            row[share]["adapted_fraction_per_drive"] = per_drive
            row[share]["min_adapted_fraction"] = min(v for v in per_drive.values() if v is not None)
        off, on = row["off"]["learner_seconds_per_step"], row["on"]["learner_seconds_per_step"]
        row["seconds_per_step_on_over_off"] = round(on / off, 3) if off and on else None
        out[setting] = row
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="shipped")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS))
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    from covio.models.checkpoint import load_checkpoint

    unknown = set(args.settings) - set(SETTINGS)
    if unknown:
        parser.error(f"--settings: unknown {sorted(unknown)}; known: {sorted(SETTINGS)}")
    torch.set_num_threads(1)  # the predictor's thread; the learner has its own process
    nets = load_checkpoint(args.checkpoint).eval()
    found = frontier.drives(nets.config.height, nets.config.width)
    results: dict[str, dict[str, dict[str, list[dict]]]] = {}
    for name, frames in found.items():
        results[name] = {s: {"off": [], "on": []} for s in args.settings}
        for repeat in range(args.repeats):
            for setting in args.settings:
                online = dataclasses.replace(OnlineConfig(), **SETTINGS[setting])
                for share in (False, True):
                    row = run(nets, frames, online, name, share)
                    results[name][setting]["on" if share else "off"].append(row)
                    print(name, setting, f"share={share}", repeat + 1, row, flush=True)
    out = {
        "what": "asynchronous CoVIO at 10 Hz, the learner encoding its pairs itself (off) or "
        "taking the predictor's PoseNet-encoder maps (on); interleaved runs",
        "rate_hz": RATE_HZ,
        "settings": {s: SETTINGS[s] for s in args.settings},
        "repeats": args.repeats,
        "drives": {name: len(frames) for name, frames in found.items()},
        "results": results,
        "summary": summary(results),
        "provenance": provenance(args.checkpoint),
    }
    text = json.dumps(out, indent=2) + "\n"
    atomic_write_text(args.out, text)
    print(json.dumps(out["summary"], indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
