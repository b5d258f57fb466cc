"""TF-faithful layers: batch-norm statistics and running averages, the fused layers against the
plain composition of PyTorch ops (values and every gradient), TF's Xavier fans and l2_normalize."""

import math

import pytest
import torch
import torch.nn.functional as F

from prbench.nn.layers import (BatchNorm, Dense, DenseBN, dense_bn_relu_max, l2_normalize,
                               relu_l2_normalize, tf_xavier_uniform_)

pytestmark = pytest.mark.usefixtures("one_thread")

f64 = torch.float64


def test_batch_norm_training_statistics_and_running_averages_by_hand():
    # one channel, rows 1, 2, 3, 6: mean 3, biased variance 14/4, Bessel-corrected 14/3
    x = torch.tensor([[1.0], [2.0], [3.0], [6.0]], dtype=f64)
    fused = BatchNorm(1).to(f64)                        # TF fused kernel: Bessel-corrected moving var
    unfused = BatchNorm(1, bessel=False).to(f64)        # loupe cluster_bn (fused=False): biased
    assert fused.momentum == 0.5                        # 1 - bn_decay at step 0 (0.5)
    y = fused(x)
    unfused(x)
    expected = (x - 3.0) / math.sqrt(14 / 4 + 1e-3)     # ε = 1e-3, normalised with the biased var
    torch.testing.assert_close(y, expected, rtol=0, atol=1e-15)
    # moving = decay·moving + (1 − decay)·batch, from mean 0 / var 1
    assert fused.running_mean.item() == pytest.approx(0.5 * 3.0, abs=1e-15)
    assert fused.running_var.item() == pytest.approx(0.5 * 1 + 0.5 * 14 / 3, abs=1e-14)
    assert unfused.running_var.item() == pytest.approx(0.5 * 1 + 0.5 * 14 / 4, abs=1e-14)


def test_batch_norm_eval_uses_running_averages():
    bn = BatchNorm(2).to(f64).eval()
    with torch.no_grad():
        bn.running_mean.copy_(torch.tensor([1.0, -2.0]))
        bn.running_var.copy_(torch.tensor([4.0 - 1e-3, 1.0 - 1e-3]))
        bn.weight.copy_(torch.tensor([2.0, 1.0]))
        bn.bias.copy_(torch.tensor([0.5, 0.0]))
    y = bn(torch.tensor([[3.0, 0.0]], dtype=f64))
    torch.testing.assert_close(y, torch.tensor([[2.0 * (3 - 1) / 2 + 0.5, (0 + 2) / 1]], dtype=f64))


@pytest.mark.parametrize("training", [True, False])
@pytest.mark.parametrize("relu", [True, False])
def test_batch_norm_matches_pytorch_values_gradients_and_statistics(training, relu):
    torch.manual_seed(0)
    bn = BatchNorm(5, decay=0.7).to(f64).train(training)
    with torch.no_grad():
        bn.weight.uniform_(-1, 1)
        bn.bias.uniform_(-1, 1)
        bn.running_mean.uniform_(-1, 1)
        bn.running_var.uniform_(0.5, 2)
    rm, rv = bn.running_mean.clone(), bn.running_var.clone()
    x = (torch.randn(37, 5, dtype=f64) * 3 + 2).requires_grad_()
    g = torch.randn(37, 5, dtype=f64)
    y = bn(x, relu=relu)
    ref = F.batch_norm(x, rm, rv, bn.weight, bn.bias, training, 0.3, 1e-3)
    ref = ref.relu() if relu else ref
    torch.testing.assert_close(y, ref)
    for a, b in zip(torch.autograd.grad(y, (x, bn.weight, bn.bias), g),
                    torch.autograd.grad(ref, (x, bn.weight, bn.bias), g)):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(bn.running_mean, rm)     # PyTorch also uses Bessel for running_var
    torch.testing.assert_close(bn.running_var, rv)


def test_batch_norm_of_a_single_row_is_defined():
    bn = BatchNorm(3)
    y = bn(torch.randn(1, 3))
    assert torch.isfinite(y).all() and torch.isfinite(bn.running_var).all()


@pytest.mark.parametrize("training", [True, False])
def test_dense_bn_relu_max_matches_the_plain_composition(training):
    torch.manual_seed(1)
    b, n, c_in, c_out = 3, 11, 4, 6
    layer = DenseBN(c_in, c_out).to(f64).train(training)
    with torch.no_grad():
        layer.bn.weight.copy_(torch.tensor([1.0, -0.5, 0.3, -2.0, 0.7, 0.0]))   # both slope signs
        layer.bn.bias.uniform_(-1, 1)
        layer.dense.bias.uniform_(-1, 1)
        layer.bn.running_mean.uniform_(-1, 1)
        layer.bn.running_var.uniform_(0.5, 2)
    rm, rv = layer.bn.running_mean.clone(), layer.bn.running_var.clone()
    h = torch.randn(b * n, c_in, dtype=f64).requires_grad_()
    params = (h, layer.dense.weight, layer.dense.bias, layer.bn.weight, layer.bn.bias)
    out = dense_bn_relu_max(h, layer, b)
    x = F.linear(h, layer.dense.weight, layer.dense.bias)
    ref = F.batch_norm(x, rm, rv, layer.bn.weight, layer.bn.bias, training, 0.5, 1e-3)
    ref = ref.relu().view(b, n, c_out).amax(1)
    torch.testing.assert_close(out, ref)
    g = torch.randn_like(out)
    for a, r in zip(torch.autograd.grad(out, params, g), torch.autograd.grad(ref, params, g)):
        torch.testing.assert_close(a, r)
    torch.testing.assert_close(layer.bn.running_mean, rm)
    torch.testing.assert_close(layer.bn.running_var, rv)


