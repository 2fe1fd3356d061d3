"""Small file helpers shared by every module: atomic writes and covio's cache folder.

Every file covio writes goes through :func:`atomic_write`, and takes the mode that the process's
umask gives a new file (``0o666 & ~umask``: 0644 under the usual umask 022, 0600 under 077),
as ``open()`` would; the temporary file's private mode is not kept.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from covio.errors import ResumeError

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "cache_dir",
    "check_or_write_json",
    "current_umask",
    "write_json",
]


def cache_dir() -> Path:
    """covio's cache folder (compiled kernels, exported graphs): ``$COVIO_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/covio``, else ``~/.cache/covio`` (not created here)."""
    if os.environ.get("COVIO_CACHE_DIR"):
        return Path(os.environ["COVIO_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "covio"


def current_umask() -> int:
    """The process's file-creation mask, read without changing it where the system allows.

    Linux reports it in ``/proc/self/status``; elsewhere it is read by setting and restoring it
    (``os.umask`` offers nothing else), which is not atomic against other threads creating files.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place.

    A crash at any moment leaves either the old file or the new one, never a partial file.
    The file gets the mode a new file gets under the current umask (see the module's docstring).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~current_umask())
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


def write_json(path: str | Path, data: object, indent: int = 1) -> str:
    """``data`` as JSON (``indent``, a final newline) written atomically to ``path`` (its
    folder created); returns the text, for a benchmark to print what it wrote."""
    text = json.dumps(data, indent=indent) + "\n"
    atomic_write_text(path, text)
    return text


def check_or_write_json(
    path: str | Path,
    ours: dict[str, object],
    stored: dict[str, object] | None,
    refusal: str,
    hint: str = "",
) -> None:
    """Write ``ours`` to ``path`` (atomically) when ``stored`` is ``None``; otherwise they must
    be equal, else a :class:`covio.errors.ResumeError` ``"<refusal> <changed keys><hint>"``
    names the keys that differ.

    How resumable runs and experiments keep a re-run to the same description."""
    if stored is None:
        atomic_write_text(path, json.dumps(ours, indent=2) + "\n")
        return
    if stored != ours:
        changed = sorted(k for k in set(stored) | set(ours) if stored.get(k) != ours.get(k))
        raise ResumeError(f"{refusal} {', '.join(changed)}{hint}")
