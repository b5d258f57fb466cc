"""A whole model class of the plugin's own, named by a method card's ``model.class``.

``PointNetMeanNet`` is deliberately small: prbench's PointNet backbone (a registered block, reused
here as a library), mean pooling over the points and a linear projection, L2-normalised. prbench
calls the class with the card's ``model:`` keys (``num_points``, ``local_dim``, ``output_dim`` and
the class's own keys) and expects ``(B, N, 3) -> (B, output_dim)`` unit-norm descriptors.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from prbench.catalog import BLOCKS


class PointNetMeanNet(nn.Module):
    def __init__(self, local_dim: int = 1024, output_dim: int = 256, *, widths=(64, 64, 64, 128),
                 input_transform: bool = True, tnet_conv_widths=(64, 128, 1024), tnet_fc_widths=(512, 256)):
        super().__init__()
        self.backbone = BLOCKS.get("pointnet")(out_dim=local_dim, widths=list(widths),
                                               input_transform=input_transform, feature_transform=False,
                                               tnet_conv_widths=list(tnet_conv_widths),
                                               tnet_fc_widths=list(tnet_fc_widths))
        self.project = nn.Linear(local_dim, output_dim)
        self.embed_dim = output_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        features = self.backbone(points)                    # (B, N, local_dim)
        return F.normalize(self.project(features.mean(1)), dim=1)