def test_relu_l2_normalize_by_hand_and_against_the_plain_composition():
    y = relu_l2_normalize(torch.tensor([[3.0, -1.0, 4.0], [0.0, -2.0, 0.0]], dtype=f64))
    torch.testing.assert_close(y, torch.tensor([[3 / 5, 0.0, 4 / 5], [0.0, 0.0, 0.0]], dtype=f64))
    torch.manual_seed(2)
    x = torch.randn(20, 7, dtype=f64, requires_grad=True)
    g = torch.randn(20, 7, dtype=f64)
    ref = l2_normalize(x.relu(), dim=1)
    torch.testing.assert_close(relu_l2_normalize(x), ref)
    torch.testing.assert_close(torch.autograd.grad(relu_l2_normalize(x), x, g)[0],
                               torch.autograd.grad(ref, x, g)[0])


def test_l2_normalize_is_tf_l2_normalize():
    # x · rsqrt(max(Σx², 1e-12)): a vector shorter than 1e-6 is scaled by 1e6, not made unit
    y = l2_normalize(torch.tensor([[3.0, 4.0], [1e-7, 0.0], [0.0, 0.0]], dtype=f64), dim=1)
    torch.testing.assert_close(y, torch.tensor([[0.6, 0.8], [0.1, 0.0], [0.0, 0.0]], dtype=f64))


def test_xavier_uses_tf_fans():
    torch.manual_seed(3)
    w = torch.empty(64, 3)
    tf_xavier_uniform_(w, 3, 3 * 64)                    # a [1, 3] kernel, 1 -> 64 channels
    bound = math.sqrt(6 / (3 + 192))
    assert w.abs().max() <= bound and w.abs().max() > 0.95 * bound
    d = Dense(6, 4, taps=2)                             # [1, 2] kernel on 3 channels: fans 6 and 8
    assert d._fans == (6, 8) and d.weight.abs().max() <= math.sqrt(6 / 14)
    assert torch.count_nonzero(d.bias) == 0


def test_parameters_are_the_tf_trainable_variables():
    # conv weights + bias (also in front of a BN) + BN β, γ; the moving averages are buffers
    layer = DenseBN(3, 4)
    assert sum(p.numel() for p in layer.parameters()) == 3 * 4 + 4 + 4 + 4
    assert {n for n, _ in layer.named_buffers()} == {"bn.running_mean", "bn.running_var",
                                                     "bn.num_batches_tracked"}


def test_every_batch_norm_feeds_the_variance_its_original_does():
    """docs/training.md, "Batch-norm statistics": the biased batch variance where the original
    takes ``tf.nn.moments`` (PointNetVLAD's tf_util T-Nets, loupe's ``cluster_bn``, PCAN's rank-3
    attention ``fc1``), the n/(n-1) one where it takes TF's fused kernel (everything else)."""
    import re

    import prbench

    biased = {
        "pn_vlad": r"backbone\.(input|feature)_tnet\..*|aggregator\.cluster_bn",
        "pcan": r"attention\.fc1\.bn|aggregator\.cluster_bn",
    }
    for method in ("pn_vlad", "pcan", "pn_vlad_s", "pn_vlad_oe", "pn_vlad_soe", "soe", "pnpp_vlad"):
        net = prbench.build_model(method, "smoke")
        rule = re.compile(biased.get(method, r"aggregator\.cluster_bn"))
        bns = [(name, m) for name, m in net.named_modules() if isinstance(m, BatchNorm)]
        assert bns
        for name, m in bns:
            assert m.bessel == (rule.fullmatch(name) is None), f"{method} {name}: bessel={m.bessel}"


def test_a_bad_moving_variance_names_the_card_key():
    import prbench
    from prbench.errors import PrbenchError

    with pytest.raises(PrbenchError, match="tnet_moving_variance must be one of unbiased, biased, got 'bised'"):
        prbench.build_model("pn_vlad", "smoke", **{"backbone.tnet_moving_variance": "bised"})


@pytest.mark.parametrize("per_product", [2, 3, 8])
def test_the_batched_max_over_points_equals_the_loop_over_clouds(per_product):
    """The GPU's grouping of clouds into batched products (forced here on the CPU) against the
    CPU's loop over clouds: the same maxima and rows, ties (duplicated points) to the first row."""
    from prbench.nn.layers import max_rows

    torch.manual_seed(4)
    hb = torch.randn(7, 33, 12, dtype=torch.float64)
    hb[:, 20] = hb[:, 5]                       # a tie in every cloud and channel: row 5 must win
    w, b = torch.randn(16, 12, dtype=torch.float64), torch.randn(16, dtype=torch.float64)
    v1, i1 = max_rows(hb, w, b, 1)
    v2, i2 = max_rows(hb, w, b, per_product)
    torch.testing.assert_close(v2, v1, rtol=1e-14, atol=1e-14)
    assert torch.equal(i1, i2)
    flat = (hb.reshape(-1, 12) @ w.t() + b).view(7, 33, 16)
    assert torch.equal(i1, flat.argmax(1) + torch.arange(7)[:, None] * 33)
    assert not (i1 % 33 == 20).any()
