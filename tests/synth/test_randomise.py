"""Domain randomisation: each effect is deterministic by seed and does what the docstring says."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from PIL import Image

from covio.synth import SyntheticSequence, load_domain, synthetic_intrinsics
from covio.synth.randomise import (
    CameraRandomisation,
    DomainRandomisation,
    ImageParams,
    LayoutRandomisation,
    LookRandomisation,
    Randomisation,
    apply_image_params,
    draw_image_params,
    greyscale,
    preset,
    randomise_camera,
    randomise_image,
    randomise_layout,
    randomise_look,
)

H, W = 64, 192
OFF = Randomisation()


def _image(seed: int = 0) -> np.ndarray:
    """A smooth image with some texture, well inside (0, 255)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    base = 60 + 50 * np.sin(u / 9.0)[..., None] + 30 * np.cos(v / 7.0)[..., None]
    image = base + rng.normal(0, 10, (H, W, 3)) + np.array([0, 15, -10])
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def _only(**fields: Any) -> Randomisation:
    return dataclasses.replace(OFF, **fields)


def test_deterministic_by_seed() -> None:
    config = preset("photometric").image
    assert config is not None
    image = _image()
    a = randomise_image(image, config, np.random.default_rng(3))
    b = randomise_image(image, config, np.random.default_rng(3))
    c = randomise_image(image, config, np.random.default_rng(4))
    assert a.dtype == np.uint8 and a.shape == image.shape
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_all_switches_off_is_identity() -> None:
    image = _image()
    out = randomise_image(image, OFF, np.random.default_rng(0))
    assert np.array_equal(out, image) and out is not image
    assert not OFF.enabled and not DomainRandomisation().enabled


@pytest.mark.parametrize(
    "switch",
    ["exposure", "gamma", "white_balance", "noise", "blur", "vignetting", "greyscale"],
)
def test_each_switch_changes_only_its_effect(switch: str) -> None:
    full = preset("photometric").image
    assert full is not None
    off = (
        dataclasses.replace(full, greyscale_probability=0.0)
        if switch == "greyscale"
        else dataclasses.replace(full, **{switch: False})  # type: ignore[arg-type]
    )
    a, b = (
        draw_image_params(full, np.random.default_rng(5)),
        draw_image_params(off, np.random.default_rng(5)),
    )
    neutral = ImageParams()
    names = {
        "white_balance": ["gains"],
        "noise": ["noise_std", "shot_gain"],
        "blur": ["blur_sigma"],
        "greyscale": ["grey"],
    }.get(switch, [switch])
    for f in dataclasses.fields(ImageParams):
        if f.name in names:
            assert getattr(b, f.name) == getattr(neutral, f.name)
        else:  # the other effects keep their draws
            assert getattr(b, f.name) == getattr(a, f.name), f.name
    alone = _only(**({"greyscale_probability": 1.0} if switch == "greyscale" else {switch: True}))
    image = _image()
    assert not np.array_equal(randomise_image(image, alone, np.random.default_rng(1)), image)


def test_greyscale_is_pillow_luma_in_three_channels() -> None:
    image = _image()
    grey = randomise_image(image, _only(greyscale_probability=1.0), np.random.default_rng(0))
    assert np.array_equal(grey[..., 0], grey[..., 1]) and np.array_equal(grey[..., 1], grey[..., 2])
    # The documented rule, and bit-equal to what a reader does with a grey file.
    r, g, b = (image[..., c].astype(np.int64) for c in range(3))
    assert np.array_equal(grey[..., 0], (19595 * r + 38470 * g + 7471 * b + 32768) >> 16)
    via_file = np.asarray(Image.fromarray(image).convert("L").convert("RGB"))
    assert np.array_equal(grey, via_file)
    assert np.array_equal(greyscale(grey), grey)
    # Noise keeps a grey frame grey.
    noisy = randomise_image(
        image, _only(greyscale_probability=1.0, noise=True), np.random.default_rng(0)
    )
    assert np.array_equal(noisy[..., 0], noisy[..., 2]) and not np.array_equal(noisy, grey)


def test_greyscale_probability_is_a_per_image_coin() -> None:
    config = _only(greyscale_probability=0.5)
    greys = [draw_image_params(config, np.random.default_rng(s)).grey for s in range(400)]
    assert 0.4 < np.mean(greys) < 0.6


