"""The attention blocks: SOE-Net's self-attention unit and PCAN's attention map (reference §4.3, §4.5).

**Self-attention** (SOE-Net ``soe.py`` ``attention_unit``, paper Eqs. 3-4 as the code does them), on
the L2-normalised local features ``X (B, N, C)``: ``f = ReLU(conv(X))`` and ``g = ReLU(conv(X))``
to C/4, ``h = ReLU(conv(X))`` to C (1×1 convs with bias, the ``tf_util`` default ReLU, no BN);
``s = g fᵀ`` (``s[i, j] = g_i · f_j``), ``β = softmax`` over the **last** axis (each row), ``o = β h``;
``x = γ·o + X`` with a scalar γ initialised to 0; no re-normalisation before NetVLAD.
:func:`attention` evaluates ``softmax(q kᵀ) v`` over chunks of query rows, keeping one
``chunk × N`` block at a time and recomputing it in the backward pass from the saved row
log-sum-exp (the flash-attention recurrence in plain matrix products), so memory grows with N,
not N², at about the cost of the plain formula (:func:`attention_reference`).
On the CPU ``torch.nn.functional.scaled_dot_product_attention`` would fall back to the N² math
kernel here (its memory-efficient CPU kernel needs q, k and v of one width, and v is 4x wider
than q, k); on CUDA, where its memory-efficient kernel takes them, :func:`attention` calls it
with ``scale=1.0`` (the unit has no 1/√d), equal to the chunked path within float32
(``tests/test_nn_attention.py``, on the CPU; the GPU check compares them on the GPU).

**PCAN's attention map** (``XLechter/PCAN:pcan_cls.py`` ``vlad_forward``): a PointNet++ on the raw
input xyz with the normalised local features as point features — SA-MSG (256 points by FPS, radii
0.1/0.2/0.4, nsample 16/32/64, MLPs [16, 16, 32], [32, 32, 64], [32, 64, 64] on
``[features, relative xyz]``), SA group-all ([256, 512] on ``[xyz, 160]``), FP to the 256 points
([256, 128] on ``[interpolated 512, 160]``), FP to every point ([128, 128] on
``[interpolated 128, xyz, features]``), then fc1 (1×1 conv to **one** channel, BN + ReLU),
dropout (keep 0.5), fc2 (1 → 1, no BN, no activation) and a sigmoid: one weight per point, which
multiplies NetVLAD's soft assignment after the softmax. PCAN calls ``vlad_forward`` without
``bn_decay``, so these batch norms keep ``tf_util``'s default decay 0.9 (not the schedule); fc1's
running variance averages the biased batch variance, the others the ``n/(n-1)`` one (fused kernel).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..catalog import BLOCKS
from .layers import Dense, DenseBN
from .pointnet2 import FeaturePropagation, SetAbstraction, SetAbstractionMSG

__all__ = ["attention", "attention_reference", "SelfAttention", "PCANAttentionMap"]


class _ChunkedAttention(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q, k, v, chunk):
        b, n, _ = q.shape
        o = q.new_empty(b, n, v.shape[-1])
        lse = q.new_empty(b, n, 1)
        kt = k.transpose(1, 2)
        for s in range(0, n, chunk):
            e = min(s + chunk, n)
            p = torch.bmm(q[:, s:e], kt)                     # (B, chunk, N) scores
            m = p.amax(-1, keepdim=True)
            p.sub_(m).exp_()
            z = p.sum(-1, keepdim=True)
            torch.bmm(p, v, out=o[:, s:e])
            o[:, s:e].div_(z)
            lse[:, s:e] = m + z.log()
        ctx.chunk = chunk
        ctx.save_for_backward(q, k, v, o, lse)
        return o

    @staticmethod
    def backward(ctx, go):
        q, k, v, o, lse = ctx.saved_tensors
        chunk = ctx.chunk
        n = q.shape[1]
        go = go.contiguous()
        dq = torch.empty_like(q)
        dk = torch.zeros_like(k)
        dv = torch.zeros_like(v)
        kt, vt = k.transpose(1, 2), v.transpose(1, 2)
        delta = torch.linalg.vecdot(go, o, dim=-1).unsqueeze(-1)     # rowsum(dO ⊙ O)
        for s in range(0, n, chunk):
            e = min(s + chunk, n)
            p = torch.bmm(q[:, s:e], kt)
            p.sub_(lse[:, s:e]).exp_()                         # softmax rows, recomputed
            dv.baddbmm_(p.transpose(1, 2), go[:, s:e])
            dp = torch.bmm(go[:, s:e], vt)
            dp.sub_(delta[:, s:e]).mul_(p)                     # dS = P ⊙ (dP − δ)
            torch.bmm(dp, k, out=dq[:, s:e])
            dk.baddbmm_(dp.transpose(1, 2), q[:, s:e])
        return dq, dk, dv, None


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, chunk: int | None = None,
              sdpa: bool | None = None) -> torch.Tensor:
    """``softmax(q kᵀ, dim=-1) v`` for ``q, k (B, N, c)`` and ``v (B, N, C)``, memory-bounded.

    ``chunk``: query rows per block (default: a ``B × chunk × N`` block of about 2²⁴ scores,
    64 MB in float32: 341 rows for 12 clouds of 4096 points). ``sdpa``: torch's
    ``scaled_dot_product_attention`` instead (default: on CUDA; float32 and float64 alike).
    """
    if q.is_cuda if sdpa is None else sdpa:
        return F.scaled_dot_product_attention(q, k, v, scale=1.0)
    b, n = k.shape[0], k.shape[1]
    if chunk is None:
        chunk = max(1, (1 << 24) // max(1, b * n))
    return _ChunkedAttention.apply(q, k, v, int(chunk))


def attention_reference(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The plain formula, with the whole ``N × N`` matrix (for tests and benchmarks)."""
    return torch.softmax(torch.bmm(q, k.transpose(1, 2)), dim=-1) @ v


