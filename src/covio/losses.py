"""Self-supervised losses of CoVIO: photometric reprojection, edge-aware smoothness, velocity,
and (beyond the paper, off by default) the gyro's rotation.

Total loss per sample ``i``::

    L_i = mean_s( L_pr,s,i + γ / 2^s · L_sm,s,i ) + λ · L_vel,i + μ · L_rot,i
                                                    (γ = 0.001, λ = 0.05, μ = 0: the paper's)

and the batch loss is ``Σ_i w_i L_i`` with per-sample weights ``w`` (default ``1/B``).

* ``L_pr``: per pixel, the minimum over the two warped source frames of
  ``0.85 · clamp((1 − SSIM)/2, 0, 1) + 0.15 · L1``; with auto-masking the two identity
  (unwarped) losses, plus tiny noise to break ties, join the minimum. Each scale's disparity is
  upsampled (bilinear) to the input size and the warp is done there.
* ``L_sm``: edge-aware smoothness of the mean-normalised disparity at scale ``s`` against the
  target image at that scale, a per-image mean (see :func:`smoothness_loss` for the reference's
  broken variant, kept behind a switch).
* ``L_vel = mean_pairs | ‖t_pred‖ − d |`` with ``d`` the IMU distance of each pair.
* ``L_rot = mean_pairs ‖r_pred − r_gyro‖`` (radians): PoseNet's axis-angle rotation of each pair
  against the gyro integrated over the pair's interval (:attr:`TripletBatch.rotations`); pairs
  without a gyro reading take no part (:func:`rotation_loss`).

The scales and the depth range come from the networks (their
:class:`~covio.models.bundle.ModelConfig`, as :class:`~covio.models.bundle.DepthOutputs`), never
from :class:`LossConfig`, so a loss cannot disagree with the decoder it trains.

What does not depend on the networks (identity losses with their noise, the target pyramid, the
back-projection rays) is gathered by :func:`prepare_loss_context`, so a learner that runs several
update cycles on one batch computes it once and passes it to :func:`self_supervised_loss`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from covio import native as covio_native
from covio.batch import CENTRE, NEXT, PREVIOUS, TripletBatch
from covio.geometry import pixel_grid, pose_vector_to_matrix, safe_grid
from covio.models.bundle import DepthOutputs
from covio.models.depth import disp_to_depth

__all__ = [
    "LossConfig",
    "LossContext",
    "LossTerms",
    "box_mean3",
    "box_mean3_adjoint",
    "identity_losses",
    "prepare_loss_context",
    "reprojection_loss",
    "rotation_loss",
    "self_supervised_loss",
    "smoothness_loss",
    "ssim_dissimilarity",
    "velocity_loss",
    "warp_sources",
]

SSIM_C1 = 0.01**2
MIN_DISPARITY = 1e-7  # depth at most min_depth · 1e7 in the warp
SSIM_C2 = 0.03**2

SmoothnessMode = Literal["per_image", "reference"]

# Keys of LossConfig dicts written before the scales and the depth range moved to the networks.
_FORMER_KEYS = ("scales", "min_depth_m", "max_depth_m")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights and settings (defaults: the paper's).

    The scales and the depth range are the networks' (:class:`~covio.models.bundle.DepthOutputs`
    passed to the loss functions), not settings of the loss.

    Attributes:
        smoothness_weight: γ.
        velocity_weight: λ (0 disables the velocity term).
        relative_velocity_floor_m: beyond the paper: ``None`` (its default, the paper's error in
            metres), or the velocity term as the error per metre of each pair's IMU distance,
            with this floor in metres under the distance (:func:`velocity_loss`).
        rotation_weight: μ, per radian: the gyro rotation term (:func:`rotation_loss`; beyond
            the paper: 0, its default, disables it). Batches need
            :attr:`~covio.batch.TripletBatch.rotations` for it to act.
        automask: include the identity losses in the per-pixel minimum.
        tie_noise_std: std of the noise added to the identity losses.
        ssim_weight: α of ``α·SSIM + (1 − α)·L1``.
        smoothness_mode: ``"per_image"`` (intended) or ``"reference"`` (reproduces the reference
            implementation's flattened-tensor indexing, for comparisons only).
    """

    smoothness_weight: float = 1e-3
    velocity_weight: float = 0.05
    relative_velocity_floor_m: float | None = None
    rotation_weight: float = 0.0
    automask: bool = True
    tie_noise_std: float = 1e-5
    ssim_weight: float = 0.85
    smoothness_mode: SmoothnessMode = "per_image"

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LossConfig:
        """From :func:`dataclasses.asdict` output read back from JSON."""
        data = dict(data)
        # Written before the networks became the one source of the scales and the depth range
        # (run.json files, learner states, pretraining configs): the networks' values win.
        for key in _FORMER_KEYS:
            data.pop(key, None)
        return cls(**data)

    def __post_init__(self) -> None:
        for name in ("smoothness_weight", "velocity_weight", "rotation_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"loss.{name}: expected a finite number >= 0, got {value!r}")
        floor = self.relative_velocity_floor_m
        if floor is not None and not (
            isinstance(floor, int | float) and math.isfinite(floor) and floor > 0
        ):
            raise ValueError(
                f"loss.relative_velocity_floor_m: expected None or a finite number > 0 (metres), "
                f"got {floor!r}"
            )


def _check(name: str, tensor: Tensor, shape: str, ok: bool) -> None:
    if not ok:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(tensor.shape)}")


