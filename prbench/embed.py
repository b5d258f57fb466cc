"""Batched descriptor extraction: clouds in, ``(n, D)`` float32 descriptors out.

The model runs in eval mode (BatchNorm with its running statistics, no dropout), so a descriptor
does not depend on which clouds share its batch: the official code's zero-cloud padding of the
last block has no effect and is not needed. Clouds are read by a torch ``DataLoader`` with worker
processes while the model runs.
"""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import torch

from .data.tuples import _FileClouds, default_workers
from .errors import PrbenchError
from .progress import progress_enabled

__all__ = ["embed", "embed_clouds", "resolve_device", "model_num_points", "eval_mode"]

log = logging.getLogger("prbench.embed")


def resolve_device(device: str | torch.device | None = None) -> torch.device:
    """``None`` or ``"auto"``: CUDA when present, else the CPU; otherwise the device named.

    A CUDA device on a machine without one is an error that says so.
    """
    if device is None or str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise PrbenchError(f"--device {device!r} is not a device: {e}",
                           hint="use auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise PrbenchError(f"--device {device} asked for CUDA, but torch sees no CUDA device "
                           f"(torch {torch.__version__})", hint="use --device cpu, or install a CUDA build of torch")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise PrbenchError(f"--device {device}: only {torch.cuda.device_count()} CUDA device(s) present")
    return dev


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return getattr(model, "module", model)


def model_num_points(model: torch.nn.Module, default: int = 4096) -> int:
    """Points per cloud the model was built for (``num_points``, or its card's ``model.num_points``)."""
    m = _unwrap(model)
    n = getattr(m, "num_points", None)
    if n is None:
        card = getattr(m, "card", None)
        data = getattr(card, "data", card)
        if isinstance(data, dict):
            n = (data.get("model") or {}).get("num_points")
    return int(n) if n else default


def _model_device(model: torch.nn.Module) -> torch.device | None:
    for p in model.parameters():
        return p.device
    return None


@contextlib.contextmanager
def eval_mode(model: torch.nn.Module) -> Iterator[torch.nn.Module]:
    """The model in eval mode without gradients, its training flag restored afterwards."""
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            yield model
    finally:
        model.train(was_training)


def _run(model: torch.nn.Module, batches, total: int, device: torch.device, progress: bool,
         desc: str) -> np.ndarray:
    from tqdm.auto import tqdm

    out: np.ndarray | None = None
    done = 0
    with eval_mode(model), tqdm(total=total, desc=desc, unit="cloud", leave=False,
                                disable=not progress_enabled(progress)) as bar:
        for clouds in batches:
            d = model(clouds.to(device, non_blocking=True)).float().cpu().numpy()
            if out is None:
                out = np.empty((total, d.shape[1]), dtype=np.float32)
            out[done:done + len(d)] = d
            done += len(d)
            bar.update(len(d))
    if out is None:
        dim = getattr(_unwrap(model), "embed_dim", 0)
        return np.empty((0, int(dim)), dtype=np.float32)
    return out


def embed(model: torch.nn.Module, data_root: str | os.PathLike, files: Sequence[str], *,
          batch_size: int, device: str | torch.device | None = None, progress: bool = True,
          workers: int | None = None) -> np.ndarray:
    """Descriptors of the submaps ``files`` (paths relative to ``data_root``), ``(n, D)`` float32.

    ``device``: ``None``/``"auto"`` keeps the model where its parameters are, or picks CUDA when
    present for a model without parameters; a named device moves the model there.
    """
    if batch_size < 1:
        raise PrbenchError(f"eval.batch_size must be at least 1, got {batch_size}")
    dev = _target_device(model, device)
    model.to(dev)
    root = Path(data_root)
    dataset = _FileClouds([root / f for f in files], model_num_points(model))
    workers = default_workers() if workers is None else workers
    # its own generator: a DataLoader draws its base seed from the global RNG otherwise, and
    # whether it runs (a cache miss) would shift the training's dropout stream (issue 11)
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False,
                                         num_workers=workers if len(dataset) > batch_size else 0,
                                         pin_memory=dev.type == "cuda", generator=torch.Generator())
    return _run(model, loader, len(dataset), dev, progress, "embedding")


def embed_clouds(model: torch.nn.Module, clouds: Any, *, batch_size: int,
                 device: str | torch.device | None = None, progress: bool = False,
                 indices: np.ndarray | None = None) -> np.ndarray:
    """Descriptors of clouds already in memory: a ``(n, N, 3)`` tensor or a
    :class:`~prbench.data.tuples.CloudStore` (optionally only its ``indices``)."""
    dev = _target_device(model, device)
    if isinstance(clouds, np.ndarray):
        clouds = torch.from_numpy(clouds)
    if isinstance(clouds, torch.Tensor):
        n = len(clouds) if indices is None else len(indices)

        def get(lo: int, hi: int) -> torch.Tensor:
            return clouds[lo:hi] if indices is None else clouds[torch.as_tensor(indices[lo:hi])]
    else:
        idx = np.arange(len(clouds)) if indices is None else np.asarray(indices)
        n = len(idx)

        def get(lo: int, hi: int) -> torch.Tensor:
            return clouds.get(idx[lo:hi])
    batches = (get(lo, min(lo + batch_size, n)) for lo in range(0, n, batch_size))
    return _run(model, batches, n, dev, progress, "embedding")


def _target_device(model: torch.nn.Module, device: str | torch.device | None) -> torch.device:
    if device is None or str(device) == "auto":
        current = _model_device(model)
        return current if current is not None else resolve_device(None)
    return resolve_device(device)
