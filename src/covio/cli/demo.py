"""``covio demo``: the shipped source model on two other synthetic domains, in sequence,
without and with online adaptation.

The model shipped with covio (:mod:`covio.pretrained`, pretrained on ``sunny_city`` at 192×64)
runs on two target domains one after the other (default ``night_city`` then ``forest_road``,
80 frames each at 10 Hz, rendered at 192×64), three times:

* ``only-source``: no adaptation;
* ``no-replay``: online adaptation of the current frame only (b = 1, c = 5);
* ``covio``: online adaptation with the diversity replay buffer (b = 3, c = 5, N = 100).

The adapting modes carry their weights, optimiser and buffer from the first domain to the
second. Afterwards each final model is evaluated, frozen, on the first domain again
(retention). Errors are the KITTI t_err (%) and r_err (deg/100 m) over short segments
(10, 20, 30, 40 m; the sequences are 60–70 m long). Writes ``OUT/results.md``,
``OUT/results.json``, ``OUT/trajectory_<domain>.png`` and a run directory per mode under
``OUT/runs/<mode>/`` (``covio report OUT/runs/covio`` renders one).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

from covio.cli.options import add_device_options, resolve_device_option
from covio.synth import list_domains

MODES = ("only-source", "no-replay", "covio")
LENGTHS_M = (10.0, 20.0, 30.0, 40.0)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="the shipped model on two synthetic domains: only-source vs no-replay vs CoVIO",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), help="output folder")
    p.add_argument(
        "--domains",
        nargs=2,
        default=["night_city", "forest_road"],
        choices=list_domains(),
        metavar="DOMAIN",
        help="the two target domains, in order (default night_city forest_road)",
    )
    p.add_argument("--frames", type=int, default=80, help="frames per domain (default 80)")
    p.add_argument("--seed", type=int, default=1, help="seed of the first domain (+1 the second)")
    p.add_argument("--cycles", type=int, default=5, help="update cycles c (default 5)")
    p.add_argument("--checkpoint", type=Path, default=None, help="instead of the shipped model")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    add_device_options(p)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from covio.data.frame import FrameList
    from covio.evaluation.plots import save_figure, trajectory_figure
    from covio.io import atomic_write_text
    from covio.online import Learner, OnlineConfig, loss_config_for
    from covio.runs import SequenceOutcome, errors_of, run_learner_on
    from covio.synth import SyntheticSequence

    start = time.perf_counter()
    try:
        device = resolve_device_option(args)
    except ValueError as exc:
        print(f"covio demo: error: {exc}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.checkpoint is not None:
        from covio.models.checkpoint import load_checkpoint

        source = load_checkpoint(args.checkpoint)
        source_name = str(args.checkpoint)
    else:
        from covio.pretrained import SHIPPED, load_shipped

        source = load_shipped()
        source_name = f"shipped {SHIPPED}"
    h, w = source.config.height, source.config.width
    print(f"model: {source_name} ({w}x{h}); rendering {len(args.domains)} x {args.frames} frames")
    targets = []
    for offset, domain in enumerate(args.domains):
        seq = SyntheticSequence(domain, args.frames, h, w, args.seed + offset)
        frames = FrameList(list(seq), name=f"{domain}_s{args.seed + offset}", domain=domain)
        targets.append((frames.name, frames))
    loss = loss_config_for(source.config)
    precision = args.precision
    configs = {
        "only-source": OnlineConfig(adapt=False, loss=loss, precision=precision),
        "no-replay": OnlineConfig(
            batch_size=1, update_cycles=args.cycles, loss=loss, precision=precision
        ),
        "covio": OnlineConfig(
            batch_size=3, update_cycles=args.cycles, loss=loss, precision=precision
        ),
    }
    results: dict[str, dict[str, object]] = {}
    outcomes: dict[str, dict[str, SequenceOutcome]] = {}
    for mode in args.modes:
        t0 = time.perf_counter()
        learner = Learner(copy.deepcopy(source), configs[mode], device=device)
        outcomes[mode] = {}
        rows: dict[str, object] = {}
        for index, (name, frames) in enumerate(targets):
            outcome = run_learner_on(learner, frames, name, progress=not args.no_progress)
            outcomes[mode][name] = outcome
            errors = outcome.errors(LENGTHS_M)
            rows[name] = (
                None if errors is None else [errors.t_err_percent, errors.r_err_deg_per_100m]
            )
            outcome.write(
                args.out / "runs" / mode,
                f"{index:02d}_{name}",
                {"mode": mode, "seconds_per_frame": outcome.seconds / len(frames)},
            )
        # Retention: the final model, frozen, on the first domain again.
        first_name, first_frames = targets[0]
        frozen = Learner(
            learner.nets, OnlineConfig(adapt=False, loss=loss, precision=precision), device=device
        )
        again = run_learner_on(frozen, first_frames, first_name)
        retained = errors_of(again.ground_truth, again.estimate, LENGTHS_M)
        rows[f"{first_name} after all"] = (
            None if retained is None else [retained.t_err_percent, retained.r_err_deg_per_100m]
        )
        rows["seconds"] = time.perf_counter() - t0
        results[mode] = rows
        print(f"{mode}: {rows['seconds']:.0f} s", flush=True)

    columns = [name for name, _ in targets] + [f"{targets[0][0]} after all"]
    lines = [
        "| mode | " + " | ".join(f"{c} t_err % / r_err °/100m" for c in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for mode, rows in results.items():
        cells = []
        for c in columns:
            value = rows.get(c)
            if isinstance(value, list):
                cells.append(f"{value[0]:.2f} / {value[1]:.2f}")
            else:
                cells.append("n/a")
        lines.append(f"| {mode} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    for name, frames in targets:
        any_mode = next(iter(outcomes.values()))[name]
        figure = trajectory_figure(
            any_mode.ground_truth,
            {mode: outcomes[mode][name].estimate for mode in outcomes},
            title=f"{name} ({len(frames)} frames)",
        )
        save_figure(figure, args.out / f"trajectory_{name}.png")
    elapsed = time.perf_counter() - start
    summary = {
        "model": source_name,
        "resolution": [w, h],
        "frames_per_domain": args.frames,
        "lengths_m": list(LENGTHS_M),
        "results": results,
        "seconds": elapsed,
    }
    atomic_write_text(args.out / "results.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(args.out / "results.md", table + "\n")
    print()
    print(table)
    print(f"\nplots: {args.out}/trajectory_*.png   runs: {args.out / 'runs'}   ({elapsed:.0f} s)")
    return 0
