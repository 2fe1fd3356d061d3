"""`covio buffer inspect` on saved buffers, and the per-frame log's max_similarity column
against a brute-force cosine computation on a real (tiny) run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.cli import main
from covio.evaluation.rundir import read_log
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import save_checkpoint
from covio.online import OnlineConfig
from covio.replay import ReplayBuffer, ReplayConfig, ReplaySample, read_buffer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _sample(key: str, feature: np.ndarray, sequence: str, rng: np.random.Generator) -> ReplaySample:
    return ReplaySample(
        key=key,
        images=rng.integers(0, 256, size=(3, 6, 10, 3), dtype=np.uint8),
        intrinsics=np.array([[8.0, 0, 4.5], [0, 8.0, 2.5], [0, 0, 1]]),
        distances_m=np.array([0.5, 0.5]),
        feature=feature.astype(np.float32),
        meta={"sequence": sequence, "frame": int(key.split("/")[1])},
    )


@pytest.fixture
def saved_buffer(tmp_path: Path) -> tuple[Path, np.ndarray]:
    """Capacity 3, θ = 0.9, unit vectors of the plane at these angles: a (0) in, a' (0.2, cos
    0.98) rejected, b (1.5) in, c (3.0) in, d (0.75: cos 0.73 to a and b) in, then the most
    similar to the others goes. Returns the folder and the kept features."""
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(ReplayConfig(3, threshold=0.9), directory=tmp_path / "buffer")
    angles = {"one/0": 0.0, "one/1": 0.2, "one/2": 1.5, "two/0": 3.0, "two/1": 0.75}
    for key, angle in angles.items():
        feature = np.array([np.cos(angle), np.sin(angle), 0.0])
        buffer.offer(_sample(key, feature, key.split("/")[0], rng))
    buffer.save()
    return tmp_path / "buffer", buffer.selector.features()


def test_inspect_prints_size_counters_and_similarity_statistics(
    saved_buffer: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, features = saved_buffer
    assert main(["buffer", "inspect", str(path)]) == 0
    out = capsys.readouterr().out
    # a, b, c, d admitted (4), a' rejected, one of the four evicted: 3 kept of 5 offers.
    assert "size:        3 of 3" in out
    assert "offers:      5" in out
    assert "admitted:    4" in out
    assert "rejected:    1 (max similarity >= 0.9)" in out
    assert "evicted:     1" in out
    assert "rule paper, threshold 0.9" in out
    upper = (features @ features.T)[np.triu_indices(3, 1)]
    assert f"pairwise cosine similarity (3 pairs): min {upper.min():.4f}" in out
    assert f"mean {upper.mean():.4f}" in out and f"max {upper.max():.4f}" in out


def test_inspect_json_equals_brute_force(
    saved_buffer: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, features = saved_buffer
    assert main(["buffer", "inspect", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data["size"], data["offers"], data["admitted"], data["rejected"]) == (3, 5, 4, 1)
    assert data["evicted"] == 1 and data["removed"] == 0
    assert data["config"]["threshold"] == 0.9 and data["config"]["similarity_rule"] == "paper"
    # Row sums a −0.19, b 0.87, c −1.55, d 0.84: b went; a from "one", c and d from "two".
    assert data["by_sequence"] == {"one": 1, "two": 2}
    assert [s["key"] for s in data["samples"]][:1] == ["one/0"]
    upper = (features @ features.T)[np.triu_indices(3, 1)]
    stats = data["pairwise_cosine"]
    assert stats["count"] == 3
    assert stats["min"] == pytest.approx(upper.min()) and stats["max"] == pytest.approx(upper.max())
    assert stats["q25"] == pytest.approx(np.quantile(upper, 0.25))
    assert [s["key"] for s in data["samples"]] == read_buffer(path).keys()


def test_inspect_reads_a_sequence_folder_holding_buffer(
    saved_buffer: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = saved_buffer
    assert main(["buffer", "inspect", str(path.parent)]) == 0
    assert f"buffer:      {path}" in capsys.readouterr().out


def test_inspect_an_old_buffer_says_unknown(
    saved_buffer: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = saved_buffer
    index = json.loads((path / "index.json").read_text())
    for key in ("similarity_rule", "offers", "rejected", "evicted", "removed", "feature_count"):
        del index["selector"][key]
    (path / "index.json").write_text(json.dumps(index))
    assert main(["buffer", "inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "offers:      unknown" in out and "evicted:     unknown" in out
    assert "admitted:    4" in out  # counted since the first format


@pytest.mark.parametrize("make", ["missing", "empty", "bad_json"])
def test_inspect_a_bad_path_is_one_line_naming_it(
    tmp_path: Path, make: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "buf"
    if make != "missing":
        path.mkdir()
    if make == "bad_json":
        (path / "index.json").write_text("{not json")
    assert main(["buffer", "inspect", str(path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("covio buffer inspect: error: ") and str(path) in err
    assert err.count("\n") == 1


# ---------------------------------------------------------------- the log's max_similarity
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from covio.runs import AdaptRun

    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("buffer_run")
    ckpt = save_checkpoint(
        Networks(ModelConfig(height=64, width=64, backbone="tiny")), root / "ckpt"
    )
    # θ above 1: every offered triplet is kept, so the buffer holds each offer's feature.
    config = OnlineConfig(update_cycles=1, replay=ReplayConfig(threshold=1.01))
    AdaptRun(root / "run", ckpt, ["synth:forest_road:frames=6"], config, lengths_m=(1.0,)).run(
        progress=False
    )
    return root


def test_log_max_similarity_equals_brute_force_cosine(tiny_run: Path) -> None:
    from covio.models.checkpoint import load_checkpoint

    folder = next((tiny_run / "run").glob("00_*"))
    log = read_log(folder / "log.csv")
    buffer = read_buffer(folder / "buffer")
    nets = load_checkpoint(tiny_run / "ckpt")
    nets.eval()
    # Brute force: the feature of each stored centre frame through the frozen depth encoder
    # (global average pool of its last map), cosines to the triplets offered before it.
    with torch.no_grad():
        centres = torch.stack(
            [
                torch.from_numpy(np.array(s.images[1])).permute(2, 0, 1).float() / 255
                for s in buffer.samples()
            ]
        )
        pooled = nets.depth_encoder(centres)[-1].mean((2, 3)).double().numpy()
    features = pooled / np.linalg.norm(pooled, axis=1, keepdims=True)
    offered = log["adapted"] == 1
    logged = log["max_similarity"][offered]
    assert len(buffer) == offered.sum() >= 3  # all kept, in arrival order
    assert np.isnan(logged[0])  # the first met an empty buffer
    expected = [float(np.max(features[:k] @ features[k])) for k in range(1, len(features))]
    np.testing.assert_allclose(logged[1:], expected, atol=1e-5)
    assert np.all(np.isnan(log["max_similarity"][~offered]))  # nothing offered there


def test_inspect_the_runs_buffer(tiny_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = next((tiny_run / "run").glob("00_*"))
    assert main(["buffer", "inspect", str(folder / "buffer"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    log = read_log(folder / "log.csv")
    offers = int(log["adapted"].sum())
    assert (data["offers"], data["admitted"], data["rejected"]) == (offers, offers, 0)
    assert data["by_sequence"] == {folder.name.split("_", 1)[1]: offers}
    assert data["pairwise_cosine"]["count"] == offers * (offers - 1) / 2
