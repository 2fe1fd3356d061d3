"""Experiment specs: reading a YAML file or a built-in spec (``experiments/*.yaml``), the
environment and command-line overrides, and the expansion into jobs (one per variant and
seed, :meth:`ExperimentSpec.jobs`)."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import string
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from covio.errors import CovioError
from covio.online import OnlineConfig
from covio.online.config import BASELINES

__all__ = [
    "BUILTIN_DIR",
    "MODES",
    "ExperimentSpec",
    "Job",
    "SpecError",
    "Variant",
    "builtin_specs",
    "load_experiments",
    "load_spec",
    "online_config",
    "shift_seed",
]


class SpecError(CovioError, ValueError):
    """A bad experiment spec or request (the message names the file, field or job)."""


# The built-in specs: covio/runs/experiments/*.yaml (package data), beside this package.
BUILTIN_DIR = Path(__file__).parent.parent / "experiments"
TableKind = Literal["continual", "transfer"]
# The learner's modes, then the baselines that show what vision adds (no learning: rows of the
# same tables, so that a table reads CoVIO against inertial dead reckoning).
MODES = ("covio", "no-replay", "only-source", *BASELINES)


@dataclass(frozen=True)
class Variant:
    """One row of the table: a name, a mode and learner settings over the spec's."""

    name: str
    mode: str = "covio"
    learner: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ExperimentSpec:
    """A parsed experiment spec (see the module docstring and ``covio experiment --help``)."""

    name: str
    table: TableKind
    checkpoint: str
    sequences: tuple[str, ...]
    seeds: tuple[int, ...]
    variants: tuple[Variant, ...]
    learner: Mapping[str, Any] = field(default_factory=dict)
    lengths_m: tuple[float, ...] = (10.0, 20.0, 30.0, 40.0)
    description: str = ""
    source_format: str | None = None
    source_options: Mapping[str, Any] = field(default_factory=dict)
    threads: int = 1
    source: str = "<spec>"

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.pop("source")
        return json.loads(json.dumps(data))

    def jobs(self) -> list[Job]:
        """Every (variant, seed) job, seeds inner."""
        jobs = []
        for variant in self.variants:
            config = online_config(variant, self.learner, self.source)
            for seed in self.seeds:
                jobs.append(
                    Job(
                        name=_safe(f"{variant.name}__s{seed}"),
                        variant=variant.name,
                        seed=seed,
                        kind=self.table,
                        checkpoint=self.checkpoint,
                        sequences=tuple(shift_seed(s, seed) for s in self.sequences),
                        online=dataclasses.replace(config, seed=seed),
                        lengths_m=self.lengths_m,
                        source_format=self.source_format,
                        source_options=dict(self.source_options),
                        threads=self.threads,
                    )
                )
        return jobs


@dataclass(frozen=True)
class Job:
    """One run of an experiment (a variant with a seed)."""

    name: str
    variant: str
    seed: int
    kind: TableKind
    checkpoint: str
    sequences: tuple[str, ...]
    online: OnlineConfig
    lengths_m: tuple[float, ...]
    source_format: str | None = None
    source_options: Mapping[str, Any] = field(default_factory=dict)
    threads: int = 1

    def to_dict(self) -> dict[str, Any]:
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        data["online"] = self.online.to_dict()
        data["sequences"] = list(self.sequences)
        data["lengths_m"] = list(self.lengths_m)
        data["source_options"] = dict(self.source_options)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Job:
        values = dict(data)
        values["online"] = OnlineConfig.from_dict(values["online"])
        values["sequences"] = tuple(values["sequences"])
        values["lengths_m"] = tuple(values["lengths_m"])
        return cls(**values)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", name)


def shift_seed(spec: str, seed: int) -> str:
    """A ``synth:`` spec with its rendering seed shifted by ``100 · seed`` (others as given)."""
    if not spec.startswith("synth:"):
        return spec
    from covio.specs import parse_synthetic_spec

    parsed = parse_synthetic_spec(spec)
    return dataclasses.replace(parsed, seed=parsed.seed + 100 * seed).spec()


def online_config(variant: Variant, shared: Mapping[str, Any], source: str) -> OnlineConfig:
    """The variant's :class:`OnlineConfig`: defaults, then the spec's ``learner``, then the
    variant's (nested ``replay`` merged), then its mode (``no-replay``: b = 1;
    ``only-source``: no adaptation; ``constant-velocity``, ``speed-only``, ``imu``: that
    baseline, no adaptation)."""
    merged: dict[str, Any] = json.loads(json.dumps(dict(shared)))
    for key, value in dict(variant.learner).items():
        if key == "replay" and isinstance(value, Mapping):
            merged["replay"] = {**merged.get("replay", {}), **value}
        else:
            merged[key] = value
    if variant.mode not in MODES:
        raise SpecError(f"{source}: variant {variant.name!r}: mode must be one of {MODES}")
    if variant.mode == "no-replay":
        merged["batch_size"] = 1
    if variant.mode == "only-source":
        merged["adapt"] = False
    if variant.mode in BASELINES:
        merged["adapt"], merged["baseline"] = False, variant.mode
    try:
        return OnlineConfig.from_dict(merged)
    except (TypeError, ValueError) as exc:
        raise SpecError(f"{source}: variant {variant.name!r}: learner settings: {exc}") from None


def builtin_specs() -> dict[str, Path]:
    """Built-in spec name → file (``covio experiment --list``)."""
    return {path.stem: path for path in sorted(BUILTIN_DIR.glob("*.yaml"))}


