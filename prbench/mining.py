"""Hard-negative mining: which negatives a tuple gets, apart from the loss.

Two miners, registered in :data:`prbench.catalog.MINERS`:

* ``latent_knn`` — the official schedule (reference §6, identical in PointNetVLAD, its PyTorch
  port, PCAN and SOE-Net; only the constants differ, and they live in the method cards). From epoch
  ``start_epoch`` (0-based; the code's ``epoch > 5`` is 6), after the training step of in-epoch
  iteration ``i`` with ``i % refresh_every == refresh_offset``, descriptors of *all* training
  submaps are recomputed in eval mode into a cache that persists across epochs. While the cache
  exists, each query's negatives are: its current descriptor; its negatives shuffled and the first
  ``sampled`` taken; a KD-tree (sklearn) on their cached descriptors; the ``hard`` nearest; the
  remaining slots filled with random negatives not in the hard set. Before the cache exists the
  negatives are random.
* ``none`` — random negatives throughout.

A miner holds state (the cache) that a checkpoint saves, so a resumed run mines what an
uninterrupted one would.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .data.tuples import negative_count, random_negatives
from .errors import PrbenchError
from .catalog import MINERS
from .specs import resolve_call

__all__ = ["RandomNegatives", "LatentKNNMiner", "build_miner", "hard_negatives"]


def hard_negatives(ts, i: int, query_descriptor: np.ndarray, cache: np.ndarray, sampled: int,
                   hard: int, rng: np.random.Generator) -> np.ndarray:
    """The ``hard`` negatives of query ``i`` nearest to ``query_descriptor`` among ``sampled``
    random ones (``get_random_hard_negatives``), nearest first."""
    from sklearn.neighbors import KDTree

    candidates = np.asarray(ts.sample_negatives(i, min(sampled, negative_count(ts, i)), rng), dtype=np.int64)
    if len(candidates) == 0:
        return candidates
    k = min(hard, len(candidates))
    tree = KDTree(np.asarray(cache[candidates], dtype=np.float64))
    _, idx = tree.query(np.asarray(query_descriptor, dtype=np.float64).reshape(1, -1), k=k)
    return candidates[idx[0]]


class RandomNegatives:
    """No mining: N random negatives per query."""

    name = "none"
    active = False

    def due(self, epoch: int, iteration: int) -> bool:
        return False

    def refresh(self, descriptors: np.ndarray) -> None:  # pragma: no cover - never due
        pass

    def negatives(self, ts, i: int, query_descriptor: np.ndarray | None, count: int,
                  rng: np.random.Generator) -> np.ndarray | None:
        return random_negatives(ts, i, count, rng)

    def state_dict(self) -> dict:
        return {"name": self.name}

    def load_state_dict(self, state: dict) -> None:
        pass

    def __repr__(self) -> str:
        return "RandomNegatives()"


class LatentKNNMiner:
    """The official cached-latent mining: the ``hard`` nearest of ``sampled`` random negatives."""

    name = "latent_knn"

    def __init__(self, start_epoch: int = 6, refresh_every: int = 700, refresh_offset: int = 29,
                 sampled: int = 4000, hard: int = 10):
        for key, v, low in (("start_epoch", start_epoch, 0), ("refresh_every", refresh_every, 1),
                            ("refresh_offset", refresh_offset, 0), ("sampled", sampled, 1),
                            ("hard", hard, 0)):
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise PrbenchError(f"train.mining.{key} must be an integer >= {low}, got {v!r}")
        if hard > sampled:
            raise PrbenchError(f"train.mining.hard ({hard}) must not exceed train.mining.sampled ({sampled})")
        self.start_epoch = start_epoch
        self.refresh_every = refresh_every
        self.refresh_offset = refresh_offset
        self.sampled = sampled
        self.hard = hard
        self.cache: np.ndarray | None = None

    @property
    def active(self) -> bool:
        """True once descriptors are cached: tuples then need the query's current descriptor."""
        return self.cache is not None

    def due(self, epoch: int, iteration: int) -> bool:
        """Whether to re-embed the training set after the step of in-epoch ``iteration``."""
        return epoch >= self.start_epoch and iteration % self.refresh_every == self.refresh_offset

    def refresh(self, descriptors: np.ndarray) -> None:
        self.cache = np.ascontiguousarray(descriptors, dtype=np.float32)

    def negatives(self, ts, i: int, query_descriptor: np.ndarray | None, count: int,
                  rng: np.random.Generator) -> np.ndarray | None:
        """``count`` negatives of query ``i``: mined while the cache exists, else random."""
        if self.cache is None or self.hard == 0:
            return random_negatives(ts, i, count, rng)
        if query_descriptor is None:
            raise ValueError("latent_knn needs the query's current descriptor once the cache exists")
        hard = hard_negatives(ts, i, query_descriptor, self.cache, self.sampled, min(self.hard, count), rng)
        # fill from a fresh shuffle of the negatives, skipping the hard ones (get_query_tuple)
        fill = random_negatives(ts, i, count, rng)
        if fill is None:
            return None
        fill = fill[~np.isin(fill, hard)][:count - len(hard)]
        out = np.concatenate([hard, fill])
        return out if len(out) == count else None

    def state_dict(self) -> dict:
        import torch

        return {"name": self.name,
                "cache": None if self.cache is None else torch.from_numpy(self.cache.copy())}

    def load_state_dict(self, state: dict) -> None:
        cache = state.get("cache")
        self.cache = None if cache is None else cache.numpy().astype(np.float32, copy=True)

    def __repr__(self) -> str:
        return (f"LatentKNNMiner(start_epoch={self.start_epoch}, refresh_every={self.refresh_every}, "
                f"refresh_offset={self.refresh_offset}, sampled={self.sampled}, hard={self.hard})")


MINERS.register("none", RandomNegatives, aliases=["random"])
MINERS.register("latent_knn", LatentKNNMiner, aliases=["official"])


def build_miner(name_or_obj: Any, **params: Any) -> Any:
    """A miner from a registered name (``latent_knn``, ``none``) and its parameters, or a miner
    object (anything with ``due``, ``refresh``, ``negatives``, ``active``) as it is."""
    params = {k: v for k, v in params.items() if v is not None}
    if not isinstance(name_or_obj, str):
        for attr in ("due", "refresh", "negatives"):
            if not hasattr(name_or_obj, attr):
                raise PrbenchError(f"miner {name_or_obj!r} has no {attr}(); see prbench.mining")
        return name_or_obj
    spec = resolve_call(MINERS, "miner", {"name": name_or_obj, **params}, explicit=params,
                        where="build_miner", key="train.mining", origin="build_miner(..., {param}=...)")
    return MINERS.build(spec.name, **spec.kwargs)
