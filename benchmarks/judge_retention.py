"""Apply the rule of ``benchmarks/results/retention/RULE.md`` to finished experiments.

``select``: the selection experiment (``select.yaml``, seeds 0 and 1) → the winner among the
candidates (retention ratio: night_city after all ÷ only-source's night_city, mean over the
seeds; eligible only with online t_err ≤ 1.25 × no-replay's on each domain, in the mean).
``confirm``: the held-out experiment (``confirm.yaml``, seeds 2–6) → whether the winner becomes
the default, and issue 25's targets read off the same tables. ``buffer``: a buffer experiment
(``buffer25.yaml``; round 15's ``buffer15.yaml``, ``kitti_buffer15.yaml``) → whether the
buffer is full within the first domain in every seed, and whether the diversity policy retains
better than FIFO and reservoir by more than the seeds' spread. ``return``: a revisit experiment
(``revisit.yaml``) → the revisited domain's online error the first time and on the return, per
variant (decides nothing). ``next``: the next round
(``next.yaml``, seeds 7–11, every mode with the IMU's length) → RULE.md "Next round": the
candidate becomes the default only if it meets conditions (1)–(4), and ``--pose-length imu``
alone only if the paper's CoVIO with it meets (1) and (2). Each writes its verdict with every
number it used and the tables' provenance (model sha256, commits, machines, dates).

    .venv/bin/python benchmarks/judge_retention.py select OUT_SELECT [OUT_ROUND2 ...] --out v.json
    .venv/bin/python benchmarks/judge_retention.py confirm OUT_CONFIRM --winner NAME --out v.json
    .venv/bin/python benchmarks/judge_retention.py buffer OUT_BUFFER --out v.json
    .venv/bin/python benchmarks/judge_retention.py next OUT_NEXT --winner NAME --out v.json
    .venv/bin/python benchmarks/judge_retention.py return OUT_REVISIT --out v.json
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

PAPER, ONLY, NO_REPLAY = "covio", "only-source", "no-replay"
FIRST, SECOND = "night_city", "forest_road"
ONLINE_FACTOR = 1.25  # online t_err at most this × no-replay's, on each domain
DIVERSITY = "diversity N=25"
OTHER_POLICIES = ("fifo N=25", "reservoir N=25")


def _table(folder: Path, family: str) -> dict[str, Any]:
    (path,) = sorted((folder / "tables").glob(f"*_{family}.json"))
    return json.loads(path.read_text())


def merge(tables: list[dict[str, Any]]) -> dict[str, Any]:
    """One table of several experiments' tables on the same drives and seeds: the first one's
    rows, then each later one's rows not yet present (their shared rows, e.g. only-source,
    must agree)."""
    merged = json.loads(json.dumps(tables[0]))
    for table in tables[1:]:
        if table["seeds"] != merged["seeds"] or table["columns"] != merged["columns"]:
            raise ValueError("tables of different seeds or columns cannot be merged")
        for r, row in enumerate(table["rows"]):
            values = [seed[r] for seed in table["values"]]
            if row in merged["rows"]:
                k = merged["rows"].index(row)
                if [seed[k] for seed in merged["values"]] != values:
                    raise ValueError(f"row {row!r} differs between the tables")
                continue
            merged["rows"].append(row)
            for seed, value in zip(merged["values"], values, strict=True):
                seed.append(value)
    merged["provenance"] = [t.get("provenance") for t in tables]
    return merged


def _values(table: dict[str, Any], row: str, column: str) -> np.ndarray:
    """The per-seed values of one cell (NaN where missing)."""
    r, c = table["rows"].index(row), table["columns"].index(column)
    return np.array([np.nan if s[r][c] is None else s[r][c] for s in table["values"]], float)


def _after(table: dict[str, Any], row: str) -> np.ndarray:
    return _values(table, row, f"t_err {FIRST} (after all)")


def _online(table: dict[str, Any], row: str, domain: str) -> float:
    return float(np.mean(_values(table, row, f"t_err {domain} (online)")))


def _online_ok(table: dict[str, Any], row: str) -> dict[str, Any]:
    checks = {
        d: {"t_err": _online(table, row, d), "no_replay": _online(table, NO_REPLAY, d)}
        for d in (FIRST, SECOND)
    }
    ok = all(v["t_err"] <= ONLINE_FACTOR * v["no_replay"] for v in checks.values())
    return {"pass": bool(ok), "mean_online_t_err": checks}


def select(t_err: dict[str, Any]) -> dict[str, Any]:
    """The selection step of the rule on the ``t_err`` table of ``select.yaml``."""
    only = _after(t_err, ONLY)  # only-source learns nothing: after all = online
    candidates = [r for r in t_err["rows"] if r not in (ONLY, NO_REPLAY)]
    scores: dict[str, Any] = {}
    for row in candidates:
        ratios = _after(t_err, row) / only
        scores[row] = {
            "retention_ratios": ratios.tolist(),
            "score": float(np.mean(ratios)),
            "online": _online_ok(t_err, row),
        }
    eligible = [r for r in candidates if scores[r]["online"]["pass"]]
    winner = min(eligible, key=lambda r: scores[r]["score"]) if eligible else None
    beats_paper = (
        winner is not None and winner != PAPER and scores[winner]["score"] < scores[PAPER]["score"]
    )
    return {
        "winner": winner,
        "to_confirm": bool(beats_paper),
        "eligible": eligible,
        "scores": scores,
        "only_source_first_t_err": only.tolist(),
    }


def confirm(t_err: dict[str, Any], quality: dict[str, Any], winner: str) -> dict[str, Any]:
    """The confirmation step and issue 25's targets on the held-out tables."""
    only = _after(t_err, ONLY)
    rows = [r for r in (PAPER, winner) if r in t_err["rows"]]
    report: dict[str, Any] = {}
    for row in rows:
        after = _after(t_err, row)
        rq = _values(quality, row, "RQ_trans")
        report[row] = {
            "after_all_first": after.tolist(),
            "mean_after_all_first": float(np.mean(after)),
            "mean_only_source_first": float(np.mean(only)),
            "seeds_not_worse_than_only_source": int(np.sum(after <= only)),
            "seeds": len(after),
            "RQ_trans": rq.tolist(),
            "mean_RQ_trans": float(np.mean(rq)),
            "online": _online_ok(t_err, row),
        }
        r = report[row]
        r["target_retention"] = bool(
            r["mean_after_all_first"] <= r["mean_only_source_first"]
            and r["seeds_not_worse_than_only_source"] >= math.ceil(0.8 * r["seeds"])
            and r["mean_RQ_trans"] >= 0
        )
    default = (
        winner != PAPER
        and winner in report
        and report[winner]["mean_after_all_first"] < report[PAPER]["mean_after_all_first"]
        and report[winner]["online"]["pass"]
    )
    return {"winner": winner, "becomes_default": bool(default), "rows": report}