def _box_sum3(p: Tensor) -> Tensor:
    """3×3 box sum (valid, stride 1) of ``p``: ``(..., H + 2, W + 2)`` → ``(..., H, W)``.

    Rows first, then columns, accumulated in place: slices shifted along the rows keep the
    inner dimension aligned, and in-place sums allocate one tensor per direction.
    """
    rows = torch.add(p[..., :-2, :], p[..., 1:-1, :])
    rows += p[..., 2:, :]
    out = torch.add(rows[..., :, :-2], rows[..., :, 1:-1])
    out += rows[..., :, 2:]
    return out


def box_mean3(x: Tensor) -> Tensor:
    """3×3 box mean (stride 1) of the reflection-padded ``x``: ``(N, C, H, W)`` → same shape.

    Separable sums of shifted slices: on the CPU several times faster than a depthwise
    convolution or average pooling, forward and backward. Equal to
    ``avg_pool2d(pad(x, reflect), 3, 1)`` up to float rounding.
    """
    return _box_sum3(F.pad(x, (1, 1, 1, 1), mode="reflect")).mul_(1.0 / 9.0)


def _box_mean3_pooling(x: Tensor) -> Tensor:
    """The reference formulation of :func:`box_mean3` (Monodepth2's ``AvgPool2d(3, 1)``)."""
    return F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, 1)


def ssim_dissimilarity(x: Tensor, y: Tensor, *, fused: bool = True) -> Tensor:
    """``clamp((1 − SSIM(x, y)) / 2, 0, 1)`` per pixel and channel.

    SSIM on a 3×3 box window (stride 1) of the reflection-padded images, with ``C1 = 0.01²``,
    ``C2 = 0.03²`` (images in ``[0, 1]``). Not kornia's SSIM, which uses a Gaussian window.
    ``fused=False`` computes the box means by average pooling, as the reference implementation
    does (same values up to float rounding; the reference learner's workload).

    Args:
        x, y: ``(N, C, H, W)``.

    Returns:
        ``(N, C, H, W)`` in ``[0, 1]``.
    """
    _check("x", x, "(N, C, H, W)", x.ndim == 4)
    _check("y", y, str(tuple(x.shape)), y.shape == x.shape)
    box = box_mean3 if fused else _box_mean3_pooling
    a, b, c, d = _ssim_terms(box(x), box(x * x), box(x * y), box(y), box(y * y))
    return torch.clamp((1 - (a * b) / (c * d)) / 2, 0, 1)


def reprojection_loss(
    pred: Tensor, target: Tensor, ssim_weight: float = 0.85, *, fused: bool = True
) -> Tensor:
    """Photometric error ``α·SSIM-dissimilarity + (1 − α)·L1``, channel-averaged.

    Args:
        pred, target: ``(N, C, H, W)`` images in ``[0, 1]``.
        fused: see :func:`ssim_dissimilarity`.

    Returns:
        ``(N, 1, H, W)``.
    """
    l1 = (target - pred).abs().mean(1, keepdim=True)
    ssim = ssim_dissimilarity(pred, target, fused=fused).mean(1, keepdim=True)
    return ssim_weight * ssim + (1 - ssim_weight) * l1


def _pairwise_reprojection(
    sources: Tensor, target: Tensor, ssim_weight: float, fused: bool = True
) -> Tensor:
    """``sources (B, S, C, H, W)``, ``target (B, C, H, W)`` → ``(B, S, H, W)``."""
    b, s = sources.shape[:2]
    flat_target = target[:, None].expand_as(sources).reshape(b * s, *target.shape[1:])
    loss = reprojection_loss(
        sources.reshape(b * s, *sources.shape[2:]), flat_target, ssim_weight, fused=fused
    )
    return loss.reshape(b, s, *target.shape[2:])


def identity_losses(
    batch: TripletBatch,
    noise_std: float = 1e-5,
    generator: torch.Generator | None = None,
    ssim_weight: float = 0.85,
    *,
    fused: bool = True,
) -> Tensor:
    """Reprojection losses of the unwarped previous and next frames against the centre.

    Returns ``(B, 2, H, W)`` (source order previous, next), plus ``N(0, noise_std²)`` noise that
    breaks ties in the auto-mask minimum (drawn from ``generator`` when given).
    """
    sources = batch.images[:, [PREVIOUS, NEXT]]
    loss = _pairwise_reprojection(sources, batch.target, ssim_weight, fused)
    if noise_std > 0:
        noise = torch.randn(loss.shape, generator=generator, dtype=loss.dtype, device="cpu")
        loss = loss + noise.to(loss.device) * noise_std
    return loss


