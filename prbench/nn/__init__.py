"""Building blocks of the methods, each registered in :data:`prbench.catalog.BLOCKS`.

* :mod:`.layers` — TF-faithful dense / batch-norm layers laid out as row matrices (not registered);
* :mod:`.pointnet` — PointNetVLAD's PointNet with its T-Nets (``pointnet``, ``transform_net``);
* :mod:`.pointnet2` — PointNet++ primitives and PN++VLAD's backbone (``pointnet2``,
  ``set_abstraction``, ``set_abstraction_msg``, ``feature_propagation``);
* :mod:`.orientation` — S8N, the OE unit and SOE-Net's PointOE (``oe_unit``, ``point_oe``);
* :mod:`.attention` — SOE-Net's self-attention and PCAN's attention map (``self_attention``,
  ``pcan_attention``);
* :mod:`.netvlad` — the loupe NetVLAD and its FC/gating head (``netvlad``, ``loupe_head``,
  ``context_gating``).

Importing this package imports torch (``import prbench`` alone does not).
"""

from . import attention, netvlad, orientation, pointnet, pointnet2  # noqa: F401  (registers the blocks)
from .attention import PCANAttentionMap, SelfAttention, attention_reference
from .attention import attention as chunked_attention
from .netvlad import ContextGating, LoupeHead, NetVLAD
from .orientation import (OrientationEncoding, PointOE, octant_nearest, s8n_reference, s8n_select,
                          stacked_8_neighbourhood)
from .pointnet import PointNetBackbone, TransformNet
from .pointnet2 import (FeaturePropagation, PointNet2Backbone, SetAbstraction, SetAbstractionMSG,
                        ball_query, farthest_point_sample, three_interpolate)

__all__ = [
    "PointNetBackbone", "TransformNet", "PointNet2Backbone", "SetAbstraction", "SetAbstractionMSG",
    "FeaturePropagation", "farthest_point_sample", "ball_query", "three_interpolate",
    "OrientationEncoding", "PointOE", "octant_nearest", "s8n_select", "stacked_8_neighbourhood",
    "s8n_reference", "SelfAttention", "PCANAttentionMap", "chunked_attention", "attention_reference",
    "NetVLAD", "LoupeHead", "ContextGating",
]
