"""PointNet++ primitives as the TF ops do them (hand-built cases), and the set abstraction /
feature propagation layers against the grouped tensors TF builds."""

import pytest
import torch
import torch.nn.functional as F

from prbench.errors import PrbenchError
from prbench.nn.pointnet2 import (FeaturePropagation, PointNet2Backbone, SetAbstraction,
                                  SetAbstractionMSG, ball_query, farthest_point_sample, gather_rows,
                                  three_interpolate)

pytestmark = pytest.mark.usefixtures("one_thread")

f64 = torch.float64


def line(xs, dtype=torch.float32):
    return torch.tensor([[[x, 0.0, 0.0] for x in xs]], dtype=dtype)


def test_farthest_point_sampling_starts_at_index_0():
    # x = 0, 1, 3, 7, 8: start 0, then 8 (index 4), then 3 (min distance 3), then 1 and 7 tie at
    # distance 1: the lower index
    assert farthest_point_sample(line([0, 1, 3, 7, 8]), 4).tolist() == [[0, 4, 2, 1]]
    assert farthest_point_sample(line([5, 1, 3]), 1).tolist() == [[0]]
    with pytest.raises(PrbenchError, match="npoint"):
        farthest_point_sample(line([0, 1]), 3)


def test_ball_query_first_points_in_index_order_strictly_inside_padded_with_the_first():
    xyz = line([0.5, 0.0, 0.2, 0.1, 0.3, 0.05, 0.2])
    centre = torch.tensor([[[0.0, 0.0, 0.0]]])
    # d < 0.2 (TF's strict test): indices 1 (0.0), 3 (0.1), 5 (0.05); 2 and 6 at exactly 0.2 excluded
    assert ball_query(xyz, centre, 0.2, 2).tolist() == [[[1, 3]]]
    assert ball_query(xyz, centre, 0.2, 5).tolist() == [[[1, 3, 5, 1, 1]]]
    assert ball_query(xyz, centre, 0.2001, 6).tolist() == [[[1, 2, 3, 5, 6, 1]]]
    assert ball_query(xyz, centre, 0.01, 3).tolist() == [[[1, 1, 1]]]


def test_three_interpolate_inverse_squared_distances():
    known = line([0.0, 1.0, 3.0, 10.0], f64)
    values = torch.tensor([[[1.0], [2.0], [4.0], [100.0]]], dtype=f64)
    out = three_interpolate(line([2.0], f64), known, values)
    # 3 nearest: x = 1, 3, 0 at d² = 1, 1, 4: weights 1, 1, 1/4 over 9/4
    assert out.item() == pytest.approx((1 * 2 + 1 * 4 + 0.25 * 1) / 2.25)
    # a single known point is repeated (TF's three_nn leaves the others at distance 1e40)
    out1 = three_interpolate(line([2.0, 5.0], f64), line([0.0], f64), torch.tensor([[[7.0]]], dtype=f64))
    assert out1.flatten().tolist() == [7.0, 7.0]
    # on a known point: d² clamped at 1e-10, so (almost) its value
    out2 = three_interpolate(line([1.0], f64), known, values)
    assert out2.item() == pytest.approx(2.0, abs=1e-8)


def test_three_nn_ties_take_the_lowest_index():
    known = line([-1.0, 1.0, 3.0, -3.0])         # from 0: d² 1, 1, 9, 9 -> indices 0, 1, 2
    values = torch.tensor([[[1.0], [1.0], [10.0], [1000.0]]])
    out = three_interpolate(line([0.0]), known, values)
    assert out.item() == pytest.approx((1 + 1 + 10 / 9) / (2 + 1 / 9))


def _mlp_plain(mlp, x):
    for layer in mlp:
        x = F.linear(x, layer.dense.weight, layer.dense.bias)
        x = F.batch_norm(x.reshape(-1, x.shape[-1]), None, None, layer.bn.weight, layer.bn.bias,
                         True, 0.0, 1e-3).view(x.shape).relu()
    return x


def test_set_abstraction_equals_grouping_then_mlp():
    torch.manual_seed(0)
    xyz = torch.rand(2, 50, 3, dtype=f64) * 2 - 1
    feats = torch.randn(2, 50, 4, dtype=f64)
    sa = SetAbstraction(10, 0.5, 8, 4, [6, 5]).to(f64)
    new_xyz, out = sa(xyz, feats)
    centre = farthest_point_sample(xyz, 10)
    torch.testing.assert_close(new_xyz, gather_rows(xyz, centre))
    idx = ball_query(xyz, new_xyz, 0.5, 8)
    grouped = torch.cat([gather_rows(xyz, idx) - new_xyz.unsqueeze(2), gather_rows(feats, idx)], -1)
    torch.testing.assert_close(out, _mlp_plain(sa.mlp, grouped).amax(2))   # [xyz, features]


def test_group_all_uses_raw_xyz_first():
    torch.manual_seed(1)
    xyz = torch.rand(2, 30, 3, dtype=f64)
    feats = torch.randn(2, 30, 4, dtype=f64)
    sa = SetAbstraction(None, None, None, 4, [6], group_all=True).to(f64)
    new_xyz, out = sa(xyz, feats)
    assert new_xyz.abs().sum() == 0 and out.shape == (2, 1, 6)
    torch.testing.assert_close(out, _mlp_plain(sa.mlp, torch.cat([xyz, feats], -1)).amax(1, keepdim=True))


def test_msg_groups_features_before_relative_xyz():
    torch.manual_seed(2)
    xyz = torch.rand(2, 60, 3, dtype=f64) * 2 - 1
    feats = torch.randn(2, 60, 5, dtype=f64)
    msg = SetAbstractionMSG(12, [0.2, 0.4], [4, 8], 5, [[3, 4], [6]]).to(f64)
    new_xyz, out = msg(xyz, feats)
    assert out.shape == (2, 12, 4 + 6)
    parts = []
    for r, ns, mlp in zip([0.2, 0.4], [4, 8], msg.branches):
        idx = ball_query(xyz, new_xyz, r, ns)
        grouped = torch.cat([gather_rows(feats, idx), gather_rows(xyz, idx) - new_xyz.unsqueeze(2)], -1)
        parts.append(_mlp_plain(mlp, grouped).amax(2))
    torch.testing.assert_close(out, torch.cat(parts, -1))


def test_feature_propagation_concatenates_interpolated_then_skip():
    torch.manual_seed(3)
    xyz1, xyz2 = torch.rand(2, 40, 3, dtype=f64), torch.rand(2, 9, 3, dtype=f64)
    p2, skip_a, skip_b = (torch.randn(2, 9, 6, dtype=f64), torch.randn(2, 40, 3, dtype=f64),
                          torch.randn(2, 40, 2, dtype=f64))
    fp = FeaturePropagation(6, 5, [4, 3]).to(f64)
    out = fp(xyz1, xyz2, [skip_a, skip_b], p2)
    ref = _mlp_plain(fp.mlp, torch.cat([three_interpolate(xyz1, xyz2, p2), skip_a, skip_b], -1))
    torch.testing.assert_close(out, ref)


def test_pointnet2_backbone_per_point_unit_features_for_small_clouds():
    torch.manual_seed(4)
    net = PointNet2Backbone(16)
    out = net(torch.rand(2, 64, 3) * 2 - 1)       # fewer points than SA1's 1024 centroids
    assert out.shape == (2, 64, 16)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(2, 64))
