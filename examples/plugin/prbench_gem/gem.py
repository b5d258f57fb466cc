"""Generalised-mean (GeM) pooling over points (Radenović et al., TPAMI 2018), as MinkLoc3D pools.

An aggregator block follows prbench's aggregator contract: ``forward(features (B, N, C), weights
(B, N) or None) -> (B, out_dim)``, with ``out_dim`` the width the head receives, and it is built
with ``feature_dim`` and ``clusters`` from the card's common keys (GeM has no clusters: ignored).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from prbench.catalog import BLOCKS


@BLOCKS.register("gem", aliases=["gem_pooling"])
class GeM(nn.Module):
    """GeM pooling: ``(mean_n max(x, eps)^p)^(1/p)`` per channel, with a learned ``p`` (init 3)."""

    def __init__(self, feature_dim: int = 1024, clusters: int = 1, *, p: float = 3.0, eps: float = 1e-6):
        super().__init__()
        self.feature_dim = feature_dim
        self.out_dim = feature_dim
        self.p = nn.Parameter(torch.tensor(float(p)))
        self.eps = eps

    def forward(self, features: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        x = features.clamp(min=self.eps).pow(self.p)
        if weights is not None:  # an attention map weights the mean
            w = weights.unsqueeze(-1)
            x = (x * w).sum(1) / w.sum(1).clamp(min=self.eps)
        else:
            x = x.mean(1)
        return x.pow(1.0 / self.p)


@BLOCKS.register("linear_head", aliases=["fc_head"])
class LinearHead(nn.Module):
    """A plain FC ``in_dim -> out_dim`` (the loupe head's BN and gating are for NetVLAD's 65k-d input)."""

    def __init__(self, in_dim: int, out_dim: int = 256, *, clusters: int = 1, gating: bool = False):
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        self.fc = nn.Linear(in_dim, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(x)
