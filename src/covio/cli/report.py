"""``covio report RUN_DIR``: one self-contained HTML page of a run (see
:mod:`covio.evaluation.report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from covio.cli.options import add_output_file_option
from covio.evaluation import EvaluationError
from covio.evaluation.kitti import parse_lengths
from covio.evaluation.report import render_report
from covio.evaluation.trajectory import ALIGNMENTS


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "report",
        help="write an offline HTML report of a run directory",
        description=(
            "Write RUN_DIR/report.html: tables and plots of every sequence of a run directory "
            "(trajectory_kitti.txt or trajectory_tum.txt, gt_*.txt, metrics.json, log.csv per "
            "sequence folder; run.json and transfer.json at the top), images embedded."
        ),
    )
    parser.add_argument("run_dir", type=Path, help="the run directory")
    add_output_file_option(
        parser, help="the HTML file (default RUN_DIR/report.html)", old=["--out"]
    )
    parser.add_argument(
        "--lengths",
        type=_lengths,
        default=None,
        help="comma-separated KITTI segment lengths in metres (default: those the run "
        "recorded in metrics.json / run.json, else 100,200,...,800)",
    )
    parser.add_argument(
        "--align", choices=ALIGNMENTS, default="se3", help="alignment before ATE (default se3)"
    )
    parser.set_defaults(func=run)


def _lengths(text: str) -> tuple[float, ...]:
    try:
        return parse_lengths(text)
    except EvaluationError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    path = render_report(args.run_dir, args.output, lengths_m=args.lengths, alignment=args.align)
    print(path)
    return 0
