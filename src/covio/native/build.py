"""Building covio's native kernels: find the C compiler, pick the flags, compile
``photometric.c`` (beside this file) into covio's cache folder and load it with :mod:`ctypes`.

The kernels are compiled at first use with the system's C compiler (``$CC``, else ``cc``;
``-O3 -march=native``, else ``-O3``) into covio's cache folder (``$COVIO_CACHE_DIR``, else
``$XDG_CACHE_HOME/covio``, else ``~/.cache/covio``; the file's name carries a hash of the
source, the flags, the compiler and the CPU; written atomically): no torch headers, no build
step at install, about a second once. Where no compiler works, or with ``COVIO_NATIVE=0`` in
the environment, :func:`available` is False (with one warning saying why). Where the cache
folder cannot be written, a private folder of this user in the temporary directory
(``covio-kernels-UID``, mode 0700) takes its place.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings
from pathlib import Path
from typing import Any

from covio.io import cache_dir

__all__ = ["available", "library", "reason_unavailable"]

_SOURCE = Path(__file__).with_name("photometric.c")
_FLAGS = ["-O3", "-std=c99", "-fopenmp-simd", "-shared", "-fPIC"]
_lock = threading.Lock()
# The loaded library ("lib") or why there is none ("why"), and the kernels' thread pool
# ("pool", "pool_size"); cleared, everything is loaded again on the next call.
_state: dict[str, Any] = {}


def _cpu_signature() -> str:
    """What ``-march=native`` depends on: the CPU's model and flags."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    lines = [line for line in info.splitlines() if line.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(lines)))


def _compiler_version(cc: str) -> str:
    try:
        done = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return ""
    return done.stdout


def _compile(cc: str, flags: list[str], target: Path) -> str | None:
    """Compile the kernel to ``target`` atomically; returns None, or the compiler's complaint."""
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(handle)
    try:
        done = subprocess.run(
            [cc, *flags, "-o", temporary, str(_SOURCE), "-lm"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        if done.returncode != 0:
            return (done.stderr or done.stdout).strip()[-500:] or f"exit status {done.returncode}"
        os.replace(temporary, target)
        return None
    except (OSError, subprocess.SubprocessError) as error:
        return f"{type(error).__name__}: {error}"
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def _load() -> ctypes.CDLL | str:
    """The compiled library, or why there is none."""
    if os.environ.get("COVIO_NATIVE", "1").strip().lower() in {"0", "false", "no", "off"}:
        return "COVIO_NATIVE=0 in the environment"
    cc = os.environ.get("CC") or "cc"
    if shutil.which(cc) is None:
        return f"no C compiler ({cc!r} is not on PATH; set CC)"
    version = _compiler_version(cc)
    complaints = []
    native = ["-march=native"]
    if platform.machine().lower() in {"x86_64", "amd64"}:
        native.append("-mprefer-vector-width=512")  # AVX-512 where there is some
    # the shared temporary folder only as this user's own (0700) folder, never another's file
    private = Path(tempfile.gettempdir()) / f"covio-kernels-{os.getuid()}"
    for flags in ([*_FLAGS, *native], _FLAGS):
        identity = [_SOURCE.read_text(), " ".join(flags), cc, version, _cpu_signature()]
        key = hashlib.sha256("\0".join(identity).encode()).hexdigest()[:20]
        for folder in (cache_dir() / "kernels", private):
            path = folder / f"photometric-{key}.so"
            if folder == private:
                try:
                    folder.mkdir(mode=0o700, exist_ok=True)
                    info = folder.stat()
                except OSError as error:
                    complaints.append(f"{folder}: {error}")
                    continue
                if info.st_uid != os.getuid() or info.st_mode & 0o077:
                    complaints.append(f"{folder}: not this user's private folder")
                    continue
            if not path.is_file():
                try:
                    complaint = _compile(cc, flags, path)
                except OSError as error:  # the folder cannot be made or written
                    complaint = f"{folder}: {error}"
                if complaint is not None:
                    complaints.append(complaint)
                    continue
            try:
                return _declare(ctypes.CDLL(str(path)))
            except OSError as error:
                complaints.append(f"{path}: {error}")
    return f"compiling {_SOURCE.name} with {cc} failed: {complaints[-1] if complaints else '?'}"


def _declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    p, i, f = ctypes.c_void_p, ctypes.c_int, ctypes.c_float
    lib.covio_photometric_forward.argtypes = [p, p, p, p, p, i, i, i, i, i, f, p, p]
    lib.covio_photometric_forward.restype = i
    lib.covio_photometric_backward.argtypes = [p, p, p, p, p, p, i, i, i, i, i, f, p]
    lib.covio_photometric_backward.restype = i
    lib.covio_warp_forward.argtypes = [p, p, p, p, i, i, i, i, p]
    lib.covio_warp_forward.restype = i
    lib.covio_warp_backward.argtypes = [p, p, p, p, p, i, i, i, i, p, p]
    lib.covio_warp_backward.restype = i
    return lib


def library() -> ctypes.CDLL | None:
    """The loaded kernels (compiled on the first call), or None where they cannot be built."""
    with _lock:
        if "lib" not in _state:
            loaded = _load()
            _state["lib"] = loaded if isinstance(loaded, ctypes.CDLL) else None
            _state["why"] = None if isinstance(loaded, ctypes.CDLL) else loaded
            if _state["lib"] is None:
                warnings.warn(
                    f"covio: the native photometric kernel is unavailable ({_state['why']}); "
                    "the loss runs its torch kernels (same values, slower)",
                    RuntimeWarning,
                    stacklevel=3,
                )
        return _state["lib"]


def available() -> bool:
    """Whether the native kernel compiled and loaded (compiles it on the first call)."""
    return library() is not None


def reason_unavailable() -> str | None:
    """Why :func:`available` is False (None when it is True)."""
    library()
    return _state.get("why")
