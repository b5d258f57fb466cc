"""TF-faithful layers shared by every block, laid out as plain matrix products.

Every block keeps its point features as rows: a ``(B, N, C)`` tensor is also a ``(B·N, C)`` matrix
(the same memory), so a TF ``conv2d`` with a 1×1 kernel is one ``(B·N, C_in) @ W`` product and a TF
batch norm over the ``[batch, points, 1]`` axes is a column statistic of that matrix.

What is TF about them (``tf_util.py`` of PointNet/PointNetVLAD/PCAN/SOE-Net, ``loupe.py``):

* :class:`Dense` is ``tf_util.conv2d``/``conv1d``/``fully_connected``: Xavier-uniform (Glorot) weights
  with TF's fans (``fan_in = kh·kw·C_in``, ``fan_out = kh·kw·C_out``, which differ from PyTorch's
  for kernels wider than 1×1), a zero bias, created even when a batch norm follows (they are
  trainable variables of the originals, so they count as parameters).
* :class:`BatchNorm` is ``tf.contrib.layers.batch_norm``: ε = 1e-3, running averages
  ``moving = decay·moving + (1 − decay)·batch`` (PyTorch momentum = 1 − decay); the fused TF kernel
  (PCAN's, SOE-Net's and PointNet++'s ``tf_util`` on rank-2 and rank-4 maps, the loupe FC/gating
  batch norms) feeds the running variance with Bessel's correction; ``tf.nn.moments`` (loupe's
  ``cluster_bn``, ``fused=False``; PointNetVLAD's own ``tf_util.batch_norm_template``, into an
  ``ExponentialMovingAverage``; a ``tf_util.conv1d``'s rank-3 map) with the biased batch variance
  (``bessel=False``; which batch norm feeds which: docs/training.md, "Batch-norm statistics"). ``scheduled`` marks the batch
  norms the TF code drives with the ``bn_decay`` schedule (see ``PlaceRecognitionNet.set_bn_decay``).
* :func:`l2_normalize` is ``tf.nn.l2_normalize``: ``x · rsqrt(max(Σx², 1e-12))``.

Speed and memory on the CPU: PyTorch's own batch-norm backward on a ``(B·N, C)`` matrix is ~20×
slower than the arithmetic needs (it takes the per-channel strided path), so the batch norm here is
a small autograd function over column sums; it also fuses the ReLU that follows it in every TF layer
(one saved tensor instead of two). :func:`dense_bn_relu_max` (a T-Net's last conv, its batch norm,
ReLU and max-pool over the points) never holds the ``(B·N, 1024)`` activation for the backward
pass, and :func:`relu_l2_normalize` (conv5 → per-point L2) saves only its output. Each matches the
plain composition of PyTorch ops to rounding (tests/test_nn_layers.py).
"""

from __future__ import annotations

import math
import os

import torch
import torch.nn as nn
import torch.nn.functional as F

# Large CPU tensors (a (44·4096, 1024) activation is 738 MB) are allocated and freed at every layer;
# with 4 kB pages each allocation costs ~180k page faults, which made element-wise passes 2-3x
# slower than memory bandwidth on the test machine. PyTorch's CPU allocator backs large blocks
# with transparent huge pages when THP_MEM_ALLOC_ENABLE=1 (read at the first large allocation).
# Set THP_MEM_ALLOC_ENABLE=0 to opt out.
os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")

__all__ = [
    "tf_xavier_uniform_", "normal_", "l2_normalize", "Dense", "BatchNorm", "DenseBN", "dense_bn_relu_max", "max_rows",
    "relu_l2_normalize", "bn_rows",
]

#: TF batch-norm epsilon (``tf.contrib.layers.batch_norm`` default)
BN_EPS = 1e-3
#: decay of the scheduled batch norms at step 0: ``min(0.99, 1 - 0.5 · 0.5**0)``
BN_DECAY_AT_STEP0 = 0.5


