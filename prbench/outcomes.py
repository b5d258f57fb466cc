"""Each query's outcome of one evaluation (:class:`QueryOutcomes`), as
:func:`prbench.evaluate.average_recall` finds it and :mod:`prbench.intervals` resamples it; stored
beside a run's metrics (``metrics/<set>.queries.npz``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["QueryOutcomes"]


@dataclass
class QueryOutcomes:
    """Each query's result against each database run, all the protocol's figures follow from:
    ``ranks[g, m]`` is the retrieval rank of query ``g``'s first true neighbour in run ``m`` (-1
    where the pair does not evaluate it: its own run, or no true neighbour there); ``owner[g]`` is
    its run. A query counts for recall@N where ``0 <= rank < min(N, retrieved[m])``, for recall@1 %
    where ``0 <= rank < cutoff[m]`` (the 1 % cut-off capped at the retrieved, as the official
    code). What :mod:`prbench.intervals` resamples."""

    ranks: np.ndarray                  # (G, R) int32
    owner: np.ndarray                  # (G,) int
    cutoff: np.ndarray                 # (R,) the recall@1 % cut-off of each database run
    retrieved: np.ndarray              # (R,) how many each query retrieves from run m (25, or fewer)
    evaluation_hash: str = ""          # the evaluation set's, where known (a stored file says which)

    def hits(self, metric: str) -> np.ndarray:
        """(G, R) bool: the query counts as found for ``metric`` (``recall_at_1pct``, or
        ``recall_at_<N>``: among the first N retrieved) against database run m."""
        if metric == "recall_at_1pct":
            limit = self.cutoff
        elif metric.startswith("recall_at_") and metric[10:].isdigit() and int(metric[10:]) >= 1:
            limit = np.minimum(int(metric[10:]), self.retrieved)
        else:
            raise ValueError(f"unknown metric {metric!r}: recall_at_1pct or recall_at_<N>")
        return (self.ranks >= 0) & (self.ranks < limit[None, :])

    @property
    def evaluated(self) -> np.ndarray:
        return self.ranks >= 0

    def recall(self, metric: str) -> float:
        """The protocol's macro average over pairs (m, n), m != n, with an evaluated query."""
        h, e = self.hits(metric), self.evaluated
        R = self.ranks.shape[1]
        per_pair = []
        for m in range(R):
            for n in range(R):
                sel = self.owner == n
                ne = int(e[sel, m].sum())
                if n != m and ne:
                    per_pair.append(h[sel, m].sum() / ne * 100)
        return float(np.mean(per_pair))

    def same_queries(self, other: "QueryOutcomes") -> bool:
        """Whether ``other`` is of the same queries and database runs (two networks on one set)."""
        return (self.ranks.shape == other.ranks.shape and np.array_equal(self.owner, other.owner)
                and np.array_equal(self.evaluated, other.evaluated) and np.array_equal(self.cutoff, other.cutoff))

    def save(self, f) -> None:
        np.savez_compressed(f, ranks=self.ranks, owner=self.owner, cutoff=self.cutoff, retrieved=self.retrieved,
                            evaluation_hash=np.asarray(self.evaluation_hash))

    @classmethod
    def load(cls, path) -> "QueryOutcomes":
        with np.load(path) as z:
            return cls(z["ranks"], z["owner"], z["cutoff"], z["retrieved"], str(z["evaluation_hash"]))
