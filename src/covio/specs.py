"""Sequence specs: the strings that name the sequences of a run (``covio adapt SEQ ...``).

* ``synth:DOMAIN[:drive=NAME][:seed=S][:frames=N]``: a built-in synthetic domain (default seed
  0, 200 frames), driven its own way or as a drive preset (:mod:`covio.synth.drives`:
  ``stop_and_go``, ``city``, ``highway``, ``intersection``, ``u_turn``), rendered at the
  requested resolution;
* any path that :func:`covio.data.open_source` reads (KITTI, EuRoC, folder, bag, Cityscapes,
  RobotCar), resized to the requested resolution; a path holding several sequences (a KITTI
  root) names all of them, in order.

:func:`open_sequences` is the one place that turns specs into sequences; every command and
library run uses it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from covio.data.frame import DataError, Sequence
from covio.data.sources import open_source
from covio.synth import SyntheticSequence

__all__ = ["SyntheticSpec", "open_sequences", "parse_synthetic_spec", "safe_name"]


@dataclass(frozen=True)
class SyntheticSpec:
    """A parsed ``synth:`` spec."""

    domain: str
    seed: int = 0
    frames: int = 200
    drive: str | None = None  # a drive preset (covio.synth.drives); None: the domain's own

    @property
    def name(self) -> str:
        drive = "" if self.drive is None else f"_{self.drive}"
        return f"{self.domain}{drive}_s{self.seed}"

    def spec(self) -> str:
        """The spec string that parses back to this."""
        drive = "" if self.drive is None else f":drive={self.drive}"
        return f"synth:{self.domain}{drive}:seed={self.seed}:frames={self.frames}"


def parse_synthetic_spec(spec: str) -> SyntheticSpec:
    """``synth:DOMAIN[:drive=NAME][:seed=S][:frames=N]`` → :class:`SyntheticSpec` (DataError if
    malformed; the domain and drive names are checked when the sequence is made)."""
    parts = spec.split(":")
    if parts[0] != "synth" or len(parts) < 2 or not parts[1]:
        raise DataError(f"{spec!r}: expected synth:DOMAIN[:drive=NAME][:seed=S][:frames=N]")
    values: dict[str, int] = {}
    drive: str | None = None
    for part in parts[2:]:
        key, sep, value = part.partition("=")
        if key == "drive" and sep and value:
            drive = value
            continue
        if not sep or key not in ("seed", "frames") or not value.lstrip("-").isdigit():
            raise DataError(f"{spec!r}: bad option {part!r} (drive=NAME, seed=S or frames=N)")
        values[key] = int(value)
    if values.get("frames", 1) < 1:
        raise DataError(f"{spec!r}: frames must be >= 1")
    return SyntheticSpec(parts[1], drive=drive, **values)


def safe_name(name: str) -> str:
    """A sequence name usable as a folder name (runs of other characters become ``_``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def open_sequences(
    specs: str | Iterable[str],
    height: int,
    width: int,
    format: str | None = None,
    source_options: Mapping[str, Any] | None = None,
) -> list[tuple[str, Sequence]]:
    """The ``(name, sequence)`` pairs that ``specs`` name, in order, at ``height × width``.

    ``format`` and ``source_options`` apply to the path specs (see
    :func:`covio.data.open_source`); names are made folder-safe (:func:`safe_name`).
    """
    opened: list[tuple[str, Sequence]] = []
    for spec in [specs] if isinstance(specs, str) else list(specs):
        if spec.startswith("synth:"):
            parsed = parse_synthetic_spec(spec)
            sequence: Sequence = SyntheticSequence(
                parsed.domain, parsed.frames, height, width, parsed.seed, drive=parsed.drive
            )
            opened.append((parsed.name, sequence))
            continue
        found = open_source(spec, format, height=height, width=width, **dict(source_options or {}))
        for one in found if isinstance(found, list) else [found]:
            opened.append((safe_name(one.name), one))
    return opened