def test_exposure_scales_the_mean() -> None:
    image = _image()
    out = apply_image_params(image, ImageParams(exposure=1.3))
    assert out.max() < 255  # no clipping in this image
    expected = np.clip(np.rint(image.astype(np.float64) * 1.3), 0, 255)
    assert np.abs(out.astype(np.float64) - expected).max() <= 1
    assert out.mean() == pytest.approx(1.3 * image.mean(), abs=0.5)
    drawn = draw_image_params(
        _only(exposure=True, exposure_range=(0.5, 2.0)), np.random.default_rng(2)
    )
    assert 0.5 <= drawn.exposure <= 2.0 and drawn.gamma == 1.0


def test_gamma_fixes_black_and_white_and_maps_the_midpoint() -> None:
    image = np.zeros((4, 6, 3), np.uint8)
    image[1] = 255
    image[2] = 128
    out = apply_image_params(image, ImageParams(gamma=1.6))
    assert np.all(out[0] == 0) and np.all(out[1] == 255)
    assert np.all(out[2] == round(255 * (128 / 255) ** 1.6))


def test_white_balance_scales_each_channel() -> None:
    image = _image()
    gains = (0.9, 1.0, 1.12)
    out = apply_image_params(image, ImageParams(gains=gains))
    for c, g in enumerate(gains):
        assert out[..., c].mean() == pytest.approx(g * image[..., c].mean(), abs=0.5)


def test_noise_std_on_a_flat_image() -> None:
    flat = np.full((128, 256, 3), 100, np.uint8)
    out = apply_image_params(flat, ImageParams(noise_std=4.0), np.random.default_rng(0))
    assert out.astype(np.float64).std() == pytest.approx(np.sqrt(4.0**2 + 1 / 12), rel=0.03)
    assert out.mean() == pytest.approx(100, abs=0.1)
    shot = apply_image_params(
        flat, ImageParams(noise_std=1.0, shot_gain=0.25), np.random.default_rng(0)
    )
    # variance s² + k·I = 1 + 25, plus the rounding's 1/12
    assert shot.astype(np.float64).std() == pytest.approx(np.sqrt(26 + 1 / 12), rel=0.03)
    with pytest.raises(ValueError, match="noise_rng"):
        apply_image_params(flat, ImageParams(noise_std=1.0))


def _high_frequency_energy(image: np.ndarray) -> float:
    x = image.astype(np.float64)
    return float(np.mean(np.diff(x, axis=0) ** 2) + np.mean(np.diff(x, axis=1) ** 2))


def test_blur_removes_high_frequencies_and_keeps_the_mean() -> None:
    image = _image()
    out = apply_image_params(image, ImageParams(blur_sigma=1.5))
    assert _high_frequency_energy(out) < 0.3 * _high_frequency_energy(image)
    assert out.mean() == pytest.approx(image.mean(), abs=0.5)
    flat = np.full((H, W, 3), 77, np.uint8)
    assert np.array_equal(apply_image_params(flat, ImageParams(blur_sigma=2.0)), flat)
    tiny = apply_image_params(image, ImageParams(blur_sigma=0.05))  # below 0.1: no blur
    assert np.array_equal(tiny, image)


def test_vignetting_darkens_the_corners_by_the_documented_factor() -> None:
    flat = np.full((65, 193, 3), 200, np.uint8)  # odd size: a pixel at the exact centre
    out = apply_image_params(flat, ImageParams(vignetting=0.3))
    assert np.all(out[32, 96] == 200)
    for y, x in ((0, 0), (0, 192), (64, 0), (64, 192)):
        assert np.all(out[y, x] == round(200 * 0.7))
    # Halfway to a corner (r = 1/2): the factor is 1 - 0.3 / 4.
    assert np.all(out[16, 48] == round(200 * (1 - 0.3 * 0.25)))
    assert out[0, 96, 0] > out[0, 0, 0]


def test_ranges_are_validated() -> None:
    with pytest.raises(ValueError, match="exposure_range"):
        Randomisation(exposure_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="greyscale_probability"):
        Randomisation(greyscale_probability=1.5)
    with pytest.raises(ValueError, match="unknown randomisation preset"):
        preset("strong")


