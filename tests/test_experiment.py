"""``covio experiment``: specs, jobs, resumption, parallel jobs, tables against the jobs' files."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.evaluation.continual import TransferMatrix, adaptation_quality, retention_quality
from covio.evaluation.tables import SeedTable
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import save_checkpoint
from covio.provenance import file_sha256
from covio.runs.experiment import builtin_specs, load_experiments, load_spec, run_experiment
from covio.runs.experiment.spec import ExperimentSpec
from helpers.images import assert_figure_png

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    return save_checkpoint(
        Networks(ModelConfig(height=64, width=64, backbone="tiny")),
        tmp_path_factory.mktemp("ckpt") / "ckpt",
    )


def _spec(tmp_path: Path, checkpoint: Path, table: str = "continual", **extra: object) -> Path:
    data = {
        "name": "tiny",
        "table": table,
        "checkpoint": str(checkpoint),
        "sequences": ["synth:forest_road:seed=1:frames=6", "synth:snowy_road:seed=2:frames=6"],
        "seeds": [0, 1, 2],
        "lengths_m": [1, 2],
        "learner": {"update_cycles": 1, "replay": {"threshold": 1.01}},
        "variants": [
            {"name": "only-source", "mode": "only-source"},
            {"name": "covio", "learner": {"batch_size": 2}},
        ],
        **extra,
    }
    path = tmp_path / f"{table}.yaml"
    path.write_text(json.dumps(data))  # JSON is YAML
    return path


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


@dataclasses.dataclass(frozen=True)
class Finished:
    """The module's continual experiment (two seeds), run once: its spec file, the loaded
    spec, its output folder and tables."""

    spec_path: Path
    spec: ExperimentSpec
    out: Path
    tables: list[SeedTable]


@pytest.fixture(scope="module")
def finished(
    tmp_path_factory: pytest.TempPathFactory, checkpoint: Path, one_torch_thread: None
) -> Finished:
    folder = tmp_path_factory.mktemp("experiment")
    spec_path = _spec(folder, checkpoint, seeds=[0, 1])
    spec = load_spec(spec_path)
    tables = run_experiment(spec, folder / "out")
    assert tables is not None
    return Finished(spec_path, spec, folder / "out", tables)


@pytest.mark.heavy
def test_tables_are_the_numbers_of_the_jobs_files(finished: Finished) -> None:
    spec, tables, out = finished.spec, finished.tables, finished.out
    assert [j.name for j in spec.jobs()][:2] == ["only-source__s0", "only-source__s1"]
    t_err = next(t for t in tables if t.name == "tiny_t_err")
    quality = next(t for t in tables if t.name == "tiny_quality")
    jobs = out / "jobs"
    for s, seed in enumerate(spec.seeds):
        for r, variant in enumerate(["only-source", "covio"]):
            job = jobs / f"{variant}__s{seed}"
            online = [
                _metrics(job / f"00_forest_road_s{1 + 100 * seed}"),
                _metrics(job / f"01_snowy_road_s{2 + 100 * seed}"),
            ]
            after = _metrics(job / "after" / f"00_forest_road_s{1 + 100 * seed}")
            assert after["optimizer_updates"] == online[1]["optimizer_updates"]
            row = t_err.values[s, r]
            assert list(row) == [
                online[0]["t_err_percent"],
                online[1]["t_err_percent"],
                after["t_err_percent"],
            ]
            aq = adaptation_quality(
                [m["t_err_percent"] for m in online], [m["r_err_deg_per_100m"] for m in online]
            )
            rq = retention_quality(
                [(after["t_err_percent"], after["r_err_deg_per_100m"])],
                [(online[0]["t_err_percent"], online[0]["r_err_deg_per_100m"])],
            )
            np.testing.assert_allclose(quality.values[s, r], [*aq, *rq])
    # A finished job keeps its final learner and buffers, not the resume state.
    job = jobs / "covio__s0"
    assert not (job / "state").exists() and (job / "done.json").is_file()
    assert not (job / "00_forest_road_s1" / "learner.pt").exists()
    assert (job / "00_forest_road_s1" / "buffer").is_dir()
    assert (job / "01_snowy_road_s2" / "learner.pt").is_file()
    # Only-source learns nothing: its error after all equals its online error, RQ is 0.
    np.testing.assert_array_equal(t_err.values[:, 0, 0], t_err.values[:, 0, 2])
    np.testing.assert_array_equal(quality.values[:, 0, 2], 0.0)
    # The seeds differ (rendering and learner), the mean and std are over them.
    assert len(set(t_err.values[:, 1, 0])) == 2
    np.testing.assert_allclose(t_err.mean, t_err.values.mean(0))
    np.testing.assert_allclose(t_err.std, t_err.values.std(0, ddof=1))
    written = json.loads((out / "tables" / "tiny_t_err.json").read_text())
    assert SeedTable.from_dict(written).values.tolist() == t_err.values.tolist()
    # The markdown table: a row per variant, mean ± std per column.
    markdown = (out / "tables" / "tiny_t_err.md").read_text().splitlines()
    assert markdown[0].startswith(f"**{t_err.title}** — mean ± standard deviation over seeds 0, 1")
    assert markdown[2] == "| | " + " | ".join(t_err.columns) + " |"
    mean, std = t_err.values.mean(0), t_err.values.std(0, ddof=1)
    for r, variant in enumerate(["only-source", "covio"]):
        cells = [f"{m:.2f} ± {d:.2f}" for m, d in zip(mean[r], std[r], strict=True)]
        assert markdown[4 + r] == f"| {variant} | " + " | ".join(cells) + " |"
    assert len(markdown) == 4 + 2 + 2  # and the provenance line after an empty one
    assert markdown[-1].startswith("Made by model ") and "on " in markdown[-1]
    # Every table names what made it: the model's hash (computed here from its files), the
    # commit, the machine and the jobs' dates, gathered from the jobs' done.json.
    made_by = written["provenance"]
    path = Path(spec.checkpoint)
    expected = (
        {str(p.relative_to(path)): file_sha256(p) for p in sorted(path.rglob("*")) if p.is_file()}
        if path.is_dir()
        else file_sha256(path)
    )
    assert [m["sha256"] for m in made_by["models"]] == [expected]
    assert made_by["jobs_without_provenance"] == 0 and len(made_by["dates"]) == 2
    assert made_by["commits"] and made_by["machines"]
    done = json.loads((jobs / "covio__s0" / "done.json").read_text())
    assert done["provenance"]["model"]["sha256"] == expected
    assert made_by["dates"][0] <= done["provenance"]["date"] <= made_by["dates"][1]
    # The bar chart: 5.3x3.2 in at 100 dpi for three columns, a bar series per variant.
    assert_figure_png(out / "tables" / "tiny_t_err.png", (530, 320), series=2, min_pixels=100)
    page = (out / "report.html").read_text()
    assert page.count("<img") == len(tables) and "only-source" in page


@pytest.mark.heavy
def test_the_buffer_table_follows_the_jobs_logs(finished: Finished) -> None:
    # θ = 1.01 admits every offer and N = 100 is never reached in 6 frames: every kept triplet
    # is admitted, nothing is evicted, and the buffer is never full. The counts are checked
    # against the per-frame logs (log.csv), the shares against the buffer that was saved.
    spec, out = finished.spec, finished.out
    table = next(t for t in finished.tables if t.name == "tiny_buffer")
    index = {c: k for k, c in enumerate(table.columns)}
    for s, seed in enumerate(spec.seeds):
        job = out / "jobs" / f"covio__s{seed}"
        names = [f"forest_road_s{1 + 100 * seed}", f"snowy_road_s{2 + 100 * seed}"]
        held = 0
        for position, name in enumerate(names):
            folder = job / f"{position:02d}_{name}"
            log = np.genfromtxt(folder / "log.csv", delimiter=",", names=True)
            label = ["forest_road", "snowy_road"][position]
            row = table.values[s, 1]

            def cell(key: str, label: str = label, row: np.ndarray = row) -> float:
                return float(row[index[f"buffer {label}: {key}"]])

            assert cell("admitted") == log["added"].sum() > 0
            assert cell("evicted") == 0 and np.isnan(cell("full at frame"))
            held += int(log["added"].sum())
            assert cell("size at end") == held == log["buffer_size"][-1]
            drawn, other = log["replay_samples"].sum(), log["replay_other"].sum()
            assert cell("replay from others %") == pytest.approx(100 * other / drawn)
            metrics = _metrics(folder)
            assert metrics["buffer_sources"] == {
                n: int(sum(log_added))
                for n, log_added in (
                    (
                        names[k],
                        np.genfromtxt(
                            job / f"{k:02d}_{names[k]}" / "log.csv", delimiter=",", names=True
                        )["added"],
                    )
                    for k in range(position + 1)
                )
            }
            if position == 0:  # nothing earlier to replay or hold
                assert other == 0 and cell("held from earlier %") == 0
            else:
                assert other > 0
                first = metrics["buffer_sources"][names[0]]
                assert cell("held from earlier %") == pytest.approx(100 * first / held)
    # Only-source keeps no buffer: no draws, nothing admitted.
    only = table.values[:, 0]
    assert np.all(only[:, index["buffer forest_road: admitted"]] == 0)
    assert np.all(np.isnan(only[:, index["buffer forest_road: replay from others %"]]))


@pytest.mark.heavy
def test_the_scale_table_is_the_path_length_ratio_of_the_trajectory_files(
    finished: Finished,
) -> None:
    table = next(t for t in finished.tables if t.name == "tiny_scale")
    assert table.columns == (
        "scale forest_road (online)",
        "scale snowy_road (online)",
        "scale forest_road (after all)",
    )
    for s, seed in enumerate(finished.spec.seeds):
        job = finished.out / "jobs" / f"covio__s{seed}"
        folders = [
            job / f"00_forest_road_s{1 + 100 * seed}",
            job / f"01_snowy_road_s{2 + 100 * seed}",
            job / "after" / f"00_forest_road_s{1 + 100 * seed}",
        ]
        for c, folder in enumerate(folders):
            positions = [
                np.loadtxt(folder / name).reshape(-1, 3, 4)[:, :, 3]
                for name in ("trajectory_kitti.txt", "gt_kitti.txt")
            ]
            est, true = (np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in positions)
            assert table.values[s, 1, c] == pytest.approx(est / true, rel=1e-6)
            assert _metrics(folder)["scale_ratio"] == pytest.approx(est / true, rel=1e-6)


def test_scale_ratio_by_hand() -> None:
    from covio.runs.record import scale_ratio

    gt = np.tile(np.eye(4), (4, 1, 1))
    gt[:, 0, 3] = [0.0, 1.0, 2.0, 3.0]  # 3 m along x
    estimate = gt.copy()
    estimate[:, 0, 3] = 0.0
    estimate[:, 2, 3] = [0.0, 2.0, 4.0, 6.0]  # 6 m along z: twice as long, any direction
    assert scale_ratio(estimate, gt) == pytest.approx(2.0)
    assert scale_ratio(estimate, np.tile(np.eye(4), (4, 1, 1))) is None


def test_buffer_over_a_sequence_by_hand() -> None:
    from covio.runs.adapt import buffer_over_sequence
    from covio.runs.record import SequenceRecord

    record = SequenceRecord("drive")
    sizes, drawn, other = [0, 1, 2, 3, 3, 3], [0, 0, 1, 2, 2, 2], [0, 0, 0, 1, 2, 0]
    record.indices = [10, 11, 12, 13, 14, 15]
    record.rows = [
        {"buffer_size": float(a), "replay_samples": float(b), "replay_other": float(c)}
        for a, b, c in zip(sizes, drawn, other, strict=True)
    ]
    assert buffer_over_sequence(record, 3) == {
        "buffer_full_at_frame": 13,
        "replay_drawn": 7,
        "replay_other_fraction": 3 / 7,
    }
    assert buffer_over_sequence(record, 4)["buffer_full_at_frame"] is None
    assert buffer_over_sequence(record, None)["buffer_full_at_frame"] is None
    record.rows = [{"buffer_size": 0.0, "replay_samples": 0.0}] * 6
    assert buffer_over_sequence(record, 3)["replay_other_fraction"] is None


@pytest.mark.slow
def test_a_killed_experiment_resumes_and_two_jobs_at_once_give_the_same_tables(
    finished: Finished, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from covio.cli import main

    out = tmp_path / "out"
    spec = str(finished.spec_path)
    command = [sys.executable, "-m", "covio.cli", "experiment", spec, "--out", str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = out / "jobs" / "only-source__s0" / "done.json"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not first.is_file() and process.poll() is None:
        time.sleep(0.05)
    assert process.poll() is None, "finished before it could be killed"
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished_jobs = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("jobs/*/done.json")}
    assert "only-source__s0" in finished_jobs and len(finished_jobs) < 4
    capsys.readouterr()
    assert main(["experiment", spec, "--out", str(out), "--jobs", "2"]) == 0  # two processes
    assert "only-source__s0: done before" in capsys.readouterr().out
    for name, mtime in finished_jobs.items():  # finished jobs were not run again
        assert (out / "jobs" / name / "done.json").stat().st_mtime_ns == mtime
    for table in finished.tables:  # the tables of the experiment run straight through
        ours = json.loads((out / "tables" / f"{table.name}.json").read_text())
        assert ours["values"] == table.to_dict()["values"], table.name


@pytest.mark.slow
def test_transfer_experiment_table_holds_the_matrices(tmp_path: Path, checkpoint: Path) -> None:
    variants = [{"name": "covio", "learner": {"batch_size": 2}}]
    spec = load_spec(_spec(tmp_path, checkpoint, "transfer", seeds=[0, 1], variants=variants))
    tables = run_experiment(spec, tmp_path / "out")
    assert tables is not None
    t_err = next(t for t in tables if t.name == "tiny_t_err")
    transfer = next(t for t in tables if t.name == "tiny_transfer")
    for s, seed in enumerate(spec.seeds):
        matrix = TransferMatrix.load(
            tmp_path / "out" / "jobs" / f"covio__s{seed}" / "transfer.json"
        )
        np.testing.assert_array_equal(t_err.values[s, 0], matrix.t_err_percent.ravel())
        fwt = matrix.transfer()["fwt_t_err"]
        assert transfer.values[s, 0, list(transfer.columns).index("FWT t_err")] == fwt


def test_seed_table_statistics_and_formats() -> None:
    values = np.array([[[1.0, np.nan]], [[3.0, 2.0]], [[5.0, np.nan]]])
    table = SeedTable("t", "title", ("row",), ("a", "b"), (0, 1, 2), values, units="%")
    np.testing.assert_allclose(table.mean, [[3.0, 2.0]])
    assert table.std[0, 0] == pytest.approx(2.0) and np.isnan(table.std[0, 1])
    assert table.cell_text(0, 0) == "3.00 ± 2.00" and table.cell_text(0, 1) == "2.00 (1/3)"
    assert "| row | 3.00 ± 2.00 | 2.00 (1/3) |" in table.to_markdown()
    again = SeedTable.from_dict(json.loads(json.dumps(table.to_dict())))
    np.testing.assert_array_equal(again.values, values)
    fine = dataclasses.replace(table, values=values / 1000.0, digits=4)
    assert "| row | 0.0030 ± 0.0020 | 0.0020 (1/3) |" in fine.to_markdown()
    assert SeedTable.from_dict(json.loads(json.dumps(fine.to_dict()))).digits == 4
    with pytest.raises(ValueError, match="values"):
        SeedTable("t", "x", ("r",), ("a",), (0,), np.zeros((2, 1, 1)))


def test_transfer_of_a_hand_made_matrix() -> None:
    # Rows a, b; columns: only source, after a, after b.
    t = np.array([[10.0, 4.0, 6.0], [20.0, 15.0, 5.0]])
    matrix = TransferMatrix(("a", "b"), ("a", "b"), t, t / 10)
    values = matrix.transfer()
    assert values["fwt_t_err"] == 20.0 - 15.0  # b before it was learnt, vs only source
    assert values["bwt_t_err"] == 4.0 - 6.0  # a forgot 2 points learning b
    assert values["fwt_r_err"] == pytest.approx(0.5)
    single = TransferMatrix(("a",), ("a",), t[:1, :2], t[:1, :2])
    assert np.isnan(single.transfer()["fwt_t_err"]) and np.isnan(single.transfer()["bwt_t_err"])


def test_spec_errors_name_the_file_and_field(
    tmp_path: Path, checkpoint: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    from covio.cli import main

    good = json.loads(_spec(tmp_path, checkpoint).read_text())
    cases = {
        "unknown": ({**good, "colour": 1}, r"unknown field\(s\) \['colour'\]"),
        "mode": ({**good, "variants": [{"name": "x", "mode": "fast"}]}, "mode must be one of"),
        "twice": ({**good, "variants": [{"name": "x"}, {"name": "x"}]}, "must be unique"),
        "setting": ({**good, "learner": {"batch_size": 0}}, "batch_size must be >= 1"),
        "env": ({**good, "sequences": ["${COVIO_NO_SUCH_ROOT}/sequences/04"]}, "COVIO_NO_SUCH"),
    }
    monkeypatch.delenv("COVIO_NO_SUCH_ROOT", raising=False)
    for name, (data, message) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=message) as info:
            load_spec(path)
        assert str(path) in str(info.value)
    assert main(["experiment", "no_such_spec", "--out", str(tmp_path / "x")]) == 1
    assert "no_such_spec: no such spec file or built-in spec" in capsys.readouterr().err
    out = tmp_path / "o"
    assert (
        main(["experiment", str(tmp_path / "continual.yaml"), "--out", str(out), "--dry-run"]) == 0
    )
    (tmp_path / "continual.yaml").write_text(json.dumps({**good, "seeds": [0]}))
    run_experiment(load_spec(tmp_path / "continual.yaml"), out, only=["only-source__s0"])
    (tmp_path / "continual.yaml").write_text(json.dumps({**good, "seeds": [0, 1]}))
    with pytest.raises(ValueError, match="different seeds"):
        run_experiment(load_spec(tmp_path / "continual.yaml"), out)


@pytest.mark.heavy
def test_baselines_are_rows_of_the_tables(
    tmp_path: Path, checkpoint: Path, one_torch_thread: None
) -> None:
    """A variant's mode may be a baseline: no learning, the baseline's poses online and after
    all, its row beside the learners'."""
    from covio.models.checkpoint import load_checkpoint
    from covio.online import Learner, OnlineConfig
    from covio.runs import run_learner_on, sequence_metrics
    from covio.synth import SyntheticSequence

    variants = [
        {"name": "only-source", "mode": "only-source"},
        {"name": "dead reckoning", "mode": "imu"},
        {"name": "straight", "mode": "speed-only"},
    ]
    spec = load_spec(_spec(tmp_path, checkpoint, seeds=[0], variants=variants))
    configs = {j.variant: j.online for j in spec.jobs()}
    assert configs["dead reckoning"].baseline == "imu" and not configs["dead reckoning"].adapt
    assert configs["straight"].baseline == "speed-only" and configs["only-source"].baseline is None
    tables = run_experiment(spec, tmp_path / "out")
    assert tables is not None
    t_err = next(t for t in tables if t.name == "tiny_t_err")
    assert t_err.rows == ("only-source", "dead reckoning", "straight")
    # The dead-reckoning row is the baseline run by hand on the same drive.
    frames = SyntheticSequence("forest_road", 6, 64, 64, 1)
    by_hand = Learner(load_checkpoint(checkpoint), OnlineConfig(adapt=False, baseline="imu"))
    expected = sequence_metrics(run_learner_on(by_hand, frames, "forest_road"), (1.0, 2.0))
    assert t_err.values[0, 1, 0] == pytest.approx(expected["t_err_percent"])
    assert t_err.values[0, 1, 2] == t_err.values[0, 1, 0]  # learns nothing: after all = online
    assert len({t_err.values[0, r, 0] for r in range(3)}) == 3


