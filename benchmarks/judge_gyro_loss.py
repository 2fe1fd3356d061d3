"""Apply round 2 of ``benchmarks/results/gyro_weight/RULE.md`` to finished runs.

Reads ``benchmarks/inertial_baselines.py`` results files (rows per drive and mode; a drive in
several files is taken from the last file that has it) and judges the candidate
(``covio + gyro loss, current 3/4``) against the paper's CoVIO (``covio``) and against the same
share without the gyro loss (``covio, current 3/4``) on every drive:

1. r_err(candidate) ≤ 0.5 × r_err(CoVIO);
2. t_err(candidate) ≤ t_err(CoVIO) + 0.2 points;
3. r_err(candidate) < r_err(``covio, current 3/4``).

Writes the verdict, with every number it used and each file's provenance, and prints it::

    .venv/bin/python benchmarks/judge_gyro_loss.py RESULTS.json [RESULTS.json ...] --out v.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

PAPER = "covio"
CANDIDATE = "covio + gyro loss, current 3/4"
SAME_SHARE = "covio, current 3/4"
R_RATIO = 0.5  # condition 1: at most this × the paper CoVIO's r_err
T_TOLERANCE = 0.2  # condition 2: t_err at most this many points above the paper CoVIO's


def judge(rows: dict[str, dict[str, dict[str, float]]]) -> dict[str, Any]:
    """``rows``: drive → mode → ``{"t_err_percent", "r_err_deg_per_100m"}``; every drive needs
    the three modes. The verdict: per drive the numbers and the conditions, and ``adopt``."""
    drives: dict[str, Any] = {}
    for drive, modes in rows.items():
        missing = [m for m in (PAPER, CANDIDATE, SAME_SHARE) if m not in modes]
        if missing:
            raise ValueError(f"drive {drive!r}: no row for {', '.join(missing)}")
        t = {m: float(modes[m]["t_err_percent"]) for m in (PAPER, CANDIDATE, SAME_SHARE)}
        r = {m: float(modes[m]["r_err_deg_per_100m"]) for m in (PAPER, CANDIDATE, SAME_SHARE)}
        drives[drive] = {
            "t_err_percent": t,
            "r_err_deg_per_100m": r,
            "r_ratio_to_covio": r[CANDIDATE] / r[PAPER],
            "r_ratio_to_same_share": r[CANDIDATE] / r[SAME_SHARE],
            "1_r_err_halved": r[CANDIDATE] <= R_RATIO * r[PAPER],
            "2_t_err_no_worse": t[CANDIDATE] <= t[PAPER] + T_TOLERANCE,
            "3_gyro_term_cuts_rotation": r[CANDIDATE] < r[SAME_SHARE],
        }
    if not drives:
        raise ValueError("no drive to judge")
    conditions = ("1_r_err_halved", "2_t_err_no_worse", "3_gyro_term_cuts_rotation")
    failed = {c: [d for d, v in drives.items() if not v[c]] for c in conditions}
    return {
        "candidate": CANDIDATE,
        "against": [PAPER, SAME_SHARE],
        "drives": drives,
        "failed": failed,
        "adopt": not any(failed.values()),
    }


def read_rows(paths: list[Path]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Drive → mode → row, and drive → the provenance of the file it came from."""
    rows: dict[str, Any] = {}
    provenance: dict[str, Any] = {}
    for path in paths:
        results = json.loads(path.read_text())["results"]
        for drive, modes in results.items():
            if all(m in modes for m in (PAPER, CANDIDATE, SAME_SHARE)):
                rows[drive] = {k: v for k, v in modes.items() if k != "provenance"}
                provenance[drive] = {"file": str(path), **modes.get("provenance", {})}
    return rows, provenance


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("results", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows, provenance = read_rows(args.results)
    verdict = judge(rows)
    verdict["provenance"] = provenance
    args.out.write_text(json.dumps(verdict, indent=1) + "\n")
    for drive, v in verdict["drives"].items():
        t, r = v["t_err_percent"], v["r_err_deg_per_100m"]
        print(
            f"{drive:26s} covio {t[PAPER]:6.2f} / {r[PAPER]:6.2f}  candidate {t[CANDIDATE]:6.2f} / "
            f"{r[CANDIDATE]:6.2f} (r ratio {v['r_ratio_to_covio']:.2f}; same share "
            f"{r[SAME_SHARE]:.2f})  1:{v['1_r_err_halved']} 2:{v['2_t_err_no_worse']} "
            f"3:{v['3_gyro_term_cuts_rotation']}"
        )
    print("adopt" if verdict["adopt"] else f"not adopted: failed {verdict['failed']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
