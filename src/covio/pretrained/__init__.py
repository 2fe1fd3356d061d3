"""The model that ships with covio, and the compact file format that holds it.

``sunny_desert_320x96.covz``: DepthNet + PoseNet (ResNet-18) pretrained with ``covio pretrain``
on the synthetic ``sunny_city`` and ``desert_road`` domains, in seven stages, each from the
previous one's last epoch; the last five at 320×96, in bfloat16 with the native loss kernels,
batch 4, on new seeds from stage 4 on:

1. 1240 steps of the paper's recipe on ``sunny_city`` at 192×64 from covio's head
   initialisation (no ImageNet weights, no PoseNet warm-up): the first shipped model;
2. 1000 PoseNet warm-up steps, then 8000 joint steps at 192×64 on six sequences of 140 frames
   of each domain, ``--randomise full``, strides 1 2 3 (the second shipped model,
   ``sunny_desert_192x64.covz``, now in the git history);
3. at 320×96 on the same data: 300 warm-up steps, 3200 joint steps;
4. 24 sequences × 60 frames per domain (seeds 10–33), horizontal flips p = 0.5, 2400 steps;
5. ``--randomise full-layout`` (seeds 34–57), 2400 steps;
6. ``--still-pairs`` (seeds 58–81), 2400 steps;
7. ``--strides 1`` (the paper's: consecutive keyframes, the geometry CoVIO deploys on), still
   pairs, seeds 82–105, 2088 steps::

    covio pretrain --init-from outputs/pretrain_320x96_d/checkpoints/epoch_003 --still-pairs \\
        --randomise full-layout --domains sunny_city desert_road --seeds $(seq 82 105) \\
        --frames 60 --strides 1 --flip-probability 0.5 --height 96 --width 320 --epochs 3 \\
        --max-steps-per-epoch 800 --lr-step-epochs 2 --learning-rate 1e-4 --batch-size 4 \\
        --precision bf16 --pose-warmup-steps 0 --seed 0 --out outputs/pretrain_320x96_e
    python -m covio.pretrained pack outputs/pretrain_320x96_e/checkpoints/epoch_003 \\
        src/covio/pretrained/sunny_desert_320x96.covz

Every stage's configuration is in the file's metadata (:func:`shipped_metadata`; each stage's
start under ``init_from_model``, back to the first, :func:`lineage`); the README's "The shipped
model" has each stage's measurements. ``night_city``, ``forest_road`` and ``snowy_road`` (the
demo's and the experiments' targets) are in no stage's source set.

The ``.covz`` format: the four state dicts in float16, each tensor's bytes split into their
high and low byte planes (the high bytes — sign, exponent, top mantissa bits — compress well),
then LZMA; a JSON header holds the model configuration, the tensor names, shapes and dtypes and
free metadata. ~27 M parameters fit in well under 50 MB. Loading restores float32 weights.
"""

from __future__ import annotations

import functools
import io
import json
import lzma
import struct
import sys
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch

from covio.io import atomic_write_bytes
from covio.models.bundle import ModelConfig, Networks
from covio.models.checkpoint import SHIPPED_NAME, load_checkpoint, networks_from_state_dicts

__all__ = ["SHIPPED", "lineage", "load_covz", "load_shipped", "save_covz", "shipped_metadata"]

SHIPPED = "sunny_desert_320x96.covz"
MAGIC = b"COVZ1\n"


def save_covz(
    nets: Networks,
    path: str | Path,
    metadata: dict[str, Any] | None = None,
    preset: int | None = 9 | lzma.PRESET_EXTREME,
) -> Path:
    """Write ``nets`` as a ``.covz`` file (float16, byte-plane split, LZMA; atomic).

    ``preset``: the LZMA preset (the default, the smallest file, takes about a minute);
    ``None`` stores the planes uncompressed (for tests).
    """
    entries = []
    planes_high, planes_low, others = [], [], []
    for part in Networks.PARTS:
        for key, value in getattr(nets, part).state_dict().items():
            v = value.detach().cpu()
            if v.is_floating_point():
                raw = v.to(torch.float16).numpy().view(np.uint8).reshape(-1, 2)
                planes_low.append(raw[:, 0].tobytes())
                planes_high.append(raw[:, 1].tobytes())
                entries.append([part, key, list(v.shape), "float16"])
            else:
                data = v.numpy().tobytes()
                others.append(data)
                entries.append([part, key, list(v.shape), str(v.numpy().dtype)])
    header = json.dumps(
        {
            "model": nets.config.to_dict(),
            "tensors": entries,
            "compression": "none" if preset is None else "lzma",
            "metadata": metadata or {},
        }
    ).encode()
    payload = b"".join(planes_high) + b"".join(planes_low) + b"".join(others)
    compressed = payload if preset is None else lzma.compress(payload, preset=preset)
    out = MAGIC + struct.pack("<Q", len(header)) + header + compressed
    atomic_write_bytes(path, out)
    return Path(path)


def _read(data: bytes, source: str) -> tuple[dict[str, Any], bytes]:
    if not data.startswith(MAGIC):
        raise ValueError(f"{source}: not a .covz file")
    (length,) = struct.unpack("<Q", data[len(MAGIC) : len(MAGIC) + 8])
    start = len(MAGIC) + 8
    return json.loads(data[start : start + length]), data[start + length :]


