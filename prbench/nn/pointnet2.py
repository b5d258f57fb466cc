"""PointNet++ primitives and the PointNet++ local-feature backbone of PN++VLAD (reference §4.3-4.4).

The primitives follow the TensorFlow ops of ``charlesq34/pointnet2`` (copied into PCAN and SOE-Net,
``pointnet_util.py`` + ``tf_ops``):

* :func:`farthest_point_sample` starts at index 0 (the TF kernel; yanx27's PyTorch port starts at a
  random index), keeps the running minimum of squared distances and takes the farthest point at
  each step (ties: the lowest index; the CUDA block reduction breaks exact ties by thread order).
* :func:`ball_query` keeps, for each centroid, the **first** ``nsample`` points in index order with
  **d < r** (strict, as TF's ``query_ball_point``, where ``d = sqrt(d²)``; yanx27 uses ``d² ≤ r²``)
  and pads with the first of them.
* :func:`three_interpolate`: the 3 nearest known points on **squared** distances (ties: the lowest
  index, as TF's ``three_nn``), clamped at 1e-10, weights ``1/d`` normalised; with fewer than 3
  known points the missing ones get weight 0 (TF's ``three_nn`` leaves them at distance 1e40).
* Set abstraction: grouped ``[relative xyz, features]`` (single scale), ``[features, relative xyz]``
  (multi-scale grouping), ``[xyz (not centred), features]`` (group all); 1×1 convs with BN + ReLU,
  max over the samples. Feature propagation: ``[interpolated, skip]``, 1×1 convs with BN + ReLU.

Layout: the first 1×1 conv of a set abstraction is applied to every point *before* grouping
(``W·[xyz_j − c, f_j] = W·[xyz_j, f_j] − W_xyz·c``, exact up to rounding), so a grouped
``(B, S, nsample, 3 + C)`` tensor (118 MB per cloud for PCAN's 1024-d input) is never built.
"""

from __future__ import annotations

import contextlib
from typing import Iterator, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import PrbenchError
from ..catalog import BLOCKS
from .layers import BN_DECAY_AT_STEP0, DenseBN, relu_l2_normalize

__all__ = [
    "farthest_point_sample", "ball_query", "three_interpolate", "gather_rows", "pairs_per_block",
    "SetAbstraction", "SetAbstractionMSG", "FeaturePropagation", "PointNet2Backbone",
]

_INDEX_BITS = 31   # index bits of the (distance bits, index) keys used for exact tie-breaking


def _sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distances ``(B, M, K)`` between ``a (B, M, 3)`` and ``b (B, K, 3)``, evaluated as the
    TF kernels do: ``(x₂−x₁)² + (y₂−y₁)² + (z₂−z₁)²`` left to right in the input precision."""
    dx = b[:, None, :, 0] - a[:, :, None, 0]
    d = dx * dx
    dy = b[:, None, :, 1] - a[:, :, None, 1]
    d += dy * dy
    dz = b[:, None, :, 2] - a[:, :, None, 2]
    d += dz * dz
    return d


def gather_rows(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``values (B, N, C)``, ``index (B, ...)`` into N -> ``(B, ..., C)`` (TF ``group_point``)."""
    b, n, c = values.shape
    offset = (torch.arange(b, device=index.device) * n).view(b, *([1] * (index.dim() - 1)))
    flat = (index + offset).reshape(-1)
    return values.reshape(b * n, c).index_select(0, flat).view(*index.shape, c)


def pairs_per_block(device: torch.device) -> int:
    """Candidate pairs per block of the chunked neighbour searches: sized for a CPU's caches
    (2²², 16 MB of float32 distances), 16x more on a GPU, where each block is a few kernel
    launches and larger blocks keep it busy. Blocks split query rows only, so the result is the
    same whatever the size."""
    return 1 << (26 if torch.device(device).type == "cuda" else 22)


@contextlib.contextmanager
def _one_intra_op_thread(device: torch.device) -> Iterator[None]:
    """Run a loop of many tiny CPU ops on one thread: a second OpenMP thread cannot speed up
    ``(B, N)``-sized ops, and on a busy machine its barrier waits made FPS ~10x slower."""
    if device.type != "cpu" or torch.get_num_threads() == 1:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """``(B, N, 3)`` -> ``(B, npoint)`` indices, starting at index 0 (TF ``farthest_point_sample``)."""
    b, n, _ = xyz.shape
    if not 1 <= npoint <= n:
        raise PrbenchError(f"farthest point sampling of {npoint} points from clouds of {n} points",
                           hint="npoint must be between 1 and the number of points")
    with _one_intra_op_thread(xyz.device):
        return _fps(xyz, npoint)


