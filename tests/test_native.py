"""The native photometric kernel (:mod:`covio.native`): forward and backward against float64
autograd of the reference formulation (pooling box means, ``torch.cat`` + ``min``), ties, NaN,
threads, bad input, the compiler cache and the fallback where no compiler works; the learner
with it against the torch kernels."""

from __future__ import annotations

import copy
import os
import warnings
from pathlib import Path

import pytest
import torch

from covio import native
from covio.losses import _pairwise_reprojection, box_mean3
from helpers.online import assert_same_run_up_to_rounding, run_learner
from helpers.planar import planar_triplet, random_outputs

pytestmark = pytest.mark.skipif(
    not native.available(), reason=f"no native kernel here: {native.reason_unavailable()}"
)


def _reference(warped: torch.Tensor, target: torch.Tensor, identity, alpha: float = 0.85):
    """``cat([identity, reprojection(warped_s, target)], 2).min(2)``, the reference way."""
    n = warped.shape[0]
    losses = torch.stack(
        [_pairwise_reprojection(warped[k], target, alpha, fused=False) for k in range(n)]
    )  # (n, B, S, H, W)
    if identity is not None:
        losses = torch.cat([identity.expand(n, -1, -1, -1, -1), losses], 2)
    return losses.min(2).values


def _native(warped: torch.Tensor, target: torch.Tensor, identity, alpha: float = 0.85):
    return native.photometric_min(
        warped, target, box_mean3(target), box_mean3(target * target), identity, alpha
    )


@pytest.mark.parametrize(
    ("n", "b", "s", "c", "h", "w", "with_identity"),
    [(4, 3, 2, 3, 12, 20, True), (1, 2, 1, 1, 4, 4, False), (2, 1, 3, 3, 7, 9, True)],
)
def test_forward_and_backward_match_float64_autograd(n, b, s, c, h, w, with_identity):
    generator = torch.Generator().manual_seed(n * 100 + h)
    warped = torch.rand(n, b, s, c, h, w, generator=generator, dtype=torch.float64)
    target = torch.rand(b, c, h, w, generator=generator, dtype=torch.float64)
    # identity losses in the range of the warped ones, so that every candidate wins somewhere
    identity = (
        0.1 + 0.3 * torch.rand(b, 2, h, w, generator=generator, dtype=torch.float64)
        if with_identity
        else None
    )
    grad_out = torch.randn(n, b, h, w, generator=generator, dtype=torch.float64)

    ref_in = warped.clone().requires_grad_()
    expected = _reference(ref_in, target, identity)
    (expected_grad,) = torch.autograd.grad(expected, ref_in, grad_out)

    ours_in = warped.float().requires_grad_()
    got = _native(ours_in, target.float(), None if identity is None else identity.float())
    (got_grad,) = torch.autograd.grad(got, ours_in, grad_out.float())

    assert got.shape == (n, b, h, w) and got.dtype == torch.float32
    torch.testing.assert_close(got.double(), expected, rtol=0, atol=2e-6)
    scale = float(expected_grad.abs().max())
    assert scale > 0.01  # the gradient is not trivially zero
    torch.testing.assert_close(got_grad.double(), expected_grad, rtol=0, atol=2e-5 * scale)


def test_gradient_reaches_only_the_source_that_won():
    # A source far worse than the identity loss everywhere gets no gradient at all.
    torch.manual_seed(0)
    target = torch.rand(1, 3, 8, 8)
    good = target + 0.01 * torch.randn(1, 3, 8, 8)
    bad = 1 - target
    warped = torch.stack([good, bad], 1)[None].requires_grad_()  # (1, 1, 2, 3, 8, 8)
    identity = torch.full((1, 1, 8, 8), 0.2)
    out = _native(warped, target, identity)
    out.sum().backward()
    assert warped.grad[0, 0, 1].abs().max() == 0
    assert warped.grad[0, 0, 0].abs().max() > 0


