"""DepthNet and PoseNet as ONNX files (``covio export onnx CKPT OUT_DIR``) and running them.

:func:`export_onnx` writes, into ``OUT_DIR``:

* ``depthnet.onnx``: input ``image`` ``(B, 3, H, W)`` float32 RGB in ``[0, 1]``; outputs
  ``disparity`` ``(B, 1, H, W)`` (the finest-scale sigmoid disparity in ``(0, 1)``, what
  ``covio infer`` writes) and ``depth_m`` ``(B, 1, H, W)`` (metres, through the checkpoint's
  depth range: ``min_depth_m / disparity`` when it is open-ended, Monodepth2's linear mapping
  onto ``[1/max_depth_m, 1/min_depth_m]`` otherwise; up to the network's scale).
* ``posenet.onnx``: inputs ``image_a``, ``image_b`` ``(B, 3, H, W)`` as above, ``a`` the
  earlier frame (t−1), ``b`` the later (t); outputs ``axis_angle`` ``(B, 3)`` (radians) and
  ``translation`` ``(B, 3)`` (metres up to the network's scale), the 6-vector of ``T_b_a``
  (``T_t_{t−1}``: maps points from camera t−1 into camera t), and ``T_b_a`` ``(B, 4, 4)``, the
  same transform as a matrix. A trajectory composes ``T_world_t = T_world_{t−1} · T_b_a⁻¹``.
* ``covio_onnx.json``: the sidecar: covio version, opset, the model configuration, each file's
  inputs and outputs (names, shapes, meaning), the exporter and the check's largest errors.

The batch dimension is dynamic (``batch``); height and width are the checkpoint's resolution
(fixed: resize images to it, as ``covio infer`` does). Each ONNX file carries the same facts as
``metadata_props`` (``covio_version``, ``opset``, ``model_config`` as JSON, ``outputs``).
The graphs are float32; the exporter is PyTorch's ``torch.export``-based one (``dynamo=True``,
which needs ``onnxscript``).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from covio import __version__
from covio.errors import CovioError
from covio.geometry import pose_vector_to_matrix
from covio.io import atomic_write, atomic_write_text
from covio.models.bundle import ModelConfig, Networks

__all__ = [
    "DEPTH_FILE",
    "OPSET",
    "POSE_FILE",
    "SIDECAR_FILE",
    "DepthExport",
    "OnnxExport",
    "OnnxExportError",
    "OnnxNetworks",
    "PoseExport",
    "check_onnx",
    "export_onnx",
    "is_onnx_export",
    "load_onnx",
    "worst_error",
]

OPSET = 18
MIN_OPSET = 18  # torch.onnx's exporter writes no older opset (it keeps 18 when asked for less)
DEPTH_FILE = "depthnet.onnx"
POSE_FILE = "posenet.onnx"
SIDECAR_FILE = "covio_onnx.json"
TOLERANCE = 1e-4  # float32 ONNX Runtime against float32 PyTorch (depth_m: relative)
DEPTH_ABS_KEY = "depth_m_abs_m"

DEPTH_INPUTS = ("image",)
DEPTH_OUTPUTS = ("disparity", "depth_m")
POSE_INPUTS = ("image_a", "image_b")
POSE_OUTPUTS = ("axis_angle", "translation", "T_b_a")


class OnnxExportError(CovioError, ValueError):
    """An export folder that cannot be used, or an export that does not match PyTorch."""


class DepthExport(nn.Module):
    """What ``depthnet.onnx`` computes: ``image (B, 3, H, W)`` → ``(disparity, depth_m)``,
    each ``(B, 1, H, W)`` at the finest decoder scale."""

    def __init__(self, nets: Networks) -> None:
        super().__init__()
        self.encoder = nets.depth_encoder
        self.decoder = nets.depth_decoder
        self.min_depth_m = nets.config.min_depth_m
        self.max_depth_m = nets.config.max_depth_m

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor]:
        from covio.models.depth import disp_to_depth

        disparity = self.decoder(self.encoder(image))[0]
        return disparity, disp_to_depth(disparity, self.min_depth_m, self.max_depth_m)


class PoseExport(nn.Module):
    """What ``posenet.onnx`` computes: ``(image_a, image_b)`` → ``(axis_angle, translation,
    T_b_a)``: ``(B, 3)``, ``(B, 3)``, ``(B, 4, 4)``."""

    def __init__(self, nets: Networks) -> None:
        super().__init__()
        self.encoder = nets.pose_encoder
        self.decoder = nets.pose_decoder

    def forward(self, image_a: Tensor, image_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        features = self.encoder(torch.cat([image_a, image_b], 1))
        axis_angle, translation = self.decoder(features[-1])
        axis_angle, translation = axis_angle[:, 0], translation[:, 0]
        return axis_angle, translation, pose_vector_to_matrix(axis_angle, translation)


@dataclass(frozen=True)
class OnnxExport:
    """An export folder: its files, opset, the model configuration and, when checked, the
    largest absolute difference to PyTorch per output on random inputs."""

    directory: Path
    opset: int
    config: ModelConfig
    max_abs_error: dict[str, float] = field(default_factory=dict)

    @property
    def depth_path(self) -> Path:
        return self.directory / DEPTH_FILE

    @property
    def pose_path(self) -> Path:
        return self.directory / POSE_FILE


def _describe(config: ModelConfig) -> dict[str, Any]:
    h, w = config.height, config.width
    image = f"(batch, 3, {h}, {w}) float32 RGB in [0, 1]"
    return {
        DEPTH_FILE: {
            "inputs": {"image": image},
            "outputs": {
                "disparity": f"(batch, 1, {h}, {w}) sigmoid disparity in (0, 1), finest scale",
                "depth_m": f"(batch, 1, {h}, {w}) depth in metres via the depth range "
                f"[{config.min_depth_m}, {config.max_depth_m or 'open'}]",
            },
        },
        POSE_FILE: {
            "inputs": {"image_a": f"{image}, frame t-1", "image_b": f"{image}, frame t"},
            "outputs": {
                "axis_angle": "(batch, 3) rotation vector of T_b_a, radians",
                "translation": "(batch, 3) translation of T_b_a, metres up to scale",
                "T_b_a": "(batch, 4, 4) T_t_{t-1}: maps points from camera t-1 into camera t "
                "(KITTI camera axes); the camera pose of t in t-1's frame is its inverse",
            },
        },
    }


def _add_metadata(path: Path, entries: Mapping[str, str]) -> None:
    import onnx

    model = onnx.load(str(path))
    written = [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")]
    if written != [int(entries["opset"])]:
        raise OnnxExportError(f"{path}: asked for opset {entries['opset']}, got {written}")
    del model.metadata_props[:]
    for key, value in entries.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    model.producer_name = "covio"
    model.producer_version = __version__
    tmp = path.with_name(path.name + ".tmp")
    onnx.save(model, str(tmp))
    tmp.replace(path)


def _export_one(
    module: nn.Module,
    example: tuple[Tensor, ...],
    path: Path,
    inputs: tuple[str, ...],
    outputs: tuple[str, ...],
    opset: int,
) -> None:
    import logging
    import warnings

    batch = torch.export.Dim("batch", min=1, max=1024)
    dynamic = tuple({0: batch} for _ in example)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.getLogger("torch.onnx").setLevel(logging.ERROR)
        program = torch.onnx.export(
            module,
            example,
            dynamo=True,
            opset_version=opset,
            input_names=list(inputs),
            output_names=list(outputs),
            dynamic_shapes=dynamic,
            external_data=False,
            verbose=False,
        )
    assert program is not None
    atomic_write(path, lambda tmp: program.save(str(tmp), external_data=False))


def export_onnx(
    nets: Networks,
    out_dir: str | Path,
    opset: int = OPSET,
    check: bool = True,
    seed: int = 0,
) -> OnnxExport:
    """Export ``nets`` (on the CPU, float32, eval mode; ``nets`` itself is not changed) as
    ``depthnet.onnx``, ``posenet.onnx`` and ``covio_onnx.json`` in ``out_dir`` (created).

    With ``check`` both files are run with ONNX Runtime on random inputs (batch 2, ``seed``)
    and compared with PyTorch (:func:`check_onnx`): a difference above 1e-4 is an
    :class:`OnnxExportError`. Returns the export's description.
    """
    try:
        import onnxscript  # noqa: F401  (torch.onnx's exporter needs it)
    except ImportError:
        raise OnnxExportError(
            "ONNX export needs onnxscript: pip install 'covio[robot]' (or onnxscript)"
        ) from None
    import onnx

    newest = onnx.defs.onnx_opset_version()
    if not MIN_OPSET <= opset <= newest:
        raise OnnxExportError(
            f"opset must be in {MIN_OPSET}..{newest} (onnx {onnx.__version__}), got {opset}"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = copy.deepcopy(nets).float().cpu().eval()
    model.to(memory_format=torch.contiguous_format)
    cfg = model.config
    image = torch.rand(1, 3, cfg.height, cfg.width, generator=torch.Generator().manual_seed(seed))
    meta = {
        "covio_version": __version__,
        "opset": str(opset),
        "model_config": json.dumps(cfg.to_dict(), sort_keys=True),
    }
    described = _describe(cfg)
    with torch.no_grad():
        _export_one(
            DepthExport(model), (image,), out / DEPTH_FILE, DEPTH_INPUTS, DEPTH_OUTPUTS, opset
        )
        _export_one(
            PoseExport(model),
            (image, image.flip(3)),
            out / POSE_FILE,
            POSE_INPUTS,
            POSE_OUTPUTS,
            opset,
        )
    for name in (DEPTH_FILE, POSE_FILE):
        _add_metadata(out / name, {**meta, "io": json.dumps(described[name])})
    result = OnnxExport(out, opset, cfg)
    errors: dict[str, float] = {}
    if check:
        errors = check_onnx(model, result, seed=seed)
        worst, error = worst_error(errors)
        if error > TOLERANCE:
            raise OnnxExportError(
                f"{out}: ONNX output {worst} differs from PyTorch by {error:.3g} (> {TOLERANCE})"
            )
    sidecar = {
        "covio_version": __version__,
        "opset": opset,
        "exporter": f"torch.onnx (dynamo) {torch.__version__}",
        "dynamic_axes": {"batch": 0},
        "model_config": cfg.to_dict(),
        "files": described,
        "check": {"inputs": "random, batch 2", "max_abs_error": errors} if check else None,
    }
    atomic_write_text(out / SIDECAR_FILE, json.dumps(sidecar, indent=2) + "\n")
    return OnnxExport(out, opset, cfg, errors)


def worst_error(errors: Mapping[str, float]) -> tuple[str, float]:
    """The output of :func:`check_onnx`'s result that differs most, and by how much (the
    absolute depth in metres left out)."""
    checked = {k: v for k, v in errors.items() if k != DEPTH_ABS_KEY}
    worst = max(checked, key=lambda k: checked[k])
    return worst, checked[worst]


def is_onnx_export(path: str | Path) -> bool:
    """Whether ``path`` is a folder written by :func:`export_onnx`."""
    return (Path(path) / SIDECAR_FILE).is_file()


class OnnxNetworks:
    """The exported networks run with ONNX Runtime (CPU): the ONNX twin of
    :class:`~covio.models.Networks`' ``disparities``/``depth``/``pose`` for inference.

    Args:
        directory: an export folder (:func:`export_onnx`).
        threads: ONNX Runtime's intra-op threads (``None``: its default).
        config: the model configuration (default: the sidecar's).
    """

    def __init__(
        self, directory: str | Path, threads: int | None = None, config: ModelConfig | None = None
    ) -> None:
        import onnxruntime as ort

        self.directory = Path(directory)
        sidecar = self.directory / SIDECAR_FILE
        try:
            if config is None:
                info = json.loads(sidecar.read_text())
                config = ModelConfig.from_dict(info["model_config"])
            self.config = config
        except FileNotFoundError:
            raise OnnxExportError(
                f"{self.directory}: not an ONNX export (no {SIDECAR_FILE})"
            ) from None
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise OnnxExportError(f"{sidecar}: unreadable ({exc})") from None
        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = int(threads)
            options.inter_op_num_threads = 1
        sessions = {}
        for name in (DEPTH_FILE, POSE_FILE):
            path = self.directory / name
            if not path.is_file():
                raise OnnxExportError(f"{path}: missing")
            try:
                sessions[name] = ort.InferenceSession(
                    str(path), options, providers=["CPUExecutionProvider"]
                )
            except Exception as exc:  # onnxruntime's own types (Fail, InvalidGraph, ...)
                raise OnnxExportError(f"{path}: ONNX Runtime cannot load it ({exc})") from None
        self.depth_session = sessions[DEPTH_FILE]
        self.pose_session = sessions[POSE_FILE]

    def _check(self, name: str, image: np.ndarray) -> np.ndarray:
        cfg = self.config
        image = np.ascontiguousarray(image, dtype=np.float32)
        if image.ndim != 4 or image.shape[1:] != (3, cfg.height, cfg.width):
            raise ValueError(
                f"{name}: expected (B, 3, {cfg.height}, {cfg.width}), got {tuple(image.shape)}"
            )
        return image

    def depth(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``image (B, 3, H, W)`` in ``[0, 1]`` → ``(disparity, depth_m)``, each
        ``(B, 1, H, W)`` float32."""
        disparity, depth_m = self.depth_session.run(None, {"image": self._check("image", image)})
        return disparity, depth_m

    def pose(self, image_a: np.ndarray, image_b: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(axis_angle (B, 3), translation (B, 3), T_b_a (B, 4, 4))``, ``a`` before ``b``."""
        feeds = {
            "image_a": self._check("image_a", image_a),
            "image_b": self._check("image_b", image_b),
        }
        return tuple(self.pose_session.run(None, feeds))


def load_onnx(directory: str | Path, threads: int | None = None) -> OnnxNetworks:
    """The export folder ``directory`` as :class:`OnnxNetworks`."""
    return OnnxNetworks(directory, threads)


def check_onnx(
    nets: Networks,
    export: OnnxExport | str | Path,
    batch: int = 2,
    seed: int = 0,
    images: Tensor | None = None,
) -> dict[str, float]:
    """Largest difference between ONNX Runtime and PyTorch (float32, CPU) per output:
    absolute, except ``depth_m`` (relative to the depth); ``depth_m_abs_m`` is its absolute
    difference in metres (for the record: :func:`export_onnx` checks the others).

    ``images``: ``(B, 3, H, W)`` in ``[0, 1]`` to use (``B >= 2``: the pose pairs are
    consecutive images); default ``batch + 1`` random images from ``seed``.
    """
    directory = export.directory if isinstance(export, OnnxExport) else Path(export)
    model = copy.deepcopy(nets).float().cpu().eval()
    cfg = model.config
    onnx_nets = OnnxNetworks(directory, config=cfg)
    if images is None:
        generator = torch.Generator().manual_seed(seed)
        images = torch.rand(batch + 1, 3, cfg.height, cfg.width, generator=generator)
    images = images.float().cpu()
    a, b = images[:-1], images[1:]
    with torch.no_grad():
        ref_depth = DepthExport(model)(images)
        ref_pose = PoseExport(model)(a, b)
    got_depth = onnx_nets.depth(images.numpy())
    got_pose = onnx_nets.pose(a.numpy(), b.numpy())
    errors = {}
    # depth_m is compared relative to the depth: depth = min_depth / disparity turns float32
    # rounding of a small disparity into millimetres at tens of metres (still ~1e-6 relative).
    for names, refs, gots in (
        (DEPTH_OUTPUTS, ref_depth, got_depth),
        (POSE_OUTPUTS, ref_pose, got_pose),
    ):
        for name, ref, got in zip(names, refs, gots, strict=True):
            expected = ref.numpy().astype(np.float64)
            diff = np.abs(expected - np.asarray(got, dtype=np.float64))
            if name == "depth_m":
                errors[DEPTH_ABS_KEY] = float(diff.max())  # metres, reported, not checked
                diff = diff / np.abs(expected)
            errors[name] = float(diff.max())
    return errors
