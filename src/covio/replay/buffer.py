"""CoVIO's buffer of triplets: :class:`ReplayBuffer` (images at network resolution kept decoded
in memory and stored losslessly compressed on disk, intrinsics, IMU distances and the image
feature; uniform sampling without replacement; persistence that reloads exactly, in the format
of :mod:`covio.replay.storage`). Which triplets stay is the :class:`DiversitySelector`'s
decision."""

from __future__ import annotations

import dataclasses
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from covio.io import atomic_write_bytes
from covio.replay.config import ReplayConfig
from covio.replay.selector import DiversitySelector
from covio.replay.storage import (
    BUFFER_FORMAT_VERSION,
    INDEX_FILE,
    SAMPLES_DIR,
    ReplayBufferError,
    decode_triplet,
    encode_triplet,
    missing_file,
    read_index,
    write_index,
)

__all__ = ["ReplayBuffer", "ReplaySample", "SampleDraw"]


@dataclass(frozen=True)
class ReplaySample:
    """One stored triplet at network resolution.

    Attributes:
        key: unique id (e.g. ``"<sequence>/<frame index>"``).
        images: ``(3, H, W, 3)`` uint8, frames (t-2, t-1, t); the centre is the target.
        intrinsics: ``(3, 3)`` pixels, for ``H × W``.
        distances_m: ``(2,)`` IMU distances t-2 → t-1 and t-1 → t in metres.
        feature: ``(d,)`` the L2-normalised DepthNet-encoder feature of the centre image.
        meta: free-form JSON-serialisable information (sequence, frame index, ...).
        rotations: optional ``(2, 3)`` the gyro's rotations of the two pairs (axis-angle,
            radians; :attr:`covio.batch.TripletBatch.rotations`), for the gyro rotation loss.
    """

    key: str
    images: np.ndarray
    intrinsics: np.ndarray
    distances_m: np.ndarray
    feature: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    rotations: np.ndarray | None = None


@dataclass(frozen=True)
class SampleDraw:
    """The result of :meth:`ReplayBuffer.sample`: the samples and whether fewer were
    available than asked for (to be said in the per-frame log)."""

    samples: list[ReplaySample]
    requested: int

    @property
    def short(self) -> bool:
        return len(self.samples) < self.requested


