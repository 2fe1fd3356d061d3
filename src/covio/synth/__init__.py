"""The built-in synthetic driving world: domains, drives, scenes and a NumPy ray caster.

>>> from covio.synth import SyntheticSequence, list_domains
>>> seq = SyntheticSequence("sunny_city", frames=50, height=96, width=320, seed=0)
>>> frame = seq[10]   # image, intrinsics, IMU, ground-truth pose and depth
"""

from covio.synth.domains import DomainConfig, list_domains, load_domain
from covio.synth.world import SyntheticSequence, synthetic_intrinsics

__all__ = [
    "DomainConfig",
    "SyntheticSequence",
    "list_domains",
    "load_domain",
    "synthetic_intrinsics",
]
