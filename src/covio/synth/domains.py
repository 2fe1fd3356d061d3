"""Domain configurations of the synthetic world, validated with pydantic.

A domain is fully described by a YAML file (``covio/synth/domains/<name>.yaml``) and a seed:
camera, driving behaviour, road, roadside objects, materials, lighting, sky and sensor noise.
:func:`load_domain` accepts a built-in name or a path to a user's YAML file of the same schema.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from covio.data.imu import GyroNoise

__all__ = ["DomainConfig", "MaterialConfig", "list_domains", "load_domain"]

Color = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MaterialConfig(_Strict):
    """A Lambertian surface: albedo ``color`` (linear RGB, 0..1) modulated by fractal noise."""

    color: Color
    color2: Color | None = Field(None, description="second albedo, blended in by large-scale noise")
    variation: float = Field(0.25, ge=0, le=1, description="relative brightness variation")
    scale_m: float = Field(0.5, gt=0, description="size of the coarsest noise cells (m)")
    octaves: int = Field(4, ge=1, le=8)
    pattern: Literal["none", "windows", "bricks", "planks"] = "none"
    pattern_color: Color = (0.05, 0.06, 0.08)
    pattern_size_m: tuple[float, float] = (1.2, 1.5)
    pattern_period_m: tuple[float, float] = (3.0, 3.2)
    emissive_probability: float = Field(0.0, ge=0, le=1, description="lit windows at night")
    emissive_color: Color = (1.0, 0.8, 0.45)
    tint_jitter: float = Field(0.15, ge=0, le=1, description="per-object colour jitter")


class CameraConfig(_Strict):
    height_m: float = Field(1.65, gt=0.2, lt=5)
    hfov_deg: float = Field(82.0, gt=20, lt=150)
    pitch_deg: float = Field(0.0, ge=-20, le=20, description="static pitch (positive: up)")
    rate_hz: float = Field(10.0, gt=0)


class TrajectoryConfig(_Strict):
    cruise_speed_mps: float = Field(9.0, gt=0)
    speed_variation: float = Field(0.3, ge=0, lt=1)
    speed_change_interval_s: tuple[float, float] = (3.0, 8.0)
    mean_stop_interval_s: float = Field(25.0, gt=0, description="mean time between stops")
    stop_duration_s: tuple[float, float] = (1.5, 4.0)
    max_curvature_per_m: float = Field(1 / 45, gt=0, le=0.1)
    segment_length_m: tuple[float, float] = (30.0, 110.0)
    straight_probability: float = Field(0.35, ge=0, le=1)
    pitch_wobble_deg: float = Field(0.3, ge=0, le=5)
    roll_wobble_deg: float = Field(0.2, ge=0, le=5)
    # What the drive presets (covio.synth.drives) set; the defaults give the domains' own drives.
    curvature_smoothing_m: float = Field(
        12.0, gt=0, le=100, description="low-pass length of curvature changes (m)"
    )
    max_heading_deg: float = Field(
        80.0, ge=10, le=180, description="the heading stays within ±this of the start's"
    )
    turn_radius_m: tuple[float, float] | None = Field(
        None, description="turns of turn_angle_deg at this radius range instead of random curves"
    )
    turn_angle_deg: float = Field(90.0, gt=0, le=180)
    turn_interval_m: tuple[float, float] = Field((30.0, 80.0), description="straight between turns")
    max_lateral_accel_mps2: float | None = Field(
        None, gt=0, description="slow down in curves to keep v² κ below this (m/s²)"
    )
    braking_pitch_deg_per_mps2: float = Field(
        0.0, ge=0, le=2, description="the body pitches nose-down by this per m/s² of braking"
    )


class RoadConfig(_Strict):
    width_m: float = Field(7.0, gt=2)
    lane_offset_m: float = Field(1.75, description="vehicle path right of the road centre")
    asphalt: MaterialConfig
    marking_color: Color = (0.8, 0.8, 0.75)
    centre_line: Literal["dashed", "solid", "none"] = "dashed"
    edge_lines: bool = True
    kerb_width_m: float = Field(0.3, ge=0)
    kerb: MaterialConfig | None = None
    verge_width_m: float = Field(3.0, ge=0)
    verge: MaterialConfig
    terrain: MaterialConfig


class BuildingsConfig(_Strict):
    enabled: bool = False
    setback_m: tuple[float, float] = (7.0, 10.0)
    height_m: tuple[float, float] = (6.0, 20.0)
    length_m: tuple[float, float] = (10.0, 25.0)
    depth_m: float = 12.0
    gap_probability: float = Field(0.25, ge=0, le=1)
    gap_m: tuple[float, float] = (3.0, 12.0)
    materials: list[MaterialConfig] = Field(default_factory=list)


class TreesConfig(_Strict):
    per_100m: float = Field(0.0, ge=0, description="trees per 100 m and side")
    setback_m: tuple[float, float] = (6.0, 16.0)
    trunk_height_m: tuple[float, float] = (1.5, 4.0)
    trunk_radius_m: tuple[float, float] = (0.15, 0.35)
    crown_radius_m: tuple[float, float] = (1.5, 3.5)
    bark: MaterialConfig | None = None
    foliage: MaterialConfig | None = None


class PolesConfig(_Strict):
    spacing_m: float = Field(0.0, ge=0, description="0 disables poles")
    offset_m: float = Field(0.8, description="beyond the road edge")
    height_m: float = 7.0
    radius_m: float = 0.12
    material: MaterialConfig | None = None
    lamp_intensity: float = Field(0.0, ge=0, description="street lamp on each pole (night)")
    lamp_color: Color = (1.0, 0.75, 0.45)


class WallsConfig(_Strict):
    enabled: bool = False
    setback_m: tuple[float, float] = (5.0, 7.0)
    height_m: tuple[float, float] = (0.8, 2.0)
    length_m: tuple[float, float] = (6.0, 14.0)
    gap_probability: float = 0.3
    material: MaterialConfig | None = None


class BouldersConfig(_Strict):
    per_100m: float = Field(0.0, ge=0)
    setback_m: tuple[float, float] = (5.0, 20.0)
    radius_m: tuple[float, float] = (0.3, 1.4)
    material: MaterialConfig | None = None


class HillsConfig(_Strict):
    count: int = Field(0, ge=0, description="distant hills (large half-buried spheres)")
    distance_m: tuple[float, float] = (600.0, 1200.0)
    radius_m: tuple[float, float] = (150.0, 400.0)
    material: MaterialConfig | None = None


class LightingConfig(_Strict):
    sun_azimuth_deg: float = 35.0
    sun_elevation_deg: float = Field(45.0, ge=-10, le=90)
    sun_intensity: float = Field(1.0, ge=0)
    sun_color: Color = (1.0, 0.97, 0.9)
    ambient: float = Field(0.35, ge=0)
    ambient_color: Color = (0.8, 0.87, 1.0)
    exposure: float = Field(1.0, gt=0)
    fog_distance_m: float = Field(400.0, gt=0)
    fog_color: Color = (0.75, 0.8, 0.9)


class SkyConfig(_Strict):
    zenith_color: Color = (0.2, 0.4, 0.85)
    horizon_color: Color = (0.7, 0.8, 0.95)
    cloud_color: Color = (0.95, 0.95, 0.97)
    cloudiness: float = Field(0.3, ge=0, le=1)


_ADIS16448 = GyroNoise()  # its defaults are the ADIS16448's


class NoiseConfig(_Strict):
    """The sensors' errors. The gyro's defaults are the ADIS16448's (the IMU of the EuRoC MAV
    data set, its ``mav0/imu0/sensor.yaml``; the same model as
    :class:`covio.data.imu.GyroNoise`, which ``--gyro-from-poses`` uses): white noise of
    1.6968e-4 rad/s/√Hz (``gyro_std_radps`` is its standard deviation per sample at
    ``imu_rate_hz``: 1.6968e-3 rad/s at 100 Hz), a bias random walk of 1.9393e-5 rad/s²/√Hz and
    a turn-on bias of 7e-5 rad/s per axis (drawn once per drive; the bias left after a
    standstill calibration, since the file gives none), so that a gain from the gyro is not
    ground truth leaking in. ``gyro_bias_radps`` adds a fixed bias on every axis."""

    image_std: float = Field(1.0, ge=0, description="Gaussian pixel noise (8-bit levels)")
    speed_std_mps: float = Field(0.02, ge=0)
    speed_bias_mps: float = 0.0
    gyro_std_radps: float = Field(1.6968e-3, ge=0)
    gyro_bias_radps: float = 0.0
    gyro_random_walk_radps2_sqrthz: float = Field(_ADIS16448.random_walk_radps2_sqrthz, ge=0)
    gyro_turn_on_bias_std_radps: float = Field(_ADIS16448.turn_on_bias_std_radps, ge=0)
    accel_std_mps2: float = Field(0.05, ge=0)
    accel_bias_mps2: float = 0.0
    imu_rate_hz: float = Field(100.0, gt=0)


class DomainConfig(_Strict):
    """Everything that defines a synthetic domain (with a seed, every byte of its frames)."""

    name: str
    description: str = ""
    camera: CameraConfig = CameraConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()
    road: RoadConfig
    buildings: BuildingsConfig = BuildingsConfig()
    trees: TreesConfig = TreesConfig()
    poles: PolesConfig = PolesConfig()
    walls: WallsConfig = WallsConfig()
    boulders: BouldersConfig = BouldersConfig()
    hills: HillsConfig = HillsConfig()
    lighting: LightingConfig = LightingConfig()
    sky: SkyConfig = SkyConfig()
    noise: NoiseConfig = NoiseConfig()


def _domain_dir() -> Path:
    return Path(str(resources.files("covio.synth") / "domains"))


def list_domains() -> list[str]:
    """Names of the built-in domains."""
    return sorted(p.stem for p in _domain_dir().glob("*.yaml"))


def load_domain(name_or_path: str | Path) -> DomainConfig:
    """Load a built-in domain by name, or a domain YAML file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = _domain_dir() / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ValueError(
                f"unknown domain {name_or_path!r}; built-in: {', '.join(list_domains())}"
            )
    try:
        data = yaml.safe_load(path.read_text())
        return DomainConfig.model_validate(data)
    except (OSError, yaml.YAMLError, ValidationError) as exc:
        raise ValueError(f"{path}: invalid domain config:\n{exc}") from None
