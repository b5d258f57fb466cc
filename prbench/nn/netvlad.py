"""NetVLAD as PointNetVLAD's "loupe" layer, and the FC + BN + context-gating head (reference §4.1).

``mikacuy/pointnetvlad:loupe.py`` (``NetVLAD.forward``, ``context_gating``), with feature size D
(``local_dim``, 1024), K clusters (64) and output dimension (256):

1. logits ``X @ Wc`` (Wc ``D × K``, N(0, 1/√D)), no bias: a batch norm over all ``B·N`` rows
   (``slim.batch_norm(fused=False)``: biased running variance) takes its place;
2. soft assignment ``A = softmax`` over the K clusters; PCAN multiplies ``A`` by its per-point
   attention weight here, after the softmax (``activation_crn = A ⊙ w``);
3. ``a = (Σ_n A) ⊙ Wc2``, Wc2 ``(1, D, K)`` N(0, 1/√D): separate learned centres, not tied to Wc;
4. ``V = (Aᵀ X)ᵀ − a`` ``(B, D, K)``; intra-normalisation (L2 over D for each cluster);
5. flattened feature-major (index ``d·K + k``) to ``(B, D·K)`` and L2-normalised.

The head: ``V @ Wh`` (Wh ``D·K × out``, **N(0, 1/√K)**), batch norm, context gating
``V ⊙ sigmoid(BN(V @ Wg))`` (Wg ``out × out``, N(0, 1/√out)). The loupe batch norms use TF's
default decay 0.999 (momentum 0.001), not the ``bn_decay`` schedule. The final L2 normalisation is
the model's (``PlaceRecognitionNet``).

Parameters keep TF's layouts (``cluster_weights`` ``D × K`` ...), so a TF checkpoint maps 1:1.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from ..catalog import BLOCKS
from .layers import BatchNorm, l2_normalize, normal_

__all__ = ["NetVLAD", "ContextGating", "LoupeHead"]

#: ``tf.contrib.layers.batch_norm`` / ``slim.batch_norm`` default decay
LOUPE_BN_DECAY = 0.999


@BLOCKS.register("netvlad", aliases=["loupe_netvlad", "net_vlad"])
class NetVLAD(nn.Module):
    """Loupe NetVLAD pooling: ``(B, N, D)`` features [+ ``(B, N)`` weights] -> ``(B, D·K)``."""

    def __init__(self, feature_dim: int = 1024, clusters: int = 64, *, add_batch_norm: bool = True):
        super().__init__()
        self.feature_dim, self.clusters = feature_dim, clusters
        self.out_dim = feature_dim * clusters
        self.cluster_weights = nn.Parameter(torch.empty(feature_dim, clusters))
        self.cluster_weights2 = nn.Parameter(torch.empty(1, feature_dim, clusters))
        if add_batch_norm:
            self.cluster_bn = BatchNorm(clusters, decay=LOUPE_BN_DECAY, scheduled=False, bessel=False)
            self.cluster_biases = None
        else:
            self.cluster_bn = None
            self.cluster_biases = nn.Parameter(torch.empty(clusters))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        std = 1.0 / math.sqrt(self.feature_dim)
        with torch.no_grad():
            normal_(self.cluster_weights, 0.0, std)
            normal_(self.cluster_weights2, 0.0, std)
            if self.cluster_biases is not None:
                normal_(self.cluster_biases, 0.0, std)

    def forward(self, features: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
        b, n, d = features.shape
        x = features.reshape(b * n, d)
        logits = x @ self.cluster_weights                              # (B·N, K)
        if self.cluster_bn is not None:
            logits = self.cluster_bn(logits)
        else:
            logits = logits + self.cluster_biases
        a = torch.softmax(logits, dim=-1).view(b, n, self.clusters)
        if weights is not None:                                        # PCAN: after the softmax
            a = a * weights.view(b, n, 1)
        a_sum = a.sum(1)                                               # (B, K)
        vlad = torch.bmm(a.transpose(1, 2), features)                  # (B, K, D) = (Aᵀ X)
        vlad = vlad - a_sum.unsqueeze(2) * self.cluster_weights2[0].t().unsqueeze(0)
        vlad = l2_normalize(vlad, dim=2)                               # intra-normalisation over D
        vlad = vlad.transpose(1, 2).reshape(b, d * self.clusters)      # feature-major: d·K + k
        return l2_normalize(vlad, dim=1)

    def extra_repr(self) -> str:
        return f"feature_dim={self.feature_dim}, clusters={self.clusters}"


@BLOCKS.register("context_gating", aliases=["gating"])
class ContextGating(nn.Module):
    """``x ⊙ sigmoid(BN(x @ Wg))`` (loupe ``context_gating`` with ``add_batch_norm``)."""

    def __init__(self, dim: int, *, add_batch_norm: bool = True):
        super().__init__()
        self.dim = dim
        self.gating_weights = nn.Parameter(torch.empty(dim, dim))
        if add_batch_norm:
            self.gating_bn = BatchNorm(dim, decay=LOUPE_BN_DECAY, scheduled=False)
            self.gating_biases = None
        else:
            self.gating_bn = None
            self.gating_biases = nn.Parameter(torch.empty(dim))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        std = 1.0 / math.sqrt(self.dim)
        with torch.no_grad():
            normal_(self.gating_weights, 0.0, std)
            if self.gating_biases is not None:
                normal_(self.gating_biases, 0.0, std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gates = x @ self.gating_weights
        gates = self.gating_bn(gates) if self.gating_bn is not None else gates + self.gating_biases
        return x * torch.sigmoid(gates)


@BLOCKS.register("loupe_head", aliases=["fc_bn_gating", "netvlad_head"])
class LoupeHead(nn.Module):
    """The loupe FC ``D·K -> out`` (N(0, 1/√K)), its batch norm, and optional context gating."""

    def __init__(self, in_dim: int, out_dim: int = 256, *, clusters: int = 64, gating: bool = True):
        super().__init__()
        self.in_dim, self.out_dim, self.clusters = in_dim, out_dim, clusters
        self.hidden1_weights = nn.Parameter(torch.empty(in_dim, out_dim))
        self.bn = BatchNorm(out_dim, decay=LOUPE_BN_DECAY, scheduled=False)
        self.gating = ContextGating(out_dim) if gating else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        with torch.no_grad():
            normal_(self.hidden1_weights, 0.0, 1.0 / math.sqrt(self.clusters))

    def forward(self, vlad: torch.Tensor) -> torch.Tensor:
        out = self.bn(vlad @ self.hidden1_weights)
        return self.gating(out) if self.gating is not None else out

    def extra_repr(self) -> str:
        return f"in_dim={self.in_dim}, out_dim={self.out_dim}, gating={self.gating is not None}"
