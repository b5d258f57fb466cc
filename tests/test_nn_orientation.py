"""S8N against the CUDA kernel's rule (hand-built neighbourhood, a literal transliteration of the
kernel's loops, the dense reference) and the OE unit's merge order (z, then y, then x)."""

import pytest
import torch
import torch.nn.functional as F

from prbench.nn.orientation import (OrientationEncoding, PointOE, octant_nearest, s8n_reference,
                                    s8n_select, stacked_8_neighbourhood)

pytestmark = pytest.mark.usefixtures("one_thread")

f64 = torch.float64


def kernel_loops(p: torch.Tensor, radius: float) -> torch.Tensor:
    """PointSIFT's ``cube_select`` for one cloud, line by line (float32 scalars)."""
    n = p.shape[0]
    r = torch.tensor(radius, dtype=torch.float32)
    judge = r * r
    idx = [[i] * 8 for i in range(n)]
    for i in range(n):
        temp = [1e8] * 8
        x, y, z = p[i]
        for j in range(n):
            if i == j:
                continue
            tx, ty, tz = p[j]
            dist = (x - tx) * (x - tx) + (y - ty) * (y - ty) + (z - tz) * (z - tz)
            if dist > judge:
                continue
            o = int(tx > x) * 4 + int(ty > y) * 2 + int(tz > z)
            if dist < temp[o]:
                idx[i][o] = j
                temp[o] = dist
    return torch.tensor(idx)


# centre 0 at the origin; octant = 4·[x_j > x_i] + 2·[y_j > y_i] + [z_j > z_i]
HAND = torch.tensor([
    [0.0, 0.0, 0.0],            # 0 centre
    [0.5, 0.0, 0.0],            # 1 octant 4 at exactly r = 0.5 (d² = 0.25 = r²): included
    [0.0, 0.0, 0.75],           # 2 octant 1, beyond r
    [0.25, 0.125, 0.125],       # 3 octant 7, d² = 0.09375
    [0.125, 0.25, 0.125],       # 4 octant 7, d² = 0.09375: tie with 3, the lower index wins
    [-0.25, -0.25, -0.25],      # 5 octant 0, d² = 0.1875
    [0.0, 0.0, 0.0],            # 6 duplicate of the centre: no coordinate greater -> octant 0, d² = 0
    [-0.125, 0.25, -0.25],      # 7 octant 2 (y only), d² = 0.140625
    [0.0, -0.375, 0.25],        # 8 octant 1 (x equal is not greater), d² = 0.203125
])


def test_s8n_hand_built_neighbourhood():
    idx = stacked_8_neighbourhood(HAND[None], 0.5)[0]
    # octants 3, 5, 6 are empty: the point itself
    assert idx[0].tolist() == [6, 8, 7, 0, 1, 0, 0, 3]
    assert idx[6].tolist() == [0, 8, 7, 6, 1, 6, 6, 3]
    # just inside 0.5 the point at exactly 0.5 drops out of octant 4
    assert stacked_8_neighbourhood(HAND[None], 0.4999)[0, 0].tolist() == [6, 8, 7, 0, 0, 0, 0, 3]
    assert (s8n_reference(HAND[None], 0.5)[0] == idx).all()
    assert (kernel_loops(HAND, 0.5) == idx).all()


def test_s8n_equals_the_kernel_on_lattices_full_of_ties():
    torch.manual_seed(0)
    for _ in range(3):
        p = torch.randint(-4, 5, (48, 3)).float() * 0.125    # equal distances, points exactly at r
        for r in (0.125, 0.25, 0.3, 0.5):
            fast = stacked_8_neighbourhood(p[None], r)[0]
            assert (fast == kernel_loops(p, r)).all()
            assert (fast == s8n_reference(p[None], r)[0]).all()


@pytest.mark.parametrize("chunk", [7, 256])
def test_s8n_equals_the_dense_reference_on_random_clouds(chunk):
    torch.manual_seed(1)
    xyz = (torch.rand(3, 300, 3) * 2 - 1) * torch.tensor([1.0, 1.0, 0.2])   # flat: empty z-octants
    for r in (0.05, 0.1, 0.25, 0.5, 3.0):
        fast = s8n_select(octant_nearest(xyz, r, chunk=chunk), r)
        ref = s8n_reference(xyz, r)
        assert (fast == ref).all()
    assert (fast == s8n_reference(xyz, 3.0)).all()
    # with r = 0.05 many octants are empty and return the point itself
    own = torch.arange(300).view(1, 300, 1)
    assert (s8n_reference(xyz, 0.05) == own).float().mean() > 0.3


def test_one_search_at_the_largest_radius_serves_every_smaller_radius():
    torch.manual_seed(2)
    xyz = torch.rand(2, 256, 3) * 2 - 1
    nearest = octant_nearest(xyz, 0.5)
    for r in (0.1, 0.25, 0.5):
        assert (s8n_select(nearest, r) == stacked_8_neighbourhood(xyz, r)).all()


