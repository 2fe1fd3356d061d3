"""PoseNet's encoder in ONNX Runtime: the real-time predictor's faster CPU path.

Only the decoders learn during adaptation (the encoders are frozen, and only the decoders travel
over the weight channel), so the predictor can run PoseNet's ResNet-18 encoder — nearly all of
PoseNet's arithmetic — as a fixed ONNX graph in ONNX Runtime, and keep the small pose decoder in
PyTorch, where the learner's published weights are swapped in between frames.

:class:`OnnxPoseEncoder` exports the encoder once (``torch.onnx.export(dynamo=True)``, batch 1,
float32) into covio's cache folder (:func:`covio.io.cache_dir` ``/onnx/``), named by a hash of
the encoder's weights, the resolution, the opset and the torch and covio versions, written
atomically (where that folder cannot be written, into a private temporary folder, with a
warning); a later predictor with the same encoder loads the file in a fraction of a second.
Every load is checked against PyTorch on a seeded random pair (largest absolute difference of
the features at most ``TOLERANCE`` times their largest magnitude); a cached file that fails to
load or to match is exported again, and a fresh export that does not match raises
:class:`~covio.export.onnx.OnnxExportError`.

With ``int8=True`` the exported graph is also quantised to 8-bit integers (ONNX Runtime's static
quantisation: per-channel int8 weights, uint8 activations in QDQ form), its activation ranges
calibrated on :func:`calibration_pairs` — pairs of covio's built-in synthetic domains rendered
at the network resolution, the same for every user, so the file is cached like the float32 one
(its name adds ``-int8`` and :data:`CALIBRATION`). Its load check allows the quantisation's
error: the features' relative (Frobenius) difference to PyTorch on a held-out synthetic pair at
most :data:`INT8_TOLERANCE`. Its speed and its accuracy on the shared drives:
``benchmarks/predictor_int8.py`` (numbers in docs/realtime-and-robot.md).

Needs ``onnxruntime`` and ``onnxscript`` (the ``robot`` extra; int8 also ``onnx``);
:func:`unavailable_reason` says what is missing.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import itertools
import logging
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from covio import __version__
from covio.export.onnx import OPSET, OnnxExportError
from covio.io import atomic_write, cache_dir

__all__ = [
    "CALIBRATION",
    "INT8_TOLERANCE",
    "TOLERANCE",
    "OnnxPoseEncoder",
    "calibration_pairs",
    "encoder_key",
    "unavailable_reason",
]

log = logging.getLogger("covio.export")
TOLERANCE = 1e-4  # relative to the features' largest magnitude (float32 both sides)
# int8 against PyTorch's float32: ‖f_int8 − f‖ / ‖f‖ on a held-out synthetic pair (the shipped
# model: 0.062, ``int8_check_relative_error`` of benchmarks/results/predictor_int8.json)
INT8_TOLERANCE = 0.15
# the calibration recipe, part of the int8 file's name: a change gives a new file
CALIBRATION = "synth1"
_MODULES = ("onnxruntime", "onnxscript")
_INT8_MODULES = ("onnx",)  # onnxruntime.quantization reads and writes the graph with it


def unavailable_reason(int8: bool = False) -> str | None:
    """``None`` where ONNX Runtime can run the encoder here (quantised to int8 with ``int8``),
    else why not (the missing packages, named)."""
    modules = _MODULES + (_INT8_MODULES if int8 else ())
    missing = [name for name in modules if importlib.util.find_spec(name) is None]
    if missing:
        return f"{' and '.join(missing)} not installed (pip install 'covio[robot]')"
    return None


def encoder_key(encoder: nn.Module, height: int, width: int) -> str:
    """The cache key of an exported encoder: its weights (names, dtypes, shapes, bytes), the
    resolution, the opset and the torch and covio versions."""
    digest = hashlib.blake2b(digest_size=16)
    header = f"{height}x{width}|opset {OPSET}|torch {torch.__version__}|covio {__version__}"
    digest.update(header.encode())
    for name, tensor in sorted(encoder.state_dict().items()):
        data = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{data.dtype}|{tuple(data.shape)}".encode())
        digest.update(data.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def calibration_pairs(
    height: int, width: int, seed: int = 0, domains: Sequence[str] | None = None
) -> list[np.ndarray]:
    """The int8 graph's calibration pairs: ``(1, 6, H, W)`` float32 in ``[0, 1]``, three from
    each built-in synthetic domain (:func:`covio.synth.list_domains`, or ``domains``; drive
    seed ``seed``, frames 0–3, 3–6, 6–9 of a 10-frame drive: about 1 m apart at city speed);
    seed 1 gives the held-out pairs of the load check."""
    from covio.synth import SyntheticSequence, list_domains

    pairs = []
    for domain in list_domains() if domains is None else domains:
        sequence = SyntheticSequence(domain, frames=10, height=height, width=width, seed=seed)
        images = [np.asarray(sequence[i].image, dtype=np.float32) / 255.0 for i in (0, 3, 6, 9)]
        for a, b in itertools.pairwise(images):
            pair = np.concatenate([a, b], axis=2).transpose(2, 0, 1)[None]
            pairs.append(np.ascontiguousarray(pair, dtype=np.float32))
    return pairs


class _LastFeatures(nn.Module):
    """What the graph computes: ``pair (1, 6, H, W)`` → the encoder's last feature map, what
    the pose decoder reads."""

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, pair: Tensor) -> Tensor:
        return self.encoder(pair)[-1]


class OnnxPoseEncoder:
    """PoseNet's encoder as an ONNX Runtime session (CPU, batch 1; float32, or int8 with
    ``int8``).

    Args:
        encoder: the pose encoder (copied; the original is not changed).
        height, width: the network resolution (the graph's fixed input size).
        threads: ONNX Runtime's intra-op threads (``None``: ``torch.get_num_threads()``); its
            threads do not spin between frames, so they leave the cores to a learner.
        cache: the folder for exported graphs (default :func:`covio.io.cache_dir` ``/onnx``).
        int8: quantise the graph to int8, calibrated on :func:`calibration_pairs` (module
            docstring); the float32 graph it starts from is cached beside it.

    Attributes:
        path: the graph file used.
        exported: the graph was exported (and, with ``int8``, quantised) now: not found in the
            cache, or found unusable.
        export_seconds: the export's (and quantisation's) wall time (0 when loaded from the
            cache).
        max_abs_error: the load check's largest absolute feature difference to PyTorch.
        relative_error: the load check's ``‖f_onnx − f‖ / ‖f‖`` (int8: on the held-out
            synthetic pair; float32: on the seeded random pair).

    Raises:
        OnnxExportError: ONNX Runtime, onnxscript (or, with ``int8``, onnx) is missing, the
            export or the quantisation fails, or a fresh graph does not match PyTorch (the
            difference, named).
    """

    def __init__(
        self,
        encoder: nn.Module,
        height: int,
        width: int,
        *,
        threads: int | None = None,
        cache: str | Path | None = None,
        int8: bool = False,
    ) -> None:
        reason = unavailable_reason(int8)
        if reason is not None:
            raise OnnxExportError(f"the ONNX Runtime predictor needs {reason}")
        self.height, self.width = int(height), int(width)
        self.threads = int(threads) if threads is not None else torch.get_num_threads()
        self.int8 = bool(int8)
        self._cache = cache
        self._reference = copy.deepcopy(encoder).float().cpu().eval()
        folder = Path(cache) if cache is not None else cache_dir() / "onnx"
        key = encoder_key(self._reference, self.height, self.width)
        suffix = f"-int8-{CALIBRATION}" if self.int8 else ""
        self.path = folder / f"pose_encoder-{key[:24]}{suffix}.onnx"
        self.exported = False
        self.export_seconds = 0.0
        self._session: Any = None
        if self.path.is_file():
            try:
                self._session = self._open()
                self.max_abs_error = self._check()
            except OnnxExportError:
                self._session = None  # unusable: export it again
        if self._session is None:
            self._export()
            self._session = self._open()
            self.max_abs_error = self._check()
        self._input = self._session.get_inputs()[0].name
        del self._reference  # only the check and the quantisation needed it

    def _export(self) -> None:
        if self.int8:
            self._quantise()
            return
        log.info("exporting PoseNet's encoder to %s (once for these weights)", self.path)
        start = time.perf_counter()
        example = torch.zeros(1, 6, self.height, self.width)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                logging.getLogger("torch.onnx").setLevel(logging.ERROR)
                program = torch.onnx.export(
                    _LastFeatures(self._reference),
                    (example,),
                    dynamo=True,
                    opset_version=OPSET,
                    input_names=["pair"],
                    output_names=["features"],
                    external_data=False,
                    verbose=False,
                )
        except Exception as exc:  # the exporter's own error types
            raise OnnxExportError(f"exporting PoseNet's encoder to ONNX failed: {exc}") from exc
        assert program is not None
        self._write(lambda tmp: program.save(str(tmp), external_data=False))
        self.exported = True
        self.export_seconds = time.perf_counter() - start

    def _write(self, write: Any) -> None:
        """``write(tmp)`` into :attr:`path` atomically; where the cache folder cannot be
        written, into a private temporary folder (a warning)."""
        try:
            atomic_write(self.path, write)
        except OSError as exc:
            folder = Path(tempfile.mkdtemp(prefix="covio-onnx-"))
            log.warning("%s: cannot write the ONNX cache (%s); using %s", self.path, exc, folder)
            self.path = folder / self.path.name
            atomic_write(self.path, write)

    def _quantise(self) -> None:
        """The float32 graph (cached beside it) quantised statically, calibrated on
        :func:`calibration_pairs`."""
        start = time.perf_counter()
        source = OnnxPoseEncoder(
            self._reference, self.height, self.width, threads=self.threads, cache=self._cache
        )
        log.info("quantising PoseNet's encoder to int8 into %s (once for these weights)", self.path)
        try:
            from onnxruntime.quantization import (
                CalibrationDataReader,
                QuantFormat,
                QuantType,
                quantize_static,
            )
            from onnxruntime.quantization.shape_inference import quant_pre_process

            class _Pairs(CalibrationDataReader):
                def __init__(self, pairs: list[np.ndarray]) -> None:
                    self._pairs = iter(pairs)

                def get_next(self) -> dict[str, np.ndarray] | None:
                    pair = next(self._pairs, None)
                    return None if pair is None else {"pair": pair}

            pairs = calibration_pairs(self.height, self.width)
            with tempfile.TemporaryDirectory(prefix="covio-int8-") as work:
                prepared = Path(work) / "prepared.onnx"
                quantised = Path(work) / "int8.onnx"
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    logging.getLogger("onnxruntime").setLevel(logging.ERROR)
                    quant_pre_process(str(source.path), str(prepared))
                    quantize_static(
                        str(prepared),
                        str(quantised),
                        _Pairs(pairs),
                        quant_format=QuantFormat.QDQ,
                        per_channel=True,
                        activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8,
                    )
                data = quantised.read_bytes()
        except Exception as exc:  # onnxruntime.quantization's and onnx's own error types
            raise OnnxExportError(f"quantising PoseNet's encoder to int8 failed: {exc}") from exc
        self._write(lambda tmp: Path(tmp).write_bytes(data))
        self.exported = True
        self.export_seconds = time.perf_counter() - start

    def _open(self) -> Any:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            return ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own types (Fail, InvalidGraph, ...)
            raise OnnxExportError(f"{self.path}: ONNX Runtime cannot load it ({exc})") from None

    def _check(self) -> float:
        """The load check (module docstring); sets :attr:`relative_error`, returns the largest
        absolute difference."""
        if self.int8:
            from covio.synth import list_domains

            # the held-out pair: the first domain's seed-1 drive only, not all five rendered
            first = calibration_pairs(self.height, self.width, 1, list_domains()[:1])[0]
            pair = torch.from_numpy(first)
        else:
            generator = torch.Generator().manual_seed(0)
            pair = torch.rand(1, 6, self.height, self.width, generator=generator)
        with torch.no_grad():
            expected = self._reference(pair)[-1].numpy().astype(np.float64)
        name = self._session.get_inputs()[0].name
        got = np.asarray(self._session.run(None, {name: pair.numpy()})[0], dtype=np.float64)
        if got.shape != expected.shape:
            raise OnnxExportError(
                f"{self.path}: features of shape {got.shape}, PyTorch gives {expected.shape}"
            )
        error = float(np.abs(got - expected).max())
        self.relative_error = float(
            np.linalg.norm(got - expected) / max(float(np.linalg.norm(expected)), 1e-12)
        )
        if self.int8:
            if not self.relative_error <= INT8_TOLERANCE:
                raise OnnxExportError(
                    f"{self.path}: the int8 features differ from PyTorch's by "
                    f"{self.relative_error:.3g} of their norm (allowed {INT8_TOLERANCE:.3g})"
                )
            return error
        scale = max(1.0, float(np.abs(expected).max()))
        if not error <= TOLERANCE * scale:
            raise OnnxExportError(
                f"{self.path}: the features differ from PyTorch's by {error:.3g} "
                f"(allowed {TOLERANCE * scale:.3g})"
            )
        return error

    def __call__(self, pair: Tensor) -> Tensor:
        """``pair (1, 6, H, W)`` float32 on the CPU → the last feature map (a float32 torch
        tensor, also with ``int8``)."""
        array = np.ascontiguousarray(pair.detach().cpu().numpy(), dtype=np.float32)
        return torch.from_numpy(self._session.run(None, {self._input: array})[0])