def test_ties_go_to_the_first_candidate_and_nan_propagates():
    target = torch.rand(1, 3, 6, 6)
    same = target.clone()
    warped = torch.stack([same, same], 1)[None].requires_grad_()  # both sources: loss 0
    out = _native(warped, target, torch.zeros(1, 1, 6, 6))  # the identity: 0 too
    assert torch.equal(out, torch.zeros(1, 1, 6, 6))
    out.sum().backward()
    assert warped.grad.abs().max() == 0  # the identity (first) won every pixel

    broken = torch.stack([same, same], 1)[None].clone()
    broken[0, 0, 1, :, 2, 3] = float("nan")
    out = _native(broken, target, torch.ones(1, 1, 6, 6))
    expected = _reference(broken.double(), target.double(), torch.ones(1, 1, 6, 6).double())
    assert torch.equal(torch.isnan(out), torch.isnan(expected))
    assert torch.isnan(out).any()


def test_threads_give_the_same_values():
    generator = torch.Generator().manual_seed(3)
    warped = torch.rand(3, 2, 2, 3, 10, 12, generator=generator).requires_grad_()
    target = torch.rand(2, 3, 10, 12, generator=generator)
    identity = torch.rand(2, 2, 10, 12, generator=generator) * 0.4
    threads = torch.get_num_threads()
    results = []
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            out = _native(warped, target, identity)
            (grad,) = torch.autograd.grad(out.square().sum(), warped)
            results.append((out, grad))
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(results[0][0], results[1][0])
    assert torch.equal(results[0][1], results[1][1])


def test_bad_input_is_a_clear_error():
    warped = torch.rand(1, 1, 2, 3, 8, 8)
    target = torch.rand(1, 3, 8, 8)
    stats = (box_mean3(target), box_mean3(target * target))
    with pytest.raises(ValueError, match=r"warped: expected \(n, B, S, C, H, W\)"):
        native.photometric_min(warped[0], target, *stats, None)
    with pytest.raises(ValueError, match="target_mean: expected shape"):
        native.photometric_min(warped, target, stats[0][:, :1], stats[1], None)
    with pytest.raises(ValueError, match="identity: expected shape"):
        native.photometric_min(warped, target, *stats, torch.rand(1, 2, 8, 7))
    with pytest.raises(ValueError, match="warped: expected float32 on the CPU"):
        native.photometric_min(warped.double(), target, *stats, None)
    small = torch.rand(1, 1, 1, 3, 3, 8)
    t = torch.rand(1, 3, 3, 8)
    with pytest.raises(ValueError, match="at least 4×4"):
        native.photometric_min(small, t, t, t, None)
    assert not native.usable(small) and native.usable(warped)
    assert not native.usable(warped.double())


@pytest.fixture
def fresh_state(monkeypatch):
    """covio.native with no library loaded yet (restored afterwards)."""
    saved = dict(native._state)
    native._state.clear()
    yield
    native._state.clear()
    native._state.update(saved)


def test_compiled_once_into_the_cache_folder(fresh_state, monkeypatch, tmp_path: Path):
    monkeypatch.setenv("COVIO_CACHE_DIR", str(tmp_path))
    assert native.available()
    built = list((tmp_path / "kernels").glob("photometric-*.so"))
    assert len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    native._state.clear()
    assert native.available()  # loads the cached file: nothing recompiled
    assert [p.stat().st_mtime_ns for p in (tmp_path / "kernels").glob("*.so")] == [stamp]
    assert not [p for p in (tmp_path / "kernels").iterdir() if p.suffix != ".so"]  # no temp files


