"""Hard-negative mining at the paper's size (skipped by default; ``pytest
tests/benchmarks/test_bench_mining.py --benchmark-only -s``): 4,000 sampled candidates of 256-d
descriptors, the 10 nearest of one query, as every query of a step asks once the cache exists.

prbench's one distance pass and sort (:func:`prbench.mining.nearest_rows`) runs beside the
official way, a KD-tree built over the candidates per query (:func:`kdtree_nearest_rows`); both
give the same rows (asserted on every round)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from prbench.mining import kdtree_nearest_rows, nearest_rows


@pytest.fixture(scope="module")
def paper_cache():
    rng = np.random.default_rng(0)
    c = rng.standard_normal((21_711, 256)).astype(np.float32)     # Oxford's training submaps
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    queries = [(rng.choice(len(c), 4000, replace=False), c[rng.integers(len(c))]) for _ in range(8)]
    return c, queries


def test_bench_mining_paper_size(benchmark, paper_cache):
    c, queries = paper_cache

    def mine():
        return [nearest_rows(c, rows, q, 10) for rows, q in queries]

    got = benchmark.pedantic(mine, rounds=5, iterations=1)
    t0 = time.perf_counter()
    ref = [kdtree_nearest_rows(c, rows, q, 10) for rows, q in queries]
    tree_s = (time.perf_counter() - t0) / len(queries)
    assert [g.tolist() for g in got] == [r.tolist() for r in ref]
    ours = benchmark.stats.stats.min / len(queries)
    print(f"\nmining one query of 4,000 x 256: prbench {ours * 1e3:.1f} ms, KD-tree {tree_s * 1e3:.1f} ms: "
          f"{tree_s / ours:.1f}x")
    benchmark.extra_info.update(kdtree_ms=tree_s * 1e3, prbench_ms=ours * 1e3, ratio=tree_s / ours)
