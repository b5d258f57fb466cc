"""Bootstrap intervals over the queries and paired comparisons (prbench.intervals), on cases whose
answer is known: identical descriptors (no difference), a network made worse (a difference), a
recall whose binomial spread is known, and the resampling unit (a query with all its pairs)."""

from __future__ import annotations

import numpy as np
import pytest

from prbench.evaluate import average_recall
from prbench.outcomes import QueryOutcomes
from prbench.intervals import difference, interval, replicates


def _set(runs=4, per_run=60, dim=16, noise=0.3, seed=0):
    """Descriptors of ``runs`` traversals of the same places (query i's true neighbour in every
    other run is place i), the queries the database rows plus ``noise``."""
    rng = np.random.default_rng(seed)
    places = rng.normal(size=(per_run, dim))
    db = [places + rng.normal(scale=noise, size=places.shape) for _ in range(runs)]
    qsets = [[{m: ([i] if m != n else []) for m in range(runs)} for i in range(per_run)] for n in range(runs)]
    return db, qsets


def _outcomes(db, qsets) -> QueryOutcomes:
    r = average_recall(db, [d.copy() for d in db], qsets)
    assert r.outcomes.recall("recall_at_1") == pytest.approx(r.recall_at_1, abs=1e-12)
    assert r.outcomes.recall("recall_at_1pct") == pytest.approx(r.recall_at_1pct, abs=1e-12)
    return r.outcomes


def test_the_outcomes_give_the_protocols_figures_and_the_interval_holds_them():
    db, qsets = _set(noise=0.9)
    o = _outcomes(db, qsets)
    iv = interval(o, "recall_at_1")
    assert iv.low < iv.value < iv.high
    assert 0 < iv.low and iv.high < 100
    reps = replicates(o, "recall_at_1")
    assert abs(reps.mean() - iv.value) < 1.0          # the bootstrap is centred on the figure


def test_identical_descriptors_differ_by_nothing():
    db, qsets = _set(noise=0.9)
    a, b = _outcomes(db, qsets), _outcomes([d.copy() for d in db], qsets)
    for metric in ("recall_at_1", "recall_at_1pct"):
        d = difference(a, b, metric)
        assert (d.value, d.low, d.high) == (0.0, 0.0, 0.0) and not d.outside_noise and d.p == 1.0


def test_a_network_made_worse_is_outside_the_noise_and_a_slight_change_is_not():
    db, qsets = _set(noise=0.6, seed=1)
    rng = np.random.default_rng(7)
    good = _outcomes(db, qsets)
    worse = _outcomes([d + rng.normal(scale=1.2, size=d.shape) for d in db], qsets)
    d = difference(good, worse, "recall_at_1")
    assert d.value > 10 and d.outside_noise and d.low > 0 and d.p < 0.01
    assert difference(worse, good, "recall_at_1").high < 0
    # one query's outcome flipped: a difference well inside the noise
    ranks = good.ranks.copy()
    g = int(np.flatnonzero((ranks[:, 1] == 0))[0])
    ranks[g, 1] = 3
    slight = QueryOutcomes(ranks, good.owner, good.cutoff, good.retrieved)
    d = difference(good, slight, "recall_at_1")
    assert 0 < d.value < 1 and not d.outside_noise


def test_the_interval_has_the_binomial_width_of_its_queries():
    """Two runs, 400 queries a run, every second one found: each pair's recall is 50 %, and the
    mean of the two pairs (independent query runs) has the standard error 50 / sqrt(800)."""
    q = 400
    ranks = np.full((2 * q, 2), -1, np.int32)
    ranks[:q, 1] = np.where(np.arange(q) % 2 == 0, 0, 5)    # run 0's queries against database run 1
    ranks[q:, 0] = np.where(np.arange(q) % 2 == 0, 0, 5)
    o = QueryOutcomes(ranks, np.repeat([0, 1], q), np.array([4, 4]), np.array([25, 25]))
    iv = interval(o, "recall_at_1")
    assert iv.value == 50.0
    assert iv.half_width == pytest.approx(1.96 * 50 / np.sqrt(2 * q), rel=0.12)
    assert interval(o, "recall_at_1pct").value == 50.0     # rank 5 is beyond the 1 % cut-off of 4
    wide = QueryOutcomes(ranks, o.owner, np.array([6, 6]), o.retrieved)
    all_found = interval(wide, "recall_at_1pct")               # every query within the cut-off of 6
    assert (all_found.value, all_found.low, all_found.high) == (100.0, 100.0, 100.0)

def test_a_query_is_resampled_with_all_its_pairs():
    """Three runs; each query is found against both other runs or against neither (one place,
    one outcome): resampling whole queries keeps that correlation, so the interval is that of 1 x
    the queries, wider than if its two pairs were drawn apart (about sqrt(2) narrower)."""
    q = 300
    ranks = np.full((3 * q, 3), -1, np.int32)
    owner = np.repeat([0, 1, 2], q)
    found = (np.arange(q) % 2 == 0)
    for n in range(3):
        for m in range(3):
            if m != n:
                ranks[owner == n, m] = np.where(found, 0, 9)
    o = QueryOutcomes(ranks, owner, np.array([1, 1, 1]), np.array([25, 25, 25]))
    iv = interval(o, "recall_at_1")
    assert iv.half_width == pytest.approx(1.96 * 50 / np.sqrt(3 * q), rel=0.12)


def test_outcomes_of_other_queries_are_not_compared():
    a = _outcomes(*_set(per_run=40))
    b = _outcomes(*_set(per_run=50))
    with pytest.raises(ValueError, match="same queries"):
        difference(a, b, "recall_at_1")
