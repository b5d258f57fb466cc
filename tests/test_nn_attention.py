"""SOE-Net's self-attention (row-wise softmax, γ = 0 at init, residual) and its memory-bounded
evaluation against the plain formula; PCAN's attention map wiring."""

import math

import pytest
import torch

from prbench.nn.attention import PCANAttentionMap, SelfAttention, attention, attention_reference

pytestmark = pytest.mark.usefixtures("one_thread")

f64 = torch.float64


def test_attention_softmax_over_each_row_by_hand():
    q = torch.tensor([[[math.log(3.0), 0.0], [0.0, 0.0]]], dtype=f64)   # g
    k = torch.tensor([[[1.0, 0.0], [0.0, 0.0]]], dtype=f64)             # f
    v = torch.tensor([[[4.0], [8.0]]], dtype=f64)                       # h
    # row 0: s = [ln 3, 0] -> β = [3/4, 1/4]; row 1: s = [0, 0] -> β = [1/2, 1/2]
    expected = torch.tensor([[[3 / 4 * 4 + 1 / 4 * 8], [6.0]]], dtype=f64)
    torch.testing.assert_close(attention(q, k, v), expected)
    torch.testing.assert_close(attention_reference(q, k, v), expected)


@pytest.mark.parametrize("chunk", [1, 7, 64, None])
def test_chunked_attention_equals_the_plain_formula(chunk):
    torch.manual_seed(0)
    q = torch.randn(2, 50, 6, dtype=f64, requires_grad=True)
    k = torch.randn(2, 50, 6, dtype=f64, requires_grad=True)
    v = torch.randn(2, 50, 9, dtype=f64, requires_grad=True)
    g = torch.randn(2, 50, 9, dtype=f64)
    out, ref = attention(q, k, v, chunk), attention_reference(q, k, v)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    for a, b in zip(torch.autograd.grad(out, (q, k, v), g), torch.autograd.grad(ref, (q, k, v), g)):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 2e-6)])
def test_sdpa_equals_the_chunked_attention(dtype, tol):
    """torch's scaled_dot_product_attention at scale 1 (the path on CUDA) against the chunked one,
    forward and backward, at the unit's shapes (v 4x wider than q and k)."""
    torch.manual_seed(2)
    q, k = (torch.randn(3, 300, 8, dtype=dtype, requires_grad=True) for _ in range(2))
    v = torch.randn(3, 300, 32, dtype=dtype, requires_grad=True)
    g = torch.randn(3, 300, 32, dtype=dtype)
    fast, chunked = attention(q, k, v, sdpa=True), attention(q, k, v, 64, sdpa=False)
    torch.testing.assert_close(fast, chunked, rtol=tol, atol=tol)
    for a, b in zip(torch.autograd.grad(fast, (q, k, v), g), torch.autograd.grad(chunked, (q, k, v), g)):
        torch.testing.assert_close(a, b, rtol=10 * tol, atol=10 * tol)
    assert not torch.equal(attention(q, k, 2 * v, sdpa=True), fast)      # it computes, not a copy


def test_self_attention_starts_as_identity_and_is_gamma_times_softmax_g_f_h_plus_input():
    torch.manual_seed(1)
    unit = SelfAttention(16).to(f64)
    assert unit.gamma.item() == 0.0 and unit.gamma.numel() == 1          # μ initialised to 0
    assert unit.f.dense.out_features == unit.g.dense.out_features == 4 and unit.h.dense.out_features == 16
    x = torch.randn(2, 30, 16, dtype=f64)
    out, weights = unit(None, x)
    assert weights is None and torch.equal(out, x)
    with torch.no_grad():
        unit.gamma.fill_(0.7)
    out, _ = unit(None, x)
    relu = torch.relu
    f = relu(x @ unit.f.dense.weight.t() + unit.f.dense.bias)
    g = relu(x @ unit.g.dense.weight.t() + unit.g.dense.bias)
    h = relu(x @ unit.h.dense.weight.t() + unit.h.dense.bias)
    beta = torch.softmax(g @ f.transpose(1, 2), dim=-1)                   # s[i, j] = g_i · f_j
    torch.testing.assert_close(out, 0.7 * beta @ h + x)


def test_pcan_attention_map_layout_and_weights():
    torch.manual_seed(2)
    net = PCANAttentionMap(16)
    assert net.sa1.npoint == 256 and net.sa1.radii == [0.1, 0.2, 0.4] and net.sa1.nsamples == [16, 32, 64]
    assert net.sa1.out_channels == 32 + 64 + 64
    assert net.sa2.mlp[0].dense.in_features == 3 + 160                   # [xyz, 160] group-all
    assert net.fp2.mlp[0].dense.in_features == 512 + 160                 # [interpolated, l1]
    assert net.fp1.mlp[0].dense.in_features == 128 + 3 + 16              # [interpolated, xyz, features]
    assert net.fc1.dense.out_features == 1 and net.fc1.bn is not None and net.fc2.weight.shape == (1, 1)
    # PCAN passes no bn_decay to vlad_forward: tf_util's default 0.9, not the schedule
    bns = [m for m in net.modules() if hasattr(m, "scheduled")]
    assert bns and all(not b.scheduled and b.momentum == pytest.approx(0.1) for b in bns)
    pts = torch.rand(2, 300, 3) * 2 - 1
    feats = torch.nn.functional.normalize(torch.rand(2, 300, 16), dim=-1)
    same, w = net(pts, feats)
    assert same is feats and w.shape == (2, 300) and ((w > 0) & (w < 1)).all()
    net.eval()
    torch.testing.assert_close(net.weights(pts, feats), net.weights(pts, feats), rtol=0, atol=0)