def test_camera_draws_within_ranges_and_by_seed() -> None:
    domain = load_domain("sunny_city")
    config = CameraRandomisation()
    cams = [randomise_camera(domain, config, s).camera for s in range(30)]
    for cam in cams:
        assert config.height_m_range[0] <= cam.height_m <= config.height_m_range[1]
        assert config.pitch_deg_range[0] <= cam.pitch_deg <= config.pitch_deg_range[1]
        assert config.hfov_deg_range[0] <= cam.hfov_deg <= config.hfov_deg_range[1]
        assert cam.rate_hz == domain.camera.rate_hz
    assert randomise_camera(domain, config, 7) == randomise_camera(domain, config, 7)
    assert len({c.hfov_deg for c in cams}) == 30
    only_fov = randomise_camera(domain, CameraRandomisation(height=False, pitch=False), 7).camera
    assert only_fov.height_m == domain.camera.height_m and only_fov.pitch_deg == 0.0
    assert only_fov.hfov_deg == randomise_camera(domain, config, 7).camera.hfov_deg


def test_randomised_sequence_renders_with_the_drawn_camera() -> None:
    plain = SyntheticSequence("sunny_city", frames=6, height=32, width=96, seed=2)
    full = preset("full")
    a = SyntheticSequence("sunny_city", frames=6, height=32, width=96, seed=2, randomisation=full)
    b = SyntheticSequence("sunny_city", frames=6, height=32, width=96, seed=2, randomisation=full)
    cam = a.config.camera
    assert cam != plain.config.camera
    np.testing.assert_allclose(a.intrinsics, synthetic_intrinsics(32, 96, cam.hfov_deg))
    assert a.intrinsics[0, 0] != plain.intrinsics[0, 0]
    assert np.array_equal(a[3].image, b[3].image)
    assert not np.array_equal(a[3].image, plain[3].image)
    # Pitch in the poses (looking up: the optical axis points to -y), IMU gravity follows.
    pose = a.poses[0]
    wobble = plain.poses[0]
    assert pose[:3, 3] == pytest.approx(wobble[:3, 3])
    assert a.metadata()["randomisation"]["name"] == "full"  # type: ignore[index]
    assert "randomisation" not in plain.metadata()
    # The camera alone leaves the photometry to the renderer: a grey coin never flips.
    camera_only = SyntheticSequence(
        "sunny_city", 6, 32, 96, 2, randomisation=DomainRandomisation(camera=CameraRandomisation())
    )
    assert camera_only.config == a.config


def test_static_pitch_tilts_the_optical_axis() -> None:
    domain = load_domain("sunny_city")
    camera = domain.camera.model_copy(update={"pitch_deg": 5.0})
    trajectory = domain.trajectory.model_copy(update={"pitch_wobble_deg": 0.0})
    tilted = domain.model_copy(update={"camera": camera, "trajectory": trajectory})
    level = domain.model_copy(update={"trajectory": trajectory})
    up = SyntheticSequence(tilted, frames=3, height=16, width=48, seed=0).poses[0]
    flat = SyntheticSequence(level, frames=3, height=16, width=48, seed=0).poses[0]
    assert flat[1, 2] == pytest.approx(0.0, abs=1e-12)
    assert up[1, 2] == pytest.approx(-np.sin(np.deg2rad(5.0)), abs=1e-9)  # y is down


def test_cli_synth_randomise_writes_randomised_frames(tmp_path) -> None:
    import argparse

    from covio.cli import synth as synth_cli
    from covio.data import KittiSequence

    parser = argparse.ArgumentParser()
    synth_cli.register(parser.add_subparsers(dest="command"))
    argv = ["synth", "--frames", "4", "--height", "32", "--width", "96", "--seed", "1"]
    argv += ["--out", str(tmp_path), "--no-progress", "--randomise", "full"]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    direct = SyntheticSequence("sunny_city", 4, 32, 96, 1, randomisation=preset("full"))
    back = KittiSequence(tmp_path, "00")
    np.testing.assert_array_equal(back[2].image, direct[2].image)
    np.testing.assert_allclose(back[2].intrinsics, direct.intrinsics, rtol=1e-6)
    assert "randomisation" in (tmp_path / "sequences" / "00" / "covio.yaml").read_text()


def _lateral(domain) -> list[float]:
    return [
        domain.road.width_m,
        domain.road.lane_offset_m,
        domain.road.verge_width_m,
        *domain.buildings.setback_m,
        *domain.walls.setback_m,
        *domain.trees.setback_m,
        *domain.boulders.setback_m,
        domain.poles.offset_m,
    ]


