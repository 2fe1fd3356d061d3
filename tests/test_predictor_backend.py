"""The real-time predictor's PoseNet encoder in ONNX Runtime (``backend="onnxruntime"``): the
same poses as PyTorch's, the learner's published weights still swapped in, the exported graph
cached by the encoder's weights, and clear choices and errors where it cannot run."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from covio.data.frame import Frame, Imu
from covio.export.onnx import OnnxExportError
from covio.models.bundle import ModelConfig, Networks
from covio.realtime import Predictor, RealtimeConfig, WeightChannel
from covio.realtime.predictor import PREDICTOR_BACKENDS

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

H, W = 64, 96
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(autouse=True)
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    cache = tmp_path / "cache"
    monkeypatch.setenv("COVIO_CACHE_DIR", str(cache))
    return cache


def _nets(seed: int) -> Networks:
    torch.manual_seed(seed)
    return Networks(ModelConfig(height=H, width=W, backbone="tiny")).eval()


def _copy(nets: Networks) -> Networks:
    copy = Networks(nets.config)
    copy.load_state_dict(nets.state_dict())
    return copy


def _frames(n: int, seed: int = 0) -> list[Frame]:
    """Random images at 10 Hz, the IMU at 100 Hz (5 m/s)."""
    rng = np.random.default_rng(seed)
    K = np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]])
    frames = []
    for i in range(n):
        t = i / 10.0
        ts = t - np.arange(10)[::-1] / 100.0 if i else np.array([0.0])
        image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        frames.append(Frame(image, t, K, Imu(ts, np.full(ts.size, 5.0))))
    return frames


def test_onnx_predictor_gives_pytorchs_poses_and_takes_published_weights(
    private_cache: Path,
) -> None:
    nets, other = _nets(0), _nets(1)
    decoder = {f"pose_decoder.{k}": v.clone() for k, v in nets.pose_decoder.state_dict().items()}
    frames = _frames(6)
    with (
        WeightChannel.from_state_dict(decoder) as channel_a,
        WeightChannel.from_state_dict(decoder) as channel_b,
    ):
        fast = Predictor(_copy(nets), channel_a, min_distance_m=0.0, backend="onnxruntime")
        slow = Predictor(_copy(nets), channel_b, min_distance_m=0.0, backend="torch")
        assert fast.backend == "onnxruntime" and slow.backend == "torch"
        assert fast.onnx_encoder is not None and fast.onnx_encoder.exported
        assert fast.onnx_encoder.path.parent == private_cache / "onnx"
        assert fast.onnx_encoder.path.is_file()
        got, expected = [], []
        for i, frame in enumerate(frames):
            if i == 3:  # the learner publishes other decoder weights
                published = {
                    f"pose_decoder.{k}": v for k, v in other.pose_decoder.state_dict().items()
                }
                channel_a.publish(published)
                channel_b.publish(published)
            got.append(fast.predict(frame))
            expected.append(slow.predict(frame))
    assert [e.weights_version for e in got] == [0, 0, 0, 1, 1, 1]
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-5)
        np.testing.assert_allclose(a.T_world_cam, b.T_world_cam, atol=1e-5)
    # and not trivially: the published decoder moved the poses
    assert not np.allclose(got[2].pose[:3, 3], got[4].pose[:3, 3], atol=1e-4)


def test_the_exported_graph_is_cached_by_the_encoders_weights(private_cache: Path) -> None:
    from covio.export.pose_encoder import OnnxPoseEncoder, encoder_key

    nets = _nets(0)
    first = OnnxPoseEncoder(nets.pose_encoder, H, W, threads=1)
    again = OnnxPoseEncoder(nets.pose_encoder, H, W, threads=1)
    assert first.exported and not again.exported and again.export_seconds == 0.0
    assert again.path == first.path and again.max_abs_error <= 1e-4
    other = OnnxPoseEncoder(_nets(1).pose_encoder, H, W, threads=1)
    assert other.path != first.path and other.exported
    assert encoder_key(nets.pose_encoder, H, W) != encoder_key(nets.pose_encoder, H, W + 32)
    # a damaged cache file is exported again, not trusted
    first.path.write_bytes(b"not an onnx graph")
    mended = OnnxPoseEncoder(nets.pose_encoder, H, W, threads=1)
    assert mended.exported and mended.path == first.path
    pair = torch.rand(1, 6, H, W)
    with torch.no_grad():
        expected = nets.pose_encoder(pair)[-1]
    torch.testing.assert_close(mended(pair), expected, atol=1e-5, rtol=1e-5)
    assert sorted(p.name for p in (private_cache / "onnx").iterdir()) == sorted(
        {first.path.name, other.path.name}
    )  # no temporary files left behind


def test_an_unwritable_cache_exports_into_a_temporary_folder(
    monkeypatch: pytest.MonkeyPatch, private_cache: Path
) -> None:
    import covio.export.pose_encoder as pose_encoder

    real = pose_encoder.atomic_write

    def refuse_the_cache(path: Path, write):  # type: ignore[no-untyped-def]
        if Path(path).is_relative_to(private_cache):
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, write)

    monkeypatch.setattr(pose_encoder, "atomic_write", refuse_the_cache)
    encoder = pose_encoder.OnnxPoseEncoder(_nets(0).pose_encoder, H, W)
    assert encoder.exported and not encoder.path.is_relative_to(private_cache)
    assert encoder.path.is_file() and encoder.max_abs_error <= 1e-4
    shutil.rmtree(encoder.path.parent)


def test_a_fresh_export_that_does_not_match_pytorch_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import covio.export.pose_encoder as pose_encoder

    monkeypatch.setattr(pose_encoder, "TOLERANCE", -1.0)  # nothing matches
    with pytest.raises(OnnxExportError, match="differ from PyTorch"):
        pose_encoder.OnnxPoseEncoder(_nets(0).pose_encoder, H, W)


# The tiny random networks' int8 error on the held-out pair: 0.04-0.06 for seeds 1-4, 0.13 for
# seed 0 (the shipped model: 0.03); seed 2 leaves the load check (0.15) a wide margin.
INT8_SEED = 2


@pytest.fixture(scope="module")
def int8_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``<cache>/onnx``, holding the int8 graph of ``_nets(INT8_SEED)``'s encoder (quantised
    once for the module: the export and the calibration take seconds)."""
    pytest.importorskip("onnx")
    from covio.export.pose_encoder import OnnxPoseEncoder

    folder = tmp_path_factory.mktemp("int8-cache") / "onnx"
    encoder = OnnxPoseEncoder(
        _nets(INT8_SEED).pose_encoder, H, W, threads=1, cache=folder, int8=True
    )
    assert encoder.exported and encoder.path.name.endswith("-int8-synth1.onnx")
    return folder


