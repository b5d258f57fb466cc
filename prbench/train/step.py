"""One optimiser step's forward and backward pass (:func:`train_step`): the whole batch at once,
or in chunks whose gradients add up to the whole batch's (``train.accumulate``), with the random
state of every chunk replayed; and the seeding of every generator."""

from __future__ import annotations

import contextlib
import logging
import random
from typing import Callable

import numpy as np
import torch



log = logging.getLogger("prbench.train")


# -- one step ------------------------------------------------------------------------------------

def split_descriptors(desc: torch.Tensor, queries: int, positives: int, negatives: int):
    """``(B_q · (P + N + 2), D)`` descriptors stacked per tuple as ``[q, p_1..p_P, n_1..n_N, n*]``
    -> query (B, D), positives (B, P, D), negatives (B, N, D), other negative (B, D)."""
    t = desc.view(queries, 1 + positives + negatives + 1, desc.shape[-1])
    return t[:, 0], t[:, 1:1 + positives], t[:, 1 + positives:1 + positives + negatives], t[:, -1]


def _bn_buffers(model: torch.nn.Module) -> list[torch.Tensor]:
    return [b for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)
            for b in m.buffers()]


def _rng_snapshot(device: torch.device):
    cuda = torch.cuda.get_rng_state(device) if device.type == "cuda" else None
    return torch.get_rng_state(), cuda


def _rng_restore(snap, device: torch.device) -> None:
    torch.set_rng_state(snap[0])
    if snap[1] is not None:
        torch.cuda.set_rng_state(snap[1], device)


def train_step(model: torch.nn.Module, loss_fn: Callable, clouds: torch.Tensor, queries: int,
               positives: int, negatives: int, *, accumulate: int = 1,
               agree_finite: Callable[[bool], bool] = bool, no_sync: Callable | None = None
               ) -> torch.Tensor:
    """Forward and backward of one batch (the optimiser step is the caller's); the loss, detached.

    ``agree_finite(ok) -> bool`` decides, after the forward pass, whether to back-propagate (all
    ranks must agree under DDP); a non-finite loss is returned without a backward pass.
    ``accumulate`` > 1: the chunked two-pass scheme of the module docstring; ``no_sync``: DDP's
    context manager that defers the gradient all-reduce to the last chunk.
    """
    if accumulate <= 1:
        loss = loss_fn(*split_descriptors(model(clouds), queries, positives, negatives))
        if agree_finite(bool(torch.isfinite(loss.detach()).item())):
            loss.backward()
        return loss.detach()
    device = clouds.device
    chunks = [c for c in torch.tensor_split(torch.arange(len(clouds)), accumulate) if len(c)]
    plain = getattr(model, "module", model)
    snaps, parts = [], []
    with torch.no_grad():
        for c in chunks:
            snaps.append(_rng_snapshot(device))
            parts.append(plain(clouds[c]))
    end_state = _rng_snapshot(device)
    desc = torch.cat(parts).detach().requires_grad_(True)
    loss = loss_fn(*split_descriptors(desc, queries, positives, negatives))
    if not agree_finite(bool(torch.isfinite(loss.detach()).item())):
        return loss.detach()
    loss.backward()
    grad = desc.grad
    # the first pass already updated the running statistics (once per chunk): keep those
    saved = [b.detach().clone() for b in _bn_buffers(plain)]
    for k, c in enumerate(chunks):
        _rng_restore(snaps[k], device)
        last = k == len(chunks) - 1
        ctx = no_sync() if (no_sync is not None and not last) else contextlib.nullcontext()
        with ctx:
            model(clouds[c]).backward(grad[c])
    with torch.no_grad():
        for b, s in zip(_bn_buffers(plain), saved):
            b.copy_(s)
    _rng_restore(end_state, device)
    return loss.detach()



def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)




def validation_loss(model: torch.nn.Module, loss_fn: Callable, vs, vstore, recipe, seed: int,
                    device: torch.device) -> float | None:
    """The mean loss of ``model`` (eval mode, no rotation, the random states outside untouched) on
    the first ``recipe.validation_batches`` whole batches of ``vs`` in an order fixed by ``seed``:
    the same batches at every call, so the values of one run compare."""
    from ..data.tuples import epoch_batches, sample_tuple
    from ..embed import eval_mode

    r = recipe
    rng = np.random.default_rng([seed, 0x7A11D])
    losses = []
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices), eval_mode(model):
        for keys in epoch_batches(rng.permutation(len(vs)), r.queries_per_batch):
            if len(losses) >= r.validation_batches:
                break
            tuples = [sample_tuple(vs, int(k), r.positives, r.negatives, rng) for k in keys]
            if any(isinstance(t, str) for t in tuples):
                continue
            clouds = vstore.get(np.concatenate([t.indices() for t in tuples]))
            desc = model(clouds.to(device))
            losses.append(float(loss_fn(*split_descriptors(desc, len(tuples), r.positives, r.negatives))))
    return float(np.mean(losses)) if losses else None
