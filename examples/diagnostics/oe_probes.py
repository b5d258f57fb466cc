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

from prbench.catalog import BLOCKS
from prbench.nn.orientation import OrientationEncoding, PointOE

__all__ = ["PointOEWithPosition", "PointOERadiusScaled"]


class _PositionUnit(OrientationEncoding):
    """An OE unit that groups the neighbours' absolute xyz as their features (3 channels)."""

    def __init__(self, out_channels: int, radius: float):
        super().__init__(3, out_channels, radius)

    def forward(self, xyz, features, index):
        return super().forward(xyz, xyz, index)


class _RadiusScaledUnit(OrientationEncoding):
    """An OE unit that groups ``(x_j - x_i) / r``: the unit is linear in xyz, so scaling its
    input scales the relative coordinates."""

    def forward(self, xyz, features, index):
        return super().forward(xyz / self.radius, features, index)


@BLOCKS.register("point_oe_xyz")
class PointOEWithPosition(PointOE):
    """PointOE whose first unit groups ``[x_j - x_i, x_j]`` (relative and absolute xyz)."""

    def __init__(self, out_dim: int = 1024, **kw):
        super().__init__(out_dim, **kw)
        first = self.units[0]
        self.units[0] = _PositionUnit(first.out_channels, first.radius)


@BLOCKS.register("point_oe_rnorm")
class PointOERadiusScaled(PointOE):
    """PointOE grouping ``(x_j - x_i) / r`` in the unit of radius ``r``."""

    def __init__(self, out_dim: int = 1024, **kw):
        super().__init__(out_dim, **kw)
        for i, u in enumerate(self.units):     # PointOE's own initial weights, regrouped
            self.units[i] = _RadiusScaledUnit(u.in_channels, u.out_channels, u.radius)
            self.units[i].load_state_dict(u.state_dict())
