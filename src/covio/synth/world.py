"""The synthetic world as a :class:`covio.data.Sequence`: rendered on demand, deterministic."""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np

from covio.data.frame import Frame, FrameList, Sequence
from covio.data.imu import ImuStream, split_imu_by_frames
from covio.synth.domains import DomainConfig, load_domain
from covio.synth.drives import DrivePreset, apply_drive, load_drive
from covio.synth.randomise import (
    DomainRandomisation,
    randomise_camera,
    randomise_image,
    randomise_layout,
    randomise_look,
)
from covio.synth.render import render_view
from covio.synth.scene import build_scene
from covio.synth.trajectory import make_drive

__all__ = ["SyntheticSequence", "synthetic_intrinsics"]


def synthetic_intrinsics(height: int, width: int, hfov_deg: float) -> np.ndarray:
    """Pinhole intrinsics with square pixels, the given horizontal field of view and the
    principal point at the image centre (pixel-centre convention)."""
    fx = (width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0)
    return np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fx, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


class SyntheticSequence(Sequence):
    """A drive through a synthetic domain, rendered frame by frame on access.

    Args:
        domain: built-in domain name (see :func:`covio.synth.list_domains`), a path to a domain
            YAML file, or a :class:`DomainConfig`.
        frames: number of frames (at the domain's camera rate, 10 Hz by default).
        height, width: image size in pixels (default 192×640, the paper's resolution).
        seed: the drive, scene, sensor noise and every pixel follow from it: the same seed gives
            the same bytes.
        cache_size: rendered frames kept in memory (triplets reuse frames).
        randomisation: domain randomisation (:mod:`covio.synth.randomise`): its ``camera``
            replaces the domain's camera height, pitch and field of view with values drawn from
            ``seed`` (``self.config`` is the drawn domain), its ``layout`` scales every lateral
            distance of the scene by a factor drawn from ``seed``, its ``look`` redraws the
            materials, light, sky and roadside objects from ``seed``; its ``image`` randomises
            each rendered frame (generator ``[seed, 5, index]``). ``None``: none of them.
        drive: a drive preset (:mod:`covio.synth.drives`: a built-in name, a YAML path or a
            :class:`DrivePreset`) that replaces the domain's own drive settings; ``None``: the
            domain's own. The name then reads ``<domain>-<drive>-seed<seed>``.

    Frames carry the image, intrinsics, IMU samples since the previous frame (speed,
    angular velocity, specific force; noisy as configured), the ground-truth pose and depth.
    """

    def __init__(
        self,
        domain: str | Path | DomainConfig = "sunny_city",
        frames: int = 100,
        height: int = 192,
        width: int = 640,
        seed: int = 0,
        *,
        cache_size: int = 16,
        randomisation: DomainRandomisation | None = None,
        drive: str | Path | DrivePreset | None = None,
    ) -> None:
        if frames < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        if height < 8 or width < 8:
            raise ValueError(f"image size must be at least 8x8, got {width}x{height}")
        self.config = domain if isinstance(domain, DomainConfig) else load_domain(domain)
        self.drive_preset = None
        if drive is not None:
            self.drive_preset = drive if isinstance(drive, DrivePreset) else load_drive(drive)
            self.config = apply_drive(self.config, self.drive_preset)
        self.randomisation = randomisation
        if randomisation is not None and randomisation.camera is not None:
            self.config = randomise_camera(self.config, randomisation.camera, int(seed))
        if randomisation is not None and randomisation.layout is not None:
            self.config = randomise_layout(self.config, randomisation.layout, int(seed))
        if randomisation is not None and randomisation.look is not None:
            self.config = randomise_look(self.config, randomisation.look, int(seed))
        self.frames = int(frames)
        self.height, self.width, self.seed = int(height), int(width), int(seed)
        rate = self.config.camera.rate_hz
        self._times = np.arange(self.frames, dtype=np.float64) / rate
        duration = float(self._times[-1])
        self.drive = make_drive(self.config, duration, np.random.default_rng([self.seed, 0]))
        self.scene = build_scene(self.config, self.drive, np.random.default_rng([self.seed, 1]))
        self.imu_stream: ImuStream = self.drive.measure_imu(
            self.config.noise,
            np.random.default_rng([self.seed, 2]),
            np.random.default_rng([self.seed, 7]),  # the gyro's bias (NoiseConfig)
        )
        self._imu = split_imu_by_frames(self.imu_stream, self._times)
        self._poses = self.drive.poses(self._times)
        self.intrinsics = synthetic_intrinsics(self.height, self.width, self.config.camera.hfov_deg)
        self._cache: OrderedDict[int, Frame] = OrderedDict()
        self._cache_size = cache_size
        drive_name = "" if self.drive_preset is None else f"-{self.drive_preset.name}"
        super().__init__(f"{self.config.name}{drive_name}-seed{self.seed}", self.config.name)

    @property
    def timestamps_s(self) -> np.ndarray:
        return self._times

    @property
    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` ground-truth ``T_world_cam`` of all frames (no rendering needed)."""
        return self._poses

    def _load(self, index: int) -> Frame:
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        image, depth = render_view(
            self.scene,
            self._poses[index],
            self.intrinsics,
            self.height,
            self.width,
            np.random.default_rng([self.seed, 3, index]),
        )
        photometric = None if self.randomisation is None else self.randomisation.image
        if photometric is not None and photometric.enabled:
            image = randomise_image(
                image, photometric, np.random.default_rng([self.seed, 5, index])
            )
        frame = Frame(
            image=image,
            timestamp_s=float(self._times[index]),
            intrinsics=self.intrinsics,
            imu=self._imu[index],
            pose=self._poses[index],
            depth=depth,
        )
        if self._cache_size > 0:
            self._cache[index] = frame
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return frame

    def materialize(self) -> FrameList:
        """Render every frame into an in-memory :class:`FrameList`."""
        return FrameList(list(self), name=self.name, domain=self.domain)

    def metadata(self) -> dict[str, object]:
        """What reproduces this sequence (written to ``covio.yaml`` by ``covio synth``; with
        randomisation, ``config`` holds the drawn camera and ``randomisation`` the settings)."""
        data: dict[str, object] = {
            "generator": "covio.synth",
            "seed": self.seed,
            "frames": self.frames,
            "height": self.height,
            "width": self.width,
            "config": self.config.model_dump(mode="json"),
        }
        if self.drive_preset is not None:
            data["drive"] = self.drive_preset.name  # its settings are in config.trajectory
        if self.randomisation is not None and self.randomisation.enabled:
            data["randomisation"] = self.randomisation.to_dict()
        return data