def load_covz(path: str | Path | io.BytesIO, source: str | None = None) -> Networks:
    """Load a ``.covz`` file as :class:`Networks` (float32, eval mode, CPU)."""
    data = path.getvalue() if isinstance(path, io.BytesIO) else Path(path).read_bytes()
    source = source or str(path)
    return _networks(*_decompress(data, source), source)


def _decompress(data: bytes, source: str) -> tuple[dict[str, Any], bytes]:
    header, compressed = _read(data, source)
    compression = header.get("compression", "lzma")
    return header, compressed if compression == "none" else lzma.decompress(compressed)


def _networks(header: dict[str, Any], payload: bytes, source: str) -> Networks:
    entries = header["tensors"]
    halves = sum(int(np.prod(shape)) for _, _, shape, dtype in entries if dtype == "float16")
    high = np.frombuffer(payload, np.uint8, halves, 0)
    low = np.frombuffer(payload, np.uint8, halves, halves)
    interleaved = np.empty((halves, 2), np.uint8)
    interleaved[:, 0], interleaved[:, 1] = low, high
    floats = interleaved.reshape(-1).view(np.float16)
    offset, other_offset = 0, 2 * halves
    states: dict[str, dict[str, torch.Tensor]] = {part: {} for part in Networks.PARTS}
    for part, key, shape, dtype in entries:
        count = int(np.prod(shape))
        if dtype == "float16":
            array = floats[offset : offset + count].astype(np.float32)
            offset += count
        else:
            size = count * np.dtype(dtype).itemsize
            array = np.frombuffer(payload, dtype, count, other_offset).copy()
            other_offset += size
        states[part][key] = torch.from_numpy(array.reshape(shape))
    config = ModelConfig.from_dict(header["model"])
    return networks_from_state_dicts(states, config, source).eval()


def _shipped_bytes() -> bytes:
    return resources.files(__package__).joinpath(SHIPPED).read_bytes()


@functools.lru_cache(maxsize=1)
def _shipped_payload() -> tuple[dict[str, Any], bytes]:
    # The package's file does not change while a process runs: decompress it once (~1.4 s of
    # lzma per load otherwise; an experiment worker loads it twice per job).
    return _decompress(_shipped_bytes(), SHIPPED)


def load_shipped() -> Networks:
    """The model shipped with covio (see the module docstring); a new copy on every call."""
    return _networks(*_shipped_payload(), SHIPPED)


def shipped_metadata() -> dict[str, Any]:
    """The metadata of the shipped model (the command and seed that made it, ...)."""
    return dict(_read(_shipped_bytes(), SHIPPED)[0]["metadata"])


def lineage(metadata: dict[str, Any], depth: int = 0) -> dict[str, Any]:
    """``metadata`` (a checkpoint's, with its ``pretrain`` configuration) with the recipe of the
    model its run started from under ``init_from_model``, and so on back to the first stage.

    ``pretrain.init_from`` is followed: a ``.covz`` file gives its header's metadata, a
    checkpoint folder its ``covio.json`` (itself followed; a relative path is taken from the
    working directory), both under ``{"checkpoint": init_from, "metadata": ...}``.
    ``shipped`` names whatever shipped when that run started, which :func:`covio.pretrain.
    pretrain` records as ``init_from_file``: the file that ships now gives ``{"file": SHIPPED,
    "metadata": shipped_metadata()}`` when the record names it (or, for the stage being packed,
    when there is no record); an older file, or a deeper stage with no record, is kept by name
    with ``"metadata": null`` rather than guessed. So is a start that cannot be read any more.
    Metadata that already hold ``init_from_model`` are left as they are.
    """
    out = dict(metadata)
    init_from = (out.get("pretrain") or {}).get("init_from")
    if init_from is None or "init_from_model" in out or depth > 50:
        return out
    if init_from == SHIPPED_NAME:
        meant = out.get("init_from_file", SHIPPED if depth == 0 else SHIPPED_NAME)
        known = meant == SHIPPED
        out["init_from_model"] = {"file": meant, "metadata": shipped_metadata() if known else None}
        return out
    start = Path(init_from)
    parent: dict[str, Any] | None = None
    if start.is_file() and start.suffix == ".covz":
        parent = dict(_read(start.read_bytes(), str(start))[0]["metadata"])
    elif (start / "covio.json").is_file():
        parent = json.loads((start / "covio.json").read_text()).get("metadata", {})
    out["init_from_model"] = {
        "checkpoint": init_from,
        "metadata": None if parent is None else lineage(parent, depth + 1),
    }
    return out


def _main(argv: list[str]) -> int:
    if len(argv) != 3 or argv[0] != "pack":
        print("usage: python -m covio.pretrained pack CHECKPOINT OUT.covz", file=sys.stderr)
        return 2
    checkpoint = Path(argv[1])
    nets = load_checkpoint(checkpoint)
    meta_file = checkpoint / "covio.json"
    metadata = json.loads(meta_file.read_text()).get("metadata", {}) if meta_file.is_file() else {}
    path = save_covz(nets, argv[2], {"source_checkpoint": str(checkpoint), **lineage(metadata)})
    print(f"{path}: {path.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
