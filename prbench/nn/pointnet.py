"""PointNet as PointNetVLAD's TensorFlow code builds it (reference §4.1).

``mikacuy/pointnetvlad:pointnetvlad_cls.py`` + ``transform_nets.py`` (PCAN's ``pcan_cls.py`` has the
same backbone):

* input T-Net (3×3) and feature T-Net (64×64): conv 64 (the input one with a ``[1, 3]`` kernel on the
  ``(N, 3, 1)`` image) → conv 128 → conv 1024 → max-pool over the points → FC 512 → FC 256, every
  layer with BN + ReLU (BN decay = the scheduled ``bn_decay``), then a linear layer to K² with
  **zero-initialised weights** and bias ``identity`` (``pc' = pc @ T``);
* main convs conv1 64 (``[1, 3]`` kernel) → conv2 64 → feature transform → conv3 64 → conv4 128 →
  conv5 1024, **ReLU and no batch norm** (``tf_util.conv2d`` defaults to ``bn=False`` and
  ``pointnetvlad_cls.py`` does not pass ``bn=True``);
* Xavier-uniform weights with TF's fans, zero biases;
* per-point L2 normalisation of the 1024-d features (``tf.nn.l2_normalize(net, 1)``).

No orthogonality regulariser on the feature transform (PointNetVLAD's loss has none).

The T-Nets' batch norms feed their running variance what the tf_util of the method's code base
does (``tnet_moving_variance``): PointNetVLAD's ``tf_util.batch_norm_template`` takes
``tf.nn.moments`` (the **biased** batch variance) into an ``ExponentialMovingAverage``; PCAN's and
SOE-Net's (whose ``transform_nets.py`` the PN_VLAD-S ablation uses) call
``tf.contrib.layers.batch_norm``, whose fused kernel feeds the ``n/(n-1)`` (**unbiased**) one.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn

from ..catalog import BLOCKS
from .layers import Dense, DenseBN, dense_bn_relu_max, relu_l2_normalize

__all__ = ["TransformNet", "PointNetBackbone"]


#: the running variances a batch norm may feed (see the module docstring)
MOVING_VARIANCES = ("unbiased", "biased")


def _unbiased(value: str, key: str = "moving_variance") -> bool:
    """Whether ``value`` (one of :data:`MOVING_VARIANCES`, the block parameter ``key``) is the
    n/(n-1) variance: :class:`~prbench.nn.layers.BatchNorm`'s ``bessel``."""
    if value not in MOVING_VARIANCES:
        raise ValueError(f"{key} must be one of {', '.join(MOVING_VARIANCES)}, got {value!r}")
    return value == "unbiased"


@BLOCKS.register("transform_net", aliases=["t_net", "tnet"])
class TransformNet(nn.Module):
    """A PointNet T-Net predicting a ``K × K`` transform of its input rows (``transform_nets.py``).

    ``in_kernel``: the first conv's kernel width over the input channels (3 for the input T-Net,
    whose first conv is ``[1, 3]`` on the ``(N, 3, 1)`` image; 1 for the feature T-Net, a 1×1 conv
    over ``K`` channels).
    """

    def __init__(self, k: int, *, conv_widths: Sequence[int] = (64, 128, 1024),
                 fc_widths: Sequence[int] = (512, 256), in_kernel: int = 1,
                 moving_variance: str = "unbiased"):
        super().__init__()
        self.k = k
        bessel = _unbiased(moving_variance)
        convs, c = [], k
        for i, w in enumerate(conv_widths):
            if i == 0 and in_kernel > 1:
                # [1, k] kernel on a 1-channel image: fans k·1 and k·w
                convs.append(DenseBN(c, w, fan_in=in_kernel, fan_out=in_kernel * w, bessel=bessel))
            else:
                convs.append(DenseBN(c, w, bessel=bessel))
            c = w
        self.convs = nn.ModuleList(convs)
        fcs = []
        for w in fc_widths:
            fcs.append(DenseBN(c, w, bessel=bessel))
            c = w
        self.fcs = nn.ModuleList(fcs)
        self.transform = Dense(c, k * k)
        self.reset_transform()

    def reset_transform(self) -> None:
        """TF ``transform_XYZ``/``transform_feat``: weights 0, bias = the flattened identity."""
        with torch.no_grad():
            self.transform.weight.zero_()
            # the diagonal filled in place: torch.eye on the meta device (parameter counts) goes
            # through torch._refs, whose first call imports torch._dynamo (seconds)
            self.transform.bias.zero_()
            self.transform.bias.view(self.k, self.k).diagonal().fill_(1.0)

    def forward(self, rows: torch.Tensor, batch: int) -> torch.Tensor:
        """``rows (B·N, K)`` -> ``(B, K, K)``."""
        h = rows
        for conv in self.convs[:-1]:
            h = conv(h)
        g = dense_bn_relu_max(h, self.convs[-1], batch)      # conv 1024 + BN + ReLU + max-pool
        for fc in self.fcs:
            g = fc(g)
        return self.transform(g).view(batch, self.k, self.k)