def test_layout_scales_every_lateral_distance_by_one_factor_drawn_from_the_seed() -> None:
    domain = load_domain("sunny_city")
    config = LayoutRandomisation()
    factors = []
    for seed in range(30):
        drawn = randomise_layout(domain, config, seed)
        f = drawn.road.width_m / domain.road.width_m
        factors.append(f)
        assert config.lateral_scale_range[0] <= f <= config.lateral_scale_range[1]
        np.testing.assert_allclose(_lateral(drawn), np.array(_lateral(domain)) * f, rtol=1e-12)
        # Only lateral distances: heights, lengths, the camera and the look stay.
        assert drawn.buildings.height_m == domain.buildings.height_m
        assert drawn.buildings.length_m == domain.buildings.length_m
        assert drawn.camera == domain.camera and drawn.lighting == domain.lighting
        assert drawn.road.asphalt == domain.road.asphalt
        # The draw is u = default_rng([seed, 6]).random(), mapped onto the range.
        u = np.random.default_rng([seed, 6]).random()
        assert f == pytest.approx(0.6 + 0.7 * u, rel=1e-12)
    assert randomise_layout(domain, config, 7) == randomise_layout(domain, config, 7)
    assert len(set(factors)) == 30


def test_layout_ranges_are_validated() -> None:
    with pytest.raises(ValueError, match="lateral_scale_range"):
        LayoutRandomisation(lateral_scale_range=(1.3, 0.6))
    with pytest.raises(ValueError, match="lateral_scale_range"):
        LayoutRandomisation(lateral_scale_range=(0.0, 1.0))
    # A factor that would leave no road fails with the field's name.
    with pytest.raises(ValueError, match="width_m"):
        randomise_layout(load_domain("sunny_city"), LayoutRandomisation((0.1, 0.1)), 0)


def test_a_narrower_layout_brings_the_scene_nearer_and_factor_one_changes_nothing() -> None:
    def sequence(f: float | None) -> SyntheticSequence:
        layout = None if f is None else DomainRandomisation(layout=LayoutRandomisation((f, f)))
        return SyntheticSequence("sunny_city", 4, 32, 96, seed=3, randomisation=layout)

    plain, same, narrow = sequence(None), sequence(1.0), sequence(0.6)
    assert np.array_equal(same[2].image, plain[2].image)
    assert not np.array_equal(narrow[2].image, plain[2].image)
    # The side columns (buildings) are nearer: depth from the renderer's ground truth.
    sides = np.r_[0:12, 84:96]
    near = np.median(np.asarray(narrow[2].depth)[:, sides])
    far = np.median(np.asarray(plain[2].depth)[:, sides])
    assert near < 0.85 * far
    assert narrow.metadata()["randomisation"]["layout"] == {"lateral_scale_range": (0.6, 0.6)}


def test_full_layout_preset_keeps_full_s_camera_and_adds_the_layout() -> None:
    full = SyntheticSequence("desert_road", 3, 32, 96, seed=4, randomisation=preset("full"))
    both = SyntheticSequence("desert_road", 3, 32, 96, seed=4, randomisation=preset("full-layout"))
    assert both.config.camera == full.config.camera
    f = both.config.road.width_m / full.config.road.width_m
    assert f != 1.0
    assert randomise_layout(full.config, LayoutRandomisation(), 4) == both.config


def _fixed_look(**ranges: Any) -> LookRandomisation:
    """A look whose every range is one value (neutral unless given), so results are by hand."""
    neutral: dict[str, Any] = {
        name: (1.0, 1.0)
        for name in (
            "colour_gain_range",
            "brightness_range",
            "variation_scale_range",
            "texture_scale_range",
            "sun_scale_range",
            "ambient_scale_range",
            "fog_scale_range",
            "sky_gain_range",
        )
    }
    neutral["extra_content_probability"] = 0.0
    return LookRandomisation(**{**neutral, **ranges})


