"""Where a result came from: the model file, the code, the machine and the date.

Every results file covio's benchmarks and the demo write carries :func:`provenance`'s record,
so that a number can always be traced to the model that made it (the file's SHA-256), the
commit (and whether the tree had uncommitted changes), the CPU (and whether it has AMX-BF16
matrix units, which changes bfloat16 speed several times) and the date.
"""

from __future__ import annotations

import datetime
import hashlib
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

__all__ = ["cpu_description", "file_sha256", "git_commit", "machine_text", "provenance"]

_REPO = Path(__file__).resolve().parents[2]


def file_sha256(path: str | Path) -> str:
    """The SHA-256 hex digest of a file's bytes (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def git_commit(repo: str | Path = _REPO) -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the checkout covio runs from
    (``None`` where covio is installed without its git folder or git is absent)."""
    try:
        sha = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": sha, "dirty": bool(status.strip())}


def cpu_description(cpuinfo: str | Path = "/proc/cpuinfo") -> dict[str, Any]:
    """The CPU's model name, vendor, family and model numbers, logical CPU count and the
    matrix/vector features that change covio's speed and digits (``amx_bf16``, ``avx512f``,
    ``avx512_bf16``), read from ``cpuinfo``.

    The family and model numbers tell apart CPUs that a virtual machine names alike (``AMD
    EPYC`` is family 23 on a Zen 2, 26 on a Zen 5); the same run gives other digits on each,
    since the loss kernels are compiled for the CPU at hand."""
    name = platform.processor() or platform.machine()
    flags: set[str] = set()
    first: dict[str, str] = {}
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "flags" and not flags:
                flags = set(value.split())
            elif key in ("model name", "vendor_id", "cpu family", "model", "stepping"):
                first.setdefault(key, value.strip())
    except OSError:
        pass

    def number(key: str) -> int | None:
        value = first.get(key, "")
        return int(value) if value.isdigit() else None

    return {
        "model": first.get("model name", name),
        "vendor": first.get("vendor_id"),
        "family": number("cpu family"),
        "model_number": number("model"),
        "stepping": number("stepping"),
        "logical_cpus": os.cpu_count(),
        "amx_bf16": "amx_bf16" in flags,
        "avx512f": "avx512f" in flags,
        "avx512_bf16": "avx512_bf16" in flags,
    }


def machine_text(machine: dict[str, Any]) -> str:
    """One line naming a record's machine: ``AMD EPYC (family 26 model 2, 2 CPUs, AVX-512 yes,
    AMX-BF16 no, host vm)``; what an older record does not hold is left out."""

    def yes(key: str) -> str:
        return "yes" if machine.get(key) else "no"

    parts = []
    if machine.get("family") is not None:
        parts.append(f"family {machine['family']} model {machine.get('model_number')}")
    parts.append(f"{machine.get('logical_cpus')} CPUs")
    if "avx512f" in machine:
        parts.append(f"AVX-512 {yes('avx512f')}")
    parts.append(f"AMX-BF16 {yes('amx_bf16')}")
    parts.append(f"host {machine.get('host')}")
    return f"{machine.get('model')} ({', '.join(parts)})"


def _model_path(model: str | Path) -> Path:
    if str(model) == "shipped":
        from importlib import resources

        from covio.pretrained import SHIPPED

        return Path(str(resources.files("covio.pretrained").joinpath(SHIPPED)))
    return Path(model)


def provenance(model: str | Path | None = None) -> dict[str, Any]:
    """The record a results file carries: ``model`` (path, size, sha256, where given), the
    code (:func:`git_commit`, covio's and torch's versions), the machine
    (:func:`cpu_description`, host name) and the date (UTC, ISO 8601).

    ``model`` is a model file or folder (a folder is hashed file by file, in name order),
    or ``"shipped"`` for the model shipped with covio."""
    from covio import __version__

    record: dict[str, Any] = {}
    if model is not None:
        path = _model_path(model)
        if path.is_dir():
            files = sorted(p for p in path.rglob("*") if p.is_file())
            record["model"] = {
                "folder": path.name,
                "bytes": sum(p.stat().st_size for p in files),
                "sha256": {str(p.relative_to(path)): file_sha256(p) for p in files},
            }
        else:
            record["model"] = {
                "file": path.name,
                "bytes": path.stat().st_size,
                "sha256": file_sha256(path),
            }
    versions: dict[str, Any] = {"covio": __version__}
    try:
        import torch

        versions["torch"] = torch.__version__
        versions["torch_threads"] = torch.get_num_threads()
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    record["code"] = {**git_commit(), **versions}
    record["machine"] = {**cpu_description(), "host": platform.node()}
    record["date"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return record