@dataclass
class LossContext:
    """Everything the loss needs that does not depend on the networks (one per batch).

    Attributes:
        identity: ``(B, 2, H, W)`` identity losses with tie noise, or ``None`` (no auto-mask).
        rays: ``(B, 3, H·W)`` ``K⁻¹ (u, v, 1)ᵀ`` of every target pixel.
        targets: per scale, the target image ``(B, 3, H/2^s, W/2^s)`` (area-downsampled).
        masks: per scale, ``(B, 1, H/2^s, W/2^s)`` bool (nearest-downsampled) or ``None``.
        target_mean, target_mean_sq: ``(B, 3, H, W)`` the 3×3 box means of the target and of
            its square (the SSIM's target statistics, computed once per batch), or ``None``
            (the reference formulation recomputes them for every warped image).
    """

    identity: Tensor | None
    rays: Tensor
    targets: list[Tensor]
    masks: list[Tensor] | None
    target_mean: Tensor | None = None
    target_mean_sq: Tensor | None = None

    def rows(self, rows: slice) -> LossContext:
        """The context of the samples ``rows`` (a slice along ``B``), for
        ``batch.rows(rows)``."""

        def pick(value: Tensor | None) -> Tensor | None:
            return None if value is None else value[rows]

        return LossContext(
            pick(self.identity),
            self.rays[rows],
            [t[rows] for t in self.targets],
            None if self.masks is None else [m[rows] for m in self.masks],
            pick(self.target_mean),
            pick(self.target_mean_sq),
        )