def _fps(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    b, n, _ = xyz.shape
    x, y, z = (xyz[..., i].contiguous() for i in range(3))
    rows = torch.arange(b, device=xyz.device)
    out = torch.empty(b, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), 1e38, dtype=xyz.dtype, device=xyz.device)
    far = torch.zeros(b, dtype=torch.long, device=xyz.device)
    for i in range(npoint):
        out[:, i] = far
        d = x - x[rows, far][:, None]
        d2 = d * d
        d = y - y[rows, far][:, None]
        d2 += d * d
        d = z - z[rows, far][:, None]
        d2 += d * d
        torch.minimum(dist, d2, out=dist)
        far = dist.argmax(1)
    return out


@torch.no_grad()
def ball_query(xyz: torch.Tensor, new_xyz: torch.Tensor, radius: float, nsample: int,
               chunk: int | None = None) -> torch.Tensor:
    """The first ``nsample`` point indices with ``d < radius`` of each centroid (TF
    ``query_ball_point``), padded with the first one; ``(B, N, 3)``, ``(B, S, 3)`` -> ``(B, S, nsample)``.
    A centroid with no point in its ball (never for centroids taken from the cloud) gets index 0."""
    b, n, _ = xyz.shape
    s = new_xyz.shape[1]
    out = torch.empty(b, s, nsample, dtype=torch.long, device=xyz.device)
    r = torch.tensor(radius, dtype=xyz.dtype)
    order = torch.arange(n, device=xyz.device)
    k = min(nsample, n)
    step = max(1, (chunk or pairs_per_block(xyz.device)) // max(1, b * n))
    for s0 in range(0, s, step):
        d = torch.sqrt(_sq_dist(new_xyz[:, s0:s0 + step], xyz))          # (B, s, N)
        key = torch.where(d < r, order, n)
        first = key.topk(k, dim=-1, largest=False, sorted=True).values
        if k < nsample:
            first = torch.cat([first, first.new_full((*first.shape[:2], nsample - k), n)], -1)
        lead = first[..., :1]
        lead = torch.where(lead == n, torch.zeros_like(lead), lead)
        out[:, s0:s0 + step] = torch.where(first == n, lead, first)
    return out


def _nearest3(xyz1: torch.Tensor, xyz2: torch.Tensor, k: int):
    """The ``k`` nearest of ``xyz2`` for each of ``xyz1`` by squared distance, ties to the lowest
    index: ``(d² (B, N, k), index (B, N, k))``."""
    d2 = _sq_dist(xyz1, xyz2)
    m = xyz2.shape[1]
    if d2.dtype == torch.float32 and m < (1 << _INDEX_BITS):
        key = (d2.view(torch.int32).to(torch.int64) << _INDEX_BITS) | torch.arange(m, device=d2.device)
        idx = (key.topk(k, dim=-1, largest=False, sorted=True).values & ((1 << _INDEX_BITS) - 1))
    else:
        idx = torch.sort(d2, dim=-1, stable=True).indices[..., :k]
    return d2.gather(-1, idx), idx


def three_interpolate(xyz1: torch.Tensor, xyz2: torch.Tensor, points2: torch.Tensor,
                      chunk: int | None = None) -> torch.Tensor:
    """Inverse squared-distance interpolation of ``points2 (B, S, C)`` known at ``xyz2 (B, S, 3)``
    onto ``xyz1 (B, N, 3)`` from the 3 nearest (TF ``three_nn`` + ``three_interpolate``)."""
    b, n, _ = xyz1.shape
    s = xyz2.shape[1]
    k = min(3, s)
    step = max(1, (chunk or pairs_per_block(xyz1.device)) // max(1, b * s))
    parts = []
    for n0 in range(0, n, step):
        with torch.no_grad():
            d2, idx = _nearest3(xyz1[:, n0:n0 + step], xyz2, k)
            inv = 1.0 / d2.clamp_min(1e-10)
            w = inv / inv.sum(-1, keepdim=True)
        parts.append((gather_rows(points2, idx) * w.unsqueeze(-1)).sum(2))
    return torch.cat(parts, 1) if len(parts) > 1 else parts[0]


# -- shared MLPs -----------------------------------------------------------------------------------

def _mlp(in_channels: int, widths: Sequence[int], *, decay: float, scheduled: bool) -> nn.ModuleList:
    layers, c = [], in_channels
    for w in widths:
        layers.append(DenseBN(c, w, decay=decay, scheduled=scheduled))
        c = w
    return nn.ModuleList(layers)


def _split_linear(layer: DenseBN, parts: Sequence[torch.Tensor]) -> torch.Tensor:
    """``layer.dense`` applied to the channel concatenation of ``parts`` without building it."""
    w = layer.dense.weight
    out = F.linear(parts[0], w[:, :parts[0].shape[-1]], layer.dense.bias)
    c = parts[0].shape[-1]
    for p in parts[1:]:
        out = out + F.linear(p, w[:, c:c + p.shape[-1]])
        c += p.shape[-1]
    if c != w.shape[1]:
        raise ValueError(f"{layer.dense} got {c} input channels")
    return out


def _finish(layers: nn.ModuleList, pre: torch.Tensor) -> torch.Tensor:
    """BN + ReLU of the first layer's pre-activation, then the remaining layers."""
    shape = pre.shape
    h = layers[0].bn(pre.reshape(-1, shape[-1]), relu=True)
    for layer in layers[1:]:
        h = layer(h)
    return h.view(*shape[:-1], h.shape[-1])


def _grouped_first_layer(layer: DenseBN, xyz: torch.Tensor, features: torch.Tensor | None,
                         centroids: torch.Tensor, idx: torch.Tensor, xyz_first: bool) -> torch.Tensor:
    """Pre-activation of the first 1×1 conv on the grouped ``[xyz_j − c, f_j]`` (or ``[f_j, xyz_j − c]``)
    of every ``(centroid, sample)``: ``(B, S, nsample, C_out)``."""
    w = layer.dense.weight
    c = features.shape[-1] if features is not None else 0
    if w.shape[1] != c + 3:
        raise ValueError(f"{layer.dense} got {c} + 3 input channels")
    w_xyz = w[:, :3] if xyz_first else w[:, c:c + 3]
    per_point = F.linear(xyz, w_xyz)
    if features is not None:
        w_f = w[:, 3:] if xyz_first else w[:, :c]
        per_point = per_point + F.linear(features, w_f)
    per_centroid = F.linear(centroids, w_xyz) - layer.dense.bias
    return gather_rows(per_point, idx) - per_centroid.unsqueeze(2)


@BLOCKS.register("set_abstraction", aliases=["pointnet_sa"])
class SetAbstraction(nn.Module):
    """PointNet++ single-scale set abstraction (``pointnet_sa_module``; ``group_all`` for the last)."""

    def __init__(self, npoint: int | None, radius: float | None, nsample: int | None, in_channels: int,
                 mlp: Sequence[int], *, group_all: bool = False, decay: float = BN_DECAY_AT_STEP0,
                 scheduled: bool = True):
        super().__init__()
        self.npoint, self.radius, self.nsample, self.group_all = npoint, radius, nsample, group_all
        self.mlp = _mlp(in_channels + 3, mlp, decay=decay, scheduled=scheduled)
        self.out_channels = mlp[-1]

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None):
        """``(B, N, 3)``, ``(B, N, C)`` -> new xyz ``(B, S, 3)`` and features ``(B, S, C_out)``."""
        b, n, _ = xyz.shape
        first = self.mlp[0]
        if self.group_all:
            pre = F.linear(xyz, first.dense.weight[:, :3], first.dense.bias)
            if features is not None:
                pre = pre + F.linear(features, first.dense.weight[:, 3:])
            new_xyz = xyz.new_zeros(b, 1, 3)
            return new_xyz, _finish(self.mlp, pre).amax(1, keepdim=True)
        s = min(self.npoint, n)
        centre = farthest_point_sample(xyz, s)
        new_xyz = gather_rows(xyz, centre)
        idx = ball_query(xyz, new_xyz, self.radius, self.nsample)
        pre = _grouped_first_layer(first, xyz, features, new_xyz, idx, xyz_first=True)
        return new_xyz, _finish(self.mlp, pre).amax(2)


@BLOCKS.register("set_abstraction_msg", aliases=["pointnet_sa_msg"])
class SetAbstractionMSG(nn.Module):
    """PointNet++ multi-scale grouping (``pointnet_sa_module_msg``): one FPS, a ball query and an
    MLP per radius on ``[features, relative xyz]``, max over the samples, branches concatenated."""

    def __init__(self, npoint: int, radii: Sequence[float], nsamples: Sequence[int], in_channels: int,
                 mlps: Sequence[Sequence[int]], *, decay: float = BN_DECAY_AT_STEP0,
                 scheduled: bool = True):
        super().__init__()
        if not (len(radii) == len(nsamples) == len(mlps)):
            raise PrbenchError(f"multi-scale grouping needs one nsample and one MLP per radius: "
                               f"radii {list(radii)}, nsamples {list(nsamples)}, {len(mlps)} MLPs")
        self.npoint, self.radii, self.nsamples = npoint, list(radii), list(nsamples)
        self.branches = nn.ModuleList(_mlp(in_channels + 3, m, decay=decay, scheduled=scheduled)
                                      for m in mlps)
        self.out_channels = sum(m[-1] for m in mlps)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None):
        n = xyz.shape[1]
        centre = farthest_point_sample(xyz, min(self.npoint, n))
        new_xyz = gather_rows(xyz, centre)
        outs = []
        for radius, nsample, mlp in zip(self.radii, self.nsamples, self.branches):
            idx = ball_query(xyz, new_xyz, radius, nsample)
            pre = _grouped_first_layer(mlp[0], xyz, features, new_xyz, idx, xyz_first=False)
            outs.append(_finish(mlp, pre).amax(2))
        return new_xyz, torch.cat(outs, -1)


