"""Training tuples as the official code builds them, and the clouds they are made of.

A training tuple (reference §5-6, ``get_query_tuple``) is, for one query: P positives drawn at
random among the query's positives, N negatives (random, or mined by :mod:`prbench.mining`), and
one other negative n*: a random training submap that is a positive of neither the query nor any
chosen negative. As in the official code, n* is *not* checked against the query or the negatives
themselves. A query with fewer than P positives, fewer than N negatives or no possible n* gives a
*faulty* tuple; the official code then skips the whole batch, and so does the engine.

Clouds are read from the ``.bin`` files once, as float32, into memory (:class:`CloudStore`), with
a torch ``DataLoader`` and worker processes; a profile with fewer than 4096 points per cloud keeps
the points farthest point sampling picks in each file (:mod:`prbench.data.subsample`), the same at
training, mining and evaluation.
Augmentation: a rotation about z by U(-90°, +90°) per cloud, ``pc @ [[c,-s,0],[s,c,0],[0,0,1]]``
(``get_rotated_tuple``; PCAN and SOE-Net use it).
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch

from .._moved import module_getattr
from ..progress import progress_enabled as _progress_enabled
from .files import POINTS_PER_SUBMAP, read_bin
from .subsample import default_workers

__all__ = [
    "load_cloud", "load_clouds", "CloudStore", "rotation_matrices", "rotate_z",
    "random_angles", "QueryTuple", "FAULTS", "choose_positives", "choose_other_negative",
    "random_negatives", "negative_count", "sample_tuple", "epoch_order", "epoch_batches",
    "default_workers",
]

log = logging.getLogger("prbench.data.tuples")


# progress_enabled moved to prbench.progress (prbench/_moved.py)
__getattr__ = module_getattr(__name__)

#: reasons a tuple is faulty (the official code prints FAULTY TUPLE / NO OTHER NEG)
FAULTS = ("few_positives", "few_negatives", "no_other_negative")

# -- clouds --------------------------------------------------------------------------------------

def load_cloud(path: str | os.PathLike, num_points: int = POINTS_PER_SUBMAP, *,
               keep: np.ndarray | None = None) -> np.ndarray:
    """One submap as a ``(num_points, 3)`` float32 array (read as float64, as the format is).

    Fewer than 4096 points: the ones farthest point sampling keeps (:mod:`prbench.data.subsample`);
    ``keep``: those indices when the caller has them already."""
    pts = read_bin(path)
    if keep is None and num_points != pts.shape[0]:
        from .subsample import subset_indices

        keep = subset_indices([path], num_points, total=pts.shape[0], progress=False)[0]
    if keep is not None:
        pts = pts[keep]
    return np.ascontiguousarray(pts, dtype=np.float32)


class _FileClouds(torch.utils.data.Dataset):
    """Clouds read from files; the kept points of every file are looked up (or computed) once."""

    def __init__(self, paths: Sequence[Path], num_points: int, *, progress: bool = False):
        from .subsample import subset_indices

        self.paths = list(paths)
        self.num_points = num_points
        self.keep = subset_indices(self.paths, num_points, progress=progress) if self.paths else None

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, k: int) -> torch.Tensor:
        keep = None if self.keep is None else self.keep[k]
        return torch.from_numpy(load_cloud(self.paths[k], self.num_points, keep=keep))


def load_clouds(data_root: str | os.PathLike, files: Sequence[str], num_points: int, *,
                workers: int | None = None, progress: bool = True,
                desc: str = "loading clouds") -> np.ndarray:
    """The clouds of ``files`` (relative to ``data_root``) as one ``(n, num_points, 3)`` float32
    array, read in parallel by ``workers`` loader processes (default: :func:`default_workers`)."""
    from tqdm.auto import tqdm

    root = Path(data_root)
    paths = [root / f for f in files]
    out = np.empty((len(paths), num_points, 3), dtype=np.float32)
    if not paths:
        return out
    workers = default_workers() if workers is None else workers
    batch = 32
    # its own generator: a DataLoader draws its base seed from the global RNG otherwise, and
    # whether it runs (a cache miss) would shift the training's dropout stream (issue 11)
    loader = torch.utils.data.DataLoader(_FileClouds(paths, num_points, progress=progress), batch_size=batch,
                                         num_workers=workers if len(paths) > batch else 0,
                                         shuffle=False, generator=torch.Generator())
    done = 0
    with tqdm(total=len(paths), desc=desc, unit="cloud", disable=not _progress_enabled(progress),
              leave=False) as bar:
        for block in loader:
            out[done:done + len(block)] = block.numpy()
            done += len(block)
            bar.update(len(block))
    return out


class CloudStore:
    """The float32 clouds of a list of files, indexed like the list.

    Held in memory when they fit (``preload``: default when the estimate is below
    ``PRBENCH_CLOUD_CACHE_GB``, 16 GB unless set), else read from disk on demand. The in-memory
    path makes a training step's data one numpy gather (a memcpy, well under a millisecond for a
    44-cloud PointNetVLAD batch): the loader never starves the model. numpy rather than torch
    indexing because torch's intra-op threads cost more than they save on such small copies when
    the cores are busy.
    """

    def __init__(self, data_root: str | os.PathLike, files: Sequence[str], num_points: int, *,
                 preload: bool | None = None, workers: int | None = None, progress: bool = True,
                 desc: str = "loading clouds"):
        self.data_root = Path(data_root)
        self.files = list(files)
        self.num_points = int(num_points)
        self.nbytes = len(self.files) * self.num_points * 3 * 4
        decided = preload is None
        if preload is None:
            budget = float(os.environ.get("PRBENCH_CLOUD_CACHE_GB", "16")) * 1e9
            preload = self.nbytes <= budget
        self.clouds: np.ndarray | None = None
        self._keep: list[np.ndarray] | None = None
        if preload:
            self.clouds = load_clouds(self.data_root, self.files, self.num_points, workers=workers,
                                      progress=progress, desc=desc)
        else:
            from .subsample import subset_indices

            self._keep = subset_indices([self.data_root / f for f in self.files], self.num_points,
                                        workers=workers, progress=progress) if self.files else None
            if decided:
                log.info("%s: %.1f GB is over PRBENCH_CLOUD_CACHE_GB; clouds are read from disk on demand",
                         desc, self.nbytes / 1e9)

    def __len__(self) -> int:
        return len(self.files)

    def get(self, indices: Iterable[int]) -> torch.Tensor:
        """``(len(indices), num_points, 3)`` float32 clouds."""
        return torch.from_numpy(self.get_array(indices))

    def get_array(self, indices: Iterable[int]) -> np.ndarray:
        """Like :meth:`get`, as a numpy array."""
        idx = np.asarray(list(indices) if not isinstance(indices, np.ndarray) else indices, dtype=np.int64)
        if self.clouds is not None:
            return self.clouds[idx]
        return np.stack([load_cloud(self.data_root / self.files[k], self.num_points,
                                    keep=None if self._keep is None else self._keep[k]) for k in idx])


# -- augmentation --------------------------------------------------------------------------------

def random_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` rotation angles, U(-π/2, +π/2) (the official ``np.random.uniform()*np.pi - np.pi/2``)."""
    return rng.uniform(0.0, 1.0, size=n) * math.pi - math.pi / 2


