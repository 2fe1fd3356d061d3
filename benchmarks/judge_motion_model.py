"""Apply the rule of ``benchmarks/results/motion_model/RULE.md`` to the measured files.

Reads the shipped model's and the candidate's ``benchmarks/posenet_motion.py`` results (the
``motion_bins`` of each) and ``benchmarks/inertial_baselines.py`` results (only-source and
CoVIO t_err on the KITTI excerpts, only-source on the unseen domains' stop_and_go and
intersection drives), checks (a)–(d) and writes the verdict with every number it used and,
per input file, the model, commit, machine and date that made it.

    .venv/bin/python benchmarks/judge_motion_model.py \\
        --motion-shipped M0.json --motion-candidate M1.json \\
        --drives-shipped D0.json --drives-candidate D1.json --out verdict.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

KITTI = ("kitti_06_excerpt", "kitti_01_excerpt")
STRESS = tuple(
    f"{domain}:{drive}"
    for domain in ("night_city", "forest_road", "snowy_road")
    for drive in ("stop_and_go", "intersection")
)
MIN_PAIRS, TOLERANCE = 10, 0.15


def _pooled(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    (entry,) = data.values()  # one checkpoint per file
    return entry["motion_bins"]["unseen_stress_pooled"]


def _provenance(path: Path) -> dict[str, Any]:
    """The provenance record of a results file (a motion file keeps it per checkpoint)."""
    data = json.loads(path.read_text())
    if "provenance" in data:
        record = data["provenance"]
    else:
        (entry,) = data.values()
        record = entry["provenance"]
    return {"file": str(path), **record}


def _bins(pooled: dict[str, Any]) -> dict[str, float]:
    return {
        f"{group}:{name}": b["slope"]
        for group in ("speed_bins", "yaw_bins")
        for name, b in pooled[group].items()
        if b["pairs"] >= MIN_PAIRS
    }


def _t_err(path: Path, drive: str, mode: str) -> float:
    value = json.loads(path.read_text())["results"][drive][mode]["t_err_percent"]
    return float("nan") if value is None else float(value)


def judge(motion: tuple[Path, Path], drives: tuple[Path, Path]) -> dict[str, Any]:
    shipped, candidate = (_bins(_pooled(p)) for p in motion)
    deviation = [sum(abs(s - 1) for s in b.values()) / max(len(b), 1) for b in (shipped, candidate)]
    kept_within = all(
        abs(candidate.get(name, float("inf")) - 1) <= TOLERANCE
        for name, slope in shipped.items()
        if abs(slope - 1) <= TOLERANCE
    )
    a = deviation[1] < deviation[0] and kept_within
    only = {k: [_t_err(p, k, "only-source") for p in drives] for k in KITTI}
    b = all(c < s for s, c in only.values())
    covio = {k: [_t_err(p, k, "covio") for p in drives] for k in KITTI}
    c = all(cand <= ship + 1.0 for ship, cand in covio.values())
    stress = {k: [_t_err(p, k, "only-source") for p in drives] for k in STRESS}
    means = [sum(v[i] for v in stress.values()) / len(stress) for i in (0, 1)]
    d = means[1] < means[0]
    return {
        "ship": bool(a and b and c and d),
        "a_reads_motion_better": {
            "pass": bool(a),
            "mean_abs_slope_minus_1": {"shipped": deviation[0], "candidate": deviation[1]},
            "bins_within_15pct_kept": kept_within,
            "slopes": {"shipped": shipped, "candidate": candidate},
        },
        "b_only_source_kitti_below": {"pass": bool(b), "t_err_shipped_candidate": only},
        "c_covio_kitti_within_1_point": {"pass": bool(c), "t_err_shipped_candidate": covio},
        "d_only_source_stress_mean_below": {
            "pass": bool(d),
            "mean_shipped_candidate": means,
            "t_err_shipped_candidate": stress,
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name in ("motion-shipped", "motion-candidate", "drives-shipped", "drives-candidate"):
        parser.add_argument(f"--{name}", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    verdict = judge(
        (args.motion_shipped, args.motion_candidate),
        (args.drives_shipped, args.drives_candidate),
    )
    verdict["provenance"] = {
        name: _provenance(getattr(args, name.replace("-", "_")))
        for name in ("motion-shipped", "motion-candidate", "drives-shipped", "drives-candidate")
    }
    args.out.write_text(json.dumps(verdict, indent=2) + "\n")
    print(json.dumps(verdict, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