@BLOCKS.register("feature_propagation", aliases=["pointnet_fp"])
class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation (``pointnet_fp_module``): interpolate, concatenate
    ``[interpolated, skip]``, 1×1 convs with BN + ReLU."""

    def __init__(self, in_channels: int, skip_channels: int, mlp: Sequence[int], *,
                 decay: float = BN_DECAY_AT_STEP0, scheduled: bool = True):
        super().__init__()
        self.mlp = _mlp(in_channels + skip_channels, mlp, decay=decay, scheduled=scheduled)
        self.out_channels = mlp[-1]

    def forward(self, xyz1: torch.Tensor, xyz2: torch.Tensor, skip: Sequence[torch.Tensor] | None,
                points2: torch.Tensor) -> torch.Tensor:
        """``skip``: the features known at ``xyz1`` as a list of parts (concatenated in order)."""
        parts = [three_interpolate(xyz1, xyz2, points2), *(skip or [])]
        return _finish(self.mlp, _split_linear(self.mlp[0], parts))


@BLOCKS.register("pointnet2", aliases=["pointnet++", "pointnet2_backbone", "pnpp"])
class PointNet2Backbone(nn.Module):
    """PN++VLAD's local-feature extractor: a PointNet++ encoder-decoder with per-point features.

    There is no public PN++VLAD code (reference §4.4), so this follows PointNet++'s own per-point
    (semantic segmentation) configuration, ``pointnet2_sem_seg``: SA(1024, 0.1, 32, [32, 32, 64]) →
    SA(256, 0.2, 32, [64, 64, 128]) → SA(64, 0.4, 32, [128, 128, 256]) → SA(16, 0.8, 32,
    [256, 256, 512]), FP [256, 256], [256, 256], [256, 128], [128, 128, 128] back to every point,
    on xyz alone (no input features). The radii suit the benchmark's clouds, normalised to
    [−1, 1] with mean radius 0.5 (PCAN uses 0.1/0.2/0.4 in the same space). A final 1×1 conv to
    ``out_dim`` (1024) with ReLU and no batch norm, then the per-point L2 normalisation, mirror
    PointNetVLAD's conv5, so the same NetVLAD aggregates the features. Every batch norm follows
    the ``bn_decay`` schedule, as PointNet++'s own models pass it.
    """

    def __init__(self, out_dim: int = 1024, *,
                 npoints: Sequence[int] = (1024, 256, 64, 16),
                 radii: Sequence[float] = (0.1, 0.2, 0.4, 0.8),
                 nsamples: Sequence[int] = (32, 32, 32, 32),
                 sa_mlps: Sequence[Sequence[int]] = ((32, 32, 64), (64, 64, 128), (128, 128, 256),
                                                     (256, 256, 512)),
                 fp_mlps: Sequence[Sequence[int]] = ((256, 256), (256, 256), (256, 128), (128, 128, 128))):
        super().__init__()
        if not (len(npoints) == len(radii) == len(nsamples) == len(sa_mlps) == len(fp_mlps)):
            raise PrbenchError("pointnet2 backbone: npoints, radii, nsamples, sa_mlps and fp_mlps "
                               "need one entry per level")
        self.out_dim = out_dim
        sa, widths, c = [], [0], 0
        for npoint, r, ns, mlp in zip(npoints, radii, nsamples, sa_mlps):
            sa.append(SetAbstraction(npoint, r, ns, c, mlp))
            c = mlp[-1]
            widths.append(c)
        self.sa = nn.ModuleList(sa)
        fp = []
        for level, mlp in zip(range(len(sa_mlps), 0, -1), fp_mlps):
            fp.append(FeaturePropagation(c, widths[level - 1], mlp))
            c = mlp[-1]
        self.fp = nn.ModuleList(fp)
        self.head = DenseBN(c, out_dim, bn=False, relu=False)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        b, n, _ = points.shape
        xyzs, feats = [points], [None]
        for sa in self.sa:
            xyz, f = sa(xyzs[-1], feats[-1])
            xyzs.append(xyz)
            feats.append(f)
        f = feats[-1]
        for i, fp in enumerate(self.fp):
            level = len(self.sa) - i          # propagate from level to level - 1
            skip = feats[level - 1]
            f = fp(xyzs[level - 1], xyzs[level], [skip] if skip is not None else None, f)
        h = self.head(f.reshape(b * n, -1))
        return relu_l2_normalize(h).view(b, n, self.out_dim)