def prepare_loss_context(
    batch: TripletBatch,
    config: LossConfig,
    generator: torch.Generator | None = None,
    *,
    depth_outputs: DepthOutputs,
    fused: bool = True,
) -> LossContext:
    """The network-independent parts of the loss for ``batch`` (see :class:`LossContext`).

    Args:
        batch: the triplets.
        config: the loss settings (auto-mask, tie noise, SSIM weight).
        generator: random source of the tie noise.
        depth_outputs: the networks' scales (``nets.config.depth_outputs``): one target and
            mask per scale.
        fused: for the fused loss (adds the target's SSIM statistics), see
            :func:`self_supervised_loss`.
    """
    h, w = batch.height, batch.width
    with torch.no_grad():
        identity = (
            identity_losses(batch, config.tie_noise_std, generator, config.ssim_weight, fused=fused)
            if config.automask
            else None
        )
        target_mean = target_mean_sq = None
        if fused:
            target_mean = box_mean3(batch.target)
            target_mean_sq = box_mean3(batch.target * batch.target)
    grid = pixel_grid(h, w, dtype=batch.images.dtype, device=batch.images.device)
    rays = torch.linalg.inv(batch.intrinsics) @ grid
    targets, masks = [], []
    for s in depth_outputs.scales:
        size = (h // 2**s, w // 2**s)
        target = batch.target
        targets.append(target if s == 0 else F.interpolate(target, size=size, mode="area"))
        if batch.mask is not None:
            m = batch.mask.float()
            masks.append((m if s == 0 else F.interpolate(m, size=size, mode="nearest")) > 0.5)
    return LossContext(
        identity,
        rays,
        targets,
        masks if batch.mask is not None else None,
        target_mean,
        target_mean_sq,
    )


def warp_sources(
    sources: Tensor, depth: Tensor, transforms: Tensor, intrinsics: Tensor, rays: Tensor
) -> Tensor:
    """Warp ``S`` source images into the target view in one sampling call.

    Args:
        sources: ``(B, S, C, H, W)``.
        depth: ``(B, 1, H, W)`` target depth, metres.
        transforms: ``(B, S, 4, 4)`` ``T_source_target``.
        intrinsics: ``(B, 3, 3)``.
        rays: ``(B, 3, H·W)`` ``K⁻¹`` times the pixel grid (see :class:`LossContext`).

    Returns:
        ``(B, S, C, H, W)`` (border padding), equal to :func:`covio.geometry.warp` per source.
    """
    b, s, c, h, w = sources.shape
    points = rays * depth.reshape(b, 1, h * w)  # (B, 3, HW)
    projection = intrinsics[:, None] @ transforms[:, :, :3, :]  # (B, S, 3, 4)
    cam = projection[..., :3] @ points[:, None] + projection[..., 3:]  # (B, S, 3, HW)
    uv = cam[:, :, :2] / (cam[:, :, 2:3] + 1e-7)
    scale = torch.tensor(
        [2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device
    ).view(1, 1, 2, 1)
    # contiguous (x, y) pairs: grid_sample's CPU backward is several times faster on them
    grid = safe_grid(uv * scale - 1.0).reshape(b * s, 2, h, w).permute(0, 2, 3, 1).contiguous()
    warped = F.grid_sample(
        sources.reshape(b * s, c, h, w),
        grid,
        mode="bilinear",
        padding_mode="border",
        align_corners=True,
    )
    return warped.reshape(b, s, c, h, w)


def box_mean3_adjoint(grad: Tensor) -> Tensor:
    """The adjoint (vector-Jacobian product) of :func:`box_mean3`: ``(N, C, H, W)`` → same.

    A zero-padded 3×3 box mean over the padded grid, whose border rows and columns are then
    folded back onto the pixels that the reflection padding copied (``−1 → 1``,
    ``H → H − 2``). Written without in-place updates, so ``torch.compile`` fuses it.
    """
    h, w = grad.shape[-2:]
    p = _box_sum3(F.pad(grad, (2, 2, 2, 2))) * (1.0 / 9.0)  # (H + 2, W + 2)
    col = torch.arange(w, device=grad.device)
    p = (
        p[..., :, 1 : w + 1]
        + p[..., :, :1] * (col == 1).to(p.dtype)
        + p[..., :, w + 1 :] * (col == w - 2).to(p.dtype)
    )
    row = torch.arange(h, device=grad.device)[:, None]
    return (
        p[..., 1 : h + 1, :]
        + p[..., :1, :] * (row == 1).to(p.dtype)
        + p[..., h + 1 :, :] * (row == h - 2).to(p.dtype)
    )


def _box_statistics(warped: Tensor, target: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The 3×3 box means of ``warped``, its square and its product with ``target``."""
    c, h, w = warped.shape[-3:]
    flat = warped.reshape(-1, c, h, w)
    mu_x = box_mean3(flat).view_as(warped)
    xx = box_mean3(flat * flat).view_as(warped)
    xy = box_mean3((warped * target).reshape(-1, c, h, w)).view_as(warped)
    return mu_x, xx, xy


def _ssim_terms(
    mu_x: Tensor, xx: Tensor, xy: Tensor, mu_y: Tensor, yy: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """SSIM's luminance and contrast factors ``(a, b, c, d)``: ``SSIM = a·b / (c·d)``."""
    a = 2 * mu_x * mu_y + SSIM_C1
    b = 2 * (xy - mu_x * mu_y) + SSIM_C2
    c = mu_x * mu_x + mu_y * mu_y + SSIM_C1
    d = (xx - mu_x * mu_x) + (yy - mu_y * mu_y) + SSIM_C2
    return a, b, c, d


def _ssim_l1_from_statistics(
    warped: Tensor,
    target: Tensor,
    mu_x: Tensor,
    xx: Tensor,
    xy: Tensor,
    mu_y: Tensor,
    yy: Tensor,
    alpha: float,
) -> Tensor:
    a, b, c, d = _ssim_terms(mu_x, xx, xy, mu_y, yy)
    dissimilarity = torch.clamp((1 - (a * b) / (c * d)) / 2, 0, 1)
    l1 = (target - warped).abs()
    return alpha * dissimilarity.mean(-3) + (1 - alpha) * l1.mean(-3)


def _ssim_l1_forward(
    warped: Tensor, target: Tensor, target_mean: Tensor, target_mean_sq: Tensor, alpha: float
) -> Tensor:
    """``α·mean_c SSIM-dissimilarity + (1 − α)·mean_c L1`` of ``warped`` against ``target``
    (broadcast), the target's box means given. Shapes as in
    :func:`_reprojection_against_target`; a pure function, so ``torch.compile`` fuses it."""
    stats = _box_statistics(warped, target)
    return _ssim_l1_from_statistics(warped, target, *stats, target_mean, target_mean_sq, alpha)


def _ssim_l1_backward_from_statistics(
    grad: Tensor,
    warped: Tensor,
    target: Tensor,
    mu_x: Tensor,
    xx: Tensor,
    xy: Tensor,
    mu_y: Tensor,
    yy: Tensor,
    alpha: float,
) -> Tensor:
    c, h, w = warped.shape[-3:]
    g = grad.unsqueeze(-3) * (1.0 / c)  # per channel
    a, b, cc, d = _ssim_terms(mu_x, xx, xy, mu_y, yy)
    ssim = (a * b) / (cc * d)
    dissimilarity = (1 - ssim) / 2
    inside = (dissimilarity >= 0) & (dissimilarity <= 1)  # where the clamp passes it on
    g_ssim = torch.where(inside, g * (-0.5 * alpha), 0.0)  # ∂L/∂SSIM
    over_ccd = g_ssim / (cc * d)
    g_mu_x = 2 * mu_y * (b - a) * over_ccd + 2 * mu_x * (g_ssim * ssim) * (1 / d - 1 / cc)
    g_xy = 2 * a * over_ccd
    g_xx = -(g_ssim * ssim) / d

    def adjoint(t: Tensor) -> Tensor:
        return box_mean3_adjoint(t.reshape(-1, c, h, w)).view_as(warped)

    return (
        adjoint(g_mu_x)
        + 2 * warped * adjoint(g_xx)
        + target * adjoint(g_xy)
        + (1 - alpha) * g * torch.sign(warped - target)
    )


def _ssim_l1_backward(
    grad: Tensor,
    warped: Tensor,
    target: Tensor,
    target_mean: Tensor,
    target_mean_sq: Tensor,
    alpha: float,
) -> Tensor:
    """The vector-Jacobian product of :func:`_ssim_l1_forward` with respect to ``warped``,
    recomputing the box means (the compiled kernels: cheaper than keeping three full-size
    tensors from the forward pass)."""
    stats = _box_statistics(warped, target)
    return _ssim_l1_backward_from_statistics(
        grad, warped, target, *stats, target_mean, target_mean_sq, alpha
    )


_compiled_kernels: dict[str, Any] = {}


def _kernel(name: str, compiled: bool) -> Any:
    """The SSIM + L1 kernel ``name`` (``"forward"``/``"backward"``), through ``torch.compile``
    when ``compiled`` (inductor fuses each into a few loops; compiled once per process and
    input shape, cached on disk by torch). Falls back to eager, with one warning, where
    compiling fails (no C++ compiler, an unsupported platform)."""
    eager = _ssim_l1_forward if name == "forward" else _ssim_l1_backward
    if not compiled or _compiled_kernels.get("disabled"):
        return eager
    if name not in _compiled_kernels:
        _compiled_kernels[name] = torch.compile(eager, dynamic=False)
    return _compiled_kernels[name]


def _run_kernel(name: str, compiled: bool, *args: Any) -> Tensor:
    try:
        result: Tensor = _kernel(name, compiled)(*args)
    except Exception as error:  # torch.compile's failures have many types
        if not compiled or _compiled_kernels.get("disabled"):
            raise
        warnings.warn(
            f"covio: compiling the loss kernels failed ({type(error).__name__}: {error}); "
            "continuing with the eager kernels (same values, slower)",
            RuntimeWarning,
            stacklevel=3,
        )
        _compiled_kernels["disabled"] = True
        result = _kernel(name, False)(*args)
    return result


class _ReprojectionAgainstTarget(torch.autograd.Function):
    """SSIM + L1 of warped images against fixed targets, with a hand-written backward.

    Autograd would keep some thirty full-resolution intermediates per warped image and run
    one kernel per operation backwards; this keeps the warped images (and, eager, their three
    box means; the compiled kernels recompute them) and computes the gradient in one pass of
    its own (same values up to float rounding: the test suite checks it with
    :func:`torch.autograd.gradcheck`). Only ``warped`` receives a gradient.
    """

    @staticmethod
    def forward(
        ctx: Any,
        warped: Tensor,
        target: Tensor,
        target_mean: Tensor,
        target_mean_sq: Tensor,
        ssim_weight: float,
        compiled: bool,
    ) -> Tensor:
        ctx.ssim_weight = ssim_weight
        ctx.compiled = compiled and not _compiled_kernels.get("disabled")
        if ctx.compiled:
            result = _run_kernel(
                "forward", True, warped, target, target_mean, target_mean_sq, ssim_weight
            )
            ctx.compiled = not _compiled_kernels.get("disabled")
            if ctx.compiled:
                ctx.save_for_backward(warped, target, target_mean, target_mean_sq)
                return result
        stats = _box_statistics(warped, target)
        ctx.save_for_backward(warped, target, target_mean, target_mean_sq, *stats)
        return _ssim_l1_from_statistics(
            warped, target, *stats, target_mean, target_mean_sq, ssim_weight
        )

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, ...]:
        warped, target, target_mean, target_mean_sq, *stats = ctx.saved_tensors
        if stats:
            mu_x, xx, xy = stats
            grad_warped = _ssim_l1_backward_from_statistics(
                grad, warped, target, mu_x, xx, xy, target_mean, target_mean_sq, ctx.ssim_weight
            )
        else:
            grad_warped = _run_kernel(
                "backward",
                True,
                grad.contiguous(),
                warped,
                target,
                target_mean,
                target_mean_sq,
                ctx.ssim_weight,
            )
        return grad_warped, None, None, None, None, None


def _reprojection_against_target(
    warped: Tensor,
    target: Tensor,
    target_mean: Tensor,
    target_mean_sq: Tensor,
    ssim_weight: float,
    compiled: bool = False,
) -> Tensor:
    """:func:`reprojection_loss` of many warped images against one target each, with the
    target's box statistics given (computed once per batch instead of once per warp).

    Args:
        warped: ``(..., B, S, C, H, W)``.
        target, target_mean, target_mean_sq: ``(B, C, H, W)``.
        compiled: run the kernels through ``torch.compile``.

    Returns:
        ``(..., B, S, H, W)``.
    """
    if not compiled:
        # Eager, autograd's own backward of the same function is faster than the hand-written
        # one (which pays off fused by torch.compile); it keeps more intermediates.
        return _ssim_l1_forward(
            warped, target[:, None], target_mean[:, None], target_mean_sq[:, None], ssim_weight
        )
    result: Tensor = _ReprojectionAgainstTarget.apply(
        warped,
        target[:, None],
        target_mean[:, None],
        target_mean_sq[:, None],
        ssim_weight,
        compiled,
    )
    return result


def _masked_image_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """``values (B, ...)`` → ``(B,)`` mean over the positions where ``mask`` is True."""
    flat = values.reshape(values.shape[0], -1)
    if mask is None:
        return flat.mean(1)
    m = mask.reshape(mask.shape[0], -1).to(flat.dtype)
    return (flat * m).sum(1) / m.sum(1).clamp_min(1.0)


def smoothness_loss(
    disp: Tensor, image: Tensor, mask: Tensor | None = None, mode: SmoothnessMode = "per_image"
) -> Tensor:
    """Edge-aware smoothness of the mean-normalised disparity, per image.

    ``|∂x d̂| · exp(−mean_c |∂x I|)`` averaged over the image, plus the same along y, with
    ``d̂ = d / (mean(d) + 1e-7)`` normalised per image. Gradients are forward differences; with a
    mask, a difference counts where the mask holds at its first (left or upper) pixel.

    ``mode="reference"`` reproduces the reference implementation: it flattens the masked
    gradients of the whole batch and then takes, for sample ``i``, the single element ``i`` of
    that flat tensor (for ``i < W − 1`` the i-th pixel of sample 0's first row) instead of a
    per-image mean, so the term carries almost no signal. Kept for comparisons only.

    Args:
        disp: ``(B, 1, h, w)`` disparity.
        image: ``(B, 3, h, w)`` the target image at the same scale.
        mask: optional ``(B, 1, h, w)`` bool, True where usable.

    Returns:
        ``(B,)``.
    """
    _check("disp", disp, "(B, 1, h, w)", disp.ndim == 4 and disp.shape[1] == 1)
    _check("image", image, "(B, C, h, w)", image.ndim == 4 and image.shape[2:] == disp.shape[2:])
    norm = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    gx = (norm[..., :, :-1] - norm[..., :, 1:]).abs()
    gy = (norm[..., :-1, :] - norm[..., 1:, :]).abs()
    gx = gx * torch.exp(-(image[..., :, :-1] - image[..., :, 1:]).abs().mean(1, keepdim=True))
    gy = gy * torch.exp(-(image[..., :-1, :] - image[..., 1:, :]).abs().mean(1, keepdim=True))
    mx = None if mask is None else mask[..., :, :-1]
    my = None if mask is None else mask[..., :-1, :]
    if mode == "per_image":
        return _masked_image_mean(gx, mx) + _masked_image_mean(gy, my)
    if mode == "reference":
        flat_x = gx.reshape(-1) if mx is None else torch.masked_select(gx, mx)
        flat_y = gy.reshape(-1) if my is None else torch.masked_select(gy, my)
        index = torch.arange(disp.shape[0], device=disp.device)
        return flat_x[index] + flat_y[index]
    raise ValueError(f"mode: expected 'per_image' or 'reference', got {mode!r}")


def velocity_loss(
    translations: Tensor, distances_m: Tensor, relative_floor_m: float | None = None
) -> Tensor:
    """``| ‖t_pred‖ − d |`` averaged over the pairs (the paper's, metres), or with
    ``relative_floor_m`` the error per metre of the pair's distance,
    ``| ‖t_pred‖ − d | / max(d, floor)`` (beyond the paper: a creeping pair read 50 % long costs
    what a highway pair read 50 % long does, where the paper's error weighs the highway pair's
    miss ten times more).

    Args:
        translations: ``(B, P, 3)`` predicted translations (metres) of the ``P`` pairs.
        distances_m: ``(B, P)`` IMU distances of the same pairs.
        relative_floor_m: ``None`` (the paper's error in metres), or the distance below which a
            pair's error is divided by the floor instead of its distance (> 0).

    Returns:
        ``(B,)``.
    """
    _check("translations", translations, "(B, P, 3)", translations.ndim == 3)
    _check("distances_m", distances_m, "(B, P)", distances_m.shape == translations.shape[:2])
    distance = distances_m.abs()
    error = (translations.norm(dim=-1) - distance).abs()
    if relative_floor_m is not None:
        error = error / distance.clamp_min(relative_floor_m)
    return error.mean(1)


def rotation_loss(axis_angle: Tensor, rotations: Tensor) -> Tensor:
    """``‖r_pred − r_gyro‖`` (radians) averaged over the pairs that have a gyro reading.

    Args:
        axis_angle: ``(B, P, 3)`` PoseNet's axis-angle rotations of the ``P`` pairs
            (``T_later_earlier``).
        rotations: ``(B, P, 3)`` the gyro's rotations of the same pairs, same convention; a
            pair with any non-finite component has no reading and is left out.

    Returns:
        ``(B,)``; 0 for a sample without any reading (no gradient from it).
    """
    _check("axis_angle", axis_angle, "(B, P, 3)", axis_angle.ndim == 3 and axis_angle.shape[2] == 3)
    _check("rotations", rotations, "(B, P, 3)", rotations.shape == axis_angle.shape)
    known = torch.isfinite(rotations).all(-1)  # (B, P)
    target = torch.where(known[..., None], rotations, torch.zeros_like(rotations))
    # The norm's gradient at 0 is NaN-free only away from 0: a tiny floor under the square.
    error = ((axis_angle - target).square().sum(-1) + 1e-12).sqrt()
    error = torch.where(known, error, torch.zeros_like(error))
    return error.sum(1) / known.sum(1).clamp_min(1).to(error.dtype)


@dataclass
class LossTerms:
    """The loss of a batch and its parts.

    Attributes:
        total: scalar, ``Σ_i w_i L_i`` (what the online learner back-propagates; pretraining
            with ``still_pairs`` adds its still-pair term to it).
        per_sample: ``(B,)`` ``L_i``.
        photometric: ``(B,)`` photometric loss averaged over scales.
        smoothness: ``(B,)`` smoothness averaged over scales, before its weight γ/2^s.
        velocity: ``(B,)`` velocity loss before its weight λ.
        rotation: ``(B,)`` gyro rotation loss before its weight μ (zeros where the batch has no
            :attr:`~covio.batch.TripletBatch.rotations`).
        per_scale_photometric: per scale, ``(B,)``.
    """

    total: Tensor
    per_sample: Tensor
    photometric: Tensor
    smoothness: Tensor
    velocity: Tensor
    per_scale_photometric: list[Tensor]
    rotation: Tensor | None = None


def _depth_for_warp(full_disp: Tensor, outputs: DepthOutputs) -> Tensor:
    # A sigmoid that underflows to 0 would give infinite depth and NaN gradients.
    return disp_to_depth(
        full_disp.clamp_min(MIN_DISPARITY), outputs.min_depth_m, outputs.max_depth_m
    )


def _photometric_one_scale(
    full_disp: Tensor,
    sources: Tensor,
    target: Tensor,
    transforms: Tensor,
    intrinsics: Tensor,
    context: LossContext,
    pixel_mask: Tensor | None,
    config: LossConfig,
    outputs: DepthOutputs,
) -> Tensor:
    """The reference formulation: one scale's ``(B, 1, H, W)`` upsampled disparity → ``(B,)``."""
    depth = _depth_for_warp(full_disp, outputs)
    warped = warp_sources(sources, depth, transforms, intrinsics, context.rays)
    losses = _pairwise_reprojection(warped, target, config.ssim_weight, fused=False)
    if context.identity is not None:
        losses = torch.cat([context.identity, losses], 1)
    per_pixel = losses.min(1, keepdim=True).values  # (B, 1, H, W)
    return _masked_image_mean(per_pixel, pixel_mask)


def _photometric_all_scales(
    full_disps: list[Tensor],
    sources: Tensor,
    target: Tensor,
    transforms: Tensor,
    intrinsics: Tensor,
    context: LossContext,
    pixel_mask: Tensor | None,
    config: LossConfig,
    outputs: DepthOutputs,
    compiled: bool = False,
    native: bool = False,
) -> Tensor:
    """All ``n`` scales in one batched warp and SSIM: upsampled disparities → ``(n, B)``.

    ``native``: the warp, the SSIM + L1 and the per-pixel minimum in :mod:`covio.native`'s C
    kernels where they can take the images (CPU, float32, compiled); else the torch kernels
    (``compiled``: the SSIM + L1 through ``torch.compile``)."""
    n, b = len(full_disps), target.shape[0]
    h, w = target.shape[-2:]
    depth = _depth_for_warp(torch.cat(full_disps, 0), outputs)  # (n·B, 1, H, W), scale-major
    native = native and covio_native.usable(sources) and depth.dtype == torch.float32
    if native:
        # float32 even under a caller's autocast (the kernels take float32 only)
        projection = (intrinsics[:, None] @ transforms[:, :, :3, :]).float()  # (B, S, 3, 4)
        warped = covio_native.warp_sources(sources, depth, projection, context.rays)
    else:
        warped = warp_sources(
            sources.repeat(n, 1, 1, 1, 1),
            depth,
            transforms.repeat(n, 1, 1, 1),
            intrinsics.repeat(n, 1, 1),
            context.rays.repeat(n, 1, 1),
        ).reshape(n, b, *sources.shape[1:])
    target_mean, target_mean_sq = context.target_mean, context.target_mean_sq
    if target_mean is None or target_mean_sq is None:
        target_mean, target_mean_sq = box_mean3(target), box_mean3(target * target)
    if native:
        per_pixel = covio_native.photometric_min(
            warped, target, target_mean, target_mean_sq, context.identity, config.ssim_weight
        ).reshape(n, b, h * w)
    else:
        losses = _reprojection_against_target(
            warped, target, target_mean, target_mean_sq, config.ssim_weight, compiled
        )  # (n, B, 2, H, W)
        if context.identity is not None:
            losses = torch.cat([context.identity.expand(n, -1, -1, -1, -1), losses], 2)
        per_pixel = losses.min(2).values.reshape(n, b, h * w)
    if pixel_mask is None:
        return per_pixel.mean(2)
    m = pixel_mask.reshape(1, b, h * w).to(per_pixel.dtype)
    return (per_pixel * m).sum(2) / m.sum(2).clamp_min(1.0)


def self_supervised_loss(
    batch: TripletBatch,
    disparities: list[Tensor],
    axis_angle: Tensor,
    translation: Tensor,
    config: LossConfig = LossConfig(),
    *,
    depth_outputs: DepthOutputs,
    context: LossContext | None = None,
    sample_weights: Tensor | None = None,
    generator: torch.Generator | None = None,
    fused: bool = True,
    compiled: bool = False,
    native: bool = True,
) -> LossTerms:
    """The full CoVIO loss of a triplet batch from the networks' outputs.

    The loss is computed in the images' precision (float32) whatever the networks' precision:
    disparities and poses given in bfloat16/float16 (mixed precision) are cast to it first, so
    warping, SSIM, the per-pixel minimum and every reduction stay in float32.

    Args:
        batch: the triplets (losses use ``batch.images``, never the augmented copies).
        disparities: the depth decoder's outputs for the centre frames, one
            ``(B, 1, H/2^s, W/2^s)`` per scale of ``depth_outputs.scales``.
        axis_angle, translation: ``(B, 2, 3)`` PoseNet outputs for the pairs
            ``(previous, centre)`` and ``(centre, next)``, each fed in temporal order, so pair
            ``p`` parameterises ``T_later_earlier``.
        config: weights and settings.
        depth_outputs: the networks' scales and depth range (``nets.config.depth_outputs``):
            which scale each disparity is, and how disparity becomes depth for the warp.
        context: the output of :func:`prepare_loss_context` for this batch (with the same
            ``depth_outputs``); computed here when omitted (pass it to reuse identity losses
            across update cycles).
        sample_weights: optional ``(B,)`` weights of the per-sample losses (default ``1/B``).
        generator: random source of the tie noise when ``context`` is computed here.
        fused: all scales' warps, SSIMs and minima in one batched pass, with the target's SSIM
            statistics from the context and shifted-slice box means (default). ``False``: the
            reference formulation, one scale after the other with pooling box means. Both give
            the same loss up to float rounding (the summation order of the box means differs).
        compiled: with ``fused``, run the SSIM + L1 kernels (forward and backward) through
            ``torch.compile`` (several times faster on the CPU; a few seconds to compile once
            per process; eager with a warning where compiling fails). Same values up to float
            rounding.
        native: with ``fused``, the warp, the SSIM + L1 and the per-pixel minimum (forward and
            backward) in :mod:`covio.native`'s C kernels where they can take the images
            (float32 on the CPU, compiled at first use; else the torch kernels, chosen by
            ``compiled``): the fastest on the CPU, same values up to float rounding (default).

    Returns:
        :class:`LossTerms`.
    """
    b, h, w = batch.batch_size, batch.height, batch.width
    scales = depth_outputs.scales
    if len(disparities) != len(scales):
        raise ValueError(
            f"disparities: expected {len(scales)} scales {scales}, got {len(disparities)}"
        )
    if context is not None and len(context.targets) != len(scales):
        raise ValueError(
            f"context: prepared for {len(context.targets)} scales, the networks have {scales}"
        )
    for s, disp in zip(scales, disparities, strict=True):
        want = (b, 1, h // 2**s, w // 2**s)
        if tuple(disp.shape) != want:
            raise ValueError(f"disparities[scale {s}]: expected {want}, got {tuple(disp.shape)}")
    for name, value in (("axis_angle", axis_angle), ("translation", translation)):
        _check(name, value, f"({b}, 2, 3)", tuple(value.shape) == (b, 2, 3))
    if sample_weights is None:
        sample_weights = torch.full(
            (b,), 1.0 / b, dtype=batch.images.dtype, device=batch.images.device
        )
    _check("sample_weights", sample_weights, f"({b},)", tuple(sample_weights.shape) == (b,))
    dtype = batch.images.dtype  # float32 (float64 in gradient checks)
    disparities = [d.to(dtype) for d in disparities]
    axis_angle, translation = axis_angle.to(dtype), translation.to(dtype)
    if context is None:
        context = prepare_loss_context(
            batch, config, generator, depth_outputs=depth_outputs, fused=fused
        )

    transforms = torch.stack(
        [
            pose_vector_to_matrix(axis_angle[:, 0], translation[:, 0], invert=True),
            pose_vector_to_matrix(axis_angle[:, 1], translation[:, 1], invert=False),
        ],
        1,
    )  # (B, 2, 4, 4) T_source_target for sources (previous, next)
    sources = batch.images[:, [PREVIOUS, NEXT]]
    target = batch.images[:, CENTRE]
    pixel_mask = None if context.masks is None else context.masks[0]
    upsampled = [
        disp if s == 0 else F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False)
        for s, disp in zip(scales, disparities, strict=True)
    ]
    n = len(scales)
    if fused:
        per_scale_pr = _photometric_all_scales(
            upsampled,
            sources,
            target,
            transforms,
            batch.intrinsics,
            context,
            pixel_mask,
            config,
            depth_outputs,
            compiled,
            native,
        ).unbind(0)
    else:
        per_scale_pr = tuple(
            _photometric_one_scale(
                disp,
                sources,
                target,
                transforms,
                batch.intrinsics,
                context,
                pixel_mask,
                config,
                depth_outputs,
            )
            for disp in upsampled
        )
    per_scale_sm: list[Tensor] = []
    per_scale_total: list[Tensor] = []
    for index, (s, disp) in enumerate(zip(scales, disparities, strict=True)):
        sm = smoothness_loss(
            disp,
            context.targets[index],
            None if context.masks is None else context.masks[index],
            config.smoothness_mode,
        )
        per_scale_sm.append(sm)
        per_scale_total.append(per_scale_pr[index] + config.smoothness_weight / 2**s * sm)

    per_sample = torch.stack(per_scale_total, 0).sum(0) / n
    velocity = velocity_loss(translation, batch.distances_m, config.relative_velocity_floor_m)
    if config.velocity_weight > 0:
        per_sample = per_sample + config.velocity_weight * velocity
    if batch.rotations is not None:
        rotation = rotation_loss(axis_angle, batch.rotations.to(dtype))
    else:
        rotation = torch.zeros_like(velocity)
    if config.rotation_weight > 0:
        if batch.rotations is None:
            raise ValueError(
                "loss.rotation_weight > 0 (the gyro rotation term) needs the batch's rotations: "
                "the source has no gyro (TripletBatch.rotations is None)"
            )
        per_sample = per_sample + config.rotation_weight * rotation
    return LossTerms(
        total=(per_sample * sample_weights).sum(),
        per_sample=per_sample,
        photometric=torch.stack(per_scale_pr, 0).sum(0) / n,
        smoothness=torch.stack(per_scale_sm, 0).sum(0) / n,
        velocity=velocity,
        per_scale_photometric=list(per_scale_pr),
        rotation=rotation,
    )
