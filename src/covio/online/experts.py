"""The deployments as experts (beyond the paper; :attr:`covio.online.OnlineConfig.experts`).

Parameter isolation against forgetting, chosen by the look, not by a label (in the spirit of
Expert Gate, Aljundi et al., CVPR 2017, with feature prototypes in place of its autoencoders):
when a deployment hands on (:meth:`covio.online.Learner.consolidate`), the decoder weights it
hands on (its final fast weights; with a generalizer, the generalizer's at that moment: the
slow copy of this deployment's learning, before the next deployment moves it) are kept as an
*expert*, with a *prototype*: the mean of the L2-normalised pooled
DepthNet-encoder features of the triplets it adapted on (the replay buffer's feature, from the
frozen encoder), normalised again. A frozen learner (``adapt=False``: the experiments' "after
all" rows, the transfer matrix's evaluations) then takes, at the first kept frame of each
sequence, the expert whose prototype has the highest cosine similarity with that frame's
feature, and puts the weights it replaced back at its next hand-on, so that networks it shares
with a learning learner are left as they were. The learning learner itself is the paper's: its
fast weights carry on (or the generalizer's, with one) whatever the experts hold.

The bank holds at most ``max_experts``; one more merges the two whose prototypes are the most
alike (their weights and prototypes averaged, each weighing its number of triplets), so a
robot that returns to one place again and again keeps one expert of it, not one per visit.
Memory: one copy of the decoders' weights per expert (17.9 MB in float32 at the shipped
model's size).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

__all__ = ["Expert", "ExpertBank", "ExpertStateError"]


class ExpertStateError(ValueError):
    """A saved expert bank that does not fit the learner (names the field)."""


@dataclass
class Expert:
    """One deployment's final decoder weights and the look they were learned on.

    Attributes:
        name: the deployment's sequence name (``a+b`` after a merge).
        prototype: ``(C,)`` unit vector, the mean pooled encoder feature of its triplets.
        weights: the learning weights, in the learner's order (on the CPU).
        triplets: how many triplets the prototype averages.
    """

    name: str
    prototype: Tensor
    weights: list[Tensor]
    triplets: int


def _unit(vector: Tensor) -> Tensor:
    return vector / vector.norm().clamp_min(1e-12)


class ExpertBank:
    """The experts so far and the current deployment's running feature sum."""

    def __init__(self, max_experts: int = 8) -> None:
        if isinstance(max_experts, bool) or not isinstance(max_experts, int) or max_experts < 1:
            raise ValueError(f"max_experts must be an integer >= 1, got {max_experts!r}")
        self.max_experts = max_experts
        self.experts: list[Expert] = []
        self.feature_sum: Tensor | None = None
        self.feature_count = 0

    def __len__(self) -> int:
        return len(self.experts)

    def observe(self, feature: Tensor) -> None:
        """Add one adapted triplet's ``(C,)`` unit feature to the current deployment's sum."""
        feature = feature.detach().float().cpu().reshape(-1)
        if self.feature_sum is not None and self.feature_sum.shape != feature.shape:
            raise ValueError(
                f"expert feature: expected {tuple(self.feature_sum.shape)}, got "
                f"{tuple(feature.shape)}"
            )
        self.feature_sum = (
            feature.clone() if self.feature_sum is None else self.feature_sum + feature
        )
        self.feature_count += 1

    def take_in(self, name: str, weights: Sequence[Tensor]) -> Expert | None:
        """The current deployment (if it adapted on any triplet) becomes an expert with
        ``weights`` (copied); over ``max_experts`` the two most alike merge. Returns the new
        expert (``None``: nothing to take in)."""
        if self.feature_sum is None or self.feature_count == 0:
            return None
        expert = Expert(
            name=name,
            prototype=_unit(self.feature_sum),
            weights=[w.detach().float().cpu().clone() for w in weights],
            triplets=self.feature_count,
        )
        self.experts.append(expert)
        self.feature_sum, self.feature_count = None, 0
        if len(self.experts) > self.max_experts:
            self._merge_most_alike()
        return expert

    def similarities(self, feature: Tensor) -> Tensor:
        """``(E,)`` cosine similarity of a ``(C,)`` feature with every prototype."""
        if not self.experts:
            return torch.empty(0)
        prototypes = torch.stack([e.prototype for e in self.experts])
        return prototypes @ _unit(feature.detach().float().cpu().reshape(-1))

    def nearest(self, feature: Tensor) -> tuple[Expert, float]:
        """The expert whose prototype is the most similar to ``feature``, and the similarity
        (ties: the earlier expert)."""
        if not self.experts:
            raise ValueError("no experts: nothing to choose from")
        sims = self.similarities(feature)
        best = int(torch.argmax(sims))
        return self.experts[best], float(sims[best])

    def _merge_most_alike(self) -> None:
        prototypes = torch.stack([e.prototype for e in self.experts])
        sims = prototypes @ prototypes.T
        sims.fill_diagonal_(-float("inf"))
        flat = int(torch.argmax(sims))
        i, j = sorted(divmod(flat, len(self.experts)))
        a, b = self.experts[i], self.experts[j]
        n = a.triplets + b.triplets
        wa, wb = a.triplets / n, b.triplets / n
        merged = Expert(
            name=f"{a.name}+{b.name}",
            prototype=_unit(wa * a.prototype + wb * b.prototype),
            weights=[wa * x + wb * y for x, y in zip(a.weights, b.weights, strict=True)],
            triplets=n,
        )
        self.experts[i] = merged
        del self.experts[j]

    # ---------------------------------------------------------------- state
    def state(self) -> dict[str, Any]:
        """Tensors and plain values only (a learner state's ``experts``)."""
        return {
            "max_experts": self.max_experts,
            "experts": [
                {
                    "name": e.name,
                    "prototype": e.prototype.clone(),
                    "weights": [w.clone() for w in e.weights],
                    "triplets": e.triplets,
                }
                for e in self.experts
            ],
            "feature_sum": None if self.feature_sum is None else self.feature_sum.clone(),
            "feature_count": self.feature_count,
        }

    def load_state(self, state: Any, shapes: Sequence[tuple[int, ...]]) -> None:
        """Restore :meth:`state`, every field checked (the learning weights' ``shapes``)
        before anything changes; :class:`ExpertStateError` names the field otherwise."""
        if not isinstance(state, dict):
            raise ExpertStateError(f"experts: expected a mapping, got {type(state).__name__}")
        experts = state.get("experts")
        if not isinstance(experts, list):
            raise ExpertStateError(f"experts.experts: expected a list, got {experts!r:.60}")
        loaded: list[Expert] = []
        dim: tuple[int, ...] | None = None
        for k, e in enumerate(experts):
            where = f"experts.experts[{k}]"
            if not isinstance(e, dict):
                raise ExpertStateError(f"{where}: expected a mapping")
            name, proto, weights, triplets = (
                e.get("name"),
                e.get("prototype"),
                e.get("weights"),
                e.get("triplets"),
            )
            if not isinstance(name, str):
                raise ExpertStateError(f"{where}.name: expected a string, got {name!r:.60}")
            if not isinstance(proto, Tensor) or proto.ndim != 1:
                raise ExpertStateError(f"{where}.prototype: expected a (C,) tensor")
            if dim is not None and tuple(proto.shape) != dim:
                raise ExpertStateError(f"{where}.prototype: {tuple(proto.shape)}, not {dim}")
            dim = tuple(proto.shape)
            if (
                not isinstance(weights, list)
                or not all(isinstance(w, Tensor) for w in weights)
                or [tuple(w.shape) for w in weights] != [tuple(s) for s in shapes]
            ):
                raise ExpertStateError(
                    f"{where}.weights: expected {len(shapes)} tensors of the learning "
                    "weights' shapes"
                )
            if isinstance(triplets, bool) or not isinstance(triplets, int) or triplets < 1:
                raise ExpertStateError(f"{where}.triplets: expected an integer >= 1")
            loaded.append(Expert(name, proto.float(), [w.float() for w in weights], triplets))
        feature_sum, count = state.get("feature_sum"), state.get("feature_count", 0)
        if feature_sum is not None and (
            not isinstance(feature_sum, Tensor) or feature_sum.ndim != 1
        ):
            raise ExpertStateError("experts.feature_sum: expected a (C,) tensor or None")
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise ExpertStateError(
                f"experts.feature_count: expected an integer >= 0, got {count!r}"
            )
        if (feature_sum is None) != (count == 0):
            raise ExpertStateError("experts.feature_sum and feature_count disagree")
        self.experts = loaded
        self.feature_sum = None if feature_sum is None else feature_sum.float()
        self.feature_count = count
