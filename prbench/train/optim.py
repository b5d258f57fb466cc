"""The optimisers a card's ``train.optimizer`` names, built by :func:`build_optimizer`.

``tf_adam`` (the cards' default) is the authors' ``tf.train.AdamOptimizer``: every train script
of PointNetVLAD, PCAN and SOE-Net minimises with it. Its arithmetic is TF's ``ApplyAdam`` kernel in
the variable's dtype, with one pair of beta powers for all variables, read before step t (β^t) and
multiplied by β after the step::

    alpha = lr * sqrt(1 - beta2^t) / (1 - beta1^t)
    m    += (g - m) * (1 - beta1)
    v    += (g*g - v) * (1 - beta2)
    w    -= (m * alpha) / (sqrt(v) + eps)

It differs from ``torch.optim.Adam`` (``torch_adam``) in two places that move numbers: ε is added
to the square root of the *uncorrected* v (Kingma & Ba's ε̂, so the bias-corrected update divides
by ``sqrt(v_hat) + eps / sqrt(1 - beta2^t)``: 3.2e-7 in place of 1e-8 at t = 1), and ``1 - beta``
is formed in float32 from the float32 betas (0.100000024, 0.00099998713), not in float64. Fed
TensorFlow's gradients, this reproduces TF's moments bit for bit and its weights to ~1e-6, where
``torch.optim.Adam`` is 1e-2 away after the first step (``../shared/data/original-graphs/training-steps``,
``tests/test_tf_training_steps.py``).

``adam`` is the name earlier cards used for ``torch.optim.Adam`` (numerics 1); it still means that,
so a stored card reads as what it ran. ``momentum`` is ``torch.optim.SGD(momentum=0.9)``, TF's
``MomentumOptimizer`` arithmetic.
"""

from __future__ import annotations

from typing import Iterable

import torch

#: the names train.optimizer takes (``adam``: the earlier name of ``torch_adam``)
OPTIMIZERS = ("tf_adam", "torch_adam", "adam", "momentum")


def _as(x: float, dtype: torch.dtype = torch.float32) -> float:
    """``x`` rounded to ``dtype`` (a Python float holds a float32 or float64 value exactly)."""
    return float(torch.tensor(x, dtype=dtype))


