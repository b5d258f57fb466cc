"""The points a submap keeps when a profile feeds fewer than the benchmark's 4096.

**Farthest point sampling** (FPS) of each file's own points: start at the file's first point,
then repeatedly take the point farthest (squared Euclidean distance, float64 on the file's
float64 values, the lowest index on ties) from those taken; the kept indices are returned sorted,
so the file's point order is kept. Deterministic per file, the same at training, mining and
evaluation.

Why not a fixed random subset (prbench before issue 11): the 4096 points of a benchmark submap
are a voxel-grid average, spread evenly over the surfaces; a random subset clumps and leaves holes,
and the local neighbourhoods that PointNet++ and PointOE group become noise. Measured with the
training-free bag of local shapes (:func:`prbench.data.synthetic.difficulty.local_shape_descriptor`,
radius 0.1) on synth-oxford (cpu size, seed 0; AR@1, chance 2.7): random subset 4.2 at 256 points
and 18.0 at 1,024; FPS 8.7 at 256, 19.0 at 512 and 33.7 at 1,024; all 4,096 points 36.9.

FPS costs 9-35 ms a cloud (256-1,024 points kept), so the indices are cached under the data home
(``prepared/points/``): one file per submap folder and point count, holding for each ``.bin`` its
name, size and modification time with its indices; a file whose size or time changed is reduced
again, and the cache is written atomically (a crash leaves the old one).
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import PrbenchError

__all__ = ["farthest_point_indices", "subset_indices", "cache_dir"]

log = logging.getLogger("prbench.data.subsample")

#: bump when the reduction changes, so that no cache of an older rule is served
RULE = "fps-v1"


def default_workers() -> int:
    """Loader worker processes: the cores there are, less one for the model, at most 8."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(0, min(8, n - 1))


def farthest_point_indices(points: np.ndarray, count: int) -> np.ndarray:
    """The ``count`` indices farthest point sampling keeps of ``points (N, 3)``, sorted."""
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if not 0 < count <= n:
        raise PrbenchError(f"cannot keep {count} of {n} points", hint="model.num_points must be between 1 and 4096")
    if count == n:
        return np.arange(n, dtype=np.int64)
    x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    dist = np.full(n, np.inf)
    d = np.empty(n)
    t = np.empty(n)
    out = np.empty(count, dtype=np.int64)
    far = 0
    for i in range(count):
        out[i] = far
        np.subtract(x, x[far], out=t)
        np.multiply(t, t, out=d)
        np.subtract(y, y[far], out=t)
        t *= t
        d += t
        np.subtract(z, z[far], out=t)
        t *= t
        d += t
        np.minimum(dist, d, out=dist)
        far = int(dist.argmax())          # the first maximum: the lowest index on ties
    out.sort()
    return out


def cache_dir() -> Path:
    from ..paths import data_home

    return data_home() / "prepared" / "points"


def _stamp(path: Path) -> tuple[int, int]:
    st = path.stat()
    return int(st.st_size), int(st.st_mtime_ns)


def _cache_file(folder: Path, num_points: int, root: Path) -> Path:
    key = hashlib.sha256(f"{RULE}\0{folder.resolve()}".encode()).hexdigest()[:16]
    return root / f"{folder.name}-{num_points}-{key}.npz"


def _read_cache(path: Path) -> dict[str, tuple[int, int, np.ndarray]]:
    try:
        with np.load(path, allow_pickle=False) as z:
            names, sizes, mtimes, idx = z["names"], z["sizes"], z["mtimes"], z["indices"]
    except (OSError, KeyError, ValueError) as e:
        log.info("ignoring the point cache %s (%s)", path, e)
        return {}
    return {str(n): (int(s), int(m), i) for n, s, m, i in zip(names, sizes, mtimes, idx)}


def _write_cache(path: Path, entries: dict[str, tuple[int, int, np.ndarray]]) -> None:
    from ..atomic import atomic_save

    names = sorted(entries)
    idx = np.stack([entries[n][2] for n in names]).astype(np.uint16)

    def write(f) -> None:
        np.savez(f, names=np.asarray(names), sizes=np.asarray([entries[n][0] for n in names], dtype=np.int64),
                 mtimes=np.asarray([entries[n][1] for n in names], dtype=np.int64), indices=idx)

    try:
        atomic_save(path, write)
    except OSError as e:      # a read-only data home: the indices are still right, only slower next time
        log.warning("could not write the point cache %s (%s)", path, e)


