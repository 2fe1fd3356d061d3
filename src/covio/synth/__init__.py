"""The built-in synthetic driving world: domains, drives, scenes and a NumPy ray caster.

>>> from covio.synth import SyntheticSequence, list_domains
>>> seq = SyntheticSequence("sunny_city", frames=50, height=96, width=320, seed=0)
>>> frame = seq[10]   # image, intrinsics, IMU, ground-truth pose and depth
>>> turns = SyntheticSequence("forest_road", frames=80, height=96, width=320, drive="intersection")

The drive presets (:mod:`covio.synth.drives`: stop-and-go, city, highway, intersection,
U-turn) drive any domain at any speed and through sharp turns.

The domains (:mod:`covio.synth.domains`) load at once; the world and its renderer
(:mod:`covio.synth.world`, which brings SciPy) on first use of :class:`SyntheticSequence` or
:func:`synthetic_intrinsics`, so that listing the domains stays quick.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from covio.synth.domains import DomainConfig, list_domains, load_domain
from covio.synth.drives import DrivePreset, apply_drive, list_drives, load_drive

if TYPE_CHECKING:
    from covio.synth.world import SyntheticSequence, synthetic_intrinsics

__all__ = [
    "DomainConfig",
    "DrivePreset",
    "SyntheticSequence",
    "apply_drive",
    "list_domains",
    "list_drives",
    "load_domain",
    "load_drive",
    "synthetic_intrinsics",
]

_FROM_WORLD = ("SyntheticSequence", "synthetic_intrinsics")


def __getattr__(name: str) -> Any:
    if name in _FROM_WORLD:
        from covio.synth import world

        return getattr(world, name)
    raise AttributeError(f"module 'covio.synth' has no attribute {name!r}")