def test_builtin_specs_load_and_smoke_is_all_five() -> None:
    names = set(builtin_specs())
    assert {"continual-kitti", "transfer-kitti", "transfer-kitti-robotcar"} <= names
    assert {"transfer", "continual", "batch-size", "buffer", "update-cycles", "smoke"} <= names
    smoke = load_experiments("smoke")
    assert [e.name for e in smoke] == [
        "transfer",
        "continual",
        "batch-size",
        "buffer",
        "update-cycles",
    ]
    for experiment in smoke:
        assert all(":frames=10" in s for s in experiment.sequences)
        assert len(experiment.seeds) >= 3 and experiment.lengths_m == (2.5, 5.0)
    cycles = next(e for e in smoke if e.name == "update-cycles")
    assert [j.online.update_cycles for j in cycles.jobs()][::3] == [1, 2, 3, 5, 10]
    buffer = load_spec("buffer")
    configs = {j.variant: j.online.replay for j in buffer.jobs()}
    assert configs["fifo N=25"].policy == "fifo" and configs["fifo N=25"].max_size == 25
    assert configs["diversity N=25 no test"].use_diversity_test is False
    assert configs["centred N=25"].similarity_rule == "centred"
    assert configs["diversity N=25"].similarity_rule == "paper"
    assert load_spec("batch-size", {"frames": 7}).sequences[0].endswith(":frames=7")


