"""The run directory, `covio report` and `covio evaluate` on a small run made here."""

from __future__ import annotations

import base64
import json
import re
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from covio.cli import main
from covio.evaluation import (
    EvaluationError,
    Similarity,
    Trajectory,
    build_transfer_matrix,
    write_kitti,
)
from covio.evaluation.report import render_report
from covio.evaluation.rundir import find_run_sequences, read_log, write_run_sequence

from .conftest import wiggly


def covio(*argv: str) -> int:
    """Run a command as `covio` does (errors reported by :func:`covio.cli.main`)."""
    return main(list(argv))


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    run = tmp_path / "run"
    gt = wiggly(260)
    noisy = Trajectory(
        Similarity(np.eye(3), np.zeros(3), 1.02).apply_to_poses(gt.poses)
    )  # 2 % long
    frames = np.arange(260)
    write_run_sequence(
        run,
        "04",
        noisy,
        gt,
        metrics={"fps": 12.5, "buffer": {"size": 100}},
        log={
            "frame": frames,
            "loss": np.exp(-frames / 50.0),
            "buffer_size": np.minimum(frames, 100),
        },
    )
    short = Trajectory(wiggly(30, seed=3).poses, 0.1 * np.arange(30))
    write_run_sequence(run, "05", short, short, format="tum")  # too short for 100 m
    write_run_sequence(run, "06", wiggly(20, seed=4))  # no ground truth
    (run / "run.json").write_text(json.dumps({"checkpoint": "source.pt", "lr": 1e-4}))
    matrix = build_transfer_matrix(["04", "05"], lambda _: (1.0, 0.5), lambda _: (2.0, 1.0))
    matrix.save(run)
    return run


def test_run_directory_layout(run_dir: Path) -> None:
    sequences = find_run_sequences(run_dir)
    assert [s.name for s in sequences] == ["04", "05", "06"]
    assert [s.format for s in sequences] == ["kitti", "tum", "kitti"]
    assert sequences[0].log is not None and sequences[0].metrics is not None
    assert sequences[2].ground_truth is None
    log = read_log(sequences[0].log)
    assert log["buffer_size"][-1] == 100.0


@pytest.mark.heavy
def test_report_is_one_self_contained_page(run_dir: Path) -> None:
    path = render_report(run_dir)
    assert path == run_dir / "report.html"
    page = path.read_text()
    images = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)">', page)
    # 04: trajectory, errors by length, log; 05 and 06: trajectory; the transfer heat map
    assert len(images) == 6
    assert not re.search(r"(src|href)=\"(?!data:)", page)  # nothing to fetch
    assert "http" not in page
    assert "Transfer matrix" in page and "after 05" in page
    assert "source.pt" in page and "buffer.size" in page
    assert "no segment" in page and "no ground truth" in page