def test_the_int8_graph_is_quantised_and_close_to_pytorch(int8_cache: Path) -> None:
    import onnx

    from covio.export.pose_encoder import INT8_TOLERANCE, OnnxPoseEncoder

    nets = _nets(INT8_SEED)
    encoder = OnnxPoseEncoder(nets.pose_encoder, H, W, threads=1, cache=int8_cache, int8=True)
    assert not encoder.exported  # the module's file, found by the weights' key
    names = sorted(p.name for p in int8_cache.iterdir())
    assert len(names) == 2 and encoder.path.name in names  # the float32 graph it came from
    assert encoder.path.name.replace("-int8-synth1", "") in names
    graph = onnx.load(str(encoder.path)).graph
    ops = {node.op_type for node in graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops  # integer activations between layers
    int8_weights = [t for t in graph.initializer if t.data_type == onnx.TensorProto.INT8]
    assert len(int8_weights) >= 5  # every convolution's weights stored as int8
    assert 0.0 < encoder.relative_error <= INT8_TOLERANCE
    # on a pair it was neither calibrated nor checked on: near PyTorch's, but not its rounding
    pair = torch.rand(1, 6, H, W, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        expected = nets.pose_encoder(pair)[-1]
    got = encoder(pair)
    assert got.dtype == torch.float32 and got.shape == expected.shape
    relative = float((got - expected).norm() / expected.norm())
    assert 1e-3 < relative < 0.25, relative


def test_the_int8_predictor_stays_near_pytorchs_poses(
    int8_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COVIO_CACHE_DIR", str(int8_cache.parent))
    nets = _nets(INT8_SEED)
    int8 = Predictor(_copy(nets), min_distance_m=0.0, backend="onnxruntime-int8", threads=1)
    plain = Predictor(_copy(nets), min_distance_m=0.0, backend="torch")
    assert int8.backend == "onnxruntime-int8" and int8.onnx_encoder is not None
    assert int8.onnx_encoder.int8 and not int8.onnx_encoder.exported
    gaps = []
    for frame in _frames(6):
        a, b = int8.predict(frame).pose, plain.predict(frame).pose
        if np.linalg.norm(b[:3, 3]) > 0:
            gaps.append(np.linalg.norm(a[:3, 3] - b[:3, 3]) / np.linalg.norm(b[:3, 3]))
        assert np.abs(a[:3, :3] - b[:3, :3]).max() < 1e-3
    assert len(gaps) == 5 and max(gaps) < 0.15 and min(gaps) > 1e-4  # quantised, and close


def test_an_int8_graph_that_fails_its_check_is_refused(
    int8_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import covio.export.pose_encoder as pose_encoder

    monkeypatch.setattr(pose_encoder, "INT8_TOLERANCE", -1.0)
    folder = int8_cache.parent / "refused"
    shutil.copytree(int8_cache, folder)
    # the cached file fails, is quantised again, and the fresh one fails too: an error
    with pytest.raises(OnnxExportError, match="int8 features differ from PyTorch's"):
        pose_encoder.OnnxPoseEncoder(_nets(INT8_SEED).pose_encoder, H, W, cache=folder, int8=True)


def test_backend_choices_and_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    import covio.export.pose_encoder as pose_encoder

    nets = _nets(0)
    with pytest.raises(ValueError, match="backend: one of"):
        Predictor(nets, backend="tensorrt")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fp32 only"):
        Predictor(nets, precision="bf16", backend="onnxruntime")
    auto = Predictor(nets, precision="bf16", backend="auto")
    assert auto.backend == "torch" and "fp32 only" in (auto.backend_note or "")
    monkeypatch.setattr(pose_encoder, "_MODULES", ("onnxruntime", "no_such_module_here"))
    with pytest.raises(ValueError, match="no_such_module_here not installed"):
        Predictor(nets, backend="onnxruntime")
    missing = Predictor(nets, backend="auto")
    assert missing.backend == "torch" and "no_such_module_here" in (missing.backend_note or "")
    with pytest.raises(ValueError, match="predictor_backend"):
        RealtimeConfig(predictor_backend="bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"'onnxruntime-int8': .*fp32 only"):
        Predictor(nets, precision="bf16", backend="onnxruntime-int8")
    monkeypatch.setattr(pose_encoder, "_MODULES", ("onnxruntime",))
    monkeypatch.setattr(pose_encoder, "_INT8_MODULES", ("no_onnx_here",))
    with pytest.raises(ValueError, match="no_onnx_here not installed"):
        Predictor(nets, backend="onnxruntime-int8")
    assert pose_encoder.unavailable_reason() is None  # float32 needs no onnx


def test_auto_falls_back_to_pytorch_with_a_warning_when_the_export_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import covio.export.pose_encoder as pose_encoder

    def fail(self: object) -> None:
        raise OnnxExportError("exporting PoseNet's encoder to ONNX failed: simulated")

    monkeypatch.setattr(pose_encoder.OnnxPoseEncoder, "_export", fail)
    with pytest.warns(UserWarning, match="PyTorch instead of ONNX Runtime.*simulated"):
        predictor = Predictor(_nets(0), backend="auto")
    assert predictor.backend == "torch" and "simulated" in (predictor.backend_note or "")
    with pytest.raises(OnnxExportError, match="simulated"):
        Predictor(_nets(0), backend="onnxruntime")


def test_the_cli_offers_the_predictors_backends() -> None:
    from covio.cli import build_parser

    parser = build_parser()
    common = ["--checkpoint", "shipped", "synth:sunny_city"]
    run = parser.parse_args(["run", "--async", *common])
    assert run.predictor_backend == "auto"  # benchmarks/predictor_backend.py's rule chose it
    node = parser.parse_args(["ros2", "node", "--predictor-backend", "onnxruntime"])
    assert node.predictor_backend == "onnxruntime"
    for backend in PREDICTOR_BACKENDS:  # the CLI spells the choices itself (no torch for --help)
        args = parser.parse_args(["run", "--predictor-backend", backend, *common])
        assert args.predictor_backend == backend
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--predictor-backend", "tensorrt", *common])


def test_the_cli_says_when_it_exports_the_encoder(
    capsys: pytest.CaptureFixture[str], private_cache: Path
) -> None:
    import logging

    from covio.cli import show_export_progress
    from covio.export.pose_encoder import OnnxPoseEncoder

    logger = logging.getLogger("covio.export")
    before = list(logger.handlers)
    try:
        show_export_progress("covio run")
        show_export_progress("covio run")  # once per process, not twice
        OnnxPoseEncoder(_nets(0).pose_encoder, H, W, threads=1)
        err = capsys.readouterr().err
        assert err.count("covio run: exporting PoseNet's encoder to ") == 1
        assert "(once for these weights)" in err
        OnnxPoseEncoder(_nets(0).pose_encoder, H, W, threads=1)  # cached: nothing said
        assert "exporting" not in capsys.readouterr().err
    finally:
        logger.handlers[:] = before


def test_the_export_benchmark_times_an_export_into_an_empty_cache_then_a_load() -> None:
    from helpers.scripts import load_script

    bench = load_script(Path(__file__).resolve().parents[1] / "benchmarks" / "onnx_export.py")
    nets = _nets(0)
    timing = bench.time_export(nets, threads=1)
    assert set(timing) == {"first_s", "export_s", "cached_s", "graph_bytes"}
    # the export is part of the first constructor's time, which the cached load does not pay
    assert 0 < timing["export_s"] <= timing["first_s"]
    assert 0 < timing["cached_s"] < timing["first_s"] and timing["graph_bytes"] > 0