class TFAdam:
    """``tf.train.AdamOptimizer`` (TF 1.x): ``ApplyAdam`` per parameter, in the parameter's dtype.

    The beta powers are one pair per parameter group, kept in the group (so they travel in
    :meth:`state_dict`) as the float32 values TF's ``beta1_power``/``beta2_power`` variables hold.
    A parameter without a gradient in a step is left alone, as TF leaves a variable the loss does
    not reach; the powers advance once per step in which any parameter of the group had one.

    The interface of :class:`torch.optim.Optimizer` that training uses (``param_groups``,
    ``state``, :meth:`step`, :meth:`zero_grad`, :meth:`state_dict` in its format,
    :meth:`load_state_dict`), without subclassing it: each of its methods imports
    ``torch._dynamo`` on first use, 2-3 s of every training process's start on a CPU machine
    (results/performance.md, "Process start and the optimiser").
    """

    def __init__(self, params: Iterable, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8):
        if not lr > 0:
            raise ValueError(f"lr must be positive, got {lr}")
        if not (0.0 <= betas[0] < 1.0 and 0.0 <= betas[1] < 1.0):
            raise ValueError(f"betas must be in [0, 1), got {betas}")
        self.defaults = dict(lr=lr, betas=tuple(betas), eps=eps,
                             beta1_power=_as(betas[0]), beta2_power=_as(betas[1]))
        params = list(params)
        groups = params if params and isinstance(params[0], dict) else [{"params": params}]
        self.param_groups: list[dict] = []
        for g in groups:
            group = {**self.defaults, **g, "params": list(g["params"])}
            if not group["params"]:
                raise ValueError("TFAdam got an empty parameter list")
            self.param_groups.append(group)
        self.state: dict = {}

    def zero_grad(self, set_to_none: bool = True) -> None:
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is None:
                    continue
                if set_to_none:
                    p.grad = None
                else:
                    p.grad.detach_()
                    p.grad.zero_()

    def state_dict(self) -> dict:
        """torch.optim's layout: ``state`` by parameter index, ``param_groups`` with the indices."""
        index: dict[int, int] = {}
        groups = []
        for group in self.param_groups:
            ids = []
            for p in group["params"]:
                index.setdefault(id(p), len(index))
                ids.append(index[id(p)])
            groups.append({**{k: v for k, v in group.items() if k != "params"}, "params": ids})
        state = {index[id(p)]: dict(st) for p, st in self.state.items() if id(p) in index}
        return {"state": state, "param_groups": groups}

    def load_state_dict(self, state_dict: dict) -> None:
        saved = state_dict["param_groups"]
        if len(saved) != len(self.param_groups) or any(
                len(a["params"]) != len(b["params"]) for a, b in zip(saved, self.param_groups)):
            raise ValueError("the optimizer state does not match this optimizer's parameter groups")
        state = {}
        for s_group, group in zip(saved, self.param_groups):
            for i, p in zip(s_group["params"], group["params"]):
                if i in state_dict["state"]:
                    state[p] = {k: v.to(device=p.device, dtype=p.dtype) if torch.is_tensor(v) else v
                                for k, v in state_dict["state"][i].items()}
            group.update({k: v for k, v in s_group.items() if k != "params"})
        self.state = state

    @torch.no_grad()
    def step(self, closure=None):  # noqa: D401
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            b1, b2 = group["betas"]
            for by_kind in _by_device_and_dtype(params).values():
                self._apply_adam(group, by_kind)
            if not params:
                continue      # nothing to update (a skipped step): the powers stay
            # the powers advance in float32, as TF's beta1_power * beta1_t
            group["beta1_power"] = _as(group["beta1_power"] * _as(b1))
            group["beta2_power"] = _as(group["beta2_power"] * _as(b2))
        return loss

    def _apply_adam(self, group: dict, params: list) -> None:
        """ApplyAdam on parameters of one device and dtype, as ``torch._foreach`` ops (one C++ loop
        per operation instead of a Python one per tensor; each is the elementwise operation TF's
        kernel applies, in the same order, so the bits are those of the per-tensor formula)."""
        dtype = params[0].dtype
        b1, b2 = group["betas"]
        one = torch.tensor(1.0, dtype=dtype)
        # alpha = lr * sqrt(1 - b2^t) / (1 - b1^t), each operation in the variable's dtype
        alpha = float(torch.tensor(group["lr"], dtype=dtype) * torch.sqrt(one - group["beta2_power"])
                      / (one - group["beta1_power"]))
        one_minus_b1, one_minus_b2 = _as(1.0 - _as(b1, dtype), dtype), _as(1.0 - _as(b2, dtype), dtype)
        for p in params:
            if p not in self.state:
                self.state[p] = {"m": torch.zeros_like(p, memory_format=torch.preserve_format),
                                 "v": torch.zeros_like(p, memory_format=torch.preserve_format)}
        grads = [p.grad for p in params]
        ms = [self.state[p]["m"] for p in params]
        vs = [self.state[p]["v"] for p in params]
        d = torch._foreach_sub(grads, ms)                   # m += (g - m) * (1 - b1)
        torch._foreach_mul_(d, one_minus_b1)
        torch._foreach_add_(ms, d)
        d = torch._foreach_mul(grads, grads)                # v += (g*g - v) * (1 - b2)
        torch._foreach_sub_(d, vs)
        torch._foreach_mul_(d, one_minus_b2)
        torch._foreach_add_(vs, d)
        den = torch._foreach_sqrt(vs)                       # w -= (m * alpha) / (sqrt(v) + eps)
        torch._foreach_add_(den, _as(group["eps"], dtype))
        d = torch._foreach_mul(ms, alpha)
        torch._foreach_div_(d, den)
        torch._foreach_sub_(params, d)


def _by_device_and_dtype(params: list) -> dict:
    groups: dict = {}
    for p in params:
        if p.grad.is_sparse:
            raise RuntimeError("TFAdam does not take sparse gradients")
        groups.setdefault((p.device, p.dtype), []).append(p)
    return groups


def build_optimizer(name: str, params: Iterable, lr: float) -> "TFAdam | torch.optim.Optimizer":
    """The optimiser a card's ``train.optimizer`` names (:data:`OPTIMIZERS`), at learning rate ``lr``."""
    if name == "tf_adam":
        return TFAdam(params, lr=lr)
    if name in ("torch_adam", "adam"):
        return torch.optim.Adam(params, lr=lr)
    if name == "momentum":
        return torch.optim.SGD(params, lr=lr, momentum=0.9)
    raise ValueError(f"unknown optimizer {name!r} (one of {', '.join(OPTIMIZERS)})")