def next_round(t_err: dict[str, Any], quality: dict[str, Any], winner: str) -> dict[str, Any]:
    """RULE.md "Next round" on its tables (every row with the IMU's length): the candidate
    ``winner`` becomes the default only if (1) its night_city-after-all t_err is at most
    only-source's in the mean and in at least 4 of 5 seeds, (2) its mean RQ_trans >= 0, (3) its
    online t_err is at most 1.25 × no-replay's on each domain in the mean, and (4) its mean
    night_city-after-all t_err is below the paper CoVIO's; ``--pose-length imu`` alone becomes
    the default only if the paper's CoVIO (with it) meets (1) and (2)."""
    verdict = confirm(t_err, quality, winner)
    rows = verdict["rows"]
    conditions = {}
    for row, r in rows.items():
        conditions[row] = {
            "1_after_all_not_worse_than_only_source": bool(
                r["mean_after_all_first"] <= r["mean_only_source_first"]
                and r["seeds_not_worse_than_only_source"] >= math.ceil(0.8 * r["seeds"])
            ),
            "2_mean_RQ_trans_at_least_0": bool(r["mean_RQ_trans"] >= 0),
            "3_online_within_1.25x_no_replay": bool(r["online"]["pass"]),
        }
    win = conditions[winner]
    below = rows[winner]["mean_after_all_first"] < rows[PAPER]["mean_after_all_first"]
    win["4_below_paper_covio_after_all"] = bool(winner != PAPER and below)
    paper = conditions[PAPER]
    return {
        "winner": winner,
        "conditions": conditions,
        "candidate_becomes_default": all(win.values()),
        "pose_length_imu_becomes_default": bool(
            paper["1_after_all_not_worse_than_only_source"] and paper["2_mean_RQ_trans_at_least_0"]
        ),
        "rows": rows,
    }


def _std(values: np.ndarray) -> float:
    """The sample standard deviation over the seeds (ddof = 1, as the tables' ± is)."""
    return float(np.std(values, ddof=1)) if values.size >= 2 else math.nan


