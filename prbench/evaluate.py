"""The PointNetVLAD evaluation protocol (reference §3), vectorised.

For every ordered pair (database run m, query run n), m != n: each query of run n whose list of
true neighbours in run m (``query_sets[n][i][m]``, the rows within 25 m) is not empty retrieves
its 25 nearest database descriptors of run m (Euclidean); recall@N counts the queries whose first
true neighbour is among the first N, recall@1% those with a true neighbour among the first
``max(int(round(len(database[m]) / 100)), 1)`` (Python 3 ``round``: half to even; capped at the 25
retrieved, as the official code). Per pair ``recall@N = cumsum / num_evaluated * 100``; the result
is the unweighted mean over pairs (macro average), accumulated in the official order.

Beside the official figures: ``pooled_recall_at_n`` / ``pooled_recall_at_1pct`` (pooled over all
evaluated queries instead of averaged over pairs) and ``recall_at_1pct_uncapped`` (the 1 % cut-off
without the 25-neighbour cap). Ties in descriptor distance go to the lower database index.

Instead of one KD-tree query per query (the official loop: ~27 s for Oxford on 2 cores), every
query is compared with every database run at once by a float32 matrix product. A query's result is
fully determined by the rank of its first true neighbour in retrieval order (recall@N: rank < N;
recall@1 %: rank < cut-off; the top-1 similarity: rank 0), which is counted directly instead of
sorting the 25 nearest; a rigorous bound on the float32 rounding error finds the few keys too close
to call, and those are compared in float64, so the ranks are the float64 ones.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .errors import DataError
from .outcomes import QueryOutcomes

log = logging.getLogger("prbench.evaluate")

__all__ = ["average_recall", "chance_recall", "RecallResult", "PairRecall", "QueryOutcomes", "one_percent_threshold"]


def one_percent_threshold(database_size: int) -> int:
    """The official 1 % cut-off ``max(int(round(n / 100.0)), 1)`` (round half to even)."""
    return max(int(round(database_size / 100.0)), 1)


@dataclass
class PairRecall:
    """One ordered pair: database run ``m``, query run ``n``."""

    m: int
    n: int
    num_queries: int               # queries of run n
    num_evaluated: int             # those with at least one true neighbour in run m
    threshold: int                 # the 1 % cut-off for run m's database
    recall_at_n: np.ndarray        # percent, (num_neighbors,)
    recall_at_1pct: float          # percent (official: within the 25 retrieved)
    recall_at_1pct_uncapped: float
    top1_similarity: float | None  # mean top-1 dot product over queries whose top-1 is correct
    hits_at_n: np.ndarray          # cumulative counts (for pooling)
    hits_1pct: int
    hits_1pct_uncapped: int
    similarities: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def to_dict(self) -> dict:
        return {"m": self.m, "n": self.n, "num_queries": self.num_queries,
                "num_evaluated": self.num_evaluated, "threshold": self.threshold,
                "recall_at_n": [float(x) for x in self.recall_at_n],
                "recall_at_1": float(self.recall_at_n[0]) if self.num_evaluated else None,
                "recall_at_1pct": self.recall_at_1pct,
                "recall_at_1pct_uncapped": self.recall_at_1pct_uncapped,
                "top1_similarity": self.top1_similarity}


@dataclass
class RecallResult:
    """Average recall over the ordered run pairs (percent)."""

    recall_at_n: np.ndarray            # (num_neighbors,): official "Average Recall @N"
    recall_at_1pct: float              # official "Average Top 1% Recall"
    average_similarity: float | None   # official "Average Similarity"
    pairs: list[PairRecall]            # evaluated pairs, official order (m outer, n inner)
    excluded_pairs: list[tuple[int, int]]  # pairs without any evaluable query (not averaged)
    pooled_recall_at_n: np.ndarray     # extra: pooled over queries
    pooled_recall_at_1pct: float       # extra: pooled over queries
    recall_at_1pct_uncapped: float     # extra: macro average, 1 % cut-off without the 25 cap
    num_neighbors: int = 25
    runs: list[str] | None = None
    outcomes: QueryOutcomes | None = field(default=None, repr=False)   # per query (prbench.intervals)

    @property
    def recall_at_1(self) -> float:
        return float(self.recall_at_n[0])

    def to_dict(self, pairs: bool = True) -> dict:
        out: dict[str, Any] = {
            "protocol": "PointNetVLAD average recall: ordered run pairs m != n, queries without a "
                        "true neighbour skipped, macro average over pairs",
            "num_neighbors": self.num_neighbors,
            "recall_at_1": self.recall_at_1,
            "recall_at_1pct": float(self.recall_at_1pct),
            "recall_at_n": [float(x) for x in self.recall_at_n],
            "average_similarity": None if self.average_similarity is None else float(self.average_similarity),
            "num_pairs": len(self.pairs),
            "excluded_pairs": [list(p) for p in self.excluded_pairs],
            "extras": {
                "pooled_recall_at_1": float(self.pooled_recall_at_n[0]),
                "pooled_recall_at_1pct": float(self.pooled_recall_at_1pct),
                "pooled_recall_at_n": [float(x) for x in self.pooled_recall_at_n],
                "recall_at_1pct_uncapped": float(self.recall_at_1pct_uncapped),
            },
        }
        if self.runs is not None:
            out["runs"] = list(self.runs)
        if pairs:
            out["pairs"] = [p.to_dict() for p in self.pairs]
        return out

    def summary_rows(self) -> list[tuple[str, str]]:
        """(metric, value) rows for a printed table."""
        sim = "-" if self.average_similarity is None else f"{self.average_similarity:.4f}"
        return [
            ("AR@1 (official)", f"{self.recall_at_1:.2f}"),
            ("AR@1% (official)", f"{self.recall_at_1pct:.2f}"),
            ("AR@5", f"{self.recall_at_n[min(4, len(self.recall_at_n) - 1)]:.2f}"),
            (f"AR@{self.num_neighbors}", f"{self.recall_at_n[-1]:.2f}"),
            ("AR@1% without the 25-neighbour cap (extra)", f"{self.recall_at_1pct_uncapped:.2f}"),
            ("pooled R@1 over queries (extra)", f"{self.pooled_recall_at_n[0]:.2f}"),
            ("pooled R@1% over queries (extra)", f"{self.pooled_recall_at_1pct:.2f}"),
            ("average similarity (top-1 dot product)", sim),
            ("pairs evaluated", f"{len(self.pairs)} of {len(self.pairs) + len(self.excluded_pairs)}"),
            ("queries evaluated (over pairs)", f"{sum(p.num_evaluated for p in self.pairs)}"),
        ]


def _as_runs(arrays, what: str) -> list[np.ndarray]:
    if isinstance(arrays, np.ndarray) and arrays.dtype != object:
        raise DataError([f"{what} must be a list over runs of (n, D) arrays, got one array of shape "
                         f"{arrays.shape}"], what="the evaluation inputs")
    try:
        out = [np.asarray(a) for a in arrays]
    except TypeError:
        raise DataError([f"{what} must be a list over runs of (n, D) arrays, got {type(arrays).__name__}"],
                        what="the evaluation inputs") from None
    return out


def _neighbour_csr(query_sets, lens_q: list[int], lens_db: list[int]):
    """``(offsets, indptr, indices)`` over slots ``g * R + m`` from an official query structure or an
    :class:`~prbench.data.sets.EvaluationSet`."""
    R = len(lens_q)
    if hasattr(query_sets, "neighbour_csr"):
        offsets, ptr, idx = query_sets.neighbour_csr()
        return offsets, ptr, np.asarray(idx, dtype=np.int64)
    problems = []
    if len(query_sets) != R:
        raise DataError([f"query_sets has {len(query_sets)} runs but there are {R} descriptor runs"],
                        what="the evaluation inputs")
    lists = []
    for n in range(R):
        qs = query_sets[n]
        if len(qs) != lens_q[n]:
            problems.append(f"run {n}: {lens_q[n]} query descriptors but {len(qs)} queries in query_sets")
            continue
        for i in range(len(qs)):
            try:
                entry = qs[i]
            except (KeyError, IndexError):
                problems.append(f"run {n}: query_sets has no query {i}")
                break
            for m in range(R):
                if m == n:
                    lists.append(())
                    continue
                try:
                    lists.append(entry[m])
                except (KeyError, IndexError, TypeError):
                    problems.append(f"run {n}, query {i}: no true-neighbour list for database run {m}")
                    lists.append(())
    if problems:
        raise DataError(problems, what="the evaluation inputs")
    lens = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
    ptr = np.zeros(len(lists) + 1, dtype=np.int64)
    np.cumsum(lens, out=ptr[1:])
    idx = np.array(list(itertools.chain.from_iterable(lists)), dtype=np.int64) if ptr[-1] else np.zeros(0, np.int64)
    offsets = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(lens_q, out=offsets[1:])
    return offsets, ptr, idx

def chance_recall(database_sizes: Sequence[int], query_sets, query_sizes: Sequence[int] | None = None
                  ) -> dict[str, float]:
    """AR@1 and AR@1% of descriptors that carry no information: the expectation, under a uniformly
    random ranking of each database run, of the protocol's macro average (the same skipped queries
    and excluded pairs). A query with t true neighbours among N database submaps is found in the
    first k with probability ``1 − C(N − t, k) / C(N, k)`` (k = 1, and the 1 % cut-off).

    ``query_sets``: as for :func:`average_recall`; ``query_sizes``: the queries per run (default:
    the lengths of ``query_sets``).
    """
    lens_db = [int(n) for n in database_sizes]
    R = len(lens_db)
    lens_q = [len(query_sets[n]) for n in range(R)] if query_sizes is None else [int(n) for n in query_sizes]
    offsets, ptr, _ = _neighbour_csr(query_sets, lens_q, lens_db)
    counts = np.diff(ptr).reshape(-1, R)          # (all queries, database runs): true neighbours
    at1, at1p = [], []
    for m in range(R):
        N = lens_db[m]
        k = min(one_percent_threshold(N), 25, N)
        for n in range(R):
            if n == m:
                continue
            t = counts[offsets[n]:offsets[n + 1], m].astype(np.float64)
            t = t[t > 0]
            if not len(t) or N == 0:
                continue
            at1.append(100.0 * float(np.mean(t / N)))
            miss = np.ones_like(t)
            for j in range(k):
                miss *= np.clip((N - t - j) / (N - j), 0.0, 1.0)
            at1p.append(100.0 * float(np.mean(1.0 - miss)))
    nan = float("nan")
    return {"recall_at_1": float(np.mean(at1)) if at1 else nan,
            "recall_at_1pct": float(np.mean(at1p)) if at1p else nan}


_U32 = float(np.finfo(np.float32).eps) / 2  # unit roundoff of float32


def _exact_keys(D, dn, Qrows, js):
    """float64 ranking keys ``|d_j|^2 - 2 q.d_j`` of the pairs (row of ``Qrows``, ``js``)."""
    return dn[js] - 2.0 * np.einsum("ij,ij->i", Qrows, D[js])


def _first_true_rank(Q, score, local, qnorm, D, dn, rows, starts, cnt, idx):
    """For each query row ``rows[r]``: the rank, in retrieval order (ascending Euclidean distance,
    ties to the lower database index), of its first true neighbour in database ``D``, and that
    neighbour's index. ``starts``/``cnt`` locate the query's true-neighbour list in ``idx``;
    row ``local[r]`` of ``score`` holds its float32 keys against ``D`` (``dn``: its squared norms).

    The ranking key of database row j is ``|d_j|^2 - 2 q.d_j`` (the squared distance less the
    query's constant). One float32 matrix product ranks everything; a rigorous bound on its
    rounding error marks the queries where a key is too close to their first true neighbour's for
    float32 to order them (a few per thousand), and only those keys are computed again in
    float64, so the result is the float64 one.
    """
    nr, L = len(rows), len(D)
    if nr == 0 or L == 0:
        return np.zeros(nr, np.int64), np.zeros(nr, np.int64)
    row_start = np.concatenate(([0], np.cumsum(cnt)[:-1]))
    tj = idx[np.repeat(starts - row_start, cnt) + np.arange(cnt.sum())].astype(np.int64)
    tr = np.repeat(np.arange(nr), cnt)
    # error bound of a float32 key (dot products of length d: gamma_d; inputs rounded to float32)
    d = D.shape[1]
    gamma = d * _U32 / (1 - d * _U32)
    dmax = float(np.sqrt(dn.max()))
    eps = 2.0 * ((gamma + 2 * _U32) * (dmax * dmax + 2.0 * qnorm[rows] * dmax) + 4 * _U32 * qnorm[rows] * dmax)
    # the true neighbour with the smallest float32 key; the exact first one is within eps of it
    tv = score[local[tr], tj]
    approx_min = np.minimum.reduceat(tv, row_start)
    at_min = np.flatnonzero(tv == approx_min[tr])
    best = tj[at_min[np.unique(tr[at_min], return_index=True)[1]]]
    # keys surely before it (< min - 2 eps), and keys float32 cannot order against it; rows of
    # ``score`` that are not asked about get empty bounds
    lo = np.full(len(score), -np.inf, np.float32)
    hi = np.full(len(score), -np.inf, np.float32)
    lo[local] = np.nextafter((approx_min - 2.0 * eps).astype(np.float32), np.float32(-np.inf))
    hi[local] = np.nextafter((approx_min + 2.0 * eps).astype(np.float32), np.float32(np.inf))
    c_lo = np.count_nonzero(score < lo[:, None], axis=1)[local]
    c_hi = np.count_nonzero(score <= hi[:, None], axis=1)[local]
    lo, hi = lo[local], hi[local]
    rank = c_lo.astype(np.int64)
    # rows whose band holds more than that neighbour: order their bands by exact (float64) keys
    need = np.flatnonzero(c_hi - c_lo > 1)
    if need.size:
        sub = score[local[need]]
        br, bj = np.nonzero((sub >= lo[need, None]) & (sub <= hi[need, None]))
        keys = _exact_keys(D, dn, Q[rows[need[br]]], bj)
        truth = np.zeros((len(need), L), dtype=bool)
        tc = cnt[need]
        tsel = np.repeat(row_start[need] - np.concatenate(([0], np.cumsum(tc)[:-1])), tc) + np.arange(tc.sum())
        truth[np.repeat(np.arange(len(need)), tc), tj[tsel]] = True
        is_true = truth[br, bj]
        t = np.flatnonzero(is_true)
        order = t[np.lexsort((bj[t], keys[t], br[t]))]
        first = order[np.concatenate(([True], np.diff(br[order]) != 0))]  # one per band row
        kmin = np.empty(len(need))
        jmin = np.empty(len(need), dtype=np.int64)
        kmin[br[first]], jmin[br[first]] = keys[first], bj[first]
        before = (keys < kmin[br]) | ((keys == kmin[br]) & (bj < jmin[br]))
        rank[need] += np.bincount(br[before], minlength=len(need))
        best[need] = jmin
    return rank, best


def average_recall(database: Sequence[np.ndarray], queries: Sequence[np.ndarray], query_sets,
                   num_neighbors: int = 25) -> RecallResult:
    """Average recall@1..``num_neighbors`` and recall@1 % of the PointNetVLAD protocol.

    ``database[m]`` / ``queries[n]``: ``(len_run, D)`` descriptor arrays per run; ``query_sets``:
    the official query structure (``query_sets[n][i][m]`` = indices into ``database[m]`` within
    25 m) or an :class:`~prbench.data.sets.EvaluationSet`. Pairs with no evaluable query are
    reported in ``excluded_pairs`` and left out of the averages, with a warning (the official code
    divides by zero there). A database run smaller than ``num_neighbors`` retrieves all its rows
    (the official KD-tree query fails there).
    """
    db = _as_runs(database, "database")
    qs = _as_runs(queries, "queries")
    K = int(num_neighbors)
    problems = []
    if K < 1:
        problems.append(f"num_neighbors must be at least 1, got {num_neighbors}")
    R = len(db)
    if len(qs) != R:
        problems.append(f"{R} database runs but {len(qs)} query runs")
    if R < 2:
        problems.append(f"{R} run(s): the protocol needs at least 2 runs (pairs m != n)")
    dims = set()
    for what, runs in (("database", db), ("queries", qs)):
        for k, a in enumerate(runs):
            if a.ndim != 2:
                problems.append(f"{what}[{k}] has shape {a.shape}, expected (n, D)")
                continue
            if a.dtype.kind not in "fiu":
                problems.append(f"{what}[{k}] has dtype {a.dtype}, expected numbers")
                continue
            dims.add(a.shape[1])
            if a.size and not np.isfinite(a).all():
                bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
                problems.append(f"{what}[{k}] has NaN or infinite descriptors (rows {bad[:5].tolist()})")
    if len(dims) > 1:
        problems.append(f"descriptors of different dimensions: {sorted(dims)}")
    if problems:
        raise DataError(problems, what="the evaluation inputs")
    lens_db = [len(a) for a in db]
    lens_q = [len(a) for a in qs]
    offsets, ptr, idx = _neighbour_csr(query_sets, lens_q, lens_db)
    if len(offsets) != R + 1 or np.diff(offsets).tolist() != lens_q or len(ptr) != offsets[-1] * R + 1:
        raise DataError([f"the query sets ({len(offsets) - 1} runs of {np.diff(offsets).tolist()} queries) do "
                         f"not match the query descriptors ({R} runs of {lens_q})"],
                        what="the evaluation inputs")
    G = int(offsets[-1])
    owner = np.repeat(np.arange(R), lens_q)
    Q = np.concatenate(qs).astype(np.float64) if G else np.zeros((0, next(iter(dims), 1)))
    Q32 = Q.astype(np.float32)
    qnorm = np.sqrt(np.einsum("ij,ij->i", Q, Q))
    all_slots_len = np.diff(ptr).reshape(G, R) if G else np.zeros((0, R), np.int64)

    if ptr[-1]:
        entry_run = np.repeat(np.tile(np.arange(R), G), np.diff(ptr))
        bad = (idx < 0) | (idx >= np.asarray(lens_db)[entry_run])
        if bad.any():
            runs_bad = sorted(set(entry_run[bad].tolist()))
            raise DataError([f"query_sets refers to row {int(idx[bad & (entry_run == m)].max())} of database "
                             f"run {m}, which has {lens_db[m]} descriptors" for m in runs_bad],
                            what="the evaluation inputs",
                            hint="the query sets and the descriptors must come from the same evaluation set")

    pairs: list[PairRecall] = []
    excluded: list[tuple[int, int]] = []
    # float32 keys of every query against every database row, one matrix product per block of
    # queries (one large product keeps both cores busy even on a loaded machine)
    D64 = [a.astype(np.float64) for a in db]
    dn64 = [np.einsum("ij,ij->i", a, a) for a in D64]
    db_off = np.concatenate(([0], np.cumsum(lens_db))).astype(np.int64)
    neg2 = np.concatenate([(-2.0 * a).astype(np.float32) for a in D64]) if db_off[-1] else np.zeros((0, Q.shape[1]), np.float32)
    dn32 = np.concatenate(dn64).astype(np.float32) if db_off[-1] else np.zeros(0, np.float32)
    rows_of = [np.flatnonzero((owner != m) & (all_slots_len[:, m] > 0)) for m in range(R)]  # evaluated queries
    rank_of = [np.zeros(len(r), np.int64) for r in rows_of]
    best_of = [np.zeros(len(r), np.int64) for r in rows_of]
    block = max(1, min(G, (1 << 23) // max(int(db_off[-1]), 1)))  # 32 MiB of keys at a time
    for g0 in range(0, G, block):
        g1 = min(G, g0 + block)
        S = Q32[g0:g1] @ neg2.T
        S += dn32[None, :]
        for m in range(R):
            r = rows_of[m]
            a, b = np.searchsorted(r, g0), np.searchsorted(r, g1)
            if a == b or lens_db[m] == 0:
                continue
            rows = r[a:b]
            rank_of[m][a:b], best_of[m][a:b] = _first_true_rank(
                Q, S[:, db_off[m]:db_off[m + 1]], rows - g0, qnorm, D64[m], dn64[m], rows, ptr[rows * R + m],
                all_slots_len[rows, m], idx)

    outcome_ranks = np.full((G, R), -1, np.int32)
    cutoffs, retrieved = np.zeros(R, np.int64), np.zeros(R, np.int64)
    for m in range(R):
        L = lens_db[m]
        D = D64[m]
        rows, rank, best = rows_of[m], rank_of[m], best_of[m]
        threshold = one_percent_threshold(L)
        k_ret = min(K, L)  # the official code retrieves 25 (fewer only if the run is smaller)
        outcome_ranks[rows, m] = rank
        cutoffs[m], retrieved[m] = min(threshold, k_ret), k_ret
        hit = rank < k_ret
        one_pct = rank < min(threshold, k_ret)  # indices[0:threshold] of the retrieved
        one_pct_unc = rank < threshold
        top1 = rank == 0
        # per query run n, all at once: rows are grouped by run in ascending order
        own = owner[rows]
        num_eval = np.bincount(own, minlength=R)
        counts = np.bincount(own[hit] * K + rank[hit], minlength=R * K).reshape(R, K)
        hits = np.cumsum(counts, axis=1)
        h1 = np.bincount(own[one_pct], minlength=R)
        hu = np.bincount(own[one_pct_unc], minlength=R)
        sims_all = np.einsum("ij,ij->i", Q[rows[top1]], D[best[top1]])
        sims_by_run = np.split(sims_all, np.cumsum(np.bincount(own[top1], minlength=R))[:-1])
        for n in range(R):
            if n == m:
                continue
            ne = int(num_eval[n])
            if ne == 0:
                excluded.append((m, n))
                continue
            sims = sims_by_run[n]
            pairs.append(PairRecall(
                m=m, n=n, num_queries=lens_q[n], num_evaluated=ne, threshold=threshold,
                recall_at_n=(hits[n] / float(ne)) * 100, recall_at_1pct=(int(h1[n]) / float(ne)) * 100,
                recall_at_1pct_uncapped=(int(hu[n]) / float(ne)) * 100,
                top1_similarity=float(sims.mean()) if len(sims) else None,
                hits_at_n=hits[n], hits_1pct=int(h1[n]), hits_1pct_uncapped=int(hu[n]), similarities=sims))
    if excluded:
        log.warning("warning: %d of %d run pairs have no query with a true neighbour and are left out "
                    "of the averages: %s", len(excluded), R * (R - 1),
                    ", ".join(f"(db {m}, query {n})" for m, n in excluded[:10])
                    + (" ..." if len(excluded) > 10 else ""))
    if not pairs:
        raise DataError(["no run pair has a query with a true neighbour: nothing to evaluate"],
                        what="the evaluation inputs",
                        hint="check that query_sets belongs to these descriptors and that runs overlap")
    # aggregate exactly as the official evaluate_model: a running float64 sum over pairs / count,
    # np.mean of the per-pair one-percent recalls, np.mean of all top-1 similarities
    total = np.zeros(K)
    for p in pairs:
        total += np.array(p.recall_at_n)
    ave_recall = total / len(pairs)
    ave_one = float(np.mean([p.recall_at_1pct for p in pairs]))
    ave_unc = float(np.mean([p.recall_at_1pct_uncapped for p in pairs]))
    sims = np.concatenate([p.similarities for p in pairs])
    n_eval = sum(p.num_evaluated for p in pairs)
    pooled = sum(p.hits_at_n for p in pairs) / float(n_eval) * 100
    pooled_one = sum(p.hits_1pct for p in pairs) / float(n_eval) * 100
    runs = list(getattr(query_sets, "runs", [])) or None
    return RecallResult(recall_at_n=ave_recall, recall_at_1pct=ave_one,
                        average_similarity=float(np.mean(sims)) if len(sims) else None,
                        pairs=pairs, excluded_pairs=excluded, pooled_recall_at_n=np.asarray(pooled, float),
                        pooled_recall_at_1pct=float(pooled_one), recall_at_1pct_uncapped=ave_unc,
                        num_neighbors=K, runs=runs,
                        outcomes=QueryOutcomes(outcome_ranks, owner, cutoffs, retrieved,
                                               str(getattr(query_sets, "data_hash", "") or "")))
