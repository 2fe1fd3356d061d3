"""Drive presets: how the vehicle moves, independent of what the domain looks like.

A domain (:mod:`covio.synth.domains`) fixes the look and a drive of its own; a drive preset
replaces the drive's settings (the domain's ``trajectory``) with those of a kind of driving, so
that every domain can be driven at every speed and through every kind of turn:

* ``stop_and_go``: creeping and stopping, 0–0.3 m per frame at 10 Hz;
* ``city``: 0.5–1.5 m per frame, curves down to 30 m radius;
* ``highway``: 2–3.5 m per frame, gentle curves, no stops;
* ``intersection``: 90° turns at 4–10 m radius, slowing down for them;
* ``u_turn``: 180° turns at 6–10 m radius.

A preset is a YAML file (``covio/synth/drives/<name>.yaml``) with ``name``, ``description`` and
``trajectory``: any fields of :class:`~covio.synth.domains.TrajectoryConfig`, which replace the
domain's. :func:`load_drive` accepts a built-in name or a path to a user's file.

>>> from covio.synth import SyntheticSequence
>>> seq = SyntheticSequence("forest_road", frames=80, height=96, width=320, drive="intersection")
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, ValidationError, field_validator

from covio.synth.domains import DomainConfig, TrajectoryConfig, _Strict

__all__ = ["DrivePreset", "apply_drive", "list_drives", "load_drive"]


class DrivePreset(_Strict):
    """A named kind of driving: the trajectory settings it gives every domain."""

    name: str
    description: str = ""
    trajectory: dict[str, Any] = Field(default_factory=dict)

    @field_validator("trajectory")
    @classmethod
    def _known_fields(cls, value: dict[str, Any]) -> dict[str, Any]:
        TrajectoryConfig.model_validate(value)  # unknown fields and bad values fail here
        return value


def _drive_dir() -> Path:
    return Path(str(resources.files("covio.synth") / "drives"))


def list_drives() -> list[str]:
    """Names of the built-in drive presets."""
    return sorted(p.stem for p in _drive_dir().glob("*.yaml"))


def load_drive(name_or_path: str | Path) -> DrivePreset:
    """Load a built-in drive preset by name, or a preset YAML file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = _drive_dir() / f"{name_or_path}.yaml"
        if not path.is_file():
            known = ", ".join(list_drives())
            raise ValueError(f"unknown drive {name_or_path!r}; built-in: {known}")
    try:
        return DrivePreset.model_validate(yaml.safe_load(path.read_text()))
    except (OSError, yaml.YAMLError, ValidationError) as exc:
        raise ValueError(f"{path}: invalid drive preset:\n{exc}") from None


def apply_drive(domain: DomainConfig, drive: str | Path | DrivePreset) -> DomainConfig:
    """``domain`` driven as ``drive``: its trajectory settings replaced by the preset's (those
    the preset leaves out keep the domain's values)."""
    preset = drive if isinstance(drive, DrivePreset) else load_drive(drive)
    trajectory = TrajectoryConfig.model_validate(
        {**domain.trajectory.model_dump(), **preset.trajectory}
    )
    return domain.model_copy(update={"trajectory": trajectory})
