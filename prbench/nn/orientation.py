"""Orientation encoding: the stacked 8-neighbourhood search (S8N), the OE unit and the PointOE
backbone of SOE-Net (paper Eq. 2; reference §4.5-4.6).

**S8N** (``MVIG-SJTU/pointSIFT:.../pointSIFT.cu`` ``cube_select``, byte-identical in SOE-Net): for
each point ``i`` and each octant ``4·[x_j > x_i] + 2·[y_j > y_i] + [z_j > z_i]`` (a tie on a
coordinate goes to the "not greater" half), the nearest other point ``j`` with
``d² = (x_i−x_j)² + (y_i−y_j)² + (z_i−z_j)² ≤ r²`` (points at exactly r are included; float32, r²
rounded as the kernel's ``radius * radius``); on equal distances the lowest index wins; an empty
octant returns ``i`` itself.

Exact and fast: the nearest point of an octant within r is the nearest one within any larger
radius if it lies within r, so one search at the largest radius of a PointOE stack serves all four
units (:func:`octant_nearest`, then :func:`s8n_select` per radius). The search packs
``(d² bits, index)`` into one int64 key (non-negative floats order like their bit patterns), so a
per-octant minimum gives the nearest point and, among equal distances, the lowest index, exactly
the kernel's rule; it runs over chunks of query points against the points of their x-slab (points
sorted by x: anything farther than r in x cannot be within r), never an N × N matrix.
:func:`s8n_reference` is the straightforward dense version (tests and benchmarks compare them).

**OE unit** (SOE-Net ``pointSIFT_module`` without PointSIFT's extra ``conv_fc``): group
``[relative xyz, neighbour features]`` into ``(B, N, 8, 3 + C)`` in octant-slot order, then three
``conv2d(C_out, kernel [1, 2], stride [1, 2])`` with BN + ReLU: 8 → 4 → 2 → 1. Slot
``4x + 2y + z`` makes the first stage merge z-pairs, the second y-pairs and the third x-pairs (the
paper's 1×1×2, 1×2×1, 2×1×1 convolutions applied in z → y → x order). The first stage is computed
per point before grouping (``W·v_j`` gathered), never building the grouped tensor.

**PointOE** (``soe.py``): no T-Net; OE units at radii 0.1, 0.1, 0.25, 0.5 on the original xyz, each
followed by a 1×1 conv with ReLU and no BN (``tf_util.conv2d`` default), widths 64/64, 64/128,
128/256, 256/1024; per-point L2 normalisation of the last.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import PrbenchError
from ..catalog import BLOCKS
from .layers import DenseBN, relu_l2_normalize
from .pointnet2 import gather_rows, pairs_per_block

__all__ = [
    "octant_nearest", "s8n_select", "stacked_8_neighbourhood", "s8n_reference",
    "OrientationEncoding", "PointOE",
]

_INDEX_BITS = 31
_INDEX_MASK = (1 << _INDEX_BITS) - 1
#: key of an octant with no candidate (larger than any packed key)
EMPTY = torch.iinfo(torch.int64).max


def _r2_bits(radius: float) -> int:
    """Bit pattern of the kernel's float32 ``radius * radius``."""
    r = torch.tensor(float(radius), dtype=torch.float32)
    return int((r * r).view(torch.int32))


