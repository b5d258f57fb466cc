"""How far a recall could move under another draw of the same places: bootstrap intervals over an
evaluation set's queries, and paired comparisons of two networks on the same queries.

The unit resampled is the query. Within each query run, its queries are drawn with replacement
(as many as it has); a drawn query brings its outcome against every database run
(:class:`prbench.evaluate.QueryOutcomes`), so a query's results against the other runs stay
together, as they are correlated (one place, one submap). Each replicate is then averaged as the
protocol averages: per ordered pair (database run m, query run n) the share of drawn evaluated
queries found, and the mean over the pairs with a drawn evaluated query. The interval is the
replicates' 2.5th and 97.5th percentiles.

The draws depend only on the set's query structure and a fixed seed, so every network evaluated
on one set is resampled with the same draws: the difference of two cells is a paired bootstrap
(the same replicate for both). A difference is *outside the noise* when its 95 % interval excludes
0. The interval covers the evaluation's sampling of places, not training: with several seeds the
seeds' outcomes are averaged within each replicate, and the spread between seeds is reported
apart (the ± of a multi-seed cell).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from .outcomes import QueryOutcomes

__all__ = ["Interval", "Difference", "REPLICATES", "replicates", "interval", "curve_band", "difference",
           "read_outcomes", "stored_outcomes"]

#: bootstrap replicates per cell (the interval's ends move by about 0.1 point between seeds of the
#: resampling at the cpu size)
REPLICATES = 2000
LEVEL = 0.95
SEED = 0x5EED


@dataclass(frozen=True)
class Interval:
    value: float        # the cell's own figure (the mean over its seeds)
    low: float
    high: float

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2


@dataclass(frozen=True)
class Difference:
    """``a - b`` on the same queries, with its paired 95 % interval."""

    value: float
    low: float
    high: float
    p: float            # two-sided bootstrap p-value: twice the smaller share of replicates on one side of 0

    @property
    def outside_noise(self) -> bool:
        return self.low > 0 or self.high < 0


def _structure_key(o: QueryOutcomes) -> tuple:
    return (o.ranks.shape[1], tuple(np.bincount(o.owner, minlength=o.ranks.shape[1]).tolist()))


@lru_cache(maxsize=16)
def _draws(structure: tuple, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Per query run: (n, queries of the run) counts, how often each query is drawn in each
    replicate. The same for every network evaluated on one set (paired)."""
    R, sizes = structure
    rng = np.random.default_rng([seed, R, *sizes])
    return tuple(rng.multinomial(q, np.full(q, 1.0 / q), size=n) if q else np.zeros((n, 0)) for q in sizes)


def replicates(outcomes: QueryOutcomes | Sequence[QueryOutcomes], metric: str, n: int = REPLICATES,
               seed: int = SEED) -> np.ndarray:
    """``(n,)`` bootstrap replicates of ``metric`` (percent). Several outcomes (the seeds of one
    cell, on the same queries) are averaged within each replicate."""
    many = [outcomes] if isinstance(outcomes, QueryOutcomes) else list(outcomes)
    first = many[0]
    for o in many[1:]:
        if not first.same_queries(o):
            raise ValueError("outcomes of different query sets cannot be resampled together")
    draws = _draws(_structure_key(first), int(n), int(seed))
    R = first.ranks.shape[1]
    out = np.zeros(n)
    for o in many:
        hits, ev = o.hits(metric).astype(np.float64), o.evaluated.astype(np.float64)
        total = np.zeros(n)
        count = np.zeros(n)
        for q_run in range(R):
            sel = o.owner == q_run
            if not sel.any():
                continue
            w = draws[q_run]                                  # (n, queries of the run)
            found, evaluated = w @ hits[sel], w @ ev[sel]     # (n, R): per database run m
            evaluated[:, q_run] = 0.0                         # m != n
            ok = evaluated > 0
            total += np.where(ok, found / np.where(ok, evaluated, 1.0), 0.0).sum(axis=1) * 100
            count += ok.sum(axis=1)
        out += total / np.maximum(count, 1)
    return out / len(many)


