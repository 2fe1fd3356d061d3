"""Small file helpers shared by every module: atomic writes."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_text", "check_or_write_json"]


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place.

    A crash at any moment leaves either the old file or the new one, never a partial file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def check_or_write_json(
    path: str | Path,
    ours: dict[str, object],
    stored: dict[str, object] | None,
    refusal: str,
    hint: str = "",
) -> None:
    """Write ``ours`` to ``path`` (atomically) when ``stored`` is ``None``; otherwise they must
    be equal, else ``ValueError("<refusal> <changed keys><hint>")`` names the keys that differ.

    How resumable runs and experiments keep a re-run to the same description."""
    if stored is None:
        atomic_write_text(path, json.dumps(ours, indent=2) + "\n")
        return
    if stored != ours:
        changed = sorted(k for k in set(stored) | set(ours) if stored.get(k) != ours.get(k))
        raise ValueError(f"{refusal} {', '.join(changed)}{hint}")
