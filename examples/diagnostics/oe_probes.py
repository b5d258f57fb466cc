"""Probes of SOE-Net's PointOE backbone (issue 11; results/README.md, "What PointOE can see"):
two backbones that are *not* methods of the paper, registered as blocks so that any PointOE card
can be trained with one of them through ``--set model.backbone.name=...``:

* ``point_oe_xyz``: PointOE whose first OE unit also gets each neighbour's absolute xyz as its
  features (3 channels), so the network sees where a shape is, not only what it is. It tells an
  optimisation failure (it would not train either) from a lack of place information in what the
  published PointOE sees (relative coordinates of the S8N neighbours only).
* ``point_oe_rnorm``: PointOE with every unit's relative coordinates divided by its radius. The
  functions it can represent are exactly PointOE's (the first merge's xyz columns absorb the
  factor), only the scale the optimiser sees changes: the coordinates, about 0.03 in unit-
  normalised clouds, otherwise meet features of order 1 in units 2-4.

    PYTHONPATH=examples/diagnostics prbench --plugin oe_probes run --methods soe --datasets oxford \\
        --synthetic --set model.backbone.name=point_oe_xyz
"""

from __future__ import annotations

import torch

from prbench.catalog import BLOCKS
from prbench.nn.layers import relu_l2_normalize
from prbench.nn.orientation import OrientationEncoding, PointOE, octant_nearest, s8n_select

__all__ = ["PointOEWithPosition", "PointOERadiusScaled"]


class _Probe(PointOE):
    def _inputs(self, points: torch.Tensor, unit: int):
        """(xyz the unit groups, the features it starts from for unit 0)"""
        raise NotImplementedError

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        b, n, _ = points.shape
        nearest = octant_nearest(points, max(self.radii))
        index = {r: s8n_select(nearest, r) for r in sorted(set(self.radii))}
        f = None
        last = len(self.units) - 1
        for i, (unit, conv) in enumerate(zip(self.units, self.convs)):
            xyz, start = self._inputs(points, i)
            f = unit(xyz, start if i == 0 else f, index[unit.radius])
            if i < last:
                f = conv(f.view(b * n, -1)).view(b, n, -1)
            else:
                f = relu_l2_normalize(conv.dense(f.view(b * n, -1))).view(b, n, self.out_dim)
        return f


@BLOCKS.register("point_oe_xyz")
class PointOEWithPosition(_Probe):
    """PointOE whose first unit groups ``[x_j - x_i, x_j]`` (relative and absolute xyz)."""

    def __init__(self, out_dim: int = 1024, **kw):
        super().__init__(out_dim, **kw)
        first = self.units[0]
        self.units[0] = OrientationEncoding(3, first.out_channels, first.radius)

    def _inputs(self, points, unit):
        return points, points


@BLOCKS.register("point_oe_rnorm")
class PointOERadiusScaled(_Probe):
    """PointOE grouping ``(x_j - x_i) / r`` in the unit of radius ``r``."""

    def _inputs(self, points, unit):
        return points / self.units[unit].radius, None