def rotation_matrices(angles: np.ndarray | Sequence[float]) -> torch.Tensor:
    """``(K, 3, 3)`` float32 matrices ``[[c, -s, 0], [s, c, 0], [0, 0, 1]]``."""
    a = torch.as_tensor(np.asarray(angles, dtype=np.float64))
    c, s = torch.cos(a), torch.sin(a)
    z, o = torch.zeros_like(a), torch.ones_like(a)
    rows = [torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)]
    return torch.stack(rows, -2).to(torch.float32)


def rotate_z(clouds: torch.Tensor | np.ndarray, angles: np.ndarray | Sequence[float]):
    """Each cloud ``(K, N, 3)`` rotated about z as ``pc @ R(angle)`` (row vectors, as the official
    code); a numpy array stays a numpy array (the loader's path), a tensor a tensor."""
    if isinstance(clouds, np.ndarray):
        a = np.asarray(angles, dtype=np.float64)
        c, s = np.cos(a), np.sin(a)
        r = np.zeros((len(a), 3, 3), dtype=clouds.dtype)
        r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
        return np.matmul(clouds, r)
    return torch.bmm(clouds, rotation_matrices(angles).to(clouds.device, clouds.dtype))


# -- tuples --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class QueryTuple:
    """One training tuple, as indices into the training set."""

    query: int
    positives: np.ndarray
    negatives: np.ndarray
    other_negative: int

    def indices(self) -> np.ndarray:
        """``[query, *positives, *negatives, other_negative]``: the order clouds are stacked in."""
        return np.concatenate([[self.query], self.positives, self.negatives,
                               [self.other_negative]]).astype(np.int64)