def _ends(x: np.ndarray, level: float) -> tuple[float, float]:
    a = (1 - level) / 2
    lo, hi = np.quantile(x, [a, 1 - a])
    return float(lo), float(hi)


def interval(outcomes: QueryOutcomes | Sequence[QueryOutcomes], metric: str, *, n: int = REPLICATES,
             level: float = LEVEL, seed: int = SEED) -> Interval:
    """The cell's figure and its bootstrap interval over the queries."""
    many = [outcomes] if isinstance(outcomes, QueryOutcomes) else list(outcomes)
    value = float(np.mean([o.recall(metric) for o in many]))
    return Interval(value, *_ends(replicates(many, metric, n, seed), level))


def curve_band(outcomes: QueryOutcomes | Sequence[QueryOutcomes], num: int = 25, *, n: int = REPLICATES,
               level: float = LEVEL, seed: int = SEED) -> tuple[np.ndarray, np.ndarray]:
    """The bootstrap interval of recall@N for N = 1..``num`` (the recall curve's band): the
    interval's low and high ends, each ``(num,)``."""
    ends = np.array([_ends(replicates(outcomes, f"recall_at_{k}", n, seed), level) for k in range(1, num + 1)])
    return ends[:, 0], ends[:, 1]


def difference(a: QueryOutcomes | Sequence[QueryOutcomes], b: QueryOutcomes | Sequence[QueryOutcomes],
               metric: str, *, n: int = REPLICATES, level: float = LEVEL, seed: int = SEED) -> Difference:
    """``a - b`` (percentage points) with a paired bootstrap over the same queries."""
    ma = [a] if isinstance(a, QueryOutcomes) else list(a)
    mb = [b] if isinstance(b, QueryOutcomes) else list(b)
    if not ma[0].same_queries(mb[0]):
        raise ValueError("a paired comparison needs the same queries on both sides")
    d = replicates(ma, metric, n, seed) - replicates(mb, metric, n, seed)
    value = float(np.mean([o.recall(metric) for o in ma]) - np.mean([o.recall(metric) for o in mb]))
    below, above = float(np.mean(d < 0)), float(np.mean(d > 0))
    p = min(1.0, 2 * min(below + np.mean(d == 0) / 2, above + np.mean(d == 0) / 2))
    return Difference(value, *_ends(d, level), p)


def read_outcomes(path, data_hash: str) -> QueryOutcomes | None:
    """The outcomes stored at ``path`` when they are of the evaluation set of ``data_hash``; None
    where the file is missing, unreadable or of another version of the set."""
    try:
        stored = QueryOutcomes.load(path)
    except (OSError, ValueError, KeyError):
        return None
    return stored if stored.evaluation_hash == data_hash else None


def stored_outcomes(run, es) -> QueryOutcomes | None:
    """Each query's outcome of the stored run ``run`` (a :class:`prbench.store.RunFolder`) on the
    evaluation set ``es``: the file its evaluation wrote, or, for a run evaluated before they were
    kept, recomputed from its stored descriptors (where the queries are database rows, as in every
    prbench set) and written beside its metrics. None where neither is there, or where they are of
    another version of the set."""
    from .atomic import atomic_save
    from .evaluate import average_recall

    path = run.outcomes_path(es.dataset)
    stored = read_outcomes(path, es.data_hash)
    if stored is not None:
        return stored
    dpath = run.descriptors_path(es.dataset)
    metrics = run.metrics(es.dataset) or {}
    if not dpath.is_file() or metrics.get("evaluation_hash") != es.data_hash or \
            any((rows < 0).any() for rows in es.query_rows):
        return None
    with np.load(dpath) as z:
        desc, lens = z["descriptors"], z["run_lengths"].tolist()
    if lens != [len(f) for f in es.database_files]:
        return None
    outcomes = average_recall(*es.runs_of(desc), es).outcomes     # carries es.data_hash
    atomic_save(path, outcomes.save)               # the same bytes whoever writes it
    return outcomes
