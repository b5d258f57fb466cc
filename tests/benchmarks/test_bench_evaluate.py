"""Evaluator benchmark at Oxford scale (skipped by default; ``pytest tests/benchmarks/test_bench_evaluate.py
--benchmark-only -s``).

The full Oxford protocol: 23 runs, 9,492 database and 3,030 query descriptors of 256 dimensions,
506 ordered pairs. Coordinates follow one route (~413 submaps per run, 20 m apart, queries in a
stretch standing in for the test boxes, true neighbours within 25 m from the real
``evaluation_neighbours``); descriptors are an L2-normalised smooth function of the position plus
noise, tuned to recalls like a real baseline model's (AR@1 ~57 %, AR@1% ~83 %). prbench's ``average_recall`` runs
beside the official per-query loop (``get_recall`` / ``evaluate_model``, one KD-tree query per
query), and both must give the same numbers to the last digit.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest

from prbench.data.sets import EvaluationSet
from prbench.data.neighbours import evaluation_neighbours
from prbench.evaluate import average_recall

RUNS, DATABASE, QUERIES, DIM = 23, 9492, 3030, 256


def oxford_scale(seed: int = 0, noise: float = 1.6):
    rng = np.random.default_rng(seed)
    sizes = np.full(RUNS, DATABASE // RUNS)
    sizes[: DATABASE - sizes.sum()] += 1
    route = 8260.0
    coords, rows = [], []
    q_sizes = np.full(RUNS, QUERIES // RUNS)
    q_sizes[: QUERIES - q_sizes.sum()] += 1
    for r in range(RUNS):
        s = np.sort(rng.uniform(0, route, sizes[r]))
        xy = np.c_[5735000.0 + 0.3 * s + rng.normal(0, 3, len(s)), 620000.0 + 400 * np.sin(s / 500) + rng.normal(0, 3, len(s))]
        coords.append(xy)
        rows.append(np.sort(np.argsort(np.abs(s - 2300.0))[: q_sizes[r]]))  # a stretch of the route
    ptr, idx = evaluation_neighbours(coords, rows, 25.0)
    es = EvaluationSet("oxford-scale", [f"run{r:02d}" for r in range(RUNS)],
                       [[f"oxford/run{r:02d}/pointcloud_20m/{k}.bin" for k in range(len(c))] for r, c in enumerate(coords)],
                       coords, rows, ptr, idx, "bench")
    w = rng.normal(size=(2, DIM))

    def describe(xy):
        f = np.c_[np.sin(xy @ w[:, : DIM // 2] / 40.0), np.cos(xy @ w[:, DIM // 2:] / 40.0)]
        f = f + rng.normal(0, noise, f.shape)
        return (f / np.linalg.norm(f, axis=1, keepdims=True)).astype(np.float32)

    database = [describe(c) for c in coords]
    queries = [database[n][rows[n]].copy() for n in range(RUNS)]  # the queries are database rows, as in the protocol
    return database, queries, es


def official_evaluate(database, queries, query_sets):
    """The official evaluate_model / get_recall loop (reference §3), verbatim in logic."""
    from sklearn.neighbors import KDTree

    recall, count, similarity, one_percent_recall = np.zeros(25), 0, [], []
    for m in range(len(query_sets)):
        for n in range(len(query_sets)):
            if m == n:
                continue
            database_output, queries_output = database[m], queries[n]
            database_nbrs = KDTree(database_output)
            num_neighbors = 25
            pair = [0] * num_neighbors
            top1 = []
            one_percent_retrieved = 0
            threshold = max(int(round(len(database_output) / 100.0)), 1)
            num_evaluated = 0
            for i in range(len(queries_output)):
                true_neighbors = query_sets[n][i][m]
                if len(true_neighbors) == 0:
                    continue
                num_evaluated += 1
                distances, indices = database_nbrs.query(np.array([queries_output[i]]), k=num_neighbors)
                for j in range(len(indices[0])):
                    if indices[0][j] in true_neighbors:
                        if j == 0:
                            top1.append(np.dot(queries_output[i], database_output[indices[0][j]]))
                        pair[j] += 1
                        break
                if len(list(set(indices[0][0:threshold]).intersection(set(true_neighbors)))) > 0:
                    one_percent_retrieved += 1
            one_percent_recall.append((one_percent_retrieved / float(num_evaluated)) * 100)
            recall += np.array((np.cumsum(pair) / float(num_evaluated)) * 100)
            count += 1
            similarity.extend(top1)
    return recall / count, np.mean(similarity), np.mean(one_percent_recall)


@pytest.fixture(scope="module")
def oxford():
    database, queries, es = oxford_scale()
    assert sum(map(len, database)) == DATABASE and es.num_queries == QUERIES and es.num_pairs == 506
    return database, queries, es


def test_bench_average_recall_oxford(benchmark, oxford):
    database, queries, es = oxford
    query_sets = es.query_sets
    r = benchmark.pedantic(average_recall, args=(database, queries, query_sets), rounds=10, iterations=1)
    assert len(r.pairs) + len(r.excluded_pairs) == 506
    tracemalloc.start()
    average_recall(database, queries, query_sets)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    benchmark.extra_info.update(ar1=r.recall_at_1, ar1pct=r.recall_at_1pct, peak_mb=peak / 2**20)
    print(f"\nprbench average_recall, Oxford scale: AR@1 {r.recall_at_1:.2f}, AR@1% {r.recall_at_1pct:.2f}, "
          f"traced peak {peak / 2**20:.0f} MiB")


def test_bench_official_loop_oxford(benchmark, oxford):
    """The official per-query loop, once; asserts the same numbers and reports the speed ratio."""
    database, queries, es = oxford
    query_sets = es.query_sets
    ar, sim, one = benchmark.pedantic(official_evaluate, args=(database, queries, query_sets), rounds=1, iterations=1)
    official_s = benchmark.stats.stats.min
    times = []
    for _ in range(10):
        t = time.perf_counter()
        r = average_recall(database, queries, query_sets)
        times.append(time.perf_counter() - t)
    np.testing.assert_array_equal(r.recall_at_n, ar)      # to the last digit
    assert r.recall_at_1pct == one
    assert r.average_similarity == pytest.approx(float(sim), rel=1e-6)  # the official sums float32 products
    ratio = official_s / min(times)
    benchmark.extra_info.update(official_s=official_s, prbench_min_s=min(times), ratio=ratio)
    print(f"\nofficial loop {official_s:.2f} s, prbench {min(times) * 1000:.0f} ms (min of 10): {ratio:.0f}x; "
          f"AR@1 {r.recall_at_1:.4f} AR@1% {r.recall_at_1pct:.4f} identical")