def choose_positives(ts, i: int, count: int, rng: np.random.Generator) -> np.ndarray | None:
    """``count`` positives of query ``i`` at random (the first of the shuffled list); None if fewer."""
    pos = np.asarray(ts.positives(i), dtype=np.int64)
    if len(pos) < count:
        return None
    return pos[rng.permutation(len(pos))[:count]]


def negative_count(ts, i: int) -> int:
    """How many negatives query ``i`` has (without materialising them when the set can say)."""
    f = getattr(ts, "num_negatives", None)
    return int(f(i)) if f is not None else len(ts.negatives(i))


def random_negatives(ts, i: int, count: int, rng: np.random.Generator) -> np.ndarray | None:
    """``count`` distinct random negatives of query ``i`` (the first of its shuffled negatives);
    None if it has fewer."""
    if negative_count(ts, i) < count:
        return None
    return np.asarray(ts.sample_negatives(i, count, rng), dtype=np.int64)


def choose_other_negative(ts, i: int, negatives: np.ndarray, rng: np.random.Generator) -> int | None:
    """n*: a random training submap that is a positive of neither query ``i`` nor any of
    ``negatives`` (not checked against the query or the negatives themselves, as the official
    code); None when no submap qualifies."""
    allowed = np.ones(len(ts), dtype=bool)
    allowed[np.asarray(ts.positives(i), dtype=np.int64)] = False
    for n in negatives:
        allowed[np.asarray(ts.positives(int(n)), dtype=np.int64)] = False
    candidates = np.flatnonzero(allowed)
    if len(candidates) == 0:
        return None
    return int(candidates[rng.integers(len(candidates))])


def sample_tuple(ts, i: int, positives: int, negatives: int, rng: np.random.Generator, *,
                 chosen_negatives: np.ndarray | None = None) -> QueryTuple | str:
    """The tuple of query ``i``, or the reason it is faulty (one of :data:`FAULTS`).

    ``chosen_negatives``: negatives already picked (by a miner); otherwise ``negatives`` random ones.
    """
    pos = choose_positives(ts, i, positives, rng)
    if pos is None:
        return "few_positives"
    if chosen_negatives is None:
        neg = random_negatives(ts, i, negatives, rng)
    else:
        neg = np.asarray(chosen_negatives, dtype=np.int64)
        neg = neg if len(neg) == negatives else None
    if neg is None:
        return "few_negatives"
    other = choose_other_negative(ts, i, neg, rng)
    if other is None:
        return "no_other_negative"
    return QueryTuple(int(i), pos, neg, other)


def epoch_order(n: int, seed: int, epoch: int, limit: int | None = None) -> np.ndarray:
    """The query order of an epoch: a permutation drawn from (seed, epoch) alone, so a resumed run
    sees the same order; ``limit`` keeps its first queries (reduced profiles)."""
    order = np.random.default_rng([int(seed), 0x7E90C, int(epoch)]).permutation(n)
    return order if limit is None or limit >= n else order[:limit]


def epoch_batches(order: np.ndarray, queries_per_batch: int) -> list[np.ndarray]:
    """Consecutive groups of ``queries_per_batch`` queries; a short remainder is dropped (official)."""
    nb = len(order) // queries_per_batch
    return [order[b * queries_per_batch:(b + 1) * queries_per_batch] for b in range(nb)]
