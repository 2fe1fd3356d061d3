"""The fixed-size, diversity-maximising replay buffer of CoVIO.

Two layers:

* :class:`DiversitySelector` — the selection logic alone, for any stream of feature vectors
  (other continual-learning tasks can use it): which keys to keep so that the kept set is as
  diverse as possible under a size limit.
* :class:`ReplayBuffer` — CoVIO's buffer of triplets: images at network resolution (kept decoded
  in memory, stored losslessly compressed on disk), intrinsics, IMU distances and the image
  feature; uniform sampling without replacement; persistence that reloads exactly.

Rules (the paper's, as defaults):

* Feature of a triplet: the last DepthNet-encoder feature map of the un-augmented centre image,
  global-average-pooled and L2-normalised; similarity is the cosine (a dot product here).
* Add the newcomer iff its maximum similarity to the buffer is below ``threshold`` (0.95); the
  first one is always added.
The settings are one record, :class:`ReplayConfig` (capacity, threshold, policy, diversity
test, storage budget), taken by both layers and by :class:`covio.online.OnlineConfig`.

* When the buffer would exceed ``max_size``, remove ``argmax_i sum_{j != i} sim(i, j)`` over the
  buffer *including* the newcomer — which may itself be removed at once. Ties go to the oldest.
* The pairwise similarity matrix and its row sums are kept up to date incrementally: an offer
  costs O(N·d) (one matrix-vector product) plus O(N) bookkeeping, never an O(N²) recompute.

Alternative policies for ablations, through the same interface: ``"fifo"`` (evict the oldest),
``"reservoir"`` (reservoir sampling: random eviction that keeps a uniform sample of the stream),
and ``use_diversity_test=False`` (every newcomer is a candidate).

An alternative similarity, ``ReplayConfig(similarity_rule="centred")``: the cosine of the
features minus the running mean of every offered feature (:meth:`DiversitySelector.offer` has
the exact rule). With an encoder trained on one world the paper's features of all frames are
nearly parallel (ReLU maps, average-pooled: offered maxima around 0.97-0.99 on the synthetic
domains and on KITTI), so θ = 0.95 admits almost nothing; centring removes that shared part
(measured in ``benchmarks/buffer_similarity.py``).

The buffer can be seen: :meth:`DiversitySelector.counters` (offers, rejected by the test,
admitted, evicted, removed; saved with the buffer, unknown for buffers saved before them),
:attr:`ReplayBuffer.last_max_similarity` (the per-frame log's ``max_similarity``), and
:func:`read_buffer` + :func:`summarise_buffer` (numpy and PIL only: ``covio buffer inspect``
and the report read saved buffers with them).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import numbers
import shutil
from collections.abc import Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from PIL import Image

from covio.io import atomic_write, atomic_write_bytes, atomic_write_text

__all__ = [
    "POLICIES",
    "QUANTILES",
    "SIMILARITY_RULES",
    "BufferSummary",
    "DiversitySelector",
    "ReplayBuffer",
    "ReplayConfig",
    "ReplaySample",
    "SampleDraw",
    "buffer_directory",
    "pairwise_values",
    "read_buffer",
    "similarity_statistics",
    "summarise_buffer",
]

Policy = Literal["diversity", "fifo", "reservoir"]
POLICIES: tuple[Policy, ...] = ("diversity", "fifo", "reservoir")
SimilarityRule = Literal["paper", "centred"]
SIMILARITY_RULES: tuple[SimilarityRule, ...] = ("paper", "centred")
# A centred feature shorter than this (features are unit vectors) is treated as the mean itself.
_CENTRED_EPS = 1e-9
BUFFER_FORMAT_VERSION = 1


@dataclass(frozen=True)
class ReplayConfig:
    """Settings of the replay buffer (defaults: the paper's).

    Attributes:
        max_size: capacity ``N`` in samples (``None``: unlimited, for ablations).
        threshold: diversity threshold ``θ``: a newcomer is admitted only if its maximum cosine
            similarity to the kept features is below it (above 1 admits everything).
        policy: eviction rule when over capacity: ``"diversity"`` (the paper's: the sample with
            the largest similarity sum), ``"fifo"`` (the oldest) or ``"reservoir"`` (reservoir
            sampling).
        use_diversity_test: apply the threshold test before admitting a newcomer.
        max_bytes: optional storage budget of :class:`ReplayBuffer`: the compressed size of all
            stored images in bytes; samples are evicted by the policy's rule until it holds
            (``None``: no budget; :class:`DiversitySelector` ignores it).
        similarity_rule: the similarity of the threshold test and of the diversity eviction:
            ``"paper"`` (default: the cosine of the features) or ``"centred"`` (the cosine of
            the features minus the running mean of every feature offered so far; see
            :meth:`DiversitySelector.offer`).

    The random seed is not a setting here: it is passed next to the configuration (one seed
    per learner, :attr:`covio.online.OnlineConfig.seed`).
    """

    max_size: int | None = 100
    threshold: float = 0.95
    policy: Policy = "diversity"
    use_diversity_test: bool = True
    max_bytes: int | None = None
    similarity_rule: SimilarityRule = "paper"

    def __post_init__(self) -> None:
        for name in ("max_size", "max_bytes"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise ValueError(f"{name}: expected an integer or None, got {value!r}")
            if value < 1:
                raise ValueError(f"{name}: must be >= 1 or None, got {value}")
            object.__setattr__(self, name, int(value))
        if isinstance(self.threshold, bool) or not isinstance(self.threshold, numbers.Real):
            raise ValueError(f"threshold: expected a number, got {self.threshold!r}")
        if not math.isfinite(self.threshold):
            raise ValueError(f"threshold: must be finite, got {self.threshold}")
        object.__setattr__(self, "threshold", float(self.threshold))
        if not isinstance(self.use_diversity_test, bool):
            raise ValueError(
                f"use_diversity_test: expected a bool, got {self.use_diversity_test!r}"
            )
        if self.policy not in POLICIES:
            raise ValueError(f"policy: unknown {self.policy!r}; choose one of {list(POLICIES)}")
        if self.similarity_rule not in SIMILARITY_RULES:
            raise ValueError(
                f"similarity_rule: unknown {self.similarity_rule!r}; "
                f"choose one of {list(SIMILARITY_RULES)}"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (plain numbers, strings, booleans and ``None``). ``similarity_rule`` is
        written only where it is not the default ``"paper"``: a run's description and a
        learner's saved settings stay what they were before the rule existed."""
        data = dataclasses.asdict(self)
        if data["similarity_rule"] == "paper":
            del data["similarity_rule"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ReplayConfig:
        """From :meth:`to_dict` output; missing keys take their defaults, unknown ones fail."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"replay config: unknown keys {unknown}")
        return cls(**data)


class DiversitySelector:
    """Keeps at most ``config.max_size`` keys whose features are as mutually dissimilar as
    possible.

    Args:
        config: capacity, threshold, policy, diversity test and similarity rule
            (:class:`ReplayConfig`; its ``max_bytes`` is the buffer's business and ignored
            here).
        seed: random seed of the reservoir policy.

    Features are L2-normalised on entry (a zero vector is rejected).

    Counters (:meth:`counters`; ``None`` where a buffer saved before they existed cannot
    know them): ``offers`` (every call of :meth:`offer`), ``rejected`` (failed the threshold
    test), ``admitted`` (passed it), ``evicted`` (removed by the policy's rule, a newcomer
    removed at once included), ``removed`` (by :meth:`remove`). Always
    ``len == admitted − evicted − removed`` and ``offers == admitted + rejected``.
    """

    def __init__(self, config: ReplayConfig = ReplayConfig(), *, seed: int = 0) -> None:
        if not isinstance(config, ReplayConfig):
            raise TypeError(f"config: expected a ReplayConfig, got {type(config).__name__}")
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._keys: list[Hashable] = []
        self._arrival: list[int] = []  # arrival counter of each slot (oldest = smallest)
        self._features = np.zeros((0, 0))
        self._similarity = np.zeros((0, 0))
        self._row_sums = np.zeros(0)  # sum over j != i of similarity(i, j)
        self._count = 0  # slots in use
        self._offered = 0  # newcomers that passed the diversity test (reservoir's n)
        self._arrivals = 0
        self._offers: int | None = 0
        self._rejected: int | None = 0
        self._evicted: int | None = 0
        self._removed: int | None = 0
        # Sum and count of every offered feature: the running mean of the "centred" rule.
        self._feature_sum = np.zeros(0)
        self._feature_count = 0
        self.last_max_similarity = math.nan
        """The rule's maximum similarity of the last offered feature to the kept ones (what
        was compared with the threshold; NaN before the first offer and when it met an empty
        selector)."""

    # --- settings -----------------------------------------------------------------------------
    @property
    def max_size(self) -> int | None:
        return self.config.max_size

    @property
    def threshold(self) -> float:
        return self.config.threshold

    @property
    def policy(self) -> Policy:
        return self.config.policy

    @property
    def use_diversity_test(self) -> bool:
        return self.config.use_diversity_test

    @property
    def similarity_rule(self) -> SimilarityRule:
        return self.config.similarity_rule

    # --- queries ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._count

    def keys(self) -> list[Hashable]:
        """The kept keys, in slot order."""
        return list(self._keys)

    def features(self) -> np.ndarray:
        """``(N, d)`` L2-normalised features of the kept keys, in slot order."""
        return self._features[: self._count].copy()

    def similarity_matrix(self) -> np.ndarray:
        """``(N, N)`` cosine similarities of the kept keys (slot order, diagonal 1)."""
        return self._similarity[: self._count, : self._count].copy()

    def running_mean(self) -> np.ndarray | None:
        """``(d,)`` mean of every feature offered so far (the "centred" rule's centre;
        ``None`` before the first offer)."""
        if self._feature_count == 0:
            return None
        return self._feature_sum / self._feature_count

    def rule_similarity_matrix(self) -> np.ndarray:
        """``(N, N)`` similarities of the kept keys under the configured rule: the cosine
        (``"paper"``) or the centred cosine at the current running mean (``"centred"``)."""
        if self.similarity_rule == "paper":
            return self.similarity_matrix()
        return self._centred_matrix()

    def max_similarity(self, feature: np.ndarray) -> float:
        """Largest cosine similarity of ``feature`` to a kept feature (-inf when empty)."""
        if self._count == 0:
            return float("-inf")
        f = self._normalise(feature)
        return float(np.max(self._features[: self._count] @ f))

    def counters(self) -> dict[str, int | None]:
        """``offers``, ``rejected``, ``admitted``, ``evicted``, ``removed`` (see the class
        docstring; ``None``: unknown, the buffer was saved before it was counted)."""
        return {
            "offers": self._offers,
            "rejected": self._rejected,
            "admitted": self._offered,
            "evicted": self._evicted,
            "removed": self._removed,
        }

    # --- updates ------------------------------------------------------------------------------
    def offer(self, feature: np.ndarray, key: Hashable) -> tuple[bool, Hashable | None]:
        """Offer a newcomer. Returns ``(added, evicted_key)``.

        ``added`` is False when the newcomer failed the diversity test (``evicted_key`` None)
        or when it was admitted and then chosen for eviction at once (``evicted_key`` is then
        the newcomer's own key). Otherwise ``evicted_key`` is the key removed to make room, or
        None.

        The similarity of the test (and of the diversity eviction) is the rule's:

        * ``"paper"``: ``sim(a, b) = a · b`` of the unit features.
        * ``"centred"``: ``sim(a, b) = cos(a − μ, b − μ)``, with ``μ`` the mean of the unit
          features of *every* offer so far, this newcomer's included (rejected ones too: the
          stream's common component, which the ReLU-then-average-pooled features of one world
          share). A centred vector shorter than 1e-9 counts as the mean itself: its similarity
          to everything is 1. The kept features are stored raw and re-centred at each offer
          (O(N·d)); the eviction's row sums are those of the centred cosine matrix, derived
          from the kept raw Gram matrix (O(N²), no O(N²·d) recompute).
        """
        if key in self._keys:
            raise KeyError(f"key {key!r} is already in the selector")
        f = self._normalise(feature)
        n = self._count
        if n == 0:
            self._ensure_capacity(1, f.size)
        elif f.size != self._features.shape[1]:
            raise ValueError(f"feature has {f.size} dims, the selector {self._features.shape[1]}")
        self._offers = _plus_one(self._offers)
        if self._feature_sum.shape != f.shape:
            self._feature_sum, self._feature_count = np.zeros_like(f), 0
        self._feature_sum += f
        self._feature_count += 1
        sims = self._features[:n] @ f
        test = sims if self.similarity_rule == "paper" else self._centred_similarities(f)
        self.last_max_similarity = float(np.max(test)) if n else math.nan
        if n and self.use_diversity_test and float(np.max(test)) >= self.threshold:
            self._rejected = _plus_one(self._rejected)
            return False, None
        self._offered += 1
        if self.policy == "reservoir" and self.max_size is not None and n >= self.max_size:
            # Reservoir sampling: the newcomer replaces a uniformly chosen slot with
            # probability max_size / offered, so the kept set stays a uniform sample.
            j = int(self._rng.integers(self._offered))
            self._evicted = _plus_one(self._evicted)
            if j >= self.max_size:
                return False, key
            evicted = self._keys[j]
            self._remove_slot(j)
            self._append(f, key, self._features[: self._count] @ f)
            return True, evicted
        self._append(f, key, sims)
        if self.max_size is None or self._count <= self.max_size:
            return True, None
        evicted = self.evict_one()
        return evicted != key, evicted

    def evict_one(self) -> Hashable:
        """Remove one key by the policy's rule and return it (e.g. to meet a storage budget)."""
        if self._count == 0:
            raise IndexError("nothing to evict")
        if self.policy == "diversity":
            if self.similarity_rule == "paper":
                scores = self._row_sums[: self._count]
            else:
                centred = self._centred_matrix()
                scores = centred.sum(1) - np.diag(centred)
            slot = int(np.argmax(scores))
            # argmax returns the first maximum in slot order; make ties go to the oldest.
            best = scores[slot]
            ties = np.flatnonzero(scores == best)
            if ties.size > 1:
                slot = int(ties[np.argmin(np.asarray(self._arrival)[ties])])
        elif self.policy == "fifo":
            slot = int(np.argmin(self._arrival))
        else:
            slot = int(self._rng.integers(self._count))
        key = self._keys[slot]
        self._remove_slot(slot)
        self._evicted = _plus_one(self._evicted)
        return key

    def remove(self, key: Hashable) -> None:
        """Remove a key (e.g. a sample whose files are gone)."""
        self._remove_slot(self._keys.index(key))
        self._removed = _plus_one(self._removed)

    # --- internals ----------------------------------------------------------------------------
    @staticmethod
    def _normalise(feature: np.ndarray) -> np.ndarray:
        f = np.asarray(feature, dtype=np.float64).reshape(-1)
        norm = float(np.linalg.norm(f))
        if not np.isfinite(norm) or norm == 0.0:
            raise ValueError("feature must be finite and non-zero")
        return f / norm

    def _centred_similarities(self, f: np.ndarray) -> np.ndarray:
        """``(N,)`` centred cosine of the unit feature ``f`` to each kept feature."""
        mean = self._feature_sum / self._feature_count
        kept = self._features[: self._count] - mean
        centred = f - mean
        norm = float(np.linalg.norm(centred))
        norms = np.linalg.norm(kept, axis=1)
        if norm < _CENTRED_EPS:
            return np.ones(self._count)
        degenerate = norms < _CENTRED_EPS
        sims = (kept @ centred) / (np.where(degenerate, 1.0, norms) * norm)
        sims[degenerate] = 1.0
        return sims

    def _centred_matrix(self) -> np.ndarray:
        """``(N, N)`` centred cosine matrix of the kept features at the running mean, from the
        kept raw Gram matrix: ``(a − μ)·(b − μ) = a·b − a·μ − b·μ + μ·μ``."""
        n = self._count
        if n == 0:
            return np.zeros((0, 0))
        mean = self._feature_sum / self._feature_count
        along = self._features[:n] @ mean
        gram = self._similarity[:n, :n] - along[:, None] - along[None, :] + float(mean @ mean)
        norms = np.sqrt(np.clip(np.diag(gram), 0.0, None))
        degenerate = norms < _CENTRED_EPS
        safe = np.where(degenerate, 1.0, norms)
        matrix = gram / np.outer(safe, safe)
        matrix[degenerate, :] = 1.0
        matrix[:, degenerate] = 1.0
        np.fill_diagonal(matrix, 1.0)
        return matrix

    def _ensure_capacity(self, needed: int, dims: int) -> None:
        cap = self._similarity.shape[0]
        if needed <= cap and self._features.shape[1] == dims:
            return
        new_cap = max(needed, 2 * cap, 8)
        if self.max_size is not None:
            new_cap = max(needed, min(new_cap, self.max_size + 1))
        features = np.zeros((new_cap, dims))
        similarity = np.zeros((new_cap, new_cap))
        row_sums = np.zeros(new_cap)
        n = self._count
        if n:
            features[:n] = self._features[:n]
            similarity[:n, :n] = self._similarity[:n, :n]
            row_sums[:n] = self._row_sums[:n]
        self._features, self._similarity, self._row_sums = features, similarity, row_sums

    def _append(self, f: np.ndarray, key: Hashable, sims: np.ndarray) -> None:
        n = self._count
        self._ensure_capacity(n + 1, f.size)
        self._features[n] = f
        self._similarity[n, :n] = sims
        self._similarity[:n, n] = sims
        self._similarity[n, n] = 1.0
        self._row_sums[:n] += sims
        self._row_sums[n] = float(np.sum(sims))
        self._keys.append(key)
        self._arrival.append(self._arrivals)
        self._arrivals += 1
        self._count = n + 1

    def _remove_slot(self, slot: int) -> None:
        n = self._count
        last = n - 1
        self._row_sums[:n] -= self._similarity[:n, slot]
        if slot != last:
            # Move the last slot into the hole: O(N), and the matrix stays dense.
            self._features[slot] = self._features[last]
            self._similarity[slot, :n] = self._similarity[last, :n]
            self._similarity[:n, slot] = self._similarity[:n, last]
            self._similarity[slot, slot] = 1.0
            self._row_sums[slot] = self._row_sums[last]
            self._keys[slot] = self._keys[last]
            self._arrival[slot] = self._arrival[last]
        self._similarity[last, :n] = 0.0
        self._similarity[:n, last] = 0.0
        self._row_sums[last] = 0.0
        self._keys.pop()
        self._arrival.pop()
        self._count = last

    # --- persistence --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (arrays stay numpy arrays). The settings are
        flat keys (``max_size``, ``threshold``, ``policy``, ``use_diversity_test``,
        ``similarity_rule``), the saved format since version 1; ``offered`` counts the
        admitted newcomers. Keys added later (``similarity_rule``, the counters ``offers``,
        ``rejected``, ``evicted``, ``removed``, the running mean's ``feature_sum`` and
        ``feature_count``) may be absent from older states: :meth:`from_state_dict` reads a
        missing rule as ``"paper"``, a missing counter as unknown (``None``) and a missing mean
        as empty (it restarts)."""
        n = self._count
        return {
            "max_size": self.max_size,
            "threshold": self.threshold,
            "policy": self.policy,
            "use_diversity_test": self.use_diversity_test,
            "similarity_rule": self.similarity_rule,
            "keys": list(self._keys),
            "arrival": list(self._arrival),
            "arrivals": self._arrivals,
            "offered": self._offered,
            "offers": self._offers,
            "rejected": self._rejected,
            "evicted": self._evicted,
            "removed": self._removed,
            "feature_count": self._feature_count,
            "features": self._features[:n].copy(),
            "similarity": self._similarity[:n, :n].copy(),
            "row_sums": self._row_sums[:n].copy(),
            "feature_sum": self._feature_sum.copy(),
            "rng": self._rng.bit_generator.state,
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> DiversitySelector:
        sel = cls(
            ReplayConfig(
                max_size=state["max_size"],
                threshold=state["threshold"],
                policy=state["policy"],
                use_diversity_test=state["use_diversity_test"],
                similarity_rule=state.get("similarity_rule", "paper"),
            )
        )
        features = np.asarray(state["features"], dtype=np.float64)
        n = len(state["keys"])
        if features.shape[0] != n:
            raise ValueError(f"selector state has {n} keys but {features.shape[0]} features")
        if n:
            sel._ensure_capacity(n, features.shape[1])
            sel._features[:n] = features
            sel._similarity[:n, :n] = state["similarity"]
            sel._row_sums[:n] = state["row_sums"]
        sel._keys = list(state["keys"])
        sel._arrival = [int(a) for a in state["arrival"]]
        sel._arrivals = int(state["arrivals"])
        sel._offered = int(state["offered"])
        for name in ("offers", "rejected", "evicted", "removed"):
            value = state.get(name)
            setattr(sel, f"_{name}", None if value is None else int(value))
        if state.get("feature_sum") is not None and int(state.get("feature_count", 0)) > 0:
            sel._feature_sum = np.array(state["feature_sum"], dtype=np.float64)
            sel._feature_count = int(state["feature_count"])
        sel._count = n
        sel._rng.bit_generator.state = state["rng"]
        return sel


def _plus_one(counter: int | None) -> int | None:
    """A counter that stays unknown (``None``) once unknown."""
    return None if counter is None else counter + 1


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
    """

    key: str
    images: np.ndarray
    intrinsics: np.ndarray
    distances_m: np.ndarray
    feature: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SampleDraw:
    """The result of :meth:`ReplayBuffer.sample`: the samples and whether fewer were
    available than asked for (to be said in the per-frame log)."""

    samples: list[ReplaySample]
    requested: int

    @property
    def short(self) -> bool:
        return len(self.samples) < self.requested


def _encode_triplet(images: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.concatenate(list(images), axis=0)).save(
        buffer, format="PNG", compress_level=1
    )
    return buffer.getvalue()


def _decode_triplet(data: bytes, path: Path) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as img:
        stacked = np.asarray(img.convert("RGB"))
    if stacked.shape[0] % 3:
        raise ValueError(
            f"{path}: a stored triplet must stack 3 images, got height {stacked.shape[0]}"
        )
    return stacked.reshape(3, stacked.shape[0] // 3, stacked.shape[1], 3)


class ReplayBuffer:
    """CoVIO's replay buffer of triplets (see the module docstring for the rules).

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
        config: ReplayConfig = ReplayConfig(),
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
        encoded = _encode_triplet(images)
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
                atomic_write_bytes(self.directory / "samples" / self._files[sample.key], encoded)
            self._write_index()
            # Files of evicted samples go only after the index no longer names them.
            for name in self._removed_files:
                (self.directory / "samples" / name).unlink(missing_ok=True)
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

        def write_npz(tmp: Path) -> None:
            with open(tmp, "wb") as handle:
                np.savez(handle, **arrays)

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
        index = {
            "version": BUFFER_FORMAT_VERSION,
            "selector": state,
            "max_bytes": self.max_bytes,
            "next_file": self._next_file,
            "sampling_rng": self._rng.bit_generator.state,
            "samples": entries,
        }
        # Arrays first, index last: the index names what is valid.
        atomic_write(self.directory / "selector.npz", write_npz)
        atomic_write_text(self.directory / "index.json", json.dumps(index, indent=1))

    def save(self, directory: str | Path | None = None) -> Path:
        """Write the whole buffer to ``directory`` (default: its own) and return it."""
        target = Path(directory) if directory is not None else self.directory
        if target is None:
            raise ValueError("no directory given")
        if self.directory is not None and target.resolve() == self.directory.resolve():
            self._write_index()
            return target
        (target / "samples").mkdir(parents=True, exist_ok=True)
        for key in self.keys():
            atomic_write_bytes(
                target / "samples" / self._files[key], _encode_triplet(self._samples[key].images)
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
        index_path = directory / "index.json"
        if not index_path.is_file():
            raise FileNotFoundError(f"{index_path}: no replay buffer index")
        index = json.loads(index_path.read_text())
        if index.get("version") != BUFFER_FORMAT_VERSION:
            raise ValueError(f"{index_path}: unsupported buffer version {index.get('version')}")
        with np.load(directory / "selector.npz") as arrays:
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
                raise ValueError(f"{index_path}: selector key {key!r} has no sample entry")
            path = directory / "samples" / entry["file"]
            if not path.is_file():
                raise FileNotFoundError(f"{path}: image file of replay sample {key!r} is missing")
            images = _decode_triplet(path.read_bytes(), path)
            buf._samples[key] = ReplaySample(
                key=key,
                images=images,
                intrinsics=np.array(entry["intrinsics"]),
                distances_m=np.array(entry["distances_m"]),
                feature=sample_features[row],
                meta=entry["meta"],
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


# --- reading a saved buffer (numpy and PIL only: the evaluation and the CLI use these) --------
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def similarity_statistics(values: np.ndarray) -> dict[str, float] | None:
    """``count``, ``min``, ``mean``, ``max`` and the :data:`QUANTILES` (``q05`` ... ``q95``,
    numpy's linear interpolation) of the finite entries of ``values``; ``None`` when there is
    none."""
    finite = np.asarray(values, dtype=np.float64).reshape(-1)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return None
    stats = {
        "count": float(finite.size),
        "min": float(finite.min()),
        "mean": float(finite.mean()),
        "max": float(finite.max()),
    }
    for q, value in zip(QUANTILES, np.quantile(finite, QUANTILES), strict=True):
        stats[f"q{round(100 * q):02d}"] = float(value)
    return stats


def pairwise_values(matrix: np.ndarray) -> np.ndarray:
    """The ``N (N − 1) / 2`` entries above the diagonal of a square ``(N, N)`` matrix."""
    rows, cols = np.triu_indices(matrix.shape[0], k=1)
    return np.asarray(matrix)[rows, cols]


@dataclass(frozen=True)
class BufferSummary:
    """What :func:`summarise_buffer` says about a replay buffer.

    Attributes:
        directory: where it was read from (``None``: a buffer in memory).
        config: its settings.
        size: samples kept; ``stored_bytes``: their compressed images.
        counters: ``offers``, ``rejected`` (by the threshold test), ``admitted``, ``evicted``,
            ``removed`` (:meth:`DiversitySelector.counters`; ``None``: unknown, the buffer was
            saved before these were counted).
        by_sequence: kept samples per source sequence (the sample's ``meta["sequence"]``).
        pairwise_cosine: :func:`similarity_statistics` of the cosine similarities of all pairs
            of kept samples (``None`` with fewer than 2).
        pairwise_rule: the same for the rule's similarity (the centred cosine for
            ``"centred"``; equal to ``pairwise_cosine`` for ``"paper"``).
        samples: per kept sample in slot order: ``key``, ``sequence``, ``frame`` and
            ``nearest`` (its largest rule similarity to another kept sample; NaN alone).
    """

    directory: Path | None
    config: ReplayConfig
    size: int
    stored_bytes: int
    counters: dict[str, int | None]
    by_sequence: dict[str, int]
    pairwise_cosine: dict[str, float] | None
    pairwise_rule: dict[str, float] | None
    samples: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN written as ``None``)."""

        def clean(value: Any) -> Any:
            if isinstance(value, float) and not math.isfinite(value):
                return None
            if isinstance(value, dict):
                return {k: clean(v) for k, v in value.items()}
            if isinstance(value, list):
                return [clean(v) for v in value]
            return value

        return clean(
            {
                "directory": None if self.directory is None else str(self.directory),
                "config": dataclasses.asdict(self.config),
                "size": self.size,
                "stored_bytes": self.stored_bytes,
                **self.counters,
                "by_sequence": dict(self.by_sequence),
                "pairwise_cosine": self.pairwise_cosine,
                "pairwise_rule": self.pairwise_rule,
                "samples": self.samples,
            }
        )


def summarise_buffer(buffer: ReplayBuffer, directory: str | Path | None = None) -> BufferSummary:
    """Size, counters, sources and similarity statistics of ``buffer`` (``directory``: where it
    was read from, default its own)."""
    selector = buffer.selector
    cosine = selector.similarity_matrix()
    rule = selector.rule_similarity_matrix()
    samples = buffer.samples()
    by_sequence: dict[str, int] = {}
    rows = []
    for i, sample in enumerate(samples):
        sequence = str(sample.meta.get("sequence", "?"))
        by_sequence[sequence] = by_sequence.get(sequence, 0) + 1
        others = np.delete(rule[i], i)
        rows.append(
            {
                "key": sample.key,
                "sequence": sequence,
                "frame": sample.meta.get("frame"),
                "nearest": float(others.max()) if others.size else math.nan,
            }
        )
    return BufferSummary(
        directory=Path(directory) if directory is not None else buffer.directory,
        config=buffer.config,
        size=len(buffer),
        stored_bytes=buffer.stored_bytes,
        counters=selector.counters(),
        by_sequence=by_sequence,
        pairwise_cosine=similarity_statistics(pairwise_values(cosine)),
        pairwise_rule=similarity_statistics(pairwise_values(rule)),
        samples=rows,
    )


def buffer_directory(path: str | Path) -> Path:
    """``path`` itself, or its ``buffer/`` where ``path`` is a folder holding a saved buffer
    there (a sequence folder of a run) rather than one itself."""
    path = Path(path)
    if not (path / "index.json").is_file() and (path / "buffer" / "index.json").is_file():
        return path / "buffer"
    return path


def read_buffer(path: str | Path) -> ReplayBuffer:
    """The replay buffer saved at ``path`` (see :func:`buffer_directory`), read-only (not
    attached). Raises :class:`ValueError` or :class:`FileNotFoundError` naming the path when
    it holds no loadable buffer."""
    path = buffer_directory(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such directory (expected a replay buffer folder)")
    if not (path / "index.json").is_file():
        raise FileNotFoundError(f"{path}: not a replay buffer (no index.json)")
    try:
        return ReplayBuffer.load(path, attach=False)
    except (KeyError, TypeError, json.JSONDecodeError, OSError) as exc:
        if isinstance(exc, FileNotFoundError) and str(path) in str(exc):
            raise
        raise ValueError(
            f"{path}: unreadable replay buffer ({type(exc).__name__}: {exc})"
        ) from None