def test_report_of_a_missing_run_dir(tmp_path: Path) -> None:
    with pytest.raises(EvaluationError, match="does not exist"):
        render_report(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    assert covio("report", str(tmp_path / "empty")) == 1


@pytest.mark.heavy
def test_cli_report_and_evaluate_run_dir(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert covio("report", str(run_dir), "--out", str(run_dir / "r.html")) == 0
    assert (run_dir / "r.html").is_file()
    capsys.readouterr()
    # 05 is 30 frames long: no segment of 100 m, a clear error
    assert covio("evaluate", str(run_dir)) == 1
    assert "'05' has no segment" in capsys.readouterr().err
    assert covio("evaluate", str(run_dir), "--lengths", "5,10", "--json") == 0
    output = json.loads(capsys.readouterr().out)
    assert set(output["sequences"]) == {"04", "05"}
    assert output["segments"] == sum(s["segments"] for s in output["sequences"].values())


def test_cli_evaluate_a_pair(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt, est = wiggly(250), wiggly(250, seed=5)
    write_kitti(tmp_path / "gt.txt", gt)
    write_kitti(tmp_path / "est.txt", est)
    code = covio(
        "eval", "--gt", str(tmp_path / "gt.txt"), "--pred", str(tmp_path / "est.txt"),
        "--align", "sim3", "--out", str(tmp_path / "m.json"),
    )  # fmt: skip
    assert code == 0
    assert "t_err %" in capsys.readouterr().out
    metrics = json.loads((tmp_path / "m.json").read_text())
    for key in ("t_err_percent", "r_err_deg_per_100m", "r_err_deg_per_m", "segments", "ate_m"):
        assert key in metrics
    assert metrics["alignment"] == "sim3"
    write_kitti(tmp_path / "short.txt", wiggly(200))
    assert (
        covio("evaluate", "--gt", str(tmp_path / "gt.txt"), "--est", str(tmp_path / "short.txt"))
        == 1
    )
    assert "short.txt, line 201: has 200 poses" in capsys.readouterr().err


def test_run_sequence_with_both_formats_reads_kitti(tmp_path) -> None:
    from covio.evaluation.rundir import find_run_sequences

    seq = tmp_path / "00_a"
    seq.mkdir()
    for name in ("trajectory_kitti.txt", "gt_kitti.txt", "trajectory_tum.txt", "gt_tum.txt"):
        (seq / name).write_text("")
    (found,) = find_run_sequences(tmp_path)
    assert found.format == "kitti" and found.ground_truth == seq / "gt_kitti.txt"
    (seq / "gt_kitti.txt").unlink()
    (found,) = find_run_sequences(tmp_path)
    assert found.format == "tum"


@pytest.fixture
def short_run(tmp_path: Path) -> Path:
    """A run made with --lengths 10,20,30,40,50: 60 frames of about 1 m, no 100 m segment."""
    run = tmp_path / "short_run"
    gt = wiggly(60)
    est = Trajectory(Similarity(np.eye(3), np.zeros(3), 1.03).apply_to_poses(gt.poses))
    lengths = [10.0, 20.0, 30.0, 40.0, 50.0]
    write_run_sequence(run, "00_night", est, gt, metrics={"frames": 60, "lengths_m": lengths})
    write_run_sequence(run, "01_day", est, gt)  # no metrics.json: run.json's lengths
    (run / "run.json").write_text(json.dumps({"lengths_m": lengths}))
    return run


@pytest.mark.heavy
def test_report_uses_the_runs_own_segment_lengths(short_run: Path) -> None:
    assert covio("report", str(short_run)) == 0
    page = (short_run / "report.html").read_text()
    assert "segments of 10, 20, 30, 40, 50 m" in page
    assert "no segment" not in page
    # an explicit option still wins
    assert covio("report", str(short_run), "--lengths", "100,200") == 0
    assert "no segment" in (short_run / "report.html").read_text()


def test_evaluate_run_dir_uses_the_runs_own_segment_lengths(
    short_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert covio("evaluate", str(short_run), "--json") == 0
    output = json.loads(capsys.readouterr().out)
    for name in ("00_night", "01_day"):
        assert output["sequences"][name]["kitti"]["lengths_m"] == [10, 20, 30, 40, 50]
    assert output["t_err_percent"] == pytest.approx(3.0, abs=0.5)
    assert covio("evaluate", str(short_run), "--lengths", "100") == 1
    assert "no segment" in capsys.readouterr().err


def test_bad_recorded_lengths_name_the_file(short_run: Path, capsys) -> None:
    (short_run / "run.json").write_text(json.dumps({"lengths_m": "ten"}))
    assert covio("evaluate", str(short_run)) == 1
    err = capsys.readouterr().err
    assert "run.json" in err and "lengths_m" in err


# ---------------------------------------------------------------- the replay buffer (issue 13)
@pytest.fixture(scope="module")
def adapted_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real run: a tiny model adapting on six synthetic frames (its folder holds buffer/)."""
    import torch

    from covio.models.bundle import ModelConfig, Networks
    from covio.models.checkpoint import save_checkpoint
    from covio.online import OnlineConfig
    from covio.replay import ReplayConfig
    from covio.runs import AdaptRun

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("adapted")
    ckpt = save_checkpoint(
        Networks(ModelConfig(height=64, width=64, backbone="tiny")), root / "ckpt"
    )
    config = OnlineConfig(update_cycles=1, replay=ReplayConfig(threshold=1.01))
    try:
        AdaptRun(root / "run", ckpt, ["synth:forest_road:frames=6"], config, lengths_m=(1.0,)).run(
            progress=False
        )
    finally:
        torch.set_num_threads(threads)
    return root / "run"


@pytest.mark.heavy
def test_report_shows_the_buffer_gallery_and_histograms(adapted_run: Path) -> None:
    from covio.replay import read_buffer

    folder = next(adapted_run.glob("00_*"))
    buffer = read_buffer(folder / "buffer")
    page = render_report(adapted_run).read_text()
    assert "Replay buffer after this sequence" in page
    gallery = re.search(r"<div class='buffer-gallery'[^>]*>(.*?)</div>", page)
    assert gallery is not None
    figures = re.findall(
        r'<figure[^>]*><img alt="[^"]*" src="data:image/png;base64,([A-Za-z0-9+/=]+)">'
        r"<figcaption>([^<]*)</figcaption></figure>",
        gallery.group(1),
    )
    assert len(figures) == len(buffer) >= 2
    # Each caption names the source sequence and frame; each image is the centre frame.
    for (data, caption), sample in zip(figures, buffer.samples(), strict=True):
        assert caption == f"{sample.meta['sequence']} / frame {sample.meta['frame']}"
        assert sample.meta["sequence"] == folder.name.split("_", 1)[1]
        image = np.asarray(Image.open(BytesIO(base64.b64decode(data))))
        np.testing.assert_array_equal(image, sample.images[1])
    assert 'alt="histograms of the pairwise similarities and the offered max similarity"' in page
    assert f"{len(buffer)} of 100 samples kept" in page
    assert not re.search(r"(src|href)=\"(?!data:)", page)


def test_report_of_a_run_without_the_max_similarity_column(adapted_run: Path, tmp_path) -> None:
    import shutil

    old = tmp_path / "old"
    shutil.copytree(adapted_run, old)
    folder = next(old.glob("00_*"))
    log = read_log(folder / "log.csv")
    del log["max_similarity"]
    header = ",".join(log)
    rows = [",".join(f"{v:.9g}" for v in row) for row in np.column_stack(list(log.values()))]
    (folder / "log.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    page = render_report(old).read_text()
    assert "no max_similarity column" in page and "buffer-gallery" in page
