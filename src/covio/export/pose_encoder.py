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

Needs ``onnxruntime`` and ``onnxscript`` (the ``robot`` extra); :func:`unavailable_reason` says
what is missing.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import logging
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from covio import __version__
from covio.export.onnx import OPSET, OnnxExportError
from covio.io import atomic_write, cache_dir

__all__ = ["TOLERANCE", "OnnxPoseEncoder", "encoder_key", "unavailable_reason"]

log = logging.getLogger("covio.export")
TOLERANCE = 1e-4  # relative to the features' largest magnitude (float32 both sides)
_MODULES = ("onnxruntime", "onnxscript")


def unavailable_reason() -> str | None:
    """``None`` where ONNX Runtime can run the encoder here, else why not (the missing
    packages, named)."""
    missing = [name for name in _MODULES if importlib.util.find_spec(name) is None]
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


class _LastFeatures(nn.Module):
    """What the graph computes: ``pair (1, 6, H, W)`` → the encoder's last feature map, what
    the pose decoder reads."""

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, pair: Tensor) -> Tensor:
        return self.encoder(pair)[-1]


class OnnxPoseEncoder:
    """PoseNet's encoder as an ONNX Runtime session (CPU, float32, batch 1).

    Args:
        encoder: the pose encoder (copied; the original is not changed).
        height, width: the network resolution (the graph's fixed input size).
        threads: ONNX Runtime's intra-op threads (``None``: ``torch.get_num_threads()``); its
            threads do not spin between frames, so they leave the cores to a learner.
        cache: the folder for exported graphs (default :func:`covio.io.cache_dir` ``/onnx``).

    Attributes:
        path: the graph file used.
        exported: the graph was exported now (not found in the cache, or found unusable).
        export_seconds: the export's wall time (0 when loaded from the cache).
        max_abs_error: the load check's largest absolute feature difference to PyTorch.

    Raises:
        OnnxExportError: ONNX Runtime or onnxscript is missing, the export fails, or a fresh
            export does not match PyTorch (the difference, named).
    """

    def __init__(
        self,
        encoder: nn.Module,
        height: int,
        width: int,
        *,
        threads: int | None = None,
        cache: str | Path | None = None,
    ) -> None:
        reason = unavailable_reason()
        if reason is not None:
            raise OnnxExportError(f"the ONNX Runtime predictor needs {reason}")
        self.height, self.width = int(height), int(width)
        self.threads = int(threads) if threads is not None else torch.get_num_threads()
        self._reference = copy.deepcopy(encoder).float().cpu().eval()
        folder = Path(cache) if cache is not None else cache_dir() / "onnx"
        key = encoder_key(self._reference, self.height, self.width)
        self.path = folder / f"pose_encoder-{key[:24]}.onnx"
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
        del self._reference  # only the check needed it

    def _export(self) -> None:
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
        try:
            atomic_write(self.path, lambda tmp: program.save(str(tmp), external_data=False))
        except OSError as exc:  # the cache folder cannot be written: a private temporary one
            folder = Path(tempfile.mkdtemp(prefix="covio-onnx-"))
            log.warning("%s: cannot write the ONNX cache (%s); using %s", self.path, exc, folder)
            self.path = folder / self.path.name
            atomic_write(self.path, lambda tmp: program.save(str(tmp), external_data=False))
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
        scale = max(1.0, float(np.abs(expected).max()))
        if not error <= TOLERANCE * scale:
            raise OnnxExportError(
                f"{self.path}: the features differ from PyTorch's by {error:.3g} "
                f"(allowed {TOLERANCE * scale:.3g})"
            )
        return error

    def __call__(self, pair: Tensor) -> Tensor:
        """``pair (1, 6, H, W)`` float32 on the CPU → the last feature map (a torch tensor)."""
        array = np.ascontiguousarray(pair.detach().cpu().numpy(), dtype=np.float32)
        return torch.from_numpy(self._session.run(None, {self._input: array})[0])