def test_look_with_fixed_ranges_changes_colours_light_and_sky_as_stated() -> None:
    domain = load_domain("sunny_city")
    look = _fixed_look(
        colour_gain_range=(1.5, 1.5),
        brightness_range=(2.0, 2.0),
        variation_scale_range=(3.0, 3.0),
        texture_scale_range=(0.5, 0.5),
        sun_elevation_deg_range=(20.0, 20.0),
        sun_scale_range=(0.5, 0.5),
        ambient_scale_range=(2.0, 2.0),
        fog_scale_range=(0.25, 0.25),
        sky_gain_range=(0.5, 0.5),
        cloudiness_range=(0.6, 0.6),
    )
    drawn = randomise_look(domain, look, 3)
    a, b = domain.road.asphalt, drawn.road.asphalt
    # colour x 1.5 (gain) x 2 (brightness) = x 3, clipped to 1.
    np.testing.assert_allclose(b.color, np.minimum(np.array(a.color) * 3.0, 1.0), rtol=1e-12)
    assert b.color2 is not None and a.color2 is not None
    np.testing.assert_allclose(b.color2, np.array(a.color2) * 3.0, rtol=1e-12)
    assert b.variation == pytest.approx(min(1.0, 3 * a.variation))
    assert b.scale_m == pytest.approx(a.scale_m / 2)
    wall = domain.buildings.materials[0]
    assert drawn.buildings.materials[0].pattern_color == pytest.approx(
        tuple(min(1.0, 3 * c) for c in wall.pattern_color)
    )
    assert drawn.lighting.sun_elevation_deg == pytest.approx(20.0)
    assert 0.0 <= drawn.lighting.sun_azimuth_deg < 360.0
    assert drawn.lighting.sun_intensity == pytest.approx(domain.lighting.sun_intensity / 2)
    assert drawn.lighting.ambient == pytest.approx(domain.lighting.ambient * 2)
    assert drawn.lighting.fog_distance_m == pytest.approx(domain.lighting.fog_distance_m / 4)
    assert drawn.sky.zenith_color == pytest.approx(tuple(c / 2 for c in domain.sky.zenith_color))
    assert drawn.lighting.fog_color == pytest.approx(
        tuple(c / 2 for c in domain.lighting.fog_color)
    )
    assert drawn.sky.cloudiness == pytest.approx(0.6)
    # The geometry stays: a look is not a layout.
    assert drawn.road.width_m == domain.road.width_m and drawn.camera == domain.camera
    assert drawn.buildings.setback_m == domain.buildings.setback_m


def test_look_adds_the_roadside_content_a_domain_lacks_and_keeps_what_it_has() -> None:
    desert = load_domain("desert_road")  # boulders, no trees, no walls
    every = randomise_look(
        desert, _fixed_look(extra_content_probability=1.0, extra_density_per_100m=(5.0, 5.0)), 0
    )
    assert every.trees.per_100m == 5.0 and every.walls.enabled
    assert every.trees.foliage is not None and every.walls.material is not None
    assert every.boulders == desert.boulders  # it had boulders: kept (neutral gains)
    never = randomise_look(desert, _fixed_look(), 0)
    assert never.trees.per_100m == 0 and not never.walls.enabled
    # With the neutral ranges nothing but the light's direction and clouds change.
    assert never.road == desert.road and never.boulders == desert.boulders


def test_look_is_drawn_from_the_seed_and_spreads_the_materials() -> None:
    domain, look = load_domain("sunny_city"), LookRandomisation()
    assert randomise_look(domain, look, 5) == randomise_look(domain, look, 5)
    ratios = []
    for seed in range(40):
        drawn = randomise_look(domain, look, seed)
        ratio = np.array(drawn.road.asphalt.color) / np.array(domain.road.asphalt.color)
        lo = look.colour_gain_range[0] * look.brightness_range[0]
        hi = look.colour_gain_range[1] * look.brightness_range[1]
        assert np.all(ratio >= lo - 1e-9) and np.all(ratio <= hi + 1e-9)
        ratios.append(ratio)
    spread = np.array(ratios)
    assert spread.min() < 0.6 and spread.max() > 1.6  # the range is used, not a corner of it
    # Channels are drawn apart: the asphalt's grey gets tinted.
    assert np.mean(np.ptp(spread, axis=1)) > 0.1


def test_look_ranges_are_validated() -> None:
    with pytest.raises(ValueError, match="brightness_range"):
        LookRandomisation(brightness_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="sun_elevation_deg_range"):
        LookRandomisation(sun_elevation_deg_range=(10.0, 95.0))
    with pytest.raises(ValueError, match="cloudiness_range"):
        LookRandomisation(cloudiness_range=(0.0, 1.5))
    with pytest.raises(ValueError, match="extra_content_probability"):
        LookRandomisation(extra_content_probability=1.5)


def test_full_look_preset_is_full_layout_plus_the_look() -> None:
    def sequence(name: str) -> SyntheticSequence:
        return SyntheticSequence("desert_road", 3, 32, 96, seed=4, randomisation=preset(name))

    layout, look = sequence("full-layout"), sequence("full-look")
    assert randomise_look(layout.config, LookRandomisation(), 4) == look.config
    assert not np.array_equal(layout[1].image, look[1].image)
    assert look.metadata()["randomisation"]["look"]["extra_content_probability"] == 0.5
