"""The optimisers of ``train.optimizer`` (prbench/train/optim.py), without the authors' fixtures.

``tf_adam`` is checked against TF's ApplyAdam written out in numpy float32 (each operation
correctly rounded, in the kernel's order): equal to the bit over several steps. The fixtures of
the authors' own train ops check it against TensorFlow itself (tests/test_tf_training_steps.py)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from prbench.train.optim import OPTIMIZERS, TFAdam, build_optimizer


def _apply_adam_numpy(w, g, m, v, t, lr, b1=0.9, b2=0.999, eps=1e-8):
    f = np.float32
    p1, p2 = f(b1), f(b2)                          # β^t in float32, as TF's beta*_power variables
    for _ in range(t - 1):
        p1, p2 = f(p1 * f(b1)), f(p2 * f(b2))
    alpha = f(f(lr) * np.sqrt(f(1) - p2)) / (f(1) - p1)
    m = m + (g - m) * (f(1) - f(b1))
    v = v + (g * g - v) * (f(1) - f(b2))
    w = w - (m * alpha) / (np.sqrt(v) + f(eps))
    return w.astype(f), m.astype(f), v.astype(f)


def _params(seed=0):
    gen = torch.Generator().manual_seed(seed)
    return [torch.nn.Parameter(torch.randn(5, 7, generator=gen)), torch.nn.Parameter(torch.randn(3, generator=gen))]


def _grads(t, params):
    gen = torch.Generator().manual_seed(100 + t)
    # a spread of magnitudes: the small gradients are where the two Adams part
    return [torch.randn(p.shape, generator=gen) * torch.logspace(-6, 1, p.numel()).view(p.shape) for p in params]


def test_tf_adam_is_applyadam_in_float32_to_the_bit():
    params = _params()
    opt = TFAdam(params, lr=5e-5)
    ref = [(p.detach().numpy().copy(), np.zeros(p.shape, np.float32), np.zeros(p.shape, np.float32)) for p in params]
    for t in range(1, 6):
        grads = _grads(t, params)
        for p, g in zip(params, grads):
            p.grad = g.clone()
        opt.step()
        ref = [_apply_adam_numpy(w, g.numpy(), m, v, t, 5e-5) for (w, m, v), g in zip(ref, grads)]
        for p, (w, m, v) in zip(params, ref):
            assert np.array_equal(p.detach().numpy(), w)
            assert np.array_equal(opt.state[p]["m"].numpy(), m) and np.array_equal(opt.state[p]["v"].numpy(), v)
    assert opt.param_groups[0]["beta1_power"] == ref_power(0.9, 6)   # β1^(t+1) after step t = 5


def ref_power(beta: float, n: int) -> float:
    p = np.float32(beta)
    for _ in range(n - 1):
        p = np.float32(p * np.float32(beta))
    return float(p)


def test_torch_adam_is_another_arithmetic():
    """The negative control: torch.optim.Adam from the same start parts from TF's on small gradients."""
    a, b = _params(), _params()
    tf, pt = build_optimizer("tf_adam", a, 5e-5), build_optimizer("torch_adam", b, 5e-5)
    assert isinstance(pt, torch.optim.Adam) and isinstance(build_optimizer("adam", _params(), 1e-3), torch.optim.Adam)
    grads = _grads(1, a)
    for p, q, g in zip(a, b, grads):
        p.grad, q.grad = g.clone(), g.clone()
    tf.step()
    pt.step()
    diff = max(float((p - q).abs().max()) for p, q in zip(a, b))
    assert diff > 1e-5, diff          # up to most of a step (5e-5) where |g| is near the effective epsilon


def test_a_resumed_tf_adam_continues_bit_for_bit():
    """The beta powers travel in the state dict with the moments: two steps, a save and a load, a
    third step equals three steps without the interruption."""
    a = _params()
    opt = TFAdam(a, lr=1e-3)
    for t in (1, 2):
        for p, g in zip(a, _grads(t, a)):
            p.grad = g
        opt.step()
    saved = copy.deepcopy(opt.state_dict())
    b = [torch.nn.Parameter(p.detach().clone()) for p in a]
    resumed = TFAdam(b, lr=1e-3)
    resumed.load_state_dict(saved)
    for params, o in ((a, opt), (b, resumed)):
        for p, g in zip(params, _grads(3, params)):
            p.grad = g
        o.step()
    for p, q in zip(a, b):
        assert torch.equal(p, q)
    assert resumed.param_groups[0]["beta2_power"] == opt.param_groups[0]["beta2_power"]


def test_a_step_without_gradients_changes_nothing():
    a = _params()
    opt = TFAdam(a, lr=1e-3)
    before = [p.detach().clone() for p in a]
    opt.step()
    assert all(torch.equal(p, q) for p, q in zip(a, before))
    assert opt.param_groups[0]["beta1_power"] == float(np.float32(0.9))


def test_unknown_optimizer_names_the_choices():
    assert OPTIMIZERS[0] == "tf_adam"
    with pytest.raises(ValueError, match="unknown optimizer 'lbfgs'"):
        build_optimizer("lbfgs", _params(), 1e-3)
