"""How similar are the offered triplets to the replay buffer, and what does θ = 0.95 admit?

The shipped model (:mod:`covio.pretrained`, at its own resolution; the recorded results are
from the first shipped model, 192×64, trained on ``sunny_city`` only) runs the learner with CoVIO's
buffer defaults (N = 100, θ = 0.95, diversity eviction, b = 3) and ``update_cycles = 0`` on
each sequence: the buffer decisions depend only on the frozen DepthNet encoder's features and
on the gate, so the decoders' updates (c = 5 on a 2-core CPU is slow) change nothing here.
Per sequence it reports

* the quantiles of the offered triplets' maximum cosine similarity to the buffer (the per-frame
  log's ``max_similarity``, the paper's feature: GAP of the last encoder map) and how many
  triplets the paper's θ = 0.95 test admits;
* the same stream of features (recorded at each offer) replayed through the alternatives:
  ``similarity_rule="centred"`` (the cosine around the running mean of all offered features,
  θ = 0.95), and, for comparison only, a threshold given as the median of the last 20 offers'
  maximum similarity (``quantile``, not in the library);
* for each rule the kept set's size, its pairwise cosine (lower: more diverse), the frames it
  kept and how many 10-frame stretches of the sequence they cover.

``chain``: night_city → forest_road → snowy_road with one buffer carried along (as the demo
does), kept samples per domain after each.

    .venv/bin/python benchmarks/buffer_similarity.py [--frames 100] [--kitti DIR]

Writes benchmarks/results/buffer_similarity.json and prints it. The KITTI excerpt
(../shared/data/kitti_odometry_excerpt, speed from its poses at 10 Hz) is skipped with a message
where absent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import atomic_write_text
from covio.online import Learner, OnlineConfig
from covio.pretrained import SHIPPED, load_shipped
from covio.replay import (
    DiversitySelector,
    ReplayConfig,
    ReplaySample,
    pairwise_values,
    similarity_statistics,
)
from covio.runs import run_learner_on
from covio.specs import open_sequences

RESULTS = Path(__file__).parent / "results" / "buffer_similarity.json"
KITTI = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti_odometry_excerpt"
DOMAINS = ("night_city", "forest_road", "snowy_road")
THRESHOLD = 0.95
QUANTILE_WINDOW, QUANTILE_Q = 20, 0.5


def record_offers(nets: Any, name: str, sequence: Any) -> dict[str, Any]:
    """Run the learner (paper's rule, c = 0) and record every offered triplet's feature."""
    learner = Learner(nets, OnlineConfig(update_cycles=0))
    offered: list[tuple[np.ndarray, str, int]] = []
    original = learner.buffer.offer

    def recording(sample: ReplaySample) -> tuple[bool, list[str]]:
        offered.append(
            (np.asarray(sample.feature), str(sample.meta["sequence"]), sample.meta["frame"])
        )
        return original(sample)

    learner.buffer.offer = recording  # type: ignore[method-assign]
    start = time.perf_counter()
    record = run_learner_on(learner, sequence, name)
    log = record.log_columns()
    return {
        "features": np.stack([f for f, _, _ in offered]),
        "sources": [s for _, s, _ in offered],
        "frames": [int(i) for _, _, i in offered],
        "logged_max_similarity": log["max_similarity"][np.isfinite(log["max_similarity"])],
        "learner_admitted": int(np.nansum(log["added"])),
        "learner_counters": learner.buffer.selector.counters(),
        "frames_total": len(record.indices),
        "seconds": time.perf_counter() - start,
    }


def replay_rule(
    features: np.ndarray, rule: str, threshold: float = THRESHOLD
) -> tuple[DiversitySelector, list[int], np.ndarray]:
    """The buffer decisions of ``rule`` on a recorded stream: the selector, the admitted offer
    indices and each offer's maximum similarity (the rule's) to the buffer."""
    if rule in ("paper", "centred"):
        config = ReplayConfig(100, threshold, similarity_rule=rule)  # type: ignore[arg-type]
        selector = DiversitySelector(config)
        admitted, max_sims = [], []
        for i, f in enumerate(features):
            added, evicted = selector.offer(f, i)
            max_sims.append(selector.last_max_similarity)
            if added or evicted == i:
                admitted.append(i)
        return selector, admitted, np.array(max_sims)
    # "quantile": admit iff the max cosine is below the median of the last 20 offers' (the
    # paper's θ until 20 offers were seen); the paper's eviction.
    selector = DiversitySelector(ReplayConfig(100, THRESHOLD, use_diversity_test=False))
    recent: list[float] = []
    admitted, max_sims = [], []
    for i, f in enumerate(features):
        best = selector.max_similarity(f) if len(selector) else math.nan
        max_sims.append(best)
        threshold = (
            float(np.quantile(recent[-QUANTILE_WINDOW:], QUANTILE_Q))
            if len(recent) >= QUANTILE_WINDOW
            else THRESHOLD
        )
        if math.isfinite(best):
            recent.append(best)
        if len(selector) and best >= threshold:
            continue
        selector.offer(f, i)
        admitted.append(i)
    return selector, admitted, np.array(max_sims)


def kept_summary(
    selector: DiversitySelector, admitted: list[int], max_sims: np.ndarray, offers: dict[str, Any]
) -> dict[str, Any]:
    keys = sorted(int(k) for k in selector.keys())  # type: ignore[call-overload]
    frames = [offers["frames"][k] for k in keys]
    features = offers["features"] / np.linalg.norm(offers["features"], axis=1, keepdims=True)
    kept = features[keys]
    cosine = similarity_statistics(pairwise_values(kept @ kept.T))
    by_source: dict[str, int] = {}
    for k in keys:
        by_source[offers["sources"][k]] = by_source.get(offers["sources"][k], 0) + 1
    return {
        "admitted": len(admitted),
        "kept": len(keys),
        "kept_by_sequence": by_source,
        "kept_frames": frames,
        "stretches_of_10_frames_covered": len({f // 10 for f in frames}),
        "offered_max_similarity": similarity_statistics(max_sims),
        "kept_pairwise_cosine": cosine,
    }


def rounded(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, 5) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [rounded(v) for v in value]
    return value


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--kitti", type=Path, default=KITTI)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    nets = load_shipped()
    height, width = nets.config.height, nets.config.width
    specs: list[tuple[str, dict[str, Any] | None]] = [
        (f"synth:{d}:frames={args.frames}", None) for d in DOMAINS
    ]
    notes = []
    if (args.kitti / "sequences").is_dir():
        specs.append((str(args.kitti), {"speed_from_poses": True, "nominal_rate_hz": 10}))
    else:
        notes.append(f"KITTI excerpt not found at {args.kitti}: skipped")
        print(notes[-1], file=sys.stderr)
    rules = ("paper", "centred", "quantile")
    sequences: dict[str, Any] = {}
    streams: dict[str, dict[str, Any]] = {}
    for spec, options in specs:
        for name, sequence in open_sequences(spec, height, width, None, options):
            offers = record_offers(nets, name, sequence)
            streams[name] = offers
            entry: dict[str, Any] = {
                "spec": spec,
                "frames": offers["frames_total"],
                "offers": len(offers["frames"]),
                "seconds": offers["seconds"],
                "learner": {
                    "admitted": offers["learner_admitted"],
                    "counters": offers["learner_counters"],
                    "logged_max_similarity": similarity_statistics(offers["logged_max_similarity"]),
                },
            }
            for rule in rules:
                selector, admitted, max_sims = replay_rule(offers["features"], rule)
                entry[rule] = kept_summary(selector, admitted, max_sims, offers)
            # The replayed paper rule must be the learner's own decisions.
            assert entry["paper"]["admitted"] == offers["learner_admitted"], name
            sequences[name] = entry
            print(name, {r: entry[r]["admitted"] for r in rules}, file=sys.stderr)
    chain: dict[str, Any] = {}
    names = [n for n in streams if any(n.startswith(d) for d in DOMAINS)]
    for rule in rules:
        steps = []
        for upto in range(1, len(names) + 1):
            part = names[:upto]
            offers = {
                key: [x for n in part for x in streams[n][key]] for key in ("sources", "frames")
            }
            offers["features"] = np.concatenate([streams[n]["features"] for n in part])
            selector, admitted, max_sims = replay_rule(offers["features"], rule)
            summary = kept_summary(selector, admitted, max_sims, offers)
            steps.append(
                {
                    "after": part[-1],
                    **{k: summary[k] for k in ("admitted", "kept", "kept_by_sequence")},
                }
            )
        chain[rule] = steps
    results = {
        "model": f"shipped ({SHIPPED}, {width}x{height})",
        "learner": "OnlineConfig defaults (b=3, N=100, θ=0.95, diversity) with update_cycles=0",
        "threshold": THRESHOLD,
        "quantile_rule": f"median of the last {QUANTILE_WINDOW} offers' max cosine",
        "device": "cpu, 1 thread",
        "notes": notes,
        "sequences": sequences,
        "chain": chain,
    }
    text = json.dumps(rounded(results), indent=1)
    atomic_write_text(args.out, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
