"""Undistortion, Bayer demosaicing, sequence wrappers and the `covio data` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from covio.data import Distortion, FrameList, Imu, Resized, Subset, Undistorter
from covio.data.bayer import demosaic_bilinear
from covio.data.frame import DataError, Frame
from covio.data.transforms import Cropped, bottom_crop, crop_to_aspect
from covio.data.undistort import distort_normalized

K = np.array([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])


def test_radtan_matches_hand_computed_point() -> None:
    d = Distortion("radial-tangential", (-0.2, 0.05, 0.001, -0.002))
    x, y = np.array([0.3]), np.array([-0.1])
    r2 = 0.1
    radial = 1 - 0.2 * r2 + 0.05 * r2**2
    xd = 0.3 * radial + 2 * 0.001 * 0.3 * -0.1 + -0.002 * (r2 + 2 * 0.09)
    yd = -0.1 * radial + 0.001 * (r2 + 2 * 0.01) + 2 * -0.002 * 0.3 * -0.1
    got = distort_normalized(x, y, d)
    np.testing.assert_allclose([got[0][0], got[1][0]], [xd, yd])
    eq = Distortion("equidistant", (0.1, 0.0, 0.0, 0.0))
    theta = np.arctan(0.5)
    got = distort_normalized(np.array([0.5]), np.array([0.0]), eq)
    np.testing.assert_allclose(got[0][0], theta * (1 + 0.1 * theta**2))
    with pytest.raises(DataError, match="unsupported distortion"):
        Distortion("kannala-foo", (0.0,))


def test_undistortion_straightens_a_distorted_line() -> None:
    """Render a vertical line through a distorting lens; undistortion makes it straight."""
    d = Distortion("radtan", (-0.3, 0.08, 0.0, 0.0))
    H, W = 96, 128
    # Distorted image of the straight line x = 0.4 (normalised): mark every source pixel whose
    # undistorted ray is on the line, via the forward model on a fine grid.
    image = np.zeros((H, W), np.uint8)
    ys = np.linspace(-0.5, 0.5, 2000)
    xd, yd = distort_normalized(np.full_like(ys, 0.4), ys, d)
    u = np.rint(K[0, 0] * xd + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * yd + K[1, 2]).astype(int)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    image[v[ok], u[ok]] = 255
    assert np.ptp(u[ok]) >= 3  # visibly curved before
    undistorter = Undistorter.from_distortion(K, d, (H, W))
    out = undistorter(image)
    cols = [np.argmax(out[row]) for row in range(10, 86) if out[row].max() > 100]
    assert len(cols) > 50
    assert np.ptp(cols) <= 1 and abs(np.median(cols) - (K[0, 2] + 40)) <= 1


def test_remap_identity_and_shift() -> None:
    image = np.arange(12, dtype=np.uint8).reshape(3, 4)
    v, u = np.mgrid[0:3, 0:4].astype(float)
    same = Undistorter(u, v, (3, 4), np.eye(3))
    np.testing.assert_array_equal(same(image), image)
    half = Undistorter(u + 0.5, v, (3, 4), np.eye(3))
    np.testing.assert_allclose(half(image.astype(np.float32))[:, :3], image[:, :3] + 0.5)


def test_demosaic_recovers_flat_colours() -> None:
    for pattern, colours in (("gbrg", "gbrg"), ("rggb", "rggb"), ("bggr", "bggr")):
        value = {"r": 200, "g": 120, "b": 40}
        raw = np.zeros((6, 8), np.uint8)
        for position, letter in enumerate(colours):
            raw[position // 2 :: 2, position % 2 :: 2] = value[letter]
        rgb = demosaic_bilinear(raw, pattern)
        np.testing.assert_array_equal(rgb[..., 0], 200)
        np.testing.assert_array_equal(rgb[..., 1], 120)
        np.testing.assert_array_equal(rgb[..., 2], 40)


def _frames(n: int = 4) -> FrameList:
    frames = [
        Frame(
            image=np.full((40, 100, 3), k, np.uint8),
            timestamp_s=0.1 * k,
            intrinsics=np.array([[50.0, 0.0, 49.5], [0.0, 50.0, 19.5], [0.0, 0.0, 1.0]]),
            imu=Imu.constant_speed(0.1 * k, 3.0),
        )
        for k in range(n)
    ]
    return FrameList(frames, name="toy", domain="toy")


def test_wrappers() -> None:
    seq = _frames()
    resized = Resized(seq, 20, 50)
    frame = resized[1]
    assert frame.image.shape == (20, 50, 3) and resized.name == "toy" and len(resized) == 4
    np.testing.assert_allclose(frame.intrinsics[0], [25.0, 0.0, 24.5])
    cropped = Resized(seq, 20, 20, crop=crop_to_aspect(20, 20))
    np.testing.assert_allclose(cropped[0].intrinsics[0, 2], 9.5)  # centre stays central
    bottom = Cropped(seq, bottom_crop(0.25))
    assert bottom[0].image.shape == (30, 100, 3) and bottom[0].intrinsics[1, 2] == 19.5
    sub = Subset(seq, [1, 3])
    np.testing.assert_allclose(sub.timestamps_s, [0.1, 0.3])
    assert sub[1].image[0, 0, 0] == 3
    with pytest.raises(DataError, match="out of range"):
        Subset(seq, [7])


def _kitti_like(root: Path, n: int = 6) -> None:
    seq_dir = root / "sequences" / "00"
    (seq_dir / "image_2").mkdir(parents=True)
    for k in range(n):
        Image.fromarray(np.full((10, 30, 3), k, np.uint8)).save(
            seq_dir / "image_2" / f"{k:06d}.png"
        )
    P = "20 0 14.5 0 0 20 4.5 0 0 0 1 0"
    (seq_dir / "calib.txt").write_text(f"P0: {P}\nP2: {P}\n")
    (root / "poses").mkdir()
    (root / "poses" / "00.txt").write_text(
        "".join(f"1 0 0 0 0 1 0 0 0 0 1 {k}\n" for k in range(n))
    )


def test_cli_data_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from covio.cli import data as data_cli

    parser = argparse.ArgumentParser()
    data_cli.register(parser.add_subparsers(dest="command"))
    _kitti_like(tmp_path)
    args = parser.parse_args(["data", "info", str(tmp_path)])
    assert args.func(args) == 1
    assert "nominal_rate_hz=10" in capsys.readouterr().out
    args = parser.parse_args(
        ["data", "info", str(tmp_path), "--nominal-rate-hz", "10", "--speed-from-poses", "--json"]
    )
    with pytest.warns(UserWarning, match="ground-truth poses"):
        assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    info = report["sequences"][0]
    assert (
        report["format"] == "kitti" and info["frames"] == 6 and info["rate_hz"] == pytest.approx(10)
    )
    assert info["imu"] == "speed from ground-truth poses" and info["poses"] == 6