def buffer(t_err: dict[str, Any], buffers: dict[str, Any]) -> dict[str, Any]:
    """The buffer part of the rule on ``buffer25.yaml``'s (or ``buffer15.yaml``'s, or a KITTI
    one's) ``t_err`` and ``buffer`` tables: "full within the first domain" is a finite "full at
    frame" of the first domain (night_city; ``06`` on KITTI 06 → 01) in every seed of every
    policy; diversity "retains better" when its mean first-domain-after-all t_err is below each
    other policy's by more than the larger of the two standard deviations. Beside it, deciding
    nothing: the spread of the seed-by-seed gaps and in how many seeds diversity is lower."""
    first = _first_domain(t_err["columns"])
    full = {
        row: _values(buffers, row, f"buffer {first}: full at frame").tolist()
        for row in (DIVERSITY, *OTHER_POLICIES)
    }
    full_ok = all(np.isfinite(v).all() for v in full.values())
    after_first = f"t_err {first} (after all)"
    diversity = _values(t_err, DIVERSITY, after_first)
    against: dict[str, Any] = {}
    for row in OTHER_POLICIES:
        other = _values(t_err, row, after_first)
        margin = max(_std(diversity), _std(other))
        gap = float(np.mean(other) - np.mean(diversity))
        paired = other - diversity
        against[row] = {
            "after_all_first": other.tolist(),
            "mean": float(np.mean(other)),
            "std": _std(other),
            "gap": gap,
            "larger_std": margin,
            "pass": bool(gap > margin),
            # Reported, deciding nothing: the same seeds' drives compared seed by seed.
            "paired_gap_std": _std(paired),
            "seeds_diversity_lower": int(np.sum(paired > 0)),
        }
    return {
        "first_domain": first,
        "full_at_frame_first": full,
        "full_within_first_domain": bool(full_ok),
        "diversity_after_all_first": diversity.tolist(),
        "diversity_mean": float(np.mean(diversity)),
        "diversity_std": _std(diversity),
        "against": against,
        "diversity_retains_better": all(v["pass"] for v in against.values()),
    }


def _first_domain(columns: list[str]) -> str:
    """The first domain of a continual table: its first ``t_err D (online)`` column's D
    (night_city on the synthetic drives, ``06`` on KITTI 06 → 01)."""
    for column in columns:
        if column.startswith("t_err ") and column.endswith(" (online)"):
            return column.removeprefix("t_err ").removesuffix(" (online)")
    raise ValueError(f"no 't_err D (online)' column among {columns}")


def the_return(t_err: dict[str, Any], quality: dict[str, Any] | None = None) -> dict[str, Any]:
    """RULE.md's return readings on a revisit experiment (``revisit.yaml``: night_city,
    forest_road, night_city's drive again): per variant, night_city's online t_err the first
    time and on the return, how many seeds return at most as high, and the return reading of
    retention, ``mean(first − return) / 100`` (≥ 0: the return, still learning, at most as high
    as the first meeting; the first meeting starts from the source model). With ``quality``
    (the same experiment's quality table) the per-seed reading must equal its ``RQ_trans
    (return)`` column. The domain met again is the one with a ``(1)`` and a ``(2)`` online
    column (night_city; ``06`` on the KITTI revisit), ``revisited`` in the verdict. Decides
    nothing."""
    domain = _revisited(t_err["columns"])
    first_column, again_column = (f"t_err {domain} ({k}) (online)" for k in (1, 2))
    rows: dict[str, Any] = {}
    for row in t_err["rows"]:
        first, again = _values(t_err, row, first_column), _values(t_err, row, again_column)
        reading = (first - again) / 100.0
        if quality is not None:
            table = _values(quality, row, "RQ_trans (return)")
            if not np.allclose(table, reading, rtol=0.0, atol=1e-12):
                raise ValueError(f"{row!r}: RQ_trans (return) {table} is not (first − return)")
        rows[row] = {
            "first": first.tolist(),
            "return": again.tolist(),
            "mean_first": float(np.mean(first)),
            "mean_return": float(np.mean(again)),
            "std_return": _std(again),
            "seeds_return_not_higher": int(np.sum(again <= first)),
            "seeds": len(first),
            "return_RQ_trans": float(np.mean(reading)),
        }
    return {"revisited": domain, "rows": rows}


def _revisited(columns: list[str]) -> str:
    """The one domain a revisit table meets twice: ``t_err D (1) (online)`` and ``(2)``."""
    found = [
        c.removeprefix("t_err ").removesuffix(" (1) (online)")
        for c in columns
        if c.startswith("t_err ") and c.endswith(" (1) (online)")
    ]
    found = [d for d in found if f"t_err {d} (2) (online)" in columns]
    if len(found) != 1:
        raise ValueError(f"a revisit table meets one domain twice; its columns: {columns}")
    return found[0]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("step", choices=["select", "confirm", "buffer", "next", "return"])
    parser.add_argument(
        "experiment",
        type=Path,
        nargs="+",
        help="the experiment's --out folder (select: "
        "several rounds on the same drives and seeds, merged)",
    )
    parser.add_argument("--winner", help="confirm, next: the candidate variant's name")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    t_err = merge([_table(folder, "t_err") for folder in args.experiment])
    if args.step == "select":
        verdict = select(t_err)
    elif args.step == "return":
        verdict = the_return(
            t_err, merge([_table(folder, "quality") for folder in args.experiment])
        )
    elif args.step == "buffer":
        verdict = buffer(t_err, merge([_table(folder, "buffer") for folder in args.experiment]))
    else:
        if not args.winner:
            parser.error(f"{args.step} needs --winner")
        quality = merge([_table(folder, "quality") for folder in args.experiment])
        judge = confirm if args.step == "confirm" else next_round
        verdict = judge(t_err, quality, args.winner)
    verdict = {"step": args.step, **verdict, "provenance": t_err.get("provenance")}
    args.out.write_text(json.dumps(verdict, indent=2) + "\n")
    print(json.dumps(verdict, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
