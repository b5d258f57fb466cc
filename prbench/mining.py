"""Hard-negative mining: which negatives a tuple gets, apart from the loss.

Two miners, registered in :data:`prbench.catalog.MINERS`:

* ``latent_knn`` — the official schedule (reference §6, identical in PointNetVLAD, its PyTorch
  port, PCAN and SOE-Net; only the constants differ, and they live in the method cards). From epoch
  ``start_epoch`` (0-based; the code's ``epoch > 5`` is 6), after the training step of in-epoch
  iteration ``i`` with ``i % refresh_every == refresh_offset``, descriptors of *all* training
  submaps are recomputed in eval mode into a cache that persists across epochs. While the cache
  exists, each query's negatives are: its current descriptor; its negatives shuffled and the first
  ``sampled`` taken; the ``hard`` nearest of them by their cached descriptors (the official code
  builds a KD-tree over them per query; :func:`hard_negatives` takes the same neighbours from one
  distance pass and a sort, on the device the cache lives on); the remaining slots filled with
  random negatives not in the hard set. Before the cache exists the negatives are random.
* ``none`` — random negatives throughout.

The nearest ``hard`` are the KD-tree's rows: squared Euclidean distances summed from the float64
differences (the KD-tree's arithmetic up to the order of the float64 sum, not the
``|a|² + |b|² − 2a·b`` expansion, whose cancellation reorders near neighbours in float32), ties
to the earlier candidate
(``tests/test_mining.py`` against sklearn's ``KDTree`` on random caches and on near neighbours;
at the paper's 4,000 × 256, 2.7 ms a query against the KD-tree's 309 ms on random descriptors,
``tests/benchmarks/test_bench_mining.py``).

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

__all__ = ["RandomNegatives", "LatentKNNMiner", "build_miner", "hard_negatives", "nearest_rows",
           "kdtree_nearest_rows"]


def hard_negatives(ts, i: int, query_descriptor, cache, sampled: int, hard: int,
                   rng: np.random.Generator) -> np.ndarray:
    """The ``hard`` negatives of query ``i`` nearest to ``query_descriptor`` among ``sampled``
    random ones (``get_random_hard_negatives``), nearest first. ``cache``: the descriptors of every
    training submap, a NumPy array or a torch tensor (on any device: the distances are computed
    there)."""
    candidates = np.asarray(ts.sample_negatives(i, min(sampled, negative_count(ts, i)), rng), dtype=np.int64)
    if len(candidates) == 0:
        return candidates
    return candidates[nearest_rows(cache, candidates, query_descriptor, min(hard, len(candidates)))]


def nearest_rows(cache, rows: np.ndarray, query, k: int) -> np.ndarray:
    """Positions in ``rows`` of the ``k`` rows of ``cache`` nearest to ``query``, nearest first,
    equal distances in ``rows`` order: what ``KDTree(cache[rows]).query(query, k)`` returns,
    from one pass of float64 squared differences (:func:`kdtree_nearest_rows` is the KD-tree)."""
    import torch

    c = cache if isinstance(cache, torch.Tensor) else torch.from_numpy(np.asarray(cache))
    idx = torch.from_numpy(np.asarray(rows, dtype=np.int64)).to(c.device)
    q = torch.as_tensor(query).to(device=c.device, dtype=torch.float64).reshape(1, -1)
    d2 = (c.index_select(0, idx).to(torch.float64) - q).square_().sum(1)
    return torch.sort(d2, stable=True).indices[:k].cpu().numpy()


def kdtree_nearest_rows(cache: np.ndarray, rows: np.ndarray, query: np.ndarray, k: int) -> np.ndarray:
    """The official way (a KD-tree over the candidates' cached descriptors, per query), kept for
    the tests and the benchmark that hold :func:`nearest_rows` to it."""
    from sklearn.neighbors import KDTree

    tree = KDTree(np.asarray(cache[rows], dtype=np.float64))
    _, idx = tree.query(np.asarray(query, dtype=np.float64).reshape(1, -1), k=k)
    return idx[0]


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
        self.device = None              # where the distances are computed (the training device)
        self._device_cache = None       # the cache's copy there, off the CPU

    @property
    def active(self) -> bool:
        """True once descriptors are cached: tuples then need the query's current descriptor."""
        return self.cache is not None

    def due(self, epoch: int, iteration: int) -> bool:
        """Whether to re-embed the training set after the step of in-epoch ``iteration``."""
        return epoch >= self.start_epoch and iteration % self.refresh_every == self.refresh_offset

    def to(self, device) -> "LatentKNNMiner":
        """Compute the distances on ``device`` (the engine passes the training device): the cache is
        copied there once per refresh, not per query."""
        import torch

        self.device = None if device is None else torch.device(device)
        self._place()
        return self

    def _place(self) -> None:
        import torch

        off_cpu = self.cache is not None and self.device is not None and self.device.type != "cpu"
        self._device_cache = torch.from_numpy(self.cache).to(self.device) if off_cpu else None

    def refresh(self, descriptors: np.ndarray) -> None:
        self.cache = np.ascontiguousarray(descriptors, dtype=np.float32)
        self._place()

    def negatives(self, ts, i: int, query_descriptor: np.ndarray | None, count: int,
                  rng: np.random.Generator) -> np.ndarray | None:
        """``count`` negatives of query ``i``: mined while the cache exists, else random."""
        if self.cache is None or self.hard == 0:
            return random_negatives(ts, i, count, rng)
        if query_descriptor is None:
            raise ValueError("latent_knn needs the query's current descriptor once the cache exists")
        cache = self._device_cache if self._device_cache is not None else self.cache
        hard = hard_negatives(ts, i, query_descriptor, cache, self.sampled, min(self.hard, count), rng)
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
        self._place()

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