def test_with_experts_the_after_all_rows_name_the_expert_they_ran(
    tmp_path: Path, checkpoint: Path
) -> None:
    variants = [{"name": "covio experts", "learner": {"batch_size": 2, "experts": True}}]
    spec = load_spec(_spec(tmp_path, checkpoint, seeds=[0], variants=variants))
    assert run_experiment(spec, tmp_path / "out") is not None
    (after,) = (tmp_path / "out" / "jobs").glob("*/after/*")
    metrics = _metrics(after)
    # forest_road was the first deployment: its expert is the nearest to its own look.
    assert "forest_road" in metrics["expert"] and 0 < metrics["expert_similarity"] <= 1 + 1e-6


def test_return_pairs_pair_each_return_with_the_first_meeting() -> None:
    from covio.runs.experiment.collect import return_pairs

    assert return_pairs(["a", "b", "a", "c", "a"]) == [(0, 2), (0, 4)]
    assert return_pairs(["06", "01", "06"]) == [(0, 2)]
    assert return_pairs(["a", "a", "b"]) == []  # nothing learned in between
    assert return_pairs(["a", "a", "b", "a"]) == [(0, 3)]
    assert return_pairs(["a", "b", "c"]) == []


@pytest.mark.heavy
def test_a_return_to_a_domain_gets_its_retention_column(tmp_path: Path, checkpoint: Path) -> None:
    sequences = [
        "synth:forest_road:seed=1:frames=6",
        "synth:snowy_road:seed=2:frames=6",
        "synth:forest_road:seed=1:frames=6",
    ]
    spec = load_spec(_spec(tmp_path, checkpoint, seeds=[0], sequences=sequences))
    tables = run_experiment(spec, tmp_path / "out")
    assert tables is not None
    quality = next(t for t in tables if t.name == "tiny_quality")
    assert quality.columns[-2:] == ("RQ_trans (return)", "RQ_rot (return)")
    jobs = tmp_path / "out" / "jobs"
    for r, variant in enumerate(["only-source", "covio"]):
        first = _metrics(jobs / f"{variant}__s0" / "00_forest_road_s1")
        again = _metrics(jobs / f"{variant}__s0" / "02_forest_road_s1")
        expected = (
            (first["t_err_percent"] - again["t_err_percent"]) / 100.0,
            (first["r_err_deg_per_100m"] - again["r_err_deg_per_100m"]) / 180.0,
        )
        np.testing.assert_allclose(quality.values[0, r, -2:], expected)
    # The frozen source meets the same drive the same way: no return cost; CoVIO has learned.
    np.testing.assert_array_equal(quality.values[0, 0, -2:], 0.0)
    assert np.all(quality.values[0, 1, -2:] != 0.0)
    # AQ and RQ are fractions of 100 % or 180°: their Markdown keeps four decimals.
    cells = (tmp_path / "out" / "tables" / "tiny_quality.md").read_text().splitlines()[4]
    assert cells.startswith("| only-source | ") and cells.endswith("| 0.0000 | 0.0000 |")
    # Without a return there is no such column: test_tables_are_the_numbers_of_the_jobs_files.