@BLOCKS.register("self_attention", aliases=["attention_unit", "soe_attention"])
class SelfAttention(nn.Module):
    """SOE-Net's self-attention unit on ``(B, N, C)`` features: ``x = γ·softmax(g fᵀ) h + X``."""

    def __init__(self, channels: int = 1024, *, reduction: int = 4, chunk: int | None = None):
        super().__init__()
        self.channels, self.reduction, self.chunk = channels, reduction, chunk
        inner = max(1, channels // reduction)
        self.f = DenseBN(channels, inner, bn=False)
        self.g = DenseBN(channels, inner, bn=False)
        self.h = DenseBN(channels, channels, bn=False)
        self.gamma = nn.Parameter(torch.zeros(1))

    def forward(self, points: torch.Tensor, features: torch.Tensor):
        """-> (features with long-range context, None)."""
        b, n, c = features.shape
        x = features.reshape(b * n, c)
        f = self.f(x).view(b, n, -1)
        g = self.g(x).view(b, n, -1)
        h = self.h(x).view(b, n, c)
        o = attention(g, f, h, self.chunk)
        return torch.addcmul(features, o, self.gamma), None

    def extra_repr(self) -> str:
        return f"channels={self.channels}, reduction={self.reduction}"


#: ``tf_util.batch_norm_template``'s decay when ``bn_decay`` is None
TF_UTIL_DEFAULT_DECAY = 0.9


@BLOCKS.register("pcan_attention", aliases=["pcan_attention_map", "attention_map"])
class PCANAttentionMap(nn.Module):
    """PCAN's per-point attention weight from a PointNet++ over ``(xyz, local features)``."""

    def __init__(self, channels: int = 1024, *, npoint: int = 256,
                 radii: Sequence[float] = (0.1, 0.2, 0.4), nsamples: Sequence[int] = (16, 32, 64),
                 mlps: Sequence[Sequence[int]] = ((16, 16, 32), (32, 32, 64), (32, 64, 64)),
                 group_all_mlp: Sequence[int] = (256, 512),
                 fp_mlps: Sequence[Sequence[int]] = ((256, 128), (128, 128)),
                 dropout: float = 0.5, bn_decay: float = TF_UTIL_DEFAULT_DECAY):
        super().__init__()
        bn = dict(decay=bn_decay, scheduled=False)
        self.channels, self.dropout = channels, dropout
        self.sa1 = SetAbstractionMSG(npoint, radii, nsamples, channels, mlps, **bn)
        self.sa2 = SetAbstraction(None, None, None, self.sa1.out_channels, group_all_mlp,
                                  group_all=True, **bn)
        self.fp2 = FeaturePropagation(self.sa2.out_channels, self.sa1.out_channels, fp_mlps[0], **bn)
        self.fp1 = FeaturePropagation(self.fp2.out_channels, 3 + channels, fp_mlps[1], **bn)
        # fc1 is tf_util.conv1d: its batch norm sees a rank-3 (B, N, C) map, which
        # tf.contrib.layers.batch_norm cannot fuse (ranks 2 and 4 only), so its legacy path feeds
        # the moving variance nn.moments' biased variance; every other batch norm here is rank 4
        self.fc1 = DenseBN(self.fp1.out_channels, 1, bessel=False, **bn)
        self.fc2 = Dense(1, 1)

    def weights(self, points: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """The attention map ``(B, N)`` in (0, 1)."""
        b, n, _ = points.shape
        l1_xyz, l1 = self.sa1(points, features)
        l2_xyz, l2 = self.sa2(l1_xyz, l1)
        l1 = self.fp2(l1_xyz, l2_xyz, [l1], l2)
        l0 = self.fp1(points, l1_xyz, [points, features], l1)
        w = self.fc1(l0.reshape(b * n, -1))
        w = F.dropout(w, self.dropout, self.training)
        return torch.sigmoid(self.fc2(w)).view(b, n)

    def forward(self, points: torch.Tensor, features: torch.Tensor):
        """-> (features unchanged, per-point weights for the NetVLAD assignment)."""
        return features, self.weights(points, features)
