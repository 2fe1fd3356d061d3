"""``covio demo``: the main job on the built-in synthetic default.

At this stage of the project it renders a sequence of every synthetic domain, writes them in
the KITTI layout and draws a contact sheet; the learning parts turn it into the full
pretrain → adapt → evaluate demo.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from covio.synth import SyntheticSequence, list_domains


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the demo on the built-in synthetic world",
        description=(
            "Render a sequence of every synthetic domain into OUT/sequences/NN (KITTI layout, "
            "one id per domain in alphabetical order) and a contact sheet OUT/contact_sheet.png "
            "(frames and ground-truth depth per domain)."
        ),
    )
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), help="output folder")
    p.add_argument("--frames", type=int, default=40, help="frames per domain (default 40)")
    p.add_argument("--height", type=int, default=192, help="image height (default 192)")
    p.add_argument("--width", type=int, default=640, help="image width (default 640)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from covio.synth.export import contact_sheet, write_synthetic

    start = time.perf_counter()
    sequences = []
    for number, name in enumerate(list_domains()):
        seq = SyntheticSequence(name, args.frames, args.height, args.width, args.seed)
        write_synthetic(seq, args.out, f"{number:02d}")
        sequences.append(seq)
    sheet = contact_sheet(sequences, args.out / "contact_sheet.png")
    elapsed = time.perf_counter() - start
    print(f"\n{'id':4s} {'domain':14s} {'frames':>6s} {'path m':>8s}")
    for number, seq in enumerate(sequences):
        length = float(
            ((seq.poses[1:, :3, 3] - seq.poses[:-1, :3, 3]) ** 2).sum(-1).__pow__(0.5).sum()
        )
        print(f"{number:02d}   {seq.domain:14s} {len(seq):6d} {length:8.1f}")
    print(f"\nsequences: {args.out / 'sequences'}\ncontact sheet: {sheet}\n({elapsed:.1f} s)")
    return 0