def tf_xavier_uniform_(weight: torch.Tensor, fan_in: int, fan_out: int) -> torch.Tensor:
    """``tf.contrib.layers.xavier_initializer()``: U(−a, a), ``a = sqrt(6 / (fan_in + fan_out))``."""
    a = math.sqrt(6.0 / (fan_in + fan_out))
    with torch.no_grad():
        return weight if weight.is_meta else weight.uniform_(-a, a)


def normal_(t: torch.Tensor, mean: float, std: float) -> torch.Tensor:
    """``t.normal_(mean, std)``; a meta tensor (a model built to count or inspect it) holds no
    values and is left as it is: torch's meta ``normal_`` is a Python reference whose first call
    imports ``torch._dynamo``, seconds of every command that checks a card."""
    with torch.no_grad():
        return t if t.is_meta else t.normal_(mean, std)


def l2_normalize(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``tf.nn.l2_normalize(x, dim)``: ``x · rsqrt(max(Σ x², 1e-12))``."""
    sq = (x * x).sum(dim, keepdim=True)
    return x * torch.rsqrt(sq.clamp_min(1e-12))


def _relu_backward(grad: torch.Tensor, out: torch.Tensor, inplace: bool = False) -> torch.Tensor:
    """``grad`` where ``out > 0``, else 0: ReLU's own backward kernel (multiplying by a boolean
    mask takes a slow type-conversion path on the CPU)."""
    if inplace:
        return torch.ops.aten.threshold_backward.grad_input(grad, out, 0.0, grad_input=grad)
    return torch.ops.aten.threshold_backward(grad, out, 0.0)


# -- dense (1×1 conv / fully connected) -----------------------------------------------------------

class Dense(nn.Module):
    """``tf_util.conv2d`` with a ``[1, k]`` kernel over rows, or ``fully_connected``.

    ``weight`` is ``(out, k·in)`` (PyTorch's layout; TF's kernel ``[1, k, in, out]`` flattened), so
    the layer is ``rows @ weight.T + bias``. ``taps = k`` only changes the Xavier fans, as in TF.
    """

    def __init__(self, in_features: int, out_features: int, *, taps: int = 1, bias: bool = True,
                 fan_in: int | None = None, fan_out: int | None = None):
        super().__init__()
        self.in_features, self.out_features, self.taps = in_features, out_features, taps
        self.weight = nn.Parameter(torch.empty(out_features, in_features))
        self.bias = nn.Parameter(torch.zeros(out_features)) if bias else None
        self._fans = (fan_in if fan_in is not None else in_features,
                      fan_out if fan_out is not None else out_features * taps)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        tf_xavier_uniform_(self.weight, *self._fans)
        if self.bias is not None:
            with torch.no_grad():
                self.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.weight, self.bias)

    def extra_repr(self) -> str:
        return f"{self.in_features}, {self.out_features}, taps={self.taps}, bias={self.bias is not None}"


# -- batch norm ------------------------------------------------------------------------------------

class BatchNorm(nn.BatchNorm1d):
    """TF batch norm over the rows of a channels-last tensor ``(..., C)``.

    A :class:`torch.nn.BatchNorm1d` (so code that looks for ``_BatchNorm`` buffers finds it) with
    ε = 1e-3, ``momentum = 1 − decay``, and a faster forward/backward for row matrices.
    ``scheduled``: driven by the TF ``bn_decay`` schedule (tf_util's batch norms);
    ``bessel``: Bessel-corrected running variance (TF's fused kernel) or the biased one (unfused).
    """

    def __init__(self, num_features: int, *, decay: float = BN_DECAY_AT_STEP0, eps: float = BN_EPS,
                 scheduled: bool = True, bessel: bool = True):
        super().__init__(num_features, eps=eps, momentum=1.0 - decay)
        self.scheduled = scheduled
        self.bessel = bessel

    @property
    def decay(self) -> float:
        return 1.0 - float(self.momentum)

    def forward(self, x: torch.Tensor, relu: bool = False) -> torch.Tensor:  # type: ignore[override]
        c = x.shape[-1]
        if c != self.num_features:
            raise ValueError(f"BatchNorm({self.num_features}) got {c} channels")
        out = bn_rows(x.reshape(-1, c), self, relu=relu)
        return out.view(x.shape)

    def extra_repr(self) -> str:
        return (f"{self.num_features}, eps={self.eps}, decay={self.decay:g}, scheduled={self.scheduled}, "
                f"bessel={self.bessel}")


def _bessel(n: int) -> float:
    return n / max(n - 1, 1)


def _update_running(bn: BatchNorm, mean: torch.Tensor, var: torch.Tensor, n: int) -> None:
    """``moving = decay·moving + (1 − decay)·batch`` with the biased ``var`` of ``n`` rows."""
    m = float(bn.momentum)
    with torch.no_grad():
        bn.running_mean.mul_(1.0 - m).add_(mean, alpha=m)
        bn.running_var.mul_(1.0 - m).add_(var, alpha=m * (_bessel(n) if bn.bessel else 1.0))
        bn.num_batches_tracked.add_(1)


class _BatchNormRows(torch.autograd.Function):
    """Batch norm (optionally followed by ReLU) over the rows of ``x (M, C)``.

    Training mode normalises with the batch statistics (and records them in ``bn``'s running
    averages); eval mode with the running averages. The backward pass is the textbook formula
    written with column sums (PyTorch's kernel is slow on row matrices), and with the ReLU fused it
    saves ``x`` and the output only.
    """

    @staticmethod
    def forward(ctx, x, weight, bias, bn, relu):  # noqa: D401
        if bn.training:
            # Two passes over the rows: the mean by torch's cascade summation, then the variance
            # of the centred rows. torch.native_batch_norm accumulates the rows one after another,
            # which in float32 loses ~M·ε of |mean|/std: 6e-5 std at 12,288 rows and
            # |mean|/std = 18 (SOE-Net's first OE unit), against 2.5e-6 here and TF's 3.2e-6.
            mean = x.mean(0)
            out = x - mean
            var = torch.linalg.vecdot(out.t(), out.t()) if out.shape[0] > 0 else mean.clone()
            var.div_(max(x.shape[0], 1))
            invstd = torch.rsqrt(var + bn.eps)
            out.mul_(invstd * weight).add_(bias)
            with torch.no_grad():
                _update_running(bn, mean, var, x.shape[0])
        else:
            mean = bn.running_mean.clone()
            invstd = torch.rsqrt(bn.running_var + bn.eps)
            a = invstd * weight
            out = torch.addcmul(bias - mean * a, x, a)
        if relu:
            out.clamp_min_(0)
        ctx.training, ctx.relu = bn.training, relu
        ctx.save_for_backward(x, weight, mean, invstd, out)
        return out

    @staticmethod
    def backward(ctx, g):
        x, weight, mean, invstd, out = ctx.saved_tensors
        if ctx.relu:
            g = _relu_backward(g, out)
        xc = x - mean
        sum_g = g.sum(0)
        d_weight = (g * xc).sum(0) * invstd
        d_bias = sum_g
        dx = None
        if ctx.needs_input_grad[0]:
            a = weight * invstd
            if ctx.training:
                # dx = a·(g − mean(g) − x̂·mean(g·x̂)),  x̂ = (x − μ)·invstd
                m = x.shape[0]
                dx = torch.addcmul(-a * (sum_g / m), g, a)
                dx.addcmul_(xc, -a * invstd * d_weight / m)
            else:
                dx = g * a
        return dx, d_weight, d_bias, None, None


def bn_rows(x: torch.Tensor, bn: BatchNorm, relu: bool = False) -> torch.Tensor:
    """Apply ``bn`` (and a ReLU) to ``x (M, C)``; training mode uses and records batch statistics."""
    weight = bn.weight if bn.weight is not None else x.new_ones(x.shape[1])
    bias = bn.bias if bn.bias is not None else x.new_zeros(x.shape[1])
    return _BatchNormRows.apply(x, weight, bias, bn, relu)


class DenseBN(nn.Module):
    """``tf_util.conv2d(..., bn=..., activation_fn=relu|None)``: dense → [batch norm] → [ReLU]."""

    def __init__(self, in_features: int, out_features: int, *, bn: bool = True, relu: bool = True,
                 taps: int = 1, decay: float = BN_DECAY_AT_STEP0, scheduled: bool = True,
                 bessel: bool = True, fan_in: int | None = None, fan_out: int | None = None):
        super().__init__()
        self.dense = Dense(in_features, out_features, taps=taps, fan_in=fan_in, fan_out=fan_out)
        self.bn = BatchNorm(out_features, decay=decay, scheduled=scheduled, bessel=bessel) if bn else None
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.dense(x)
        if self.bn is not None:
            return self.bn(y, relu=self.relu)
        return F.relu(y) if self.relu else y


# -- dense → BN → ReLU → max over the points --------------------------------------------------------

class _DenseBNReLUMax(torch.autograd.Function):
    """``max_n ReLU(BN(h_n W^T + b))`` per cloud, without keeping ``(M, C_out)`` for backward.

    BN is a per-channel affine map with a positive or negative slope ``α = γ·invstd``, and ReLU is
    monotone, so the max over the points is reached where ``x = h W^T + b`` is largest (α ≥ 0) or
    smallest (α < 0): the forward pass only keeps, per cloud and channel, that row. The batch
    statistics of ``x`` follow from those of ``h`` (``μ = W h̄ + b``, ``σ² = diag(W Σ_h W^T)``), and
    the gradient of BN with respect to ``x`` is a sparse term at the kept rows plus a term affine
    in ``x``, so the backward pass needs only ``h`` and ``C_in × C_in`` matrices.
    """

    @staticmethod
    def forward(ctx, h, weight, bias, gamma, beta, stats, training, batch):
        mean, invstd, h_mean, cov = stats
        alpha = gamma * invstd
        sign = torch.where(alpha < 0, -1.0, 1.0).to(h.dtype)
        n = h.shape[0] // batch
        ws, bs = weight * sign[:, None], bias * sign
        value, index = max_rows(h.view(batch, n, -1), ws, bs)
        value *= sign
        z = alpha * (value - mean) + beta
        out = z.clamp_min(0)
        ctx.training = training
        ctx.save_for_backward(h, weight, gamma, mean, invstd, h_mean, cov, value, index, z)
        return out

    @staticmethod
    def backward(ctx, g):
        h, weight, gamma, mean, invstd, h_mean, cov, value, index, z = ctx.saved_tensors
        m, c_in = h.shape
        gz = g * (z > 0)                       # (B, C_out) gradient at the kept rows
        xhat = (value - mean) * invstd
        d_beta = gz.sum(0)
        d_gamma = (gz * xhat).sum(0)
        alpha = gamma * invstd
        sparse = alpha * gz                    # dL/dx at the kept rows (the α·g term)
        h_sel = h[index.flatten()].view(*index.shape, c_in)       # (B, C_out, C_in)
        d_weight = torch.einsum("bc,bci->ci", sparse, h_sel)
        d_h = torch.zeros_like(h) if ctx.needs_input_grad[0] else None
        if ctx.training:
            # dx = α·g − α·ḡ − (α·m̄·invstd)·(x − μ),  ḡ = Σg/M, m̄ = Σ g·x̂ / M
            g_bar = d_beta / m
            k = alpha * (d_gamma / m) * invstd
            # Σ_i (x_i − μ) h_i = M·Σ_h·w  and  Σ_i h_i = M·h̄
            d_weight += -(k * m)[:, None] * (weight @ cov) - (alpha * g_bar * m)[:, None] * h_mean[None]
            d_bias = torch.zeros_like(d_beta)  # exactly zero: BN removes the mean
            if d_h is not None:
                p = weight.t() @ (weight * (-k)[:, None])        # W^T diag(−k) W
                const = -(alpha * g_bar) @ weight - h_mean @ p
                torch.addmm(const, h, p, out=d_h)
        else:
            d_bias = sparse.sum(0)
        if d_h is not None:
            d_h.index_add_(0, index.flatten(), (sparse[..., None] * weight[None]).view(-1, c_in))
        return d_h, d_weight, d_bias, d_gamma, d_beta, None, None, None


def max_rows(hb: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, clouds_per_product: int | None = None):
    """Per cloud and channel, the max over the points of ``hb[s] Wᵀ + b`` and the flat row
    (``s·N + n``) where it is, first on ties: ``(B, C_out)`` values and indices.

    ``clouds_per_product``: clouds in one batched product (default: one at a time on a CPU, where
    each ``(C_out, N)`` product stays in cache and the max runs along contiguous memory; blocks of
    about 2²⁶ values on a GPU, where a loop over the clouds is B kernel launches)."""
    batch, n, _ = hb.shape
    c_out = weight.shape[0]
    if clouds_per_product is None:
        clouds_per_product = max(1, (1 << 26) // max(1, c_out * n)) if hb.is_cuda else 1
    value = hb.new_empty(batch, c_out)
    index = torch.empty(batch, c_out, dtype=torch.long, device=hb.device)
    for s in range(0, batch, clouds_per_product):
        e = min(s + clouds_per_product, batch)
        if e - s == 1:
            xt = torch.addmm(bias[:, None], weight, hb[s].t())[None]
        else:
            xt = torch.baddbmm(bias[None, :, None], weight.expand(e - s, -1, -1), hb[s:e].transpose(1, 2))
        value[s:e], i = xt.max(2)
        index[s:e] = i + torch.arange(s, e, device=hb.device)[:, None] * n
    return value, index


def dense_bn_relu_max(h: torch.Tensor, layer: DenseBN, batch: int) -> torch.Tensor:
    """``layer`` (dense → BN → ReLU) on ``h (B·N, C_in)`` then the max over each cloud's N rows."""
    bn, dense = layer.bn, layer.dense
    assert bn is not None and layer.relu, "dense_bn_relu_max needs a DenseBN with BN and ReLU"
    weight, bias = dense.weight, dense.bias if dense.bias is not None else h.new_zeros(dense.out_features)
    m = h.shape[0]
    with torch.no_grad():
        hd = h.detach()
        h_mean = hd.mean(0)
        if bn.training:
            hc = hd - h_mean
            cov = (hc.t() @ hc) / m
            mean = weight.detach() @ h_mean + bias.detach()
            var = ((weight.detach() @ cov) * weight.detach()).sum(1).clamp_min(0)
            invstd = torch.rsqrt(var + bn.eps)
            _update_running(bn, mean, var, m)
        else:
            cov = hd.new_zeros(hd.shape[1], hd.shape[1])
            mean = bn.running_mean.clone()
            invstd = torch.rsqrt(bn.running_var + bn.eps)
    return _DenseBNReLUMax.apply(h, weight, bias, bn.weight, bn.bias, (mean, invstd, h_mean, cov),
                                 bn.training, batch)


# -- ReLU → per-point L2 normalisation ------------------------------------------------------------

class _ReLUL2Normalize(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        y = x.clamp_min(0)
        # rsqrt(max(Σy², 1e-12)) = 1 / max(‖y‖, 1e-6)
        inv = torch.linalg.vector_norm(y, dim=1, keepdim=True).clamp_min(1e-6).reciprocal()
        y.mul_(inv)
        ctx.save_for_backward(y, inv)
        return y

    @staticmethod
    def backward(ctx, g):
        y, inv = ctx.saved_tensors
        s = torch.linalg.vecdot(y, g, dim=1).unsqueeze(1)
        dx = torch.addcmul(g, y, -s)
        dx.mul_(inv)
        return _relu_backward(dx, y, inplace=True)


def relu_l2_normalize(x: torch.Tensor) -> torch.Tensor:
    """``l2_normalize(relu(x), dim=1)`` for rows ``x (M, C)``, saving only the output."""
    return _ReLUL2Normalize.apply(x)
