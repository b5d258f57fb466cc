"""Farthest point sampling of the reduced profiles (skipped by default;
``pytest tests/benchmarks/test_bench_subsample.py --benchmark-only``).

* one submap (4,096 points) reduced to 512: prbench's in-place numpy loop
  (:func:`prbench.data.subsample.farthest_point_indices`) beside the straightforward loop
  (a fresh distance array per step) and the model's torch kernel (PointNet++'s sampler);
* 64 submaps through :func:`prbench.data.subsample.subset_indices`: computed (an empty cache) and
  read back from the cache.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prbench.data.files import write_bin
from prbench.data.subsample import farthest_point_indices, subset_indices


def _cloud(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (4096, 3))


def _straightforward(points: np.ndarray, count: int) -> np.ndarray:
    dist = np.full(len(points), np.inf)
    out, far = [], 0
    for _ in range(count):
        out.append(far)
        dist = np.minimum(dist, ((points - points[far]) ** 2).sum(1))
        far = int(dist.argmax())
    return np.sort(np.asarray(out))


@pytest.mark.parametrize("impl", ["prbench", "straightforward", "torch_kernel"])
def test_bench_fps_one_submap(benchmark, impl):
    pts = _cloud()
    if impl == "prbench":
        fn = lambda: farthest_point_indices(pts, 512)                      # noqa: E731
    elif impl == "straightforward":
        fn = lambda: _straightforward(pts, 512)                            # noqa: E731
    else:
        from prbench.nn.pointnet2 import farthest_point_sample

        t = torch.tensor(pts, dtype=torch.float32)[None]
        fn = lambda: farthest_point_sample(t, 512)                         # noqa: E731
    out = benchmark.pedantic(fn, rounds=10, warmup_rounds=1)
    if impl != "torch_kernel":              # float64: the same indices as prbench's
        assert np.array_equal(np.asarray(out), farthest_point_indices(pts, 512))


@pytest.mark.parametrize("cache", ["computed", "cached"])
def test_bench_subset_indices_64_submaps(benchmark, cache, tmp_path):
    paths = []
    for k in range(64):
        p = tmp_path / "run" / f"{k}.bin"
        write_bin(p, _cloud(k))
        paths.append(p)
    store = tmp_path / "cache"
    if cache == "cached":
        subset_indices(paths, 512, cache=store, workers=0, progress=False)
        fn = lambda: subset_indices(paths, 512, cache=store, workers=0, progress=False)   # noqa: E731
    else:
        fn = lambda: subset_indices(paths, 512, cache=False, workers=0, progress=False)   # noqa: E731
    benchmark.pedantic(fn, rounds=3, warmup_rounds=0)