@torch.no_grad()
def octant_nearest(xyz: torch.Tensor, max_radius: float, chunk: int | None = None) -> torch.Tensor:
    """Per point and octant, the nearest other point within ``max_radius`` as a packed key.

    ``xyz (B, N, 3)`` -> ``(B, N, 8)`` int64: ``(bits(d²) << 31) | j`` of the nearest ``j``
    (lowest ``j`` on equal distances), or :data:`EMPTY`. Computed in float32. ``chunk``: query
    points per block (default: about 2²² candidate pairs per block on a CPU, 1024 queries at
    N = 4096, fewer, larger operations, which matters on a busy CPU; 2²⁶ on a GPU,
    :func:`~prbench.nn.pointnet2.pairs_per_block`).
    """
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise PrbenchError(f"S8N expects points of shape (B, N, 3), got {tuple(xyz.shape)}")
    b, n, _ = xyz.shape
    if n >= (1 << _INDEX_BITS):
        raise PrbenchError(f"S8N supports clouds of fewer than 2^31 points, got {n}")
    if chunk is None:
        chunk = max(64, pairs_per_block(xyz.device) // max(1, n))
    pts = xyz.detach().to(torch.float32)
    r2 = _r2_bits(max_radius)
    # a point farther than this in x has fl(dx²) > r², so fl(d²) > r² (see the module docstring)
    reach = float(max_radius) * (1.0 + 1e-5) + 1e-30
    out = torch.empty(b, n, 8, dtype=torch.int64, device=xyz.device)
    for c in range(b):
        order = torch.argsort(pts[c, :, 0], stable=True)
        p = pts[c][order]
        x, y, z = p[:, 0].contiguous(), p[:, 1].contiguous(), p[:, 2].contiguous()
        xs = x.double()
        lo_all = torch.searchsorted(xs, xs - reach, side="left")
        hi_all = torch.searchsorted(xs, xs + reach, side="right")
        best_rows = torch.empty(n, 8, dtype=torch.int64, device=xyz.device)
        starts = list(range(0, n, chunk))
        # every block's x-slab bounds in one transfer (one host sync per cloud, not two per block)
        bounds = torch.stack([lo_all[starts], hi_all[[min(s + chunk, n) - 1 for s in starts]]], 1).tolist()
        for s, (lo, hi) in zip(starts, bounds):
            e = min(s + chunk, n)
            dx = x[None, lo:hi] - x[s:e, None]
            dy = y[None, lo:hi] - y[s:e, None]
            dz = z[None, lo:hi] - z[s:e, None]
            d2 = dx * dx
            d2 += dy * dy
            d2 += dz * dz
            code = (dx > 0).view(torch.uint8) << 2
            code |= (dy > 0).view(torch.uint8) << 1
            code |= (dz > 0).view(torch.uint8)
            bits = d2.view(torch.int32)
            key = bits.to(torch.int64)
            key <<= _INDEX_BITS
            key |= order[None, lo:hi]
            far = bits > r2
            rows = torch.arange(s, e, device=xyz.device)        # the query itself is not a neighbour
            far[rows - s, rows - lo] = True
            key.masked_fill_(far, EMPTY)
            best = torch.full((e - s, 8), EMPTY, dtype=torch.int64, device=xyz.device)
            best.scatter_reduce_(1, code.long(), key, "amin")
            best_rows[s:e] = best
        out[c, order] = best_rows
    return out


def s8n_select(nearest: torch.Tensor, radius: float) -> torch.Tensor:
    """S8N indices at ``radius`` from :func:`octant_nearest` keys (searched at a radius ≥ this):
    ``(B, N, 8)`` int64, the point itself where the octant has no point within ``radius``."""
    b, n, _ = nearest.shape
    inside = (nearest != EMPTY) & ((nearest >> _INDEX_BITS) <= _r2_bits(radius))
    own = torch.arange(n, device=nearest.device).view(1, n, 1).expand(b, n, 8)
    return torch.where(inside, nearest & _INDEX_MASK, own)


def stacked_8_neighbourhood(xyz: torch.Tensor, radius: float) -> torch.Tensor:
    """S8N (PointSIFT's ``cube_select``): ``(B, N, 3)`` -> ``(B, N, 8)`` neighbour indices."""
    return s8n_select(octant_nearest(xyz, radius), radius)


@torch.no_grad()
def s8n_reference(xyz: torch.Tensor, radius: float) -> torch.Tensor:
    """Straightforward dense S8N: the whole ``N × N`` distance matrix per cloud (for tests and
    benchmarks). Same float32 arithmetic as :func:`stacked_8_neighbourhood`."""
    pts = xyz.detach().to(torch.float32)
    b, n, _ = pts.shape
    r = torch.tensor(float(radius), dtype=torch.float32)
    r2 = r * r
    out = torch.empty(b, n, 8, dtype=torch.int64, device=xyz.device)
    own = torch.arange(n, device=xyz.device)
    eye = torch.eye(n, dtype=torch.bool, device=xyz.device)
    for c in range(b):
        p = pts[c]
        dx = p[None, :, 0] - p[:, None, 0]          # [i, j] = x_j − x_i
        dy = p[None, :, 1] - p[:, None, 1]
        dz = p[None, :, 2] - p[:, None, 2]
        d2 = dx * dx + dy * dy + dz * dz
        code = (dx > 0).long() * 4 + (dy > 0).long() * 2 + (dz > 0).long()
        ok = (d2 <= r2) & ~eye
        inf = torch.tensor(float("inf"), device=xyz.device)
        for o in range(8):
            v, j = torch.where(ok & (code == o), d2, inf).min(1)     # first index on ties
            out[c, :, o] = torch.where(torch.isfinite(v), j, own)
    return out


@BLOCKS.register("oe_unit", aliases=["orientation_encoding", "pointsift_module"])
class OrientationEncoding(nn.Module):
    """The OE unit: S8N grouping and three ``[1, 2]``-stride-2 convs (BN + ReLU) merging z, y, x.

    ``in_channels``: neighbour feature channels C (0 for the first unit, which sees xyz only).
    ``forward(xyz (B, N, 3), features (B, N, C) | None, index (B, N, 8))`` -> ``(B, N, out)``.
    """

    def __init__(self, in_channels: int, out_channels: int, radius: float):
        super().__init__()
        self.in_channels, self.out_channels, self.radius = in_channels, out_channels, float(radius)
        c = 3 + in_channels
        # TF kernel [1, 2, C_in, C_out]: fans 2·C_in and 2·C_out; weight columns [tap 0 | tap 1]
        self.merge_z = DenseBN(2 * c, out_channels, taps=2, fan_in=2 * c)
        self.merge_y = DenseBN(2 * out_channels, out_channels, taps=2, fan_in=2 * out_channels)
        self.merge_x = DenseBN(2 * out_channels, out_channels, taps=2, fan_in=2 * out_channels)

    def grouped(self, xyz: torch.Tensor, features: torch.Tensor | None, index: torch.Tensor) -> torch.Tensor:
        """The grouped input ``(B, N, 8, 3 + C)``: ``[x_j − x_i, f_j]`` in octant-slot order (what TF
        feeds the first conv; only for tests, the forward pass never builds it)."""
        parts = [gather_rows(xyz, index) - xyz.unsqueeze(2)]
        if features is not None:
            parts.append(gather_rows(features, index))
        return torch.cat(parts, -1)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None, index: torch.Tensor) -> torch.Tensor:
        b, n, _ = xyz.shape
        c = 3 + self.in_channels
        if (features.shape[-1] if features is not None else 0) != self.in_channels:
            raise ValueError(f"OE unit expects {self.in_channels} feature channels")
        w = self.merge_z.dense.weight
        taps = []
        for t in (0, 1):          # tap 0 takes the even slots (z-), tap 1 the odd ones (z+)
            wt = w[:, t * c:(t + 1) * c]
            u = F.linear(xyz, wt[:, :3])
            if features is not None:
                u = u + F.linear(features, wt[:, 3:])
            taps.append(gather_rows(u, index[..., t::2]))               # (B, N, 4, C_out)
        pre = taps[0]
        pre += taps[1]
        centre = F.linear(xyz, w[:, :3] + w[:, c:c + 3]) - self.merge_z.dense.bias
        pre -= centre.unsqueeze(2)                                      # x_j − x_i for both taps
        co = self.out_channels
        h = self.merge_z.bn(pre.view(-1, co), relu=True)               # (B·N·4, C): slots 2x + y
        h = self.merge_y(h.view(-1, 2 * co))                            # (B·N·2, C): slots x
        h = self.merge_x(h.view(-1, 2 * co))                            # (B·N, C)
        return h.view(b, n, co)

    def extra_repr(self) -> str:
        return f"in_channels={self.in_channels}, out_channels={self.out_channels}, radius={self.radius}"


