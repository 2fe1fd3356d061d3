"""Domain randomisation: photometric effects per image, camera geometry per sequence.

Synthetic-to-real robustness of pretraining: the networks see the synthetic world through many
cameras, so that a real one (KITTI's grey ``image_0``, EuRoC's grey global-shutter camera) is one
more of them. Every effect has its own switch; everything follows from a seed.

Image effects (:class:`Randomisation`, :func:`randomise_image`)
--------------------------------------------------------------
An ``(H, W, 3)`` uint8 image ``I`` becomes ``x = I / 255`` (float32) and goes through, in order
(each step only where switched on; parameters drawn by :func:`draw_image_params`):

1. white balance: ``x_c ← g_c · x_c`` with per-channel gains ``g_c ~ U(white_balance_range)``,
   independent for R, G, B;
2. exposure: ``x ← e · x`` with ``e = exp(U(log lo, log hi))`` of ``exposure_range``
   (log-uniform: a gain and its inverse are equally likely), then ``x ← clip(x, 0, 1)``;
3. gamma: ``x ← x ** γ``, ``γ ~ U(gamma_range)`` (0 and 1 stay fixed);
4. vignetting: ``x ← x · (1 − v · r²)``, ``v ~ U(vignetting_range)``, ``r`` the distance of a
   pixel centre from the image centre divided by the centre-to-corner-pixel distance (``r = 1``
   at the four corner pixels: they are darkened by the factor ``1 − v``, the centre not at all);
5. blur: a separable Gaussian of standard deviation ``σ ~ U(blur_sigma_range)`` pixels, taps
   ``exp(−k² / 2σ²)`` for ``|k| ≤ ceil(3σ)``, normalised to sum 1, edges mirrored (a flat image
   stays flat; the mean is kept up to edge effects); ``σ < 0.1`` is no blur;
6. quantisation: ``I' = clip(round(255 · x), 0, 255)`` as uint8;
7. greyscale, with probability ``greyscale_probability``: ITU-R 601-2 luma exactly as Pillow's
   ``Image.convert("L")`` computes it, ``L = (19595 R + 38470 G + 7471 B + 32768) >> 16``,
   replicated to three channels — the way every reader here turns a grey file (KITTI
   ``image_0``, EuRoC) into RGB (:func:`covio.data._common.load_rgb`: ``convert("RGB")``
   replicates), so a grey training image reaches the networks as a grey real one does;
8. sensor noise: ``I'' = clip(round(I' + n), 0, 255)``, ``n ~ N(0, s² + k · I')`` per pixel —
   read noise of standard deviation ``s ~ U(noise_std_range)`` (8-bit levels) plus a shot-noise
   term whose variance grows with the signal, gain ``k ~ U(shot_noise_range)`` (levels per
   level). A grey image gets one noise plane, replicated (it stays grey).

All parameters are drawn, in a fixed order, whether their effect is on or not: switching one
effect off leaves the others' values unchanged for the same seed. With every switch off
:func:`randomise_image` returns a copy of its input.

Camera effects (:class:`CameraRandomisation`, :func:`randomise_camera`)
-----------------------------------------------------------------------
Per sequence, from the sequence seed (``numpy.random.default_rng([seed, 4])``, a stream the
world uses for nothing else): camera height above the road ``~ U(height_m_range)``, static
pitch ``~ U(pitch_deg_range)`` (positive: looking up; added to the drive's pitch wobble, IMU
included) and horizontal field of view ``~ U(hfov_deg_range)`` (the intrinsics follow it:
:func:`covio.synth.synthetic_intrinsics`). It returns the domain with its ``camera`` replaced,
so ``covio.yaml`` records the drawn camera.

Layout effects (:class:`LayoutRandomisation`, :func:`randomise_layout`)
-----------------------------------------------------------------------
Per sequence, from ``numpy.random.default_rng([seed, 6])`` (another stream of its own): one
factor ``f ~ U(lateral_scale_range)`` multiplies every lateral distance of the scene — the road
width, the vehicle's lane offset, the verge, the setbacks of buildings, walls, trees and
boulders and the poles' offset beyond the road edge — so the street gets narrower or wider as a
whole (nothing moves into the road); heights and lengths along the road stay. A monocular
network reads metric motion partly from how near the scene usually is: trained on one layout it
over-reads the motion in a narrower street (a sunny_city drive with the lateral distances × 0.6
reads 1.34× its motion with the 192×64 model that shipped before, × 1.0 reads 0.99×), as on KITTI's
streets lined with parked cars. Drawing the layout per sequence takes that cue away.

Look effects (:class:`LookRandomisation`, :func:`randomise_look`)
-----------------------------------------------------------------
Per sequence, from ``numpy.random.default_rng([seed, 8])`` (a stream of its own): the domain's
look is redrawn so that two sequences of one domain look as different as two domains do. Every
material of the scene (road, kerb, verge, terrain, buildings, trees, poles, walls, boulders,
hills, in the order of :meth:`DomainConfig.model_dump`) gets per-channel colour gains
``g_c ~ logU(colour_gain_range)`` and a brightness ``b ~ logU(brightness_range)`` on its
``color``, ``color2`` and ``pattern_color`` (``c ← clip(b · g_c · c, 0, 1)``), its texture
contrast ``variation ← min(1, variation · U(variation_scale_range))`` and its noise cell size
``scale_m ← scale_m · logU(texture_scale_range)``. The light: sun elevation
``~ U(sun_elevation_deg_range)``, azimuth ``~ U(0, 360)``, sun intensity ``× U(sun_scale_range)``,
ambient ``× logU(ambient_scale_range)``, fog distance ``× logU(fog_scale_range)``; the sky's
three colours (and the fog colour) get per-channel gains ``~ logU(sky_gain_range)``, its
cloudiness ``~ U(cloudiness_range)``. Scene content: each of trees, boulders and walls that the
domain lacks is added with probability ``extra_content_probability`` (trees and boulders at
``U(extra_density_per_100m)`` per 100 m and side, with grey materials that the colour gains
then tint), so that no kind of roadside object belongs to one domain. The ranges are generic
(none is fitted to a held-out domain); the numbers are drawn in a fixed order whatever the
domain, per material in its order.

Presets (:func:`preset`): ``none`` (nothing), ``photometric`` (all image effects, greyscale in
half of the images), ``full`` (``photometric`` and the camera), ``full-layout`` (``full`` and
the layout), ``full-look`` (``full-layout`` and the look).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from covio.synth.domains import CameraConfig, DomainConfig, RoadConfig

__all__ = [
    "PRESETS",
    "CameraRandomisation",
    "DomainRandomisation",
    "ImageParams",
    "LayoutRandomisation",
    "LookRandomisation",
    "Randomisation",
    "apply_image_params",
    "draw_image_params",
    "greyscale",
    "preset",
    "randomise_camera",
    "randomise_image",
    "randomise_layout",
    "randomise_look",
]

Range = tuple[float, float]


def _check_range(name: str, value: Range, low: float | None = None) -> None:
    lo, hi = value
    if not lo <= hi:
        raise ValueError(f"{name}: expected (low, high) with low <= high, got {value}")
    if low is not None and lo < low:
        raise ValueError(f"{name}: values must be >= {low}, got {value}")


@dataclass(frozen=True)
class Randomisation:
    """Per-image photometric randomisation (see the module docstring for the formulas).

    Attributes:
        exposure, exposure_range: multiplicative gain, drawn log-uniformly.
        gamma, gamma_range: exponent on ``[0, 1]`` intensities.
        white_balance, white_balance_range: per-channel gains, each drawn uniformly.
        noise, noise_std_range, shot_noise_range: read-noise standard deviation (8-bit levels)
            and shot-noise gain (variance per level of signal).
        blur, blur_sigma_range: Gaussian standard deviation, pixels.
        vignetting, vignetting_range: darkening at the corner pixels (0: none, 1: black).
        greyscale_probability: chance that an image becomes grey (luma in three channels).
    """

    exposure: bool = False
    exposure_range: Range = (0.6, 1.6)
    gamma: bool = False
    gamma_range: Range = (0.75, 1.35)
    white_balance: bool = False
    white_balance_range: Range = (0.85, 1.15)
    noise: bool = False
    noise_std_range: Range = (0.5, 3.0)
    shot_noise_range: Range = (0.0, 0.3)
    blur: bool = False
    blur_sigma_range: Range = (0.0, 1.0)
    vignetting: bool = False
    vignetting_range: Range = (0.0, 0.35)
    greyscale_probability: float = 0.0

    def __post_init__(self) -> None:
        _check_range("exposure_range", self.exposure_range, 1e-6)
        _check_range("gamma_range", self.gamma_range, 1e-6)
        _check_range("white_balance_range", self.white_balance_range, 0.0)
        _check_range("noise_std_range", self.noise_std_range, 0.0)
        _check_range("shot_noise_range", self.shot_noise_range, 0.0)
        _check_range("blur_sigma_range", self.blur_sigma_range, 0.0)
        _check_range("vignetting_range", self.vignetting_range, 0.0)
        if self.vignetting_range[1] > 1:
            raise ValueError(f"vignetting_range: values must be <= 1, got {self.vignetting_range}")
        if not 0.0 <= self.greyscale_probability <= 1.0:
            raise ValueError(
                f"greyscale_probability: expected 0..1, got {self.greyscale_probability}"
            )

    @property
    def enabled(self) -> bool:
        """Whether any effect is on."""
        return (
            self.exposure
            or self.gamma
            or self.white_balance
            or self.noise
            or self.blur
            or self.vignetting
            or self.greyscale_probability > 0
        )


@dataclass(frozen=True)
class ImageParams:
    """The drawn values of one image's effects (neutral where an effect is off): ``exposure``
    gain, ``gamma``, ``gains`` (R, G, B), ``vignetting``, ``blur_sigma`` (px), ``grey``,
    ``noise_std`` (levels) and ``shot_gain`` (levels per level)."""

    exposure: float = 1.0
    gamma: float = 1.0
    gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vignetting: float = 0.0
    blur_sigma: float = 0.0
    grey: bool = False
    noise_std: float = 0.0
    shot_gain: float = 0.0

    @property
    def photometric(self) -> bool:
        """Whether steps 1–5 (the float part) change anything."""
        return (
            self.exposure != 1.0
            or self.gamma != 1.0
            or self.gains != (1.0, 1.0, 1.0)
            or self.vignetting > 0
            or self.blur_sigma >= 0.1
        )


def _uniform(r: Range, x: float) -> float:
    """The point ``x`` of the way (``x`` in [0, 1)) from ``r[0]`` to ``r[1]``."""
    return float(r[0] + (r[1] - r[0]) * x)


def draw_image_params(config: Randomisation, rng: np.random.Generator) -> ImageParams:
    """Draw one image's parameters: always the same 10 numbers in the same order (exposure,
    gamma, three gains, vignetting, blur, greyscale coin, read noise, shot gain)."""
    lo, hi = np.log(config.exposure_range[0]), np.log(config.exposure_range[1])
    u = rng.random(10)
    exposure = float(np.exp(lo + (hi - lo) * u[0]))

    gamma = _uniform(config.gamma_range, u[1])
    gains = tuple(_uniform(config.white_balance_range, x) for x in u[2:5])
    vignetting = _uniform(config.vignetting_range, u[5])
    blur = _uniform(config.blur_sigma_range, u[6])
    grey = bool(u[7] < config.greyscale_probability)
    noise_std = _uniform(config.noise_std_range, u[8])
    shot = _uniform(config.shot_noise_range, u[9])
    return ImageParams(
        exposure=exposure if config.exposure else 1.0,
        gamma=gamma if config.gamma else 1.0,
        gains=gains if config.white_balance else (1.0, 1.0, 1.0),  # type: ignore[arg-type]
        vignetting=vignetting if config.vignetting else 0.0,
        blur_sigma=blur if config.blur else 0.0,
        grey=grey,
        noise_std=noise_std if config.noise else 0.0,
        shot_gain=shot if config.noise else 0.0,
    )


def greyscale(image: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB → ``(H, W, 3)`` uint8 with the ITU-R 601-2 luma (Pillow's
    ``convert("L")`` integer rule, bit-exact) in all three channels."""
    rgb = image.astype(np.uint32)
    luma = (rgb[..., 0] * 19595 + rgb[..., 1] * 38470 + rgb[..., 2] * 7471 + 32768) >> 16
    return np.repeat(luma.astype(np.uint8)[..., None], 3, axis=2)