@BLOCKS.register("pointnet", aliases=["pointnet_backbone", "pointnetvlad_backbone"])
class PointNetBackbone(nn.Module):
    """PointNetVLAD's PointNet: ``(B, N, 3)`` points -> ``(B, N, out_dim)`` L2-normalised features.

    ``widths``: conv1..conv4 (conv5 is ``out_dim``, the card's ``local_dim``); the feature transform
    sits after conv2 (``feature_transform_after``). ``tnet_moving_variance``: ``biased`` (PointNetVLAD's
    tf_util) or ``unbiased`` (PCAN's and SOE-Net's).
    """

    def __init__(self, out_dim: int = 1024, *, widths: Sequence[int] = (64, 64, 64, 128),
                 input_transform: bool = True, feature_transform: bool = True,
                 feature_transform_after: int = 2,
                 tnet_conv_widths: Sequence[int] = (64, 128, 1024),
                 tnet_fc_widths: Sequence[int] = (512, 256), tnet_moving_variance: str = "unbiased"):
        super().__init__()
        self.out_dim = out_dim
        widths = list(widths) + [out_dim]
        _unbiased(tnet_moving_variance, "tnet_moving_variance")     # named as the card names it
        tnet = dict(conv_widths=tnet_conv_widths, fc_widths=tnet_fc_widths, moving_variance=tnet_moving_variance)
        self.input_tnet = TransformNet(3, in_kernel=3, **tnet) if input_transform else None
        convs, c = [], 3
        for i, w in enumerate(widths):
            if i == 0:
                convs.append(DenseBN(3, w, bn=False, fan_in=3, fan_out=3 * w))   # [1, 3] kernel
            else:
                convs.append(DenseBN(c, w, bn=False, relu=i < len(widths) - 1))
            c = w
        self.convs = nn.ModuleList(convs)
        self.feature_transform_after = feature_transform_after
        ft_k = widths[feature_transform_after - 1]
        self.feature_tnet = TransformNet(ft_k, **tnet) if feature_transform else None

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        b, n, _ = points.shape
        pts = points
        if self.input_tnet is not None:
            pts = torch.bmm(points, self.input_tnet(points.reshape(b * n, 3), b))
        h = pts.reshape(b * n, 3)
        last = len(self.convs) - 1
        for i, conv in enumerate(self.convs):
            if i == self.feature_transform_after and self.feature_tnet is not None:
                t = self.feature_tnet(h, b)
                h = torch.bmm(h.view(b, n, -1), t).view(b * n, -1)
            h = conv(h)
            if i == last:
                h = relu_l2_normalize(h)          # conv5's ReLU, then the per-point L2 norm
        return h.view(b, n, self.out_dim)