def _expand(value: Any, source: str) -> Any:
    """``${VAR}`` in strings from the environment (an unset variable is an error)."""
    if isinstance(value, str) and "$" in value:
        try:
            return string.Template(value).substitute(os.environ)
        except KeyError as exc:
            raise SpecError(
                f"{source}: {value!r} needs the environment variable {exc.args[0]} "
                "(e.g. the root of your KITTI or RobotCar copy)"
            ) from None
    if isinstance(value, list):
        return [_expand(v, source) for v in value]
    if isinstance(value, dict):
        return {k: _expand(v, source) for k, v in value.items()}
    return value


def _read_yaml(spec: str | Path) -> tuple[str, dict[str, Any]]:
    path = Path(spec)
    if not path.is_file():
        builtin = builtin_specs()
        if str(spec) not in builtin:
            raise SpecError(
                f"{spec}: no such spec file or built-in spec (built-in: {', '.join(builtin)})"
            )
        path = builtin[str(spec)]
    source = str(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise SpecError(f"{source}: invalid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise SpecError(f"{source}: expected a mapping at the top level")
    return source, data


def _with_frames(sequence: str, frames: int) -> str:
    if not sequence.startswith("synth:"):
        return sequence
    from covio.specs import parse_synthetic_spec

    return dataclasses.replace(parse_synthetic_spec(sequence), frames=frames).spec()


def _apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any], source: str) -> None:
    unknown = sorted(set(overrides) - {"frames", "seeds", "learner", "lengths_m"})
    if unknown:
        raise SpecError(f"{source}: unknown override(s) {unknown}")
    if overrides.get("frames") is not None:
        data["sequences"] = [
            _with_frames(str(s), int(overrides["frames"])) for s in data["sequences"]
        ]
    if overrides.get("seeds") is not None:
        data["seeds"] = list(overrides["seeds"])
    if overrides.get("lengths_m") is not None:
        data["lengths_m"] = list(overrides["lengths_m"])
    if overrides.get("learner"):
        data["learner"] = {**dict(data.get("learner") or {}), **dict(overrides["learner"])}


def load_experiments(
    spec: str | Path, overrides: Mapping[str, Any] | None = None
) -> list[ExperimentSpec]:
    """The experiments a spec names: one, or a suite's (``suite: [names]`` with its own
    ``overrides``). ``overrides`` (``frames``: synthetic frames per sequence, ``seeds``,
    ``lengths_m``, ``learner`` settings) apply on top, e.g. from the command line."""
    source, data = _read_yaml(spec)
    if "suite" in data:
        extra = sorted(set(data) - {"suite", "name", "overrides", "description"})
        if extra:
            raise SpecError(f"{source}: a suite takes suite, name, overrides; got {extra}")
        merged = dict(data.get("overrides") or {})
        for key, value in dict(overrides or {}).items():
            if key == "learner":
                merged["learner"] = {**merged.get("learner", {}), **value}
            elif value is not None:
                merged[key] = value
        return [load_spec(name, merged) for name in data["suite"]]
    return [load_spec(spec, overrides)]


def load_spec(spec: str | Path, overrides: Mapping[str, Any] | None = None) -> ExperimentSpec:
    """One experiment: a YAML file or the name of a built-in spec (see
    :func:`load_experiments` for ``overrides``); ValueError naming the file and field."""
    source, data = _read_yaml(spec)
    if "suite" in data:
        raise SpecError(f"{source}: a suite of experiments (use load_experiments)")
    data = _expand(data, source)
    for key in ("sequences", "seeds"):
        if key not in data:
            raise SpecError(f"{source}: missing field {key!r}")
    _apply_overrides(data, dict(overrides or {}), source)
    known = {f.name for f in dataclasses.fields(ExperimentSpec)} - {"source"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SpecError(f"{source}: unknown field(s) {unknown}; fields: {sorted(known)}")
    for key in ("name", "table", "sequences", "seeds", "variants"):
        if key not in data:
            raise SpecError(f"{source}: missing field {key!r}")
    if data["table"] not in ("continual", "transfer"):
        raise SpecError(f"{source}: table must be 'continual' or 'transfer', got {data['table']!r}")
    variants = []
    for index, entry in enumerate(data["variants"]):
        if not isinstance(entry, dict) or "name" not in entry:
            raise SpecError(f"{source}: variants[{index}] must be a mapping with a 'name'")
        extra = sorted(set(entry) - {"name", "mode", "learner"})
        if extra:
            raise SpecError(f"{source}: variants[{index}]: unknown field(s) {extra}")
        variants.append(
            Variant(
                str(entry["name"]), entry.get("mode", "covio"), dict(entry.get("learner") or {})
            )
        )
    if len({v.name for v in variants}) != len(variants):
        raise SpecError(f"{source}: variant names must be unique")
    seeds = tuple(int(s) for s in data["seeds"])
    if not seeds or len(set(seeds)) != len(seeds):
        raise SpecError(f"{source}: seeds must be a non-empty list of distinct integers")
    sequences = tuple(str(s) for s in data["sequences"])
    if not sequences or (data["table"] == "continual" and len(sequences) < 1):
        raise SpecError(f"{source}: sequences must not be empty")
    spec_obj = ExperimentSpec(
        name=str(data["name"]),
        table=data["table"],
        checkpoint=str(data.get("checkpoint", "shipped")),
        sequences=sequences,
        seeds=seeds,
        variants=tuple(variants),
        learner=dict(data.get("learner") or {}),
        lengths_m=tuple(float(x) for x in data.get("lengths_m", (10, 20, 30, 40))),
        description=str(data.get("description", "")),
        source_format=data.get("source_format"),
        source_options=dict(data.get("source_options") or {}),
        threads=int(data.get("threads", 1)),
        source=source,
    )
    spec_obj.jobs()  # every variant's settings are checked here
    return spec_obj