@BLOCKS.register("point_oe", aliases=["pointoe", "soe_backbone"])
class PointOE(nn.Module):
    """SOE-Net's PointOE module: ``(B, N, 3)`` -> ``(B, N, out_dim)`` L2-normalised features."""

    def __init__(self, out_dim: int = 1024, *, radii: Sequence[float] = (0.1, 0.1, 0.25, 0.5),
                 oe_widths: Sequence[int] = (64, 64, 128, 256), conv_widths: Sequence[int] = (64, 128, 256)):
        super().__init__()
        if not (len(radii) == len(oe_widths) == len(conv_widths) + 1):
            raise PrbenchError(f"point_oe: radii {list(radii)} and oe_widths {list(oe_widths)} need one "
                               f"entry per OE unit, conv_widths {list(conv_widths)} one fewer "
                               f"(the last conv is local_dim)")
        self.out_dim = out_dim
        widths = list(conv_widths) + [out_dim]
        units, convs, c = [], [], 0
        for r, w_oe, w in zip(radii, oe_widths, widths):
            units.append(OrientationEncoding(c, w_oe, r))
            convs.append(DenseBN(w_oe, w, bn=False))      # 1×1 conv + ReLU, no BN
            c = w
        self.units = nn.ModuleList(units)
        self.convs = nn.ModuleList(convs)
        self.radii = [float(r) for r in radii]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        b, n, _ = points.shape
        nearest = octant_nearest(points, max(self.radii))
        index = {r: s8n_select(nearest, r) for r in sorted(set(self.radii))}
        f = None
        last = len(self.units) - 1
        for i, (unit, conv) in enumerate(zip(self.units, self.convs)):
            f = unit(points, f, index[unit.radius])
            if i < last:
                f = conv(f.view(b * n, -1)).view(b, n, -1)
            else:   # conv4's ReLU fused with the per-point L2 normalisation
                f = relu_l2_normalize(conv.dense(f.view(b * n, -1))).view(b, n, self.out_dim)
        return f
