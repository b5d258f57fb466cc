"""Bootstrap intervals at Oxford scale (skipped by default; ``pytest tests/benchmarks/test_bench_intervals.py
--benchmark-only -s``): 23 runs, 3,030 queries, 506 pairs, 2,000 replicates of AR@1.

prbench's ``replicates`` (one product of the draw counts with the hit indicators per query run)
runs beside a straightforward bootstrap (per replicate: draw each run's queries, gather their rows,
average over pairs with :meth:`QueryOutcomes.recall`), timed on 50 replicates and scaled; both give
the same replicate for the same draw (checked on the first five)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from prbench.evaluate import average_recall
from prbench.intervals import REPLICATES, SEED, _draws, _structure_key, replicates
from prbench.outcomes import QueryOutcomes

from test_bench_evaluate import oxford_scale


@pytest.fixture(scope="module")
def outcomes():
    database, queries, query_sets = oxford_scale()
    return average_recall(database, queries, query_sets).outcomes


def straightforward(o: QueryOutcomes, draws, b: int) -> float:
    """Replicate ``b``: every query repeated as often as the draw says, then the protocol's average."""
    R = o.ranks.shape[1]
    rows = np.concatenate([np.repeat(np.flatnonzero(o.owner == n), draws[n][b]) for n in range(R)])
    return QueryOutcomes(o.ranks[rows], o.owner[rows], o.cutoff, o.retrieved).recall("recall_at_1")


def test_bench_replicates_oxford(benchmark, outcomes):
    o = outcomes
    draws = _draws(_structure_key(o), REPLICATES, SEED)
    reps = benchmark.pedantic(replicates, args=(o, "recall_at_1"), rounds=5, iterations=1)
    for b in range(5):
        assert reps[b] == pytest.approx(straightforward(o, draws, b), abs=1e-9)
    t0 = time.perf_counter()
    for b in range(50):
        straightforward(o, draws, b)
    loop_s = (time.perf_counter() - t0) / 50 * REPLICATES
    ratio = loop_s / benchmark.stats.stats.min
    print(f"\n{REPLICATES} replicates at Oxford scale: prbench {benchmark.stats.stats.min:.3f} s, "
          f"straightforward {loop_s:.1f} s (scaled from 50): {ratio:.0f}x")
    benchmark.extra_info.update(straightforward_s=loop_s, ratio=ratio)