def _vignette(height: int, width: int, strength: float) -> np.ndarray:
    cy, cx = (height - 1) / 2.0, (width - 1) / 2.0
    y = np.arange(height, dtype=np.float32) - cy
    x = np.arange(width, dtype=np.float32) - cx
    r2 = (y[:, None] ** 2 + x[None, :] ** 2) / max(cy * cy + cx * cx, 1e-12)
    return (1.0 - strength * r2).astype(np.float32)


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
    radius = int(np.ceil(3.0 * sigma))
    k = np.arange(-radius, radius + 1, dtype=np.float32)
    taps = np.exp(-(k * k) / (2.0 * sigma * sigma))
    taps /= taps.sum()
    h, w = x.shape[:2]
    padded = np.pad(x, ((radius, radius), (0, 0), (0, 0)), mode="symmetric")
    rows = taps[0] * padded[0:h]
    for i in range(1, taps.size):
        rows += taps[i] * padded[i : i + h]
    padded = np.pad(rows, ((0, 0), (radius, radius), (0, 0)), mode="symmetric")
    out = taps[0] * padded[:, 0:w]
    for i in range(1, taps.size):
        out += taps[i] * padded[:, i : i + w]
    return out


def apply_image_params(
    image: np.ndarray, params: ImageParams, noise_rng: np.random.Generator | None = None
) -> np.ndarray:
    """Apply drawn parameters to ``image`` (``(H, W, 3)`` uint8) → a new ``(H, W, 3)`` uint8.

    ``noise_rng`` draws the sensor noise (required when ``params`` has noise)."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got {image.shape} {image.dtype}")
    out = image
    if params.photometric:
        # Steps 1-3 are a function of each channel's 8-bit value: one 256-entry table each.
        lut = np.arange(256, dtype=np.float32)[None, :] * np.float32(1.0 / 255.0)
        lut = lut * np.asarray(params.gains, dtype=np.float32)[:, None]
        lut = np.clip(lut * np.float32(params.exposure), 0.0, 1.0)
        if params.gamma != 1.0:
            lut = np.power(lut, np.float32(params.gamma))
        x = np.empty(image.shape, dtype=np.float32)
        for c in range(3):
            x[..., c] = lut[c][image[..., c]]
        if params.vignetting > 0:
            x *= _vignette(image.shape[0], image.shape[1], params.vignetting)[..., None]
        if params.blur_sigma >= 0.1:
            x = _blur(x, params.blur_sigma)
        out = np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)
    if params.grey:
        out = greyscale(out)
    if params.noise_std > 0 or params.shot_gain > 0:
        if noise_rng is None:
            raise ValueError("noise_rng: required for sensor noise")
        signal = out[..., :1] if params.grey else out
        level = signal.astype(np.float32)
        std = np.sqrt(np.float32(params.noise_std**2) + np.float32(params.shot_gain) * level)
        noise = noise_rng.standard_normal(level.shape, dtype=np.float32) * std
        noisy = np.clip(np.rint(level + noise), 0, 255).astype(np.uint8)
        out = np.repeat(noisy, 3, axis=2) if params.grey else noisy
    return out.copy() if out is image else out


def randomise_image(
    image: np.ndarray, config: Randomisation, rng: np.random.Generator
) -> np.ndarray:
    """Randomise one ``(H, W, 3)`` uint8 image: draw its parameters from ``rng``
    (:func:`draw_image_params`), then its noise from ``rng`` too. The same generator state
    gives the same bytes."""
    return apply_image_params(image, draw_image_params(config, rng), rng)


@dataclass(frozen=True)
class CameraRandomisation:
    """Per-sequence camera randomisation (see the module docstring).

    Attributes:
        height, height_m_range: camera height above the road, metres.
        pitch, pitch_deg_range: static pitch, degrees (positive: looking up).
        fov, hfov_deg_range: horizontal field of view, degrees.
    """

    height: bool = True
    height_m_range: Range = (1.4, 2.0)
    pitch: bool = True
    pitch_deg_range: Range = (-2.5, 2.5)
    fov: bool = True
    hfov_deg_range: Range = (65.0, 95.0)

    def __post_init__(self) -> None:
        _check_range("height_m_range", self.height_m_range, 0.21)
        _check_range("pitch_deg_range", self.pitch_deg_range, -20.0)
        _check_range("hfov_deg_range", self.hfov_deg_range, 20.1)
        if self.pitch_deg_range[1] > 20 or self.hfov_deg_range[1] >= 150:
            raise ValueError("pitch_deg_range must lie in [-20, 20], hfov_deg_range in (20, 150)")


def randomise_camera(domain: DomainConfig, config: CameraRandomisation, seed: int) -> DomainConfig:
    """``domain`` with its camera's height, pitch and field of view drawn from ``seed``
    (three uniforms from ``default_rng([seed, 4])``, always drawn; only the switched-on ones
    replace the domain's values)."""
    u = np.random.default_rng([int(seed), 4]).random(3)

    camera = domain.camera.model_dump()
    if config.height:
        camera["height_m"] = _uniform(config.height_m_range, u[0])
    if config.pitch:
        camera["pitch_deg"] = _uniform(config.pitch_deg_range, u[1])
    if config.fov:
        camera["hfov_deg"] = _uniform(config.hfov_deg_range, u[2])
    return domain.model_copy(update={"camera": CameraConfig.model_validate(camera)})


@dataclass(frozen=True)
class LayoutRandomisation:
    """Per-sequence scene layout (see the module docstring).

    Attributes:
        lateral_scale_range: the factor on every lateral distance of the scene.
    """

    lateral_scale_range: Range = (0.6, 1.3)

    def __post_init__(self) -> None:
        _check_range("lateral_scale_range", self.lateral_scale_range, 0.05)
        if self.lateral_scale_range[1] > 20:
            raise ValueError("lateral_scale_range must lie in [0.05, 20]")


def _scaled(pair: tuple[float, float], f: float) -> tuple[float, float]:
    return (pair[0] * f, pair[1] * f)


def randomise_layout(domain: DomainConfig, config: LayoutRandomisation, seed: int) -> DomainConfig:
    """``domain`` with every lateral distance times ``f ~ U(config.lateral_scale_range)`` drawn
    from ``default_rng([seed, 6])`` (the road width, lane offset, verge, the setbacks of
    buildings, walls, trees and boulders, the poles' offset)."""
    f = _uniform(config.lateral_scale_range, float(np.random.default_rng([int(seed), 6]).random()))
    road = RoadConfig.model_validate(  # validated: a road must stay wider than 2 m
        {
            **domain.road.model_dump(),
            "width_m": domain.road.width_m * f,
            "lane_offset_m": domain.road.lane_offset_m * f,
            "verge_width_m": domain.road.verge_width_m * f,
        }
    )
    update: dict[str, Any] = {
        "road": road,
        "poles": domain.poles.model_copy(update={"offset_m": domain.poles.offset_m * f}),
    }
    for name in ("buildings", "walls", "trees", "boulders"):
        part = getattr(domain, name)
        update[name] = part.model_copy(update={"setback_m": _scaled(part.setback_m, f)})
    return domain.model_copy(update=update)


@dataclass(frozen=True)
class LookRandomisation:
    """Per-sequence look of the scene: materials, light, sky, roadside content (see the module
    docstring; ``logU`` ranges are drawn log-uniformly, the others uniformly)."""

    colour_gain_range: Range = (0.7, 1.4)
    brightness_range: Range = (0.55, 1.8)
    variation_scale_range: Range = (0.6, 1.6)
    texture_scale_range: Range = (0.5, 2.0)
    sun_elevation_deg_range: Range = (8.0, 80.0)
    sun_scale_range: Range = (0.3, 1.3)
    ambient_scale_range: Range = (0.5, 2.0)
    fog_scale_range: Range = (0.3, 2.5)
    sky_gain_range: Range = (0.6, 1.6)
    cloudiness_range: Range = (0.0, 0.85)
    extra_content_probability: float = 0.5
    extra_density_per_100m: Range = (2.0, 14.0)

    def __post_init__(self) -> None:
        for name in (
            "colour_gain_range",
            "brightness_range",
            "variation_scale_range",
            "texture_scale_range",
            "ambient_scale_range",
            "fog_scale_range",
            "sky_gain_range",
        ):
            _check_range(name, getattr(self, name), 1e-6)
        _check_range("sun_elevation_deg_range", self.sun_elevation_deg_range, -10.0)
        if self.sun_elevation_deg_range[1] > 90:
            raise ValueError("sun_elevation_deg_range must lie in [-10, 90]")
        _check_range("sun_scale_range", self.sun_scale_range, 0.0)
        _check_range("cloudiness_range", self.cloudiness_range, 0.0)
        if self.cloudiness_range[1] > 1:
            raise ValueError("cloudiness_range must lie in [0, 1]")
        _check_range("extra_density_per_100m", self.extra_density_per_100m, 0.0)
        if not 0.0 <= self.extra_content_probability <= 1.0:
            raise ValueError(
                f"extra_content_probability: expected 0..1, got {self.extra_content_probability}"
            )


def _log_uniform(r: Range, x: float) -> float:
    lo, hi = np.log(r[0]), np.log(r[1])
    return float(np.exp(lo + (hi - lo) * x))


def _tinted(colour: Any, gains: np.ndarray) -> list[float]:
    return [float(v) for v in np.clip(np.asarray(colour, dtype=np.float64) * gains, 0.0, 1.0)]


def _redraw_material(m: dict[str, Any], config: LookRandomisation, u: np.ndarray) -> None:
    """Redraw one material (a ``model_dump`` dict) in place from its six uniforms."""
    gains = np.array([_log_uniform(config.colour_gain_range, x) for x in u[0:3]])
    gains *= _log_uniform(config.brightness_range, u[3])
    for key in ("color", "color2", "pattern_color"):
        if m.get(key) is not None:
            m[key] = _tinted(m[key], gains)
    m["variation"] = min(1.0, m["variation"] * _uniform(config.variation_scale_range, u[4]))
    m["scale_m"] = m["scale_m"] * _log_uniform(config.texture_scale_range, u[5])


def _materials(node: Any) -> list[dict[str, Any]]:
    """Every material dict under ``node`` (a ``model_dump``), depth first in key order."""
    found: list[dict[str, Any]] = []
    if isinstance(node, dict):
        if "color" in node and "variation" in node and "scale_m" in node:
            found.append(node)
        else:
            for value in node.values():
                found.extend(_materials(value))
    elif isinstance(node, list):
        for value in node:
            found.extend(_materials(value))
    return found


_GREY = {"variation": 0.35, "scale_m": 0.3, "octaves": 4}


def randomise_look(domain: DomainConfig, config: LookRandomisation, seed: int) -> DomainConfig:
    """``domain`` with its materials, light, sky and roadside content redrawn from
    ``default_rng([seed, 8])`` (see the module docstring). The same seed gives the same look."""
    rng = np.random.default_rng([int(seed), 8])
    d = domain.model_dump()
    # Roadside content first, so that added objects are tinted like the others.
    extra = rng.random(6)
    if d["trees"]["per_100m"] == 0 and extra[0] < config.extra_content_probability:
        d["trees"]["per_100m"] = _uniform(config.extra_density_per_100m, extra[1])
        d["trees"]["bark"] = {**_GREY, "color": [0.3, 0.3, 0.3], "scale_m": 0.1}
        d["trees"]["foliage"] = {**_GREY, "color": [0.3, 0.3, 0.3], "color2": [0.4, 0.4, 0.4]}
    if d["boulders"]["per_100m"] == 0 and extra[2] < config.extra_content_probability:
        d["boulders"]["per_100m"] = _uniform(config.extra_density_per_100m, extra[3])
        d["boulders"]["material"] = {**_GREY, "color": [0.45, 0.45, 0.45], "scale_m": 0.2}
    if not d["walls"]["enabled"] and extra[4] < config.extra_content_probability:
        d["walls"]["enabled"] = True
        d["walls"]["material"] = {**_GREY, "color": [0.5, 0.5, 0.5], "scale_m": 0.5}
    for material in _materials({k: v for k, v in d.items() if k not in ("lighting", "sky")}):
        _redraw_material(material, config, rng.random(6))
    u = rng.random(13)
    light = d["lighting"]
    light["sun_elevation_deg"] = _uniform(config.sun_elevation_deg_range, u[0])
    light["sun_azimuth_deg"] = 360.0 * float(u[1])
    light["sun_intensity"] = light["sun_intensity"] * _uniform(config.sun_scale_range, u[2])
    light["ambient"] = light["ambient"] * _log_uniform(config.ambient_scale_range, u[3])
    light["fog_distance_m"] = light["fog_distance_m"] * _log_uniform(config.fog_scale_range, u[4])
    sky_gains = np.array([_log_uniform(config.sky_gain_range, x) for x in u[5:8]])
    sky = d["sky"]
    for key in ("zenith_color", "horizon_color", "cloud_color"):
        sky[key] = _tinted(sky[key], sky_gains)
    light["fog_color"] = _tinted(light["fog_color"], sky_gains)
    sky["cloudiness"] = _uniform(config.cloudiness_range, u[8])
    return DomainConfig.model_validate(d)


@dataclass(frozen=True)
class DomainRandomisation:
    """What to randomise: ``image`` per frame, ``camera``, ``layout`` and ``look`` per sequence
    (``None``: nothing)."""

    image: Randomisation | None = None
    camera: CameraRandomisation | None = None
    name: str = field(default="custom", compare=False)
    layout: LayoutRandomisation | None = None
    look: LookRandomisation | None = None

    @property
    def enabled(self) -> bool:
        return (
            self.camera is not None
            or self.layout is not None
            or self.look is not None
            or (self.image is not None and self.image.enabled)
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (for ``covio.yaml`` and run configs)."""
        return {
            "name": self.name,
            "image": None if self.image is None else asdict(self.image),
            "camera": None if self.camera is None else asdict(self.camera),
            "layout": None if self.layout is None else asdict(self.layout),
            "look": None if self.look is None else asdict(self.look),
        }


_PHOTOMETRIC = Randomisation(
    exposure=True,
    gamma=True,
    white_balance=True,
    noise=True,
    blur=True,
    vignetting=True,
    greyscale_probability=0.5,
)

PRESETS: dict[str, DomainRandomisation] = {
    "none": DomainRandomisation(name="none"),
    "photometric": DomainRandomisation(image=_PHOTOMETRIC, name="photometric"),
    "full": DomainRandomisation(image=_PHOTOMETRIC, camera=CameraRandomisation(), name="full"),
    "full-layout": DomainRandomisation(
        image=_PHOTOMETRIC,
        camera=CameraRandomisation(),
        layout=LayoutRandomisation(),
        name="full-layout",
    ),
    "full-look": DomainRandomisation(
        image=_PHOTOMETRIC,
        camera=CameraRandomisation(),
        layout=LayoutRandomisation(),
        look=LookRandomisation(),
        name="full-look",
    ),
}


def preset(name: str) -> DomainRandomisation:
    """A named preset: ``none``, ``photometric``, ``full``, ``full-layout`` or ``full-look`` (see
    the module docstring)."""
    if name not in PRESETS:
        raise ValueError(f"unknown randomisation preset {name!r}; choose from {', '.join(PRESETS)}")
    return PRESETS[name]
