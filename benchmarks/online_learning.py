"""Learning result on synthetic data: adaptation helps on a target domain, replay limits
forgetting of an earlier one.

Runs the demo experiment (``covio demo``: the shipped ``sunny_city`` model on two target
domains in sequence, only-source vs no-replay vs CoVIO; see :mod:`covio.cli.demo`) on seeds
not used by the demo, and reports:

* adaptation: t_err / r_err on the first target domain, online, for only-source, no-replay and
  CoVIO;
* retention: the final models (after also adapting to the second domain), frozen, on the first
  domain again — CoVIO's replay buffer should forget less than no-replay.

Writes benchmarks/results/online_learning.json and prints it:

    .venv/bin/python benchmarks/online_learning.py [--frames 100] [--seed 11]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from covio.cli import main as covio_main
from covio.io import atomic_write_text

RESULTS = Path(__file__).parent / "results" / "online_learning.json"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--domains", nargs=2, default=["night_city", "forest_road"])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["demo", "--out", tmp, "--frames", str(args.frames), "--seed", str(args.seed)]
        argv += ["--domains", *args.domains, "--no-progress"]
        if args.checkpoint:
            argv += ["--checkpoint", args.checkpoint]
        if covio_main(argv) != 0:
            return 1
        demo = json.loads((Path(tmp) / "results.json").read_text())
    first = f"{args.domains[0]}_s{args.seed}"
    rows = demo["results"]
    results = {
        "model": demo["model"],
        "resolution": demo["resolution"],
        "frames_per_domain": args.frames,
        "lengths_m": demo["lengths_m"],
        "domains": [first, f"{args.domains[1]}_s{args.seed + 1}"],
        "adaptation_on_first": {mode: rows[mode][first] for mode in rows},
        "retention_on_first_after_second": {
            mode: rows[mode][f"{first} after all"] for mode in rows
        },
        "all": rows,
        "units": "[t_err %, r_err deg/100 m]",
    }
    atomic_write_text(args.out, json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