def _tf_oe_reference(unit: OrientationEncoding, xyz, features, index):
    """The OE unit as TF computes it: the grouped (B, N, 8, 3 + C) tensor and three conv2d with a
    [1, 2] kernel and stride [1, 2] (NCHW here), each with BN (batch statistics) + ReLU."""
    v = unit.grouped(xyz, features, index).permute(0, 3, 1, 2)        # (B, C, N, 8)
    for stage in (unit.merge_z, unit.merge_y, unit.merge_x):
        w = stage.dense.weight                                          # (out, 2·C): [tap 0 | tap 1]
        c = w.shape[1] // 2
        kernel = torch.stack([w[:, :c], w[:, c:]], -1).unsqueeze(2)    # (out, C, 1, 2)
        v = F.conv2d(v, kernel, stage.dense.bias, stride=(1, 2))
        v = F.batch_norm(v, None, None, stage.bn.weight, stage.bn.bias, True, 0.0, 1e-3).relu()
    return v.squeeze(3).permute(0, 2, 1)                                 # (B, N, out)


def test_oe_unit_equals_the_tf_grouped_convolutions():
    torch.manual_seed(3)
    unit = OrientationEncoding(5, 7, 0.4).to(f64)
    xyz = torch.rand(2, 40, 3, dtype=f64) * 2 - 1
    feats = torch.randn(2, 40, 5, dtype=f64)
    index = stacked_8_neighbourhood(xyz, 0.4)
    out = unit(xyz, feats, index)
    torch.testing.assert_close(out, _tf_oe_reference(unit, xyz, feats, index))


def _identity_bn(stage):
    bn = stage.bn
    bn.eps = 0.0
    with torch.no_grad():
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0)
        bn.weight.fill_(1.0)
        bn.bias.zero_()


@pytest.mark.parametrize("empty_octant", [None, 5])
def test_oe_merge_order_is_z_then_y_then_x(empty_octant):
    # a centre with one neighbour per octant o, whose only feature is o + 1; stage weights 1 and
    # 10 (z), 1 and 100 (y), 1 and 10^4 (x) on the feature channel. Slot o = 4x + 2y + z then
    # lands at 10^(z + 2y + 4x) = 10^o: the output reads 87654321 exactly when the stages merge
    # z-pairs, then y-pairs, then x-pairs of the octant-ordered slots.
    pts, feats = [[0.0, 0.0, 0.0]], [[9.0]]              # the centre's own feature is 9
    for o in range(8):
        if o == empty_octant:
            continue
        s = [1.0 if (o >> k) & 1 else -1.0 for k in (2, 1, 0)]
        pts.append([0.01 * s[0] * (1 + o), 0.01 * s[1] * (1 + o), 0.01 * s[2] * (1 + o)])
        feats.append([o + 1.0])
    xyz = torch.tensor([pts], dtype=f64)
    f = torch.tensor([feats], dtype=f64)
    unit = OrientationEncoding(1, 1, 0.5).to(f64).eval()
    with torch.no_grad():
        for stage, scale in ((unit.merge_z, 10.0), (unit.merge_y, 100.0), (unit.merge_x, 1e4)):
            stage.dense.weight.zero_()
            c = stage.dense.weight.shape[1] // 2
            stage.dense.weight[0, c - 1] = 1.0            # tap 0: the feature channel (last)
            stage.dense.weight[0, 2 * c - 1] = scale      # tap 1
            _identity_bn(stage)
    index = stacked_8_neighbourhood(xyz, 0.5)
    out = unit(xyz, f, index)[0, 0, 0].item()
    # an empty octant groups the centre itself (relative xyz 0, its own feature 9)
    assert out == (87654321.0 if empty_octant is None else 87954321.0)
    torch.testing.assert_close(unit(xyz, f, index), _tf_oe_reference_eval(unit, xyz, f, index))


def _tf_oe_reference_eval(unit, xyz, features, index):
    v = unit.grouped(xyz, features, index).permute(0, 3, 1, 2)
    for stage in (unit.merge_z, unit.merge_y, unit.merge_x):
        w = stage.dense.weight
        c = w.shape[1] // 2
        v = F.conv2d(v, torch.stack([w[:, :c], w[:, c:]], -1).unsqueeze(2), stage.dense.bias, stride=(1, 2))
        v = F.batch_norm(v, stage.bn.running_mean, stage.bn.running_var, stage.bn.weight, stage.bn.bias,
                         False, 0.0, stage.bn.eps).relu()
    return v.squeeze(3).permute(0, 2, 1)


def test_point_oe_stack_uses_s8n_at_each_units_radius_on_the_original_xyz():
    torch.manual_seed(4)
    net = PointOE(32, radii=(0.1, 0.1, 0.25, 0.5), oe_widths=(8, 8, 16, 16), conv_widths=(8, 16, 16)).to(f64)
    xyz = torch.rand(2, 96, 3, dtype=f64) * 2 - 1
    out = net(xyz)
    f = None
    for i, (unit, conv) in enumerate(zip(net.units, net.convs)):
        f = unit(xyz, f, s8n_reference(xyz, unit.radius))
        f = conv.dense(f).relu()
    ref = f / f.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(out, ref)
    assert [u.radius for u in net.units] == [0.1, 0.1, 0.25, 0.5]
    assert [u.in_channels for u in net.units] == [0, 8, 16, 16]   # no T-Net: xyz first, then features
