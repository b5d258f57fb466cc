"""Batch-hard triplet loss (Hermans et al., 2017) in prbench's loss signature.

prbench passes every loss ``(query (B, D), positives (B, P, D), negatives (B, N, D), other_negative
(B, D))`` and expects a scalar, the mean over the B tuples, on squared Euclidean distances.
"""

from __future__ import annotations

import torch

from prbench.catalog import LOSSES


@LOSSES.register("batch_hard_triplet", aliases=["batch_hard"])
class BatchHardTriplet:
    """``mean_b [m + max_p d(q_b, p) − min_j d(q_b, n_j)]+``: the hardest positive against the
    hardest negative of each tuple, one hinge (Hermans et al.'s batch-hard triplet, with the tuple's
    sampled negatives as the batch)."""

    def __init__(self, margin: float = 0.5, second_margin: float = 0.2, positive: str = "hardest"):
        self.margin = float(margin)

    def __call__(self, query, positives, negatives, other_negative):
        d_pos = ((positives - query.unsqueeze(1)) ** 2).sum(-1).amax(1)           # (B,)
        d_neg = ((negatives - query.unsqueeze(1)) ** 2).sum(-1).amin(1)           # (B,)
        return torch.clamp(self.margin + d_pos - d_neg, min=0.0).mean()