def test_without_a_compiler_the_loss_falls_back_with_one_warning(
    fresh_state, monkeypatch, tmp_path: Path
):
    from covio.batch import TripletBatch
    from covio.losses import LossConfig, self_supervised_loss
    from covio.models.bundle import DepthOutputs

    batch, _, _ = planar_triplet(16, 32)
    batch = TripletBatch.collate([batch, batch])
    depth = DepthOutputs(scales=(0, 1, 2))
    disps, aa, t = random_outputs(batch, depth.scales, seed=5)

    def loss(native_on: bool) -> torch.Tensor:
        return self_supervised_loss(
            batch,
            disps,
            aa,
            t,
            LossConfig(),
            depth_outputs=depth,
            generator=torch.Generator().manual_seed(1),
            native=native_on,
        ).per_sample

    with_kernel = loss(True)
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    native._state.clear()
    with pytest.warns(RuntimeWarning, match="the loss runs its torch kernels"):
        fallback = loss(True)
    torch.testing.assert_close(fallback, loss(False), rtol=0, atol=0)
    torch.testing.assert_close(with_kernel, fallback, rtol=1e-5, atol=1e-7)


def test_unavailable_reasons(fresh_state, monkeypatch, tmp_path: Path):
    monkeypatch.setenv("COVIO_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        assert not native.available()
    assert "no-such-cc" in native.reason_unavailable()
    native._state.clear()
    monkeypatch.delenv("CC")
    monkeypatch.setenv("COVIO_NATIVE", "0")
    with pytest.warns(RuntimeWarning, match="COVIO_NATIVE=0"):
        assert not native.available()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the warning comes once per process
        assert not native.available()
    assert os.environ["COVIO_NATIVE"] == "0"
    native._state.clear()
    monkeypatch.delenv("COVIO_NATIVE")
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\necho 'this compiler is broken' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    with pytest.warns(RuntimeWarning, match="this compiler is broken"):
        assert not native.available()


@pytest.mark.heavy
def test_learner_with_the_native_kernel_equals_the_torch_kernels(monkeypatch):
    from covio.models.bundle import ModelConfig, Networks
    from covio.online import OnlineConfig
    from covio.replay import ReplayConfig
    from covio.synth import SyntheticSequence

    torch.manual_seed(0)
    networks = Networks(ModelConfig(height=64, width=64, backbone="tiny"))
    seq = SyntheticSequence("forest_road", frames=6, height=64, width=64, seed=1)
    frames = [seq[i] for i in range(len(seq))]
    outputs = []
    calls = {"warp": 0, "photometric": 0}

    def counted(name, function):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return function(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(native, "warp_sources", counted("warp", native.warp_sources))
    monkeypatch.setattr(native, "photometric_min", counted("photometric", native.photometric_min))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for on in (True, False):
            nets = copy.deepcopy(networks)
            config = OnlineConfig(
                update_cycles=2, replay=ReplayConfig(threshold=1.01), native_loss=on
            )
            _, results = run_learner(nets, frames, config)
            outputs.append((nets.state_dict(), [r.pose for r in results], results))
            if on:  # the kernels ran: once per forward pass (4 adapted frames × 2 cycles)
                assert calls["warp"] == calls["photometric"] >= 8
                seen = dict(calls)
        assert calls == seen  # and not at all with native_loss=False
    finally:
        torch.set_num_threads(threads)
    assert max(r.replay_samples for r in outputs[0][2]) == 2
    assert_same_run_up_to_rounding(outputs[0], outputs[1], networks.state_dict())


def _camera(b: int, s: int, h: int, w: int, dtype: torch.dtype, seed: int):
    """Intrinsics with a non-integer principal point and random small motions (a generic
    camera: no pixel lands exactly on a kink of the bilinear interpolation)."""
    from covio.geometry import pixel_grid, pose_vector_to_matrix

    g = torch.Generator().manual_seed(seed)
    k = torch.tensor([[0.6 * w, 0, w / 2 + 0.37], [0, 0.61 * w, h / 2 - 0.21], [0, 0, 1.0]])
    k = k.to(dtype).expand(b, 3, 3).contiguous()
    rays = torch.linalg.inv(k) @ pixel_grid(h, w, dtype=dtype)
    axis_angle = 0.02 * torch.randn(b * s, 3, generator=g, dtype=dtype)
    translation = torch.tensor([0.05, 0.02, 0.4], dtype=dtype) * torch.randn(
        b * s, 3, generator=g, dtype=dtype
    )
    transforms = pose_vector_to_matrix(axis_angle, translation).reshape(b, s, 4, 4)
    return k, rays, transforms


@pytest.mark.parametrize(("n", "b", "s", "c", "h", "w"), [(3, 2, 2, 3, 16, 24), (1, 1, 1, 1, 5, 7)])
def test_warp_matches_float64_autograd_of_the_torch_warp(n, b, s, c, h, w):
    from covio.losses import warp_sources

    g = torch.Generator().manual_seed(h)
    k, rays, transforms = _camera(b, s, h, w, torch.float64, seed=w)
    sources = torch.rand(b, s, c, h, w, generator=g, dtype=torch.float64)
    depth = 1 + 10 * torch.rand(n * b, 1, h, w, generator=g, dtype=torch.float64)
    grad_out = torch.randn(n, b, s, c, h, w, generator=g, dtype=torch.float64)

    d, t = depth.clone().requires_grad_(), transforms.clone().requires_grad_()
    expected = warp_sources(
        sources.repeat(n, 1, 1, 1, 1),
        d,
        t.repeat(n, 1, 1, 1),
        k.repeat(n, 1, 1),
        rays.repeat(n, 1, 1),
    ).reshape(n, b, s, c, h, w)
    grads = torch.autograd.grad(expected, (d, t), grad_out)

    d32, t32 = depth.float().requires_grad_(), transforms.float().requires_grad_()
    projection = k.float()[:, None] @ t32[:, :, :3, :]
    got = native.warp_sources(sources.float(), d32, projection, rays.float())
    ours = torch.autograd.grad(got, (d32, t32), grad_out.float())

    torch.testing.assert_close(got.double(), expected, rtol=0, atol=1e-5)
    for mine, theirs in zip(ours, grads, strict=True):
        scale = float(theirs.abs().max())
        assert scale > 0.01
        torch.testing.assert_close(mine.double(), theirs, rtol=0, atol=1e-5 * scale)


def test_warp_of_non_finite_depth_samples_the_border_and_passes_no_gradient():
    from covio.losses import warp_sources

    k, rays, transforms = _camera(1, 1, 6, 8, torch.float32, seed=1)
    sources = torch.rand(1, 1, 3, 6, 8)
    depth = torch.full((1, 1, 6, 8), 4.0)
    depth[0, 0, 2, 3], depth[0, 0, 4, 5] = float("inf"), float("nan")
    d = depth.clone().requires_grad_()
    got = native.warp_sources(sources, d, k[:, None] @ transforms[:, :, :3, :], rays)
    expected = warp_sources(sources, depth, transforms, k, rays)
    torch.testing.assert_close(got[0], expected, equal_nan=True)
    got.sum().backward()
    assert d.grad[0, 0, 2, 3] == 0 and d.grad[0, 0, 4, 5] == 0


def test_warp_bad_input_is_a_clear_error():
    k, rays, transforms = _camera(1, 2, 6, 8, torch.float32, seed=1)
    sources, depth = torch.rand(1, 2, 3, 6, 8), torch.rand(2, 1, 6, 8)
    projection = k[:, None] @ transforms[:, :, :3, :]
    with pytest.raises(ValueError, match=r"depth: expected \(n·1, 1, 6, 8\)"):
        native.warp_sources(sources, depth[:, :, :5], projection, rays)
    with pytest.raises(ValueError, match=r"projection: expected \(1, 2, 3, 4\)"):
        native.warp_sources(sources, depth, projection[:, :1], rays)
    with pytest.raises(ValueError, match=r"rays: expected \(1, 3, 48\)"):
        native.warp_sources(sources, depth, projection, rays[..., :40])
    with pytest.raises(ValueError, match="depth: expected float32"):
        native.warp_sources(sources, depth.double(), projection, rays)