def _reduce_file(args: tuple[str, int]) -> np.ndarray:
    from .files import read_bin

    path, num_points = args
    return farthest_point_indices(read_bin(path), num_points)


def subset_indices(paths: Sequence[str | os.PathLike], num_points: int, *, total: int = 4096,
                   cache: Path | None | bool = None, workers: int | None = None,
                   progress: bool = True) -> list[np.ndarray] | None:
    """The kept point indices of each file (see the module docstring); None when every point is
    kept (``num_points == total``). ``cache``: a folder, None for the data home's, False for none.
    ``workers``: processes that reduce the files the cache lacks (default: the loader's)."""
    if num_points == total:
        return None
    if not 0 < num_points < total:
        raise PrbenchError(f"model.num_points must be between 1 and {total}, got {num_points}",
                           hint=f"the benchmark's .bin files hold {total} points each")
    paths = [Path(p) for p in paths]
    root = None if cache is False else (cache_dir() if cache in (None, True) else Path(cache))
    out: list[np.ndarray | None] = [None] * len(paths)
    todo: list[int] = []
    caches: dict[Path, dict] = {}
    stamps = [_stamp(p) if p.is_file() else (-1, -1) for p in paths]
    for k, p in enumerate(paths):
        if root is not None:
            cf = _cache_file(p.parent, num_points, root)
            entries = caches.get(cf)
            if entries is None:
                entries = caches[cf] = _read_cache(cf) if cf.is_file() else {}
            hit = entries.get(p.name)
            if hit is not None and (hit[0], hit[1]) == stamps[k] and len(hit[2]) == num_points:
                out[k] = hit[2].astype(np.int64)
                continue
        todo.append(k)
    if todo:
        computed = _compute([paths[k] for k in todo], num_points, workers, progress)
        changed: set[Path] = set()
        for k, idx in zip(todo, computed):
            out[k] = idx
            if root is not None and stamps[k][0] >= 0:
                cf = _cache_file(paths[k].parent, num_points, root)
                caches[cf][paths[k].name] = (stamps[k][0], stamps[k][1], idx)
                changed.add(cf)
        for cf in changed:
            # merge with what another process may have written meanwhile
            merged = _read_cache(cf) if cf.is_file() else {}
            merged.update(caches[cf])
            _write_cache(cf, merged)
    return out  # type: ignore[return-value]


class _Reduce:
    """A map-style dataset: the kept indices of file ``k`` (for a torch DataLoader's workers)."""

    def __init__(self, paths: list[Path], num_points: int):
        self.paths, self.num_points = paths, num_points

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, k: int) -> np.ndarray:
        return _reduce_file((str(self.paths[k]), self.num_points))


def _compute(paths: list[Path], num_points: int, workers: int | None, progress: bool) -> list[np.ndarray]:
    """FPS of ``paths``, in the loader's worker processes (torch's DataLoader: the same process
    model the cloud loading uses, safe under DDP and with torch's threads running)."""
    import torch
    from tqdm.auto import tqdm

    from ..progress import progress_enabled

    workers = default_workers() if workers is None else workers
    data = _Reduce(paths, num_points)
    # its own generator: a DataLoader draws its base seed from the global RNG otherwise, and
    # whether it runs (a cache miss) would shift the training's dropout stream (issue 11)
    loader = torch.utils.data.DataLoader(data, batch_size=None, shuffle=False,
                                         num_workers=workers if len(paths) >= 64 else 0,
                                         collate_fn=lambda x: x, generator=torch.Generator())
    results = []
    with tqdm(total=len(paths), desc=f"farthest point sampling ({num_points} points)", unit="cloud",
              disable=not progress_enabled(progress) or len(paths) < 64, leave=False) as bar:
        for idx in loader:
            results.append(np.asarray(idx, dtype=np.int64))
            bar.update(1)
    return results