class ReplayBuffer:
    """CoVIO's replay buffer of triplets (see :mod:`covio.replay` for the rules).

    Args:
        config: capacity, threshold, policy, diversity test and storage budget
            (:class:`ReplayConfig`).
        seed: seeds the reservoir policy and the sampling.
        directory: where the buffer persists itself (``None``: memory only). Each added sample
            is written at once as ``samples/<n>.png`` (the three frames stacked vertically,
            lossless) and ``index.json`` + ``selector.npz`` are rewritten atomically, so a crash
            at any moment leaves a loadable buffer.

    Images stay decoded in memory, so drawing a sample never re-decodes or resizes anything.
    """

    def __init__(
        self,
        config: ReplayConfig = ReplayConfig(),  # noqa: B008 (frozen: immutable)
        *,
        seed: int = 0,
        directory: str | Path | None = None,
    ) -> None:
        self.selector = DiversitySelector(config, seed=seed)
        self._samples: dict[str, ReplaySample] = {}
        self._files: dict[str, str] = {}
        self._sizes: dict[str, int] = {}
        self._next_file = 0
        self._removed_files: list[str] = []
        self._rng = np.random.default_rng([seed, 1])
        self.directory = None if directory is None else Path(directory)

    @property
    def config(self) -> ReplayConfig:
        """The buffer's settings (the selector's, which holds them)."""
        return self.selector.config

    @property
    def max_bytes(self) -> int | None:
        return self.config.max_bytes

    def __len__(self) -> int:
        return len(self.selector)

    def __contains__(self, key: str) -> bool:
        return key in self._samples

    def keys(self) -> list[str]:
        return [str(k) for k in self.selector.keys()]

    def samples(self) -> list[ReplaySample]:
        return [self._samples[k] for k in self.keys()]

    @property
    def stored_bytes(self) -> int:
        return sum(self._sizes.values())

    @property
    def last_max_similarity(self) -> float:
        """The rule's maximum similarity of the last offered triplet to the buffer, as the
        threshold test saw it (NaN before the first offer and when the buffer was empty;
        :attr:`DiversitySelector.last_max_similarity`)."""
        return self.selector.last_max_similarity

    def offer(self, sample: ReplaySample) -> tuple[bool, list[str]]:
        """Offer a triplet. Returns ``(added, evicted_keys)``; a newcomer evicted at once is
        reported as not added (and not listed)."""
        images = np.asarray(sample.images)
        if (
            images.dtype != np.uint8
            or images.ndim != 4
            or images.shape[0] != 3
            or images.shape[3] != 3
        ):
            raise ValueError(
                f"sample {sample.key}: images must be (3, H, W, 3) uint8, "
                f"got {images.dtype} {images.shape}"
            )
        added, evicted = self.selector.offer(sample.feature, sample.key)
        if not added:
            return False, []
        encoded = encode_triplet(images)
        self._samples[sample.key] = sample
        self._sizes[sample.key] = len(encoded)
        self._files[sample.key] = f"{self._next_file:08d}.png"
        self._next_file += 1
        evicted_keys = [] if evicted is None else [str(evicted)]
        if evicted is not None:
            self._forget(str(evicted))
        if self.max_bytes is not None:
            while self.stored_bytes > self.max_bytes and len(self.selector) > 1:
                evicted_keys.append(str(self.selector.evict_one()))
                self._forget(evicted_keys[-1])
        still_in = sample.key in self._samples
        if self.directory is not None:
            if still_in:
                atomic_write_bytes(self.directory / SAMPLES_DIR / self._files[sample.key], encoded)
            self._write_index()
            # Files of evicted samples go only after the index no longer names them.
            for name in self._removed_files:
                (self.directory / SAMPLES_DIR / name).unlink(missing_ok=True)
        self._removed_files.clear()
        return still_in, [k for k in evicted_keys if k != sample.key]

    def _forget(self, key: str) -> None:
        self._samples.pop(key, None)
        self._sizes.pop(key, None)
        name = self._files.pop(key, None)
        if name is not None:
            self._removed_files.append(name)

    def sample(self, count: int, exclude: str | None = None) -> SampleDraw:
        """Up to ``count`` samples drawn uniformly without replacement, never ``exclude``
        (the current frame's key). Fewer available → all of them (``draw.short`` is True)."""
        if count < 0:
            raise ValueError("count must be >= 0")
        candidates = [k for k in self.keys() if k != exclude]
        take = min(count, len(candidates))
        picks: list[int] = []
        if take:
            picks = [int(i) for i in self._rng.choice(len(candidates), size=take, replace=False)]
        return SampleDraw([self._samples[candidates[i]] for i in picks], count)

    # --- persistence --------------------------------------------------------------------------
    def _write_index(self) -> None:
        assert self.directory is not None
        state = self.selector.state_dict()
        arrays = {k: state.pop(k) for k in ("features", "similarity", "row_sums", "feature_sum")}
        arrays["sample_features"] = (
            np.stack([np.asarray(self._samples[k].feature, dtype=np.float32) for k in self.keys()])
            if len(self)
            else np.zeros((0, 0), np.float32)
        )

        entries = []
        for key in self.keys():
            s = self._samples[key]
            entries.append(
                {
                    "key": key,
                    "file": self._files[key],
                    "bytes": self._sizes[key],
                    "intrinsics": np.asarray(s.intrinsics).tolist(),
                    "distances_m": np.asarray(s.distances_m).tolist(),
                    "meta": s.meta,
                }
            )
            if s.rotations is not None:
                entries[-1]["rotations"] = np.asarray(s.rotations, dtype=np.float64).tolist()
        index = {
            "version": BUFFER_FORMAT_VERSION,
            "selector": state,
            "max_bytes": self.max_bytes,
            "next_file": self._next_file,
            "sampling_rng": self._rng.bit_generator.state,
            "samples": entries,
        }
        write_index(self.directory, index, arrays)

    def save(self, directory: str | Path | None = None) -> Path:
        """Write the whole buffer to ``directory`` (default: its own) and return it."""
        target = Path(directory) if directory is not None else self.directory
        if target is None:
            raise ValueError("no directory given")
        if self.directory is not None and target.resolve() == self.directory.resolve():
            self._write_index()
            return target
        (target / SAMPLES_DIR).mkdir(parents=True, exist_ok=True)
        for key in self.keys():
            atomic_write_bytes(
                target / SAMPLES_DIR / self._files[key], encode_triplet(self._samples[key].images)
            )
        previous, self.directory = self.directory, target
        try:
            self._write_index()
        finally:
            self.directory = previous
        return target

    @classmethod
    def load(cls, directory: str | Path, *, attach: bool = True) -> ReplayBuffer:
        """Load a buffer saved in ``directory``. With ``attach`` it keeps persisting there."""
        directory = Path(directory)
        index_path = directory / INDEX_FILE
        index, arrays = read_index(directory)
        state = dict(index["selector"])
        state["features"] = arrays["features"]
        state["similarity"] = arrays["similarity"]
        state["row_sums"] = arrays["row_sums"]
        if "feature_sum" in arrays:  # saved since the counters (older buffers lack it)
            state["feature_sum"] = arrays["feature_sum"]
        sample_features = arrays["sample_features"]
        sel = DiversitySelector.from_state_dict(state)
        # The budget is stored next to the selector's settings (format version 1).
        sel.config = dataclasses.replace(sel.config, max_bytes=index["max_bytes"])
        buf = cls(sel.config)
        buf.selector = sel
        buf._next_file = int(index["next_file"])
        buf._rng.bit_generator.state = index["sampling_rng"]
        by_key = {e["key"]: e for e in index["samples"]}
        for row, key in enumerate(buf.keys()):
            entry = by_key.get(key)
            if entry is None:
                raise ReplayBufferError(f"{index_path}: selector key {key!r} has no sample entry")
            path = directory / SAMPLES_DIR / entry["file"]
            if not path.is_file():
                raise missing_file(path, f"image file of replay sample {key!r} is missing")
            images = decode_triplet(path.read_bytes(), path)
            buf._samples[key] = ReplaySample(
                key=key,
                images=images,
                intrinsics=np.array(entry["intrinsics"]),
                distances_m=np.array(entry["distances_m"]),
                feature=sample_features[row],
                meta=entry["meta"],
                rotations=_rotations(entry, index_path, key),
            )
            buf._files[key] = entry["file"]
            buf._sizes[key] = int(entry["bytes"])
        if attach:
            buf.directory = directory
        return buf

    def copy_to(self, directory: str | Path) -> ReplayBuffer:
        """Save to ``directory`` and return the buffer loaded from there (to carry a buffer to
        the next deployment without touching the original)."""
        directory = Path(directory)
        if directory.exists():
            shutil.rmtree(directory)
        self.save(directory)
        return ReplayBuffer.load(directory)


def _rotations(entry: dict[str, Any], index_path: Path, key: str) -> np.ndarray | None:
    """A sample entry's gyro rotations ``(2, 3)`` (absent: none, as in buffers written before
    the gyro rotation loss)."""
    if entry.get("rotations") is None:
        return None
    rotations = np.asarray(entry["rotations"], dtype=np.float64)
    if rotations.shape != (2, 3):
        raise ReplayBufferError(
            f"{index_path}: sample {key!r}: rotations: expected (2, 3), got {rotations.shape}"
        )
    return rotations
