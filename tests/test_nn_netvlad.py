"""The loupe NetVLAD by hand: separate centres, intra then global L2, feature-major flattening,
PCAN's weight on the assignment after the softmax; the head's initialisation and gating."""

import math

import pytest
import torch

from prbench.nn.netvlad import LoupeHead, NetVLAD

pytestmark = pytest.mark.usefixtures("one_thread")

f64 = torch.float64


def _identity_bn(bn):
    bn.eps = 0.0
    with torch.no_grad():
        bn.running_mean.zero_()
        bn.running_var.fill_(1.0)


def test_one_cluster_by_hand():
    vlad = NetVLAD(2, 1).to(f64).eval()
    _identity_bn(vlad.cluster_bn)
    with torch.no_grad():
        vlad.cluster_weights2.copy_(torch.tensor([[[0.1], [0.2]]]))
    x = torch.tensor([[[0.6, 0.8], [1.0, 0.0]]], dtype=f64)
    # V = Σ_n x_n − (Σ_n a_n)·c = (1.6, 0.8) − 2·(0.1, 0.2) = (1.4, 0.4), then L2
    out = vlad(x)
    torch.testing.assert_close(out, torch.tensor([[1.4, 0.4]], dtype=f64) / math.sqrt(1.4 ** 2 + 0.4 ** 2))


def _two_cluster_vlad():
    vlad = NetVLAD(2, 2).to(f64).eval()
    _identity_bn(vlad.cluster_bn)
    with torch.no_grad():
        vlad.cluster_weights.copy_(torch.tensor([[1000.0, -1000.0], [-1000.0, 1000.0]]))  # hard assignment
        vlad.cluster_weights2.copy_(torch.tensor([[[0.5, 0.0], [0.0, 0.4]]]))             # c_0 = (.5, 0), c_1 = (0, .4)
    return vlad


def test_two_clusters_intra_norm_then_feature_major_flatten_then_global_norm():
    vlad = _two_cluster_vlad()
    x = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]]], dtype=f64)
    # cluster 0 gets x1: V_0 = (1, 0) − (0.5, 0) = (0.5, 0) -> (1, 0)
    # cluster 1 gets x2, x3: V_1 = (0.6, 1.8) − 2·(0, 0.4) = (0.6, 1.0) -> /√1.36
    s = math.sqrt(1.36)
    flat = torch.tensor([[1.0, 0.6 / s, 0.0, 1.0 / s]], dtype=f64)           # index d·K + k
    torch.testing.assert_close(vlad(x), flat / math.sqrt(2.0))


def test_pcan_weight_scales_the_assignment_after_the_softmax():
    vlad = _two_cluster_vlad()
    x = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]]], dtype=f64)
    # a zero weight removes a point from both Aᵀ X and Σ A (the centre term)
    w = torch.tensor([[1.0, 1.0, 0.0]], dtype=f64)
    torch.testing.assert_close(vlad(x, w), vlad(x[:, :2]))
    torch.testing.assert_close(vlad(x, torch.ones(1, 3, dtype=f64)), vlad(x))
    # half weights on every point: V = ½(Aᵀ X − (Σ A) c), the same after normalisation
    torch.testing.assert_close(vlad(x, torch.full((1, 3), 0.5, dtype=f64)), vlad(x))


def test_loupe_initialisation_and_batch_norm_decays():
    torch.manual_seed(0)
    vlad = NetVLAD(64, 16)
    assert vlad.cluster_weights.shape == (64, 16) and vlad.cluster_weights2.shape == (1, 64, 16)
    assert abs(vlad.cluster_weights2.std().item() - 1 / 8) < 0.01                  # N(0, 1/√D)
    assert vlad.cluster_bn.momentum == pytest.approx(0.001) and not vlad.cluster_bn.scheduled      # TF default 0.999
    assert not vlad.cluster_bn.bessel                                                # fused=False
    head = LoupeHead(64 * 16, 256, clusters=16)
    assert abs(head.hidden1_weights.std().item() - 1 / 4) < 0.005                   # N(0, 1/√K)
    assert abs(head.gating.gating_weights.std().item() - 1 / 16) < 0.005           # N(0, 1/√out)
    assert head.bn.momentum == pytest.approx(0.001) and head.bn.bessel and not head.bn.scheduled


def test_head_fc_bn_then_context_gating():
    torch.manual_seed(1)
    head = LoupeHead(6, 3, clusters=2).to(f64).eval()
    for bn in (head.bn, head.gating.gating_bn):
        _identity_bn(bn)
    v = torch.randn(4, 6, dtype=f64)
    hidden = v @ head.hidden1_weights
    expected = hidden * torch.sigmoid(hidden @ head.gating.gating_weights)
    torch.testing.assert_close(head(v), expected)
    assert LoupeHead(6, 3, clusters=2, gating=False).gating is None
