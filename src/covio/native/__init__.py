"""covio's native loss kernels (``photometric.c`` beside this file), forward and backward:

* :func:`warp_sources`: back-project the target pixels with their depths, move them into each
  source camera, project and sample the source bilinearly (border padding) — for all scales'
  depth maps at once, without the full-size coordinate tensors and the copies of the sources
  that the torch formulation writes and reads;
* :func:`photometric_min`: SSIM + L1 of the warped images against their target and the
  per-pixel minimum over the sources and the auto-mask's identity losses, in one pass over the
  pixels (the torch kernels, even fused by ``torch.compile``, write and read some ten
  full-size tensors per warped image and cycle).

On the CPU the loss at full resolution is memory traffic; these are the optimised learner's
and pretraining's default there (``OnlineConfig.native_loss``, ``PretrainConfig.native_loss``,
``--no-native-loss``; :func:`covio.losses.self_supervised_loss`'s ``native``).

The kernels are compiled at first use with the system's C compiler (``$CC``, else ``cc``;
``-O3 -march=native``, else ``-O3``) into covio's cache folder (``$COVIO_CACHE_DIR``, else
``$XDG_CACHE_HOME/covio``, else ``~/.cache/covio``; the file's name carries a hash of the
source, the flags, the compiler and the CPU; written atomically) and loaded with
:mod:`ctypes`: no torch headers, no build step at install, about a second once. Where no
compiler works, or with ``COVIO_NATIVE=0`` in the environment, :func:`available` is False
(with one warning saying why) and the loss runs its torch kernels: same values up to float
rounding. Where the cache folder cannot be written, a private folder of this user in the
temporary directory (``covio-kernels-UID``, mode 0700) takes its place. Independent (scale,
sample) planes run on a pool of ``torch.get_num_threads()`` Python threads (ctypes releases the
interpreter lock); the results do not depend on the thread count.

Numerics: float32, the formulas of :mod:`covio.losses` per pixel, the box means summed in the
order of :func:`covio.losses.box_mean3`; the channel means, the L1 term and the SSIM's
divisions are arranged differently (rounding-level differences, tested against float64
autograd of the torch formulation). Ties in the minimum go to the first of
``[identity..., sources...]``; NaN propagates, as in :func:`torch.min`. The warp's pose
gradient is summed in float32 along each row of pixels and over the rows in float64.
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
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

__all__ = ["available", "photometric_min", "reason_unavailable", "usable", "warp_sources"]

_SOURCE = Path(__file__).with_name("photometric.c")
_FLAGS = ["-O3", "-std=c99", "-fopenmp-simd", "-shared", "-fPIC"]
_lock = threading.Lock()
_state: dict[str, Any] = {}


def _cache_dir() -> Path:
    if os.environ.get("COVIO_CACHE_DIR"):
        return Path(os.environ["COVIO_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "covio"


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
        for folder in (_cache_dir() / "kernels", private):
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


def _library() -> ctypes.CDLL | None:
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
    return _library() is not None


def reason_unavailable() -> str | None:
    """Why :func:`available` is False (None when it is True)."""
    _library()
    return _state.get("why")


def usable(warped: Tensor) -> bool:
    """Whether :func:`photometric_min` can take ``warped``: CPU, float32, images of at least
    4×4 pixels (the adjoint of the reflection padding), and the kernel available."""
    return (
        warped.device.type == "cpu"
        and warped.dtype == torch.float32
        and warped.shape[-1] >= 4
        and warped.shape[-2] >= 4
        and available()
    )


def _run(tasks: list[Any]) -> None:
    """Run the kernel calls ``tasks`` (callables returning a status) on up to
    ``torch.get_num_threads()`` threads."""
    threads = min(torch.get_num_threads(), len(tasks))
    if threads <= 1:
        statuses = [task() for task in tasks]
    else:
        with _lock:
            pool, size = _state.get("pool"), _state.get("pool_size", 0)
            if pool is None or size != threads:
                if pool is not None:
                    pool.shutdown(wait=False)
                pool = _state["pool"] = ThreadPoolExecutor(threads, thread_name_prefix="covio-loss")
                _state["pool_size"] = threads
        statuses = list(pool.map(lambda task: task(), tasks))
    if any(statuses):
        raise MemoryError("covio's native loss kernels could not allocate their buffers")


def _pointer(t: Tensor) -> int:
    return int(t.data_ptr())


class _PhotometricMin(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any,
        warped: Tensor,
        target: Tensor,
        target_mean: Tensor,
        target_mean_sq: Tensor,
        identity: Tensor | None,
        ssim_weight: float,
    ) -> Tensor:
        lib = _library()
        assert lib is not None
        n, b, s, c, h, w = warped.shape
        i = 0 if identity is None else identity.shape[1]
        out = torch.empty(n, b, h, w, dtype=torch.float32)
        argmin = torch.empty(n, b, h, w, dtype=torch.uint8)
        plane, image = h * w, c * h * w
        item = 4  # bytes per float32
        base = [_pointer(t) for t in (warped, target, target_mean, target_mean_sq)]
        ident = 0 if identity is None else _pointer(identity)
        o, k = _pointer(out), _pointer(argmin)

        def task(scale: int, row: int) -> Any:
            return lambda: lib.covio_photometric_forward(
                base[0] + ((scale * b + row) * s * image) * item,
                base[1] + row * image * item,
                base[2] + row * image * item,
                base[3] + row * image * item,
                (ident + row * i * plane * item) if i else None,
                s,
                i,
                c,
                h,
                w,
                ssim_weight,
                o + (scale * b + row) * plane * item,
                k + (scale * b + row) * plane,
            )

        _run([task(scale, row) for scale in range(n) for row in range(b)])
        ctx.save_for_backward(warped, target, target_mean, target_mean_sq, argmin)
        ctx.ssim_weight, ctx.identities = ssim_weight, i
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        lib = _library()
        assert lib is not None
        warped, target, target_mean, target_mean_sq, argmin = ctx.saved_tensors
        grad = grad.contiguous().float()
        n, b, s, c, h, w = warped.shape
        result = torch.empty_like(warped)
        plane, image = h * w, c * h * w
        item = 4
        base = [_pointer(t) for t in (warped, target, target_mean, target_mean_sq)]
        g, k, r = _pointer(grad), _pointer(argmin), _pointer(result)

        def task(scale: int, row: int) -> Any:
            at = scale * b + row
            return lambda: lib.covio_photometric_backward(
                g + at * plane * item,
                k + at * plane,
                base[0] + at * s * image * item,
                base[1] + row * image * item,
                base[2] + row * image * item,
                base[3] + row * image * item,
                s,
                ctx.identities,
                c,
                h,
                w,
                ctx.ssim_weight,
                r + at * s * image * item,
            )

        _run([task(scale, row) for scale in range(n) for row in range(b)])
        return result, None, None, None, None, None


def photometric_min(
    warped: Tensor,
    target: Tensor,
    target_mean: Tensor,
    target_mean_sq: Tensor,
    identity: Tensor | None,
    ssim_weight: float = 0.85,
) -> Tensor:
    """Per pixel, the minimum of the identity losses and of the sources' SSIM + L1 losses.

    Args:
        warped: ``(n, B, S, C, H, W)`` float32 on the CPU: ``n`` scales' warped sources.
        target, target_mean, target_mean_sq: ``(B, C, H, W)``: the target and the 3×3 box means
            of it and of its square (reflection padding).
        identity: ``(B, I, H, W)`` the auto-mask's identity losses (constants), or None.
        ssim_weight: ``α`` of ``α·SSIM-dissimilarity + (1 − α)·L1``.

    Returns:
        ``(n, B, H, W)``: ``min(identity..., loss(warped[:, :, 0]), …)`` per pixel, equal to
        ``cat([identity, reprojection losses], 2).min(2)`` of :mod:`covio.losses` up to float
        rounding. Differentiable with respect to ``warped`` only.

    Raises:
        ValueError: shapes, dtypes or devices that do not fit (the kernel reads raw memory).
    """
    if warped.ndim != 6:
        raise ValueError(f"warped: expected (n, B, S, C, H, W), got {tuple(warped.shape)}")
    _, b, s, c, h, w = warped.shape
    want = (b, c, h, w)
    named = {"target": target, "target_mean": target_mean, "target_mean_sq": target_mean_sq}
    if identity is not None:
        named["identity"] = identity
    for name, value in named.items():
        shape = (b, value.shape[1] if name == "identity" else c, h, w)
        if tuple(value.shape) != (shape if name == "identity" else want):
            raise ValueError(f"{name}: expected shape {shape}, got {tuple(value.shape)}")
    candidates = s + (0 if identity is None else identity.shape[1])
    if candidates > 255:
        raise ValueError(f"at most 255 candidates per pixel, got {candidates}")
    for name, value in {"warped": warped, **named}.items():
        if value.dtype != torch.float32 or value.device.type != "cpu":
            raise ValueError(
                f"{name}: expected float32 on the CPU, got {value.dtype} on {value.device}"
            )
    if min(h, w) < 4:
        raise ValueError(f"images of at least 4×4 pixels, got {w}×{h}")
    if not available():
        raise RuntimeError(f"the native photometric kernel is unavailable: {reason_unavailable()}")
    result: Tensor = _PhotometricMin.apply(
        warped.contiguous(),
        target.detach().contiguous(),
        target_mean.detach().contiguous(),
        target_mean_sq.detach().contiguous(),
        None if identity is None else identity.detach().contiguous(),
        float(ssim_weight),
    )
    return result


class _Warp(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any, sources: Tensor, depth: Tensor, projection: Tensor, rays: Tensor, n: int
    ) -> Tensor:
        lib = _library()
        assert lib is not None
        b, s, c, h, w = sources.shape
        out = torch.empty(n, b, s, c, h, w, dtype=torch.float32)
        plane, image = h * w, s * c * h * w
        src, dep, pro, ray, o = (_pointer(t) for t in (sources, depth, projection, rays, out))

        def task(scale: int, row: int) -> Any:
            at = scale * b + row
            return lambda: lib.covio_warp_forward(
                src + row * image * 4,
                dep + at * plane * 4,
                ray + row * 3 * plane * 4,
                pro + row * s * 12 * 4,
                s,
                c,
                h,
                w,
                o + at * image * 4,
            )

        _run([task(scale, row) for scale in range(n) for row in range(b)])
        ctx.save_for_backward(sources, depth, projection, rays)
        ctx.n = n
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        lib = _library()
        assert lib is not None
        sources, depth, projection, rays = ctx.saved_tensors
        grad = grad.contiguous().float()
        n = ctx.n
        b, s, c, h, w = sources.shape
        grad_depth = torch.empty_like(depth)
        grad_projection = torch.empty(n, b, s, 3, 4, dtype=torch.float32)
        plane, image = h * w, s * c * h * w
        g, src, dep, pro, ray = (_pointer(t) for t in (grad, sources, depth, projection, rays))
        gd, gp = _pointer(grad_depth), _pointer(grad_projection)

        def task(scale: int, row: int) -> Any:
            at = scale * b + row
            return lambda: lib.covio_warp_backward(
                g + at * image * 4,
                src + row * image * 4,
                dep + at * plane * 4,
                ray + row * 3 * plane * 4,
                pro + row * s * 12 * 4,
                s,
                c,
                h,
                w,
                gd + at * plane * 4,
                gp + at * s * 12 * 4,
            )

        _run([task(scale, row) for scale in range(n) for row in range(b)])
        return None, grad_depth, grad_projection.sum(0), None, None


def warp_sources(sources: Tensor, depth: Tensor, projection: Tensor, rays: Tensor) -> Tensor:
    """Warp ``S`` source images into the target view for ``n`` depth maps per sample at once.

    The kernel of :func:`covio.losses.warp_sources` (back-project, transform, project,
    bilinear sampling with border padding, :func:`covio.geometry.safe_grid`'s handling of
    non-finite coordinates), without its full-size intermediates: the projected coordinates,
    the sampling grid and ``n`` copies of the sources are never stored.

    Args:
        sources: ``(B, S, C, H, W)`` float32 on the CPU (constants: no gradient).
        depth: ``(n·B, 1, H, W)``: ``n`` depth maps (metres) per sample, scale-major.
        projection: ``(B, S, 3, 4)``: ``K · T_source_target[:3, :]`` per source.
        rays: ``(B, 3, H·W)``: ``K⁻¹ (u, v, 1)ᵀ`` of every target pixel (constants).

    Returns:
        ``(n, B, S, C, H, W)``, equal to :func:`covio.losses.warp_sources` up to float
        rounding; differentiable with respect to ``depth`` and ``projection``.
    """
    if sources.ndim != 5:
        raise ValueError(f"sources: expected (B, S, C, H, W), got {tuple(sources.shape)}")
    b, s, _, h, w = sources.shape
    if depth.ndim != 4 or depth.shape[0] % b or tuple(depth.shape[1:]) != (1, h, w):
        raise ValueError(f"depth: expected (n·{b}, 1, {h}, {w}), got {tuple(depth.shape)}")
    if tuple(projection.shape) != (b, s, 3, 4):
        raise ValueError(f"projection: expected ({b}, {s}, 3, 4), got {tuple(projection.shape)}")
    if tuple(rays.shape) != (b, 3, h * w):
        raise ValueError(f"rays: expected ({b}, 3, {h * w}), got {tuple(rays.shape)}")
    checked = (("sources", sources), ("depth", depth), ("projection", projection), ("rays", rays))
    for name, value in checked:
        if value.dtype != torch.float32 or value.device.type != "cpu":
            raise ValueError(
                f"{name}: expected float32 on the CPU, got {value.dtype} on {value.device}"
            )
    if not available():
        raise RuntimeError(f"the native kernels are unavailable: {reason_unavailable()}")
    result: Tensor = _Warp.apply(
        sources.detach().contiguous(),
        depth.contiguous(),
        projection.contiguous(),
        rays.detach().float().contiguous(),
        depth.shape[0] // b,
    )
    return result
