"""One training engine for every method, loss and protocol.

:func:`train` runs a method card's recipe (reference §6) on a training set:

* **Batches.** Each epoch visits the training queries in an order drawn from (seed, epoch) in
  groups of ``train.queries_per_batch`` (B_q); each query gets P positives, N negatives and one
  other negative (:mod:`prbench.data.tuples`). A batch with a faulty tuple (fewer than P
  positives, fewer than N negatives, no n*) is skipped whole and counted, as the official code
  does. Negatives come from the card's miner (:mod:`prbench.mining`), rotation about z from
  ``train.rotation``.
* **Optimiser and schedules.** Adam (or ``momentum``: SGD with momentum 0.9) at ``train.lr``;
  ``lr = max(lr · factor^(epoch // every), floor)`` per epoch (the TF code's 0.9 every 5 epochs,
  floored at 1e-5); BatchNorm decay ``min(clip, 1 − init · rate^floor(step · B_q / step_size))``
  set through ``model.set_bn_decay`` before every step, with step = optimiser steps taken. The
  batch norms outside that schedule keep their library decay (loupe NetVLAD 0.999) unless
  ``train.bn_decay.unscheduled`` sets one: a run of a few hundred steps (the reduced profiles)
  would otherwise evaluate with running averages still near their initial values.
* **Gradient accumulation** (``train.accumulate: k``, default 1). The ``B_q · (P + N + 2)`` clouds of
  a step are split into k chunks of consecutive clouds so that only one chunk's activations are in
  memory at a time: a first pass computes every descriptor without gradients, the loss and its
  gradient with respect to the descriptors are computed on the whole batch, then each chunk is
  recomputed with gradients (same random state) and back-propagated with its part of that
  gradient. The loss and the gradient are exactly those of the full batch *for a network whose
  BatchNorm layers normalise each chunk on its own*: with k > 1, training-mode BatchNorm uses the
  statistics of one chunk (about 1/k of the clouds) instead of the whole batch, and its running
  statistics receive k exponential-average updates per step (one per chunk) instead of one. For
  k = 1 nothing changes. Costs about one extra forward pass per step.
* **Validation loss** on ``test_queries_baseline`` (``validation_set``) every
  ``train.validation.every`` steps and at each epoch's end, on the same ``train.validation.batches``
  batches each time, model in eval mode. It is reported only: the checkpoint used afterwards is
  always the last one, never one selected on held-out data.
* **Devices.** CUDA when present, else the CPU (``device`` forces one). Under ``torchrun`` (or in
  a process group the caller initialised) the model is wrapped in DistributedDataParallel (gloo on
  CPU, NCCL on CUDA): rank r takes batches r, r + W, ... of the epoch, so one step consumes
  W · B_q tuples (the effective batch grows with the world size W); a batch skipped on one rank is
  skipped on all; each rank's BatchNorm normalises its own clouds, and the running statistics of
  rank 0 are broadcast before every step, every mining refresh and every checkpoint (DDP's
  ``broadcast_buffers``, done by the engine so the chunked path gets it too), so the replicas stay
  identical; a checkpoint records each replica's weight digest.
* **Determinism.** Seeded (python, numpy, torch); on the CPU the same seed on the same machine
  gives the same weights, and a resumed run gives bit for bit the weights of an uninterrupted one.
* **Checkpoints** (``out_dir/checkpoints/step-*.ckpt``) at every epoch's end, every
  ``checkpoint_minutes`` and on SIGINT/SIGTERM, written atomically (temporary file, fsync, rename)
  with a SHA-256 of their content; the last two are kept. They hold the model, optimiser,
  scheduler, miner cache, sampler and every RNG state, the step, epoch and in-epoch position, the
  history, the resolved card and the training data's hash. A truncated or corrupt checkpoint is
  reported, set aside (``*.corrupt``) and the previous one used. A NaN or infinite loss stops the
  run with :class:`TrainingDiverged` before the weights are touched; the checkpoints already
  written stay as they are.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import os
import random
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from . import __version__
from .cards import Card
from .data.tuples import (CloudStore, QueryTuple, epoch_batches, epoch_order, progress_enabled,
                          random_angles, rotate_z, sample_tuple)
from .embed import embed_clouds, eval_mode, resolve_device
from .errors import CardError, PrbenchError
from .io import atomic_save, atomic_write_json, stable_hash
from .losses import build_loss, loss_parameters
from .mining import build_miner, miner_parameters

__all__ = [
    "train", "TrainResult", "Recipe", "load_checkpoint", "read_checkpoint", "save_checkpoint",
    "latest_checkpoint", "learning_rate", "bn_decay", "TrainingDiverged", "TrainingInterrupted",
    "CheckpointError", "CHECKPOINT_FORMAT", "train_step", "split_descriptors", "model_hash",
    "weights_digest", "initial_model", "calibrate_batch_norms", "CURVE_STEPS",
]

log = logging.getLogger("prbench.train")

#: bump when the checkpoint layout changes; older checkpoints are then refused
CHECKPOINT_FORMAT = 1
_MAGIC = b"PRBENCH-CHECKPOINT\n"
_KEEP = 2
#: the training curve (history.json "curve"): the mean loss of each block of this many steps
CURVE_STEPS = 32


class CheckpointError(PrbenchError):
    """A checkpoint that cannot be used: corrupt, truncated, another format or another card."""


class TrainingDiverged(PrbenchError):
    """The training loss became NaN or infinite."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; a checkpoint was saved first."""

    def __init__(self, signum: int, checkpoint: Path | None):
        self.signum = signum
        self.checkpoint = checkpoint
        super().__init__(f"interrupted by {signal.Signals(signum).name}; checkpoint {checkpoint}")


# -- the recipe ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Recipe:
    """The training section of a resolved method card, checked."""

    queries_per_batch: int
    positives: int
    negatives: int
    epochs: int
    optimizer: str
    lr: float
    lr_every: int
    lr_factor: float
    lr_floor: float
    bn_init: float
    bn_rate: float
    bn_step: int
    bn_clip: float
    rotation: bool
    mining: dict
    accumulate: int = 1
    max_queries_per_epoch: int = 0
    validation_every: int = 0
    validation_batches: int = 5
    num_points: int = 4096
    eval_batch_size: int = 16
    bn_unscheduled: float | None = None

    @property
    def clouds_per_tuple(self) -> int:
        return 1 + self.positives + self.negatives + 1

    @classmethod
    def from_card(cls, card: Card) -> "Recipe":
        where = f"method card {card.name!r} ({card.path})"

        def get(key: str, kind: type | tuple, default: Any = ..., low: float | None = None,
                above: float | None = None, high: float | None = None) -> Any:
            v = card.get(key, default)
            if v is ...:
                raise CardError(f"{where} has no {key}", hint="add it to the card or to methods/_base.yaml")
            kinds = kind if isinstance(kind, tuple) else (kind,)
            if not isinstance(v, kinds) or (isinstance(v, bool) and bool not in kinds):
                names = " or ".join(k.__name__ for k in kinds)
                raise CardError(f"{where}: {key} must be {names}, got {v!r}")
            if low is not None and v < low:
                raise CardError(f"{where}: {key} must be at least {low}, got {v!r}")
            if above is not None and not v > above:
                raise CardError(f"{where}: {key} must be greater than {above}, got {v!r}")
            if high is not None and v > high:
                raise CardError(f"{where}: {key} must be at most {high}, got {v!r}")
            return v

        num = (int, float)
        other = get("train.other_negative", (int, bool), 1)
        if int(other) != 1:
            raise CardError(f"{where}: train.other_negative must be 1 (each tuple has one other "
                            f"negative n*, as in the official code), got {other!r}")
        optimizer = str(get("train.optimizer", str, "adam")).lower()
        if optimizer not in ("adam", "momentum"):
            raise CardError(f"{where}: train.optimizer must be adam or momentum, got {optimizer!r}")
        mining = get("train.mining", dict)
        if "name" not in mining:
            raise CardError(f"{where}: train.mining has no name", hint="latent_knn or none")
        r = cls(
            queries_per_batch=get("train.queries_per_batch", int, low=1),
            positives=get("train.positives", int, low=1),
            negatives=get("train.negatives", int, low=1),
            epochs=get("train.epochs", int, low=1),
            optimizer=optimizer,
            lr=float(get("train.lr", num, above=0)),
            lr_every=get("train.lr_decay.every", int, low=1),
            lr_factor=float(get("train.lr_decay.factor", num, above=0)),
            lr_floor=float(get("train.lr_decay.floor", num, low=0)),
            bn_init=float(get("train.bn_decay.init", num, low=0, high=1)),
            bn_rate=float(get("train.bn_decay.rate", num, above=0)),
            bn_step=get("train.bn_decay.step", int, low=1),
            bn_clip=float(get("train.bn_decay.clip", num, low=0, high=1)),
            rotation=bool(get("train.rotation", bool, False)),
            mining=dict(mining),
            accumulate=get("train.accumulate", int, 1, low=1),
            max_queries_per_epoch=get("train.max_queries_per_epoch", int, 0, low=0),
            validation_every=get("train.validation.every", int, 0, low=0),
            validation_batches=get("train.validation.batches", int, 5, low=0),
            num_points=get("model.num_points", int, 4096, low=1),
            eval_batch_size=get("eval.batch_size", int, 16, low=1),
            bn_unscheduled=_optional_fraction(card.get("train.bn_decay.unscheduled"), where),
        )
        clouds = r.queries_per_batch * r.clouds_per_tuple
        if r.accumulate > clouds:
            raise CardError(f"{where}: train.accumulate ({r.accumulate}) exceeds the clouds per step ({clouds})")
        return r


def card_loss(card: Card) -> Callable:
    """The loss of a card's ``loss:`` section (its parameters checked; the ones this loss does
    not use, e.g. HPHN's second margin, are left out)."""
    section = card.get("loss")
    if isinstance(section, str):
        return build_loss(section)
    if not isinstance(section, dict) or "name" not in section:
        raise CardError(f"method card {card.name!r} ({card.path}) has no loss.name")
    params = {k: v for k, v in section.items() if k != "name"}
    accepted = loss_parameters(section["name"])
    unused = sorted(set(params) - set(accepted))
    if unused:
        log.debug("loss %s does not use %s", section["name"], ", ".join(unused))
    return build_loss(section["name"], **{k: v for k, v in params.items() if k in accepted})


def check_card(card: Card) -> Recipe:
    """Every value of a card's training recipe, loss and miner checked, without data or a model:
    what ``prbench run``/``train``/``tables`` call before any work starts."""
    recipe = Recipe.from_card(card)
    card_loss(card)
    mining = dict(recipe.mining)
    name = mining.pop("name")
    if isinstance(name, str):
        accepted = miner_parameters(name)
        mining = {k: v for k, v in mining.items() if k in accepted}
    build_miner(name, **mining)
    return recipe


def _optional_fraction(v: Any, where: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= float(v) < 1.0:
        raise CardError(f"{where}: train.bn_decay.unscheduled must be null or a decay in [0, 1), got {v!r}")
    return float(v)


def learning_rate(recipe: Recipe, epoch: int) -> float:
    """``max(lr · factor^(epoch // every), floor)`` (the TF ``get_learning_rate``)."""
    return max(recipe.lr * recipe.lr_factor ** (epoch // recipe.lr_every), recipe.lr_floor)


def bn_decay(recipe: Recipe, step: int) -> float:
    """``min(clip, 1 − init · rate^floor(step · B_q / step_size))`` (the TF ``get_bn_decay``)."""
    exponent = (step * recipe.queries_per_batch) // recipe.bn_step
    return min(recipe.bn_clip, 1.0 - recipe.bn_init * recipe.bn_rate ** exponent)


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 of a model's parameters and buffers (names, dtypes, shapes and bytes)."""
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def model_hash(card_data: dict) -> str:
    """Hash of the resolved card's model section: what a checkpoint's weights fit."""
    return stable_hash(card_data.get("model", {}), length=16)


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


# -- checkpoints ---------------------------------------------------------------------------------

def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` atomically with a header holding the format and a SHA-256 of the body."""
    buf = io.BytesIO()
    torch.save(payload, buf)
    blob = buf.getbuffer()
    header = _MAGIC + f"{CHECKPOINT_FORMAT} {len(blob)} {hashlib.sha256(blob).hexdigest()}\n".encode()

    def write(f) -> None:
        f.write(header)
        f.write(blob)

    atomic_save(path, write)
    return Path(path)


def read_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict:
    """A checkpoint's payload, verified (format, length, SHA-256) and loaded without executing
    code (``torch.load(weights_only=True)``); :class:`CheckpointError` says what is wrong."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path}: {e.strerror or e}") from None
    if not data.startswith(_MAGIC):
        raise CheckpointError(f"{path} is not a prbench checkpoint (no header)",
                              hint="prbench writes checkpoints under <out>/checkpoints/step-*.ckpt")
    end = data.find(b"\n", len(_MAGIC))
    try:
        fmt, length, digest = data[len(_MAGIC):end].decode("ascii").split()
        fmt_i, length_i = int(fmt), int(length)
    except (ValueError, UnicodeDecodeError):
        raise CheckpointError(f"{path}: damaged checkpoint header") from None
    if fmt_i != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} has checkpoint format {fmt_i}; this prbench ({__version__}) "
                              f"reads format {CHECKPOINT_FORMAT}",
                              hint="retrain with this version, or use the prbench that wrote it")
    body = memoryview(data)[end + 1:]
    if len(body) != length_i:
        raise CheckpointError(f"{path} is truncated: {len(body)} of {length_i} bytes",
                              hint="the previous checkpoint is used when there is one")
    if hashlib.sha256(body).hexdigest() != digest:
        raise CheckpointError(f"{path} is corrupt: its SHA-256 does not match its header")
    try:
        return torch.load(io.BytesIO(body), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise CheckpointError(f"{path} cannot be loaded: {type(e).__name__}: {e}") from None


def _checkpoint_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("step-*.ckpt"), key=lambda p: p.name, reverse=True)


def latest_checkpoint(folder: str | os.PathLike, map_location: Any = "cpu",
                      set_aside: bool = True) -> tuple[Path, dict] | None:
    """The newest readable checkpoint in ``folder`` and its payload; unreadable newer ones are
    reported (warning) and renamed ``*.corrupt`` (when ``set_aside``). None if there is none."""
    folder = Path(folder)
    for path in _checkpoint_files(folder):
        try:
            return path, read_checkpoint(path, map_location)
        except CheckpointError as e:
            log.warning("skipping checkpoint: %s", e.message)
            if set_aside:
                with contextlib.suppress(OSError):
                    path.rename(path.with_suffix(".corrupt"))
    return None


def _card_from_payload(state: dict) -> Card:
    return Card("method", state["card_name"], Path(state.get("card_path", "")), state["card"],
                state.get("profile"), list(state.get("overrides", [])))


def _build_model(card: Card) -> torch.nn.Module:
    from .models import build_model

    return build_model(card)


def initial_model(card: Card, seed: int = 0) -> torch.nn.Module:
    """The network a run of ``card`` with ``seed`` starts from, before its first step (the same
    weights and running statistics as the engine's), in eval mode: the untrained baseline of the
    learning table. The global random states are left as they were."""
    with torch.random.fork_rng(devices=[]):
        py, npstate = random.getstate(), np.random.get_state()
        try:
            _seed_everything(seed)
            model = _build_model(card)
        finally:
            random.setstate(py)
            np.random.set_state(npstate)
    return model.eval()


@torch.no_grad()
def calibrate_batch_norms(model: torch.nn.Module, batches) -> torch.nn.Module:
    """Set every batch norm's running statistics to the average of its batch statistics over
    ``batches`` (clouds ``(B, N, 3)``; training-mode forward passes, no gradient, no step), then
    return the model in eval mode. Applied to :func:`initial_model`, it gives the untrained
    network as a batch-normalised network is used: normalised with the statistics of the data,
    which is what a training step's forward pass sees (batch statistics), not the initial
    running averages (0 and 1: batch norm as an identity)."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in bns]
    model.train()
    try:
        for k, clouds in enumerate(batches):
            for m in bns:
                m.momentum = 1.0 / (k + 1)          # the running average of k + 1 batches
            model(clouds)
    finally:
        for m, mom in zip(bns, saved):
            m.momentum = mom
    return model.eval()


def load_checkpoint(path: str | os.PathLike, card: Card | None = None, *,
                    map_location: Any = "cpu") -> tuple[torch.nn.Module, dict]:
    """The model of a checkpoint (eval mode) and the checkpoint's payload.

    ``path``: a checkpoint file, or a run folder / its ``checkpoints`` folder (newest readable
    checkpoint). With ``card``, a checkpoint whose model section differs is refused; without, the
    model is built from the card stored in the checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = latest_checkpoint(folder, map_location, set_aside=False)
        if found is None:
            raise CheckpointError(f"no readable checkpoint in {folder}")
        path, state = found
    else:
        state = read_checkpoint(path, map_location)
    if card is not None:
        want = model_hash(card.data)
        if state.get("model_hash") != want:
            raise CheckpointError(
                f"{path} was trained with another model configuration than method card "
                f"{card.name!r} (profile {card.profile}): model hash {state.get('model_hash')} != {want}",
                hint="pass the card (profile, --set) the checkpoint was trained with, or card=None")
    model = _build_model(card if card is not None else _card_from_payload(state))
    model.load_state_dict(state["model"])
    model.to(map_location if isinstance(map_location, (str, torch.device)) else "cpu")
    model.eval()
    return model, state


# -- signals and processes -------------------------------------------------------------------------

class _Signals:
    """SIGINT/SIGTERM set a flag the loop checks between steps; a second one aborts at once."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_Signals":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum
        log.warning("%s: finishing this step and saving a checkpoint (again to abort without saving)",
                    signal.Signals(signum).name)

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class _Dist:
    """The process group, when there is one (torchrun, or initialised by the caller)."""

    def __init__(self, device_pref: Any) -> None:
        import torch.distributed as dist

        self.dist = dist
        self.owns = False
        env_world = int(os.environ.get("WORLD_SIZE", "1"))
        if dist.is_available() and not dist.is_initialized() and env_world > 1:
            cuda = torch.cuda.is_available() and str(device_pref or "auto") != "cpu"
            dist.init_process_group("nccl" if cuda else "gloo")
            self.owns = True
        self.enabled = dist.is_available() and dist.is_initialized()
        self.world = dist.get_world_size() if self.enabled else 1
        self.rank = dist.get_rank() if self.enabled else 0
        self.local_rank = int(os.environ.get("LOCAL_RANK", self.rank)) if self.enabled else 0

    def device(self, pref: Any) -> torch.device:
        dev = resolve_device(pref)
        if self.enabled and dev.type == "cuda" and dev.index is None:
            dev = torch.device("cuda", self.local_rank % torch.cuda.device_count())
        return dev

    def sum(self, values: Sequence[float], device: torch.device) -> list[float]:
        if not self.enabled:
            return [float(v) for v in values]
        dev = device if self.dist.get_backend() == "nccl" else torch.device("cpu")
        t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=dev)
        self.dist.all_reduce(t)
        return t.cpu().tolist()

    def gather_objects(self, obj: Any) -> list[Any]:
        if not self.enabled:
            return [obj]
        out: list[Any] = [None] * self.world
        self.dist.all_gather_object(out, obj)
        return out

    def gather_rows(self, rows: np.ndarray, total: int) -> np.ndarray:
        """Concatenate each rank's block of rows (rank order)."""
        if not self.enabled:
            return rows
        parts = self.gather_objects(rows)
        out = np.concatenate(parts)
        assert len(out) == total
        return out

    def broadcast_buffers(self, model: torch.nn.Module) -> None:
        """Every rank takes rank 0's buffers (BatchNorm running statistics), one collective per dtype."""
        if not self.enabled:
            return
        from torch._utils import _flatten_dense_tensors, _unflatten_dense_tensors

        groups: dict = {}
        for b in model.buffers():
            groups.setdefault(b.dtype, []).append(b)
        for bufs in groups.values():
            flat = _flatten_dense_tensors([b.detach() for b in bufs])
            self.dist.broadcast(flat, src=0)
            with torch.no_grad():
                for b, v in zip(bufs, _unflatten_dense_tensors(flat, bufs)):
                    b.copy_(v)

    def close(self) -> None:
        if self.owns and self.dist.is_initialized():
            self.dist.destroy_process_group()


# -- the engine ----------------------------------------------------------------------------------

@dataclass
class TrainResult:
    """What :func:`train` returns: the trained model (eval mode), the final checkpoint, the
    per-epoch history and the number of optimiser steps taken."""

    model: torch.nn.Module
    checkpoint: Path | None
    history: list[dict]
    steps: int
    complete: bool = True
    validation: list[dict] = field(default_factory=list)


def _new_epoch_stats() -> dict:
    return {"loss_sum": 0.0, "steps": 0, "skipped_batches": 0, "faulty_tuples": {}, "clouds": 0,
            "data_seconds": 0.0, "model_seconds": 0.0, "mining_seconds": 0.0, "validation_seconds": 0.0,
            "seconds": 0.0, "mining_refreshes": 0}


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _rng_states(device: torch.device, sampler: np.random.Generator) -> dict:
    mt = np.random.get_state()
    return {
        "python": random.getstate(),
        "numpy": [mt[0], torch.from_numpy(np.asarray(mt[1]).astype(np.int64)), int(mt[2]), int(mt[3]),
                  float(mt[4])],
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
        "sampler": sampler.bit_generator.state,
    }


def _set_rng_states(states: dict, device: torch.device, sampler: np.random.Generator) -> None:
    random.setstate(_as_tuple(states["python"]))
    n = states["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    torch.set_rng_state(states["torch"])
    if states.get("cuda") is not None and device.type == "cuda":
        torch.cuda.set_rng_state(states["cuda"], device)
    sampler.bit_generator.state = states["sampler"]


def _as_tuple(x: Any) -> Any:
    return tuple(_as_tuple(v) for v in x) if isinstance(x, (list, tuple)) else x


class _EpochSchedule:
    """The TF learning-rate schedule, set at the start of each epoch (see :func:`learning_rate`)."""

    def __init__(self, optimizer: torch.optim.Optimizer, recipe: Recipe):
        self.optimizer = optimizer
        self.recipe = recipe
        self.epoch = 0
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(self.recipe, self.epoch)

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "lr": learning_rate(self.recipe, self.epoch)}

    def load_state_dict(self, state: dict) -> None:
        self.set_epoch(state["epoch"])


class _Engine:
    def __init__(self, card: Card, training_set, data_root, out_dir, *, validation_set, device,
                 seed, resume, progress, checkpoint_minutes, max_steps, loss):
        self.card = card
        self.recipe = Recipe.from_card(card)
        self.ts = training_set
        self.vs = validation_set
        self.data_root = Path(data_root)
        self.out_dir = Path(out_dir)
        self.ckpt_dir = self.out_dir / "checkpoints"
        self.seed = int(seed)
        self.resume = resume
        self.progress = progress
        self.checkpoint_seconds = float(checkpoint_minutes) * 60.0
        self.max_steps = max_steps
        self.dist = _Dist(device)
        self.device = self.dist.device(device)
        self.rank0 = self.dist.rank == 0
        self.loss_fn = self._loss(loss)
        mining = dict(self.recipe.mining)
        name = mining.pop("name")
        if isinstance(name, str):
            accepted = miner_parameters(name)
            mining = {k: v for k, v in mining.items() if k in accepted}
        self.miner = build_miner(name, **mining)
        self.card_hash = stable_hash(card.data, length=16)
        self.data_hash = str(getattr(training_set, "data_hash", ""))
        if len(training_set) < self.recipe.queries_per_batch * self.dist.world:
            raise PrbenchError(f"the training set has {len(training_set)} queries, fewer than one batch "
                               f"({self.recipe.queries_per_batch} per rank x {self.dist.world} ranks)")

    def _loss(self, loss: Any) -> Callable:
        return build_loss(loss) if loss is not None else card_loss(self.card)

    # -- setup --------------------------------------------------------------------------------
    def release_model(self) -> None:
        """Drop the DDP wrapper before the process group goes. The wrapper's reducer holds a
        reference to the group; freed last, the group's destructor runs inside the reducer's
        deallocation, which keeps the GIL while it joins gloo's worker threads, and a worker still
        freeing a finished allreduce's tensors needs the GIL: a deadlock (about one run in two of
        ``tests/test_train_engine.py::test_two_process_gloo_ddp_via_torchrun`` hung at exit).
        Freed first, the group survives it, and ``destroy_process_group`` then frees the group."""
        import gc

        if getattr(self, "model", None) is not None and self.model is not getattr(self, "raw_model", None):
            self.model = getattr(self, "raw_model", None)
            gc.collect()

    def setup(self) -> None:
        r = self.recipe
        _seed_everything(self.seed)
        self.sampler = np.random.default_rng([self.seed, 0x5A3D1E, self.dist.rank])
        self.raw_model = _build_model(self.card).to(self.device)   # initial_model() builds the same
        self.raw_model.train()
        if r.bn_unscheduled is not None:
            # a reduced profile's short run: the batch norms the TF code leaves at a library decay
            # (loupe NetVLAD 0.999) would keep running averages far from the weights they serve
            bns = self.raw_model.batch_norms(scheduled=False) if hasattr(self.raw_model, "batch_norms") else []
            for m in bns:
                m.momentum = 1.0 - r.bn_unscheduled
        if self.dist.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [self.device.index] if self.device.type == "cuda" else None
            # buffers are broadcast by the engine at the start of every step (both the plain and
            # the chunked path) and before every checkpoint, so the replicas stay identical
            self.model = DDP(self.raw_model, device_ids=ids, broadcast_buffers=False)
        else:
            self.model = self.raw_model
        params = [p for p in self.raw_model.parameters() if p.requires_grad]
        if r.optimizer == "adam":
            self.optimizer = torch.optim.Adam(params, lr=r.lr)
        else:
            self.optimizer = torch.optim.SGD(params, lr=r.lr, momentum=0.9)
        self.scheduler = _EpochSchedule(self.optimizer, r)
        self.epoch, self.iteration, self.step = 0, 0, 0
        self.history: list[dict] = []
        self.validation: list[dict] = []
        self.curve: list[dict] = []          # mean training loss every CURVE_STEPS steps
        self.curve_acc = [0.0, 0]
        self.stats = _new_epoch_stats()
        self.complete = False
        self.last_checkpoint: Path | None = None
        self.last_checkpoint_step = -1
        self.last_checkpoint_complete = False

    def restore(self) -> bool:
        """Load the newest good checkpoint of out_dir; True if there was one."""
        if not self.ckpt_dir.is_dir():
            return False
        if not self.resume:
            old = _checkpoint_files(self.ckpt_dir)
            if old and self.rank0:
                log.warning("--no-resume: removing %d checkpoint(s) in %s", len(old), self.ckpt_dir)
                for p in old:
                    p.unlink()
            if self.dist.enabled:
                self.dist.sum([0], self.device)  # wait for rank 0
            return False
        found = latest_checkpoint(self.ckpt_dir, map_location="cpu", set_aside=self.rank0)
        if self.dist.enabled:
            self.dist.sum([0], self.device)
        if found is None:
            return False
        path, state = found
        if state.get("card_hash") != self.card_hash:
            raise CheckpointError(
                f"{path} belongs to a run with another card than {self.card.name!r} "
                f"(profile {self.card.profile}, overrides {self.card.overrides})",
                hint=f"use another output folder, or --no-resume to start {self.out_dir} afresh")
        if state.get("data_hash") != self.data_hash:
            raise CheckpointError(f"{path} was trained on other training data (hash "
                                  f"{state.get('data_hash')} != {self.data_hash})",
                                  hint="use another output folder, or --no-resume")
        if int(state.get("seed", self.seed)) != self.seed:
            raise CheckpointError(f"{path} was trained with seed {state.get('seed')}, not {self.seed}",
                                  hint="use the same --seed, another output folder, or --no-resume")
        self.raw_model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.miner.load_state_dict(state["miner"]) if hasattr(self.miner, "load_state_dict") else None
        self.epoch, self.iteration, self.step = state["epoch"], state["iteration"], state["step"]
        self.history = list(state["history"])
        self.validation = list(state.get("validation", []))
        self.curve = list(state.get("curve", []))
        self.curve_acc = list(state.get("curve_acc", [0.0, 0]))
        self.stats = dict(state["epoch_stats"])
        self.complete = bool(state.get("complete"))
        rng = state["rng"]
        if len(rng) == self.dist.world:
            _set_rng_states(rng[self.dist.rank], self.device, self.sampler)
        else:
            log.warning("%s was written by %d process(es), this run has %d: continuing with fresh "
                        "random states (not bit for bit the uninterrupted run)", path, len(rng), self.dist.world)
            self.sampler = np.random.default_rng([self.seed, 0x5A3D1E, self.dist.rank, self.step])
        self.last_checkpoint = path
        self.last_checkpoint_step = self.step
        self.last_checkpoint_complete = self.complete
        if self.rank0:
            log.info("resuming from %s (epoch %d, iteration %d, step %d)", path.name, self.epoch,
                     self.iteration, self.step)
        return True

    # -- checkpoints ----------------------------------------------------------------------------
    def checkpoint(self) -> Path:
        self.dist.broadcast_buffers(self.raw_model)
        rng = self.dist.gather_objects(_rng_states(self.device, self.sampler))
        # every rank's weights must be the same under DDP: record each replica's digest
        digests = self.dist.gather_objects(weights_digest(self.raw_model))
        path = self.ckpt_dir / f"step-{self.step:09d}.ckpt"
        if self.rank0:
            payload = {
                "format": CHECKPOINT_FORMAT, "prbench_version": __version__,
                "card": self.card.data, "card_name": self.card.name, "card_path": str(self.card.path),
                "profile": self.card.profile, "overrides": list(self.card.overrides),
                "card_hash": self.card_hash, "model_hash": model_hash(self.card.data),
                "data_hash": self.data_hash, "seed": self.seed, "world_size": self.dist.world,
                "model": self.raw_model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "miner": self.miner.state_dict() if hasattr(self.miner, "state_dict") else {},
                "epoch": self.epoch, "iteration": self.iteration, "step": self.step,
                "history": self.history, "validation": self.validation, "epoch_stats": self.stats,
                "curve": self.curve, "curve_acc": self.curve_acc,
                "complete": self.complete, "rng": rng, "replica_digests": digests, "saved_at": time.time(),
            }
            save_checkpoint(path, payload)
            for old in _checkpoint_files(self.ckpt_dir)[_KEEP:]:
                with contextlib.suppress(OSError):
                    old.unlink()
            atomic_write_json(self.out_dir / "history.json",
                              {"card": self.card.name, "profile": self.card.profile, "step": self.step,
                               "complete": self.complete, "epochs": self.history,
                               "validation": self.validation, "curve": self.curve,
                               "curve_steps": CURVE_STEPS})
        if self.dist.enabled:
            self.dist.sum([0], self.device)  # nobody runs ahead of a checkpoint being written
        self.last_checkpoint = path
        self.last_checkpoint_step = self.step
        self.last_checkpoint_complete = self.complete
        self.last_checkpoint_time = time.monotonic()
        return path

    # -- data -----------------------------------------------------------------------------------
    def load_clouds(self) -> None:
        r = self.recipe
        t0 = time.perf_counter()
        self.store = CloudStore(self.data_root, self.ts.files, r.num_points, progress=self.progress and self.rank0,
                                desc="loading training clouds")
        self.vstore = None
        if self.vs is not None and len(self.vs) >= r.queries_per_batch and r.validation_batches > 0:
            self.vstore = CloudStore(self.data_root, self.vs.files, r.num_points, preload=False)
        if self.rank0:
            log.info("%d training clouds (%d points, %.0f MB) in %.1f s", len(self.store), r.num_points,
                     self.store.nbytes / 1e6, time.perf_counter() - t0)

    def sample_batch(self, keys: np.ndarray) -> list[QueryTuple] | str:
        r = self.recipe
        qdesc = None
        if self.miner.active:
            qdesc = embed_clouds(self.raw_model, self.store, batch_size=r.eval_batch_size,
                                 device=self.device, indices=keys)
        tuples = []
        for j, k in enumerate(keys):
            k = int(k)
            if len(self.ts.positives(k)) < r.positives:
                return "few_positives"
            negs = self.miner.negatives(self.ts, k, None if qdesc is None else qdesc[j], r.negatives,
                                        self.sampler)
            if negs is None:
                return "few_negatives"
            t = sample_tuple(self.ts, k, r.positives, r.negatives, self.sampler, chosen_negatives=negs)
            if isinstance(t, str):
                return t
            tuples.append(t)
        return tuples

    def batch_clouds(self, tuples: list[QueryTuple], store: CloudStore, rotate: bool) -> torch.Tensor:
        idx = np.concatenate([t.indices() for t in tuples])
        clouds = store.get_array(idx)
        if rotate:
            clouds = rotate_z(clouds, random_angles(self.sampler, len(clouds)))
        return torch.from_numpy(clouds).to(self.device, non_blocking=True)

    def refresh_miner(self) -> None:
        t0 = time.perf_counter()
        self.dist.broadcast_buffers(self.raw_model)
        shards = np.array_split(np.arange(len(self.store)), self.dist.world)
        mine = embed_clouds(self.raw_model, self.store, batch_size=self.recipe.eval_batch_size,
                            device=self.device, indices=shards[self.dist.rank],
                            progress=self.progress and self.rank0)
        self.miner.refresh(self.dist.gather_rows(mine, len(self.store)))
        self.stats["mining_seconds"] += time.perf_counter() - t0
        self.stats["mining_refreshes"] += 1
        if self.rank0:
            log.info("mining: re-embedded %d training submaps (epoch %d, iteration %d)", len(self.store),
                     self.epoch, self.iteration)

    def validation_loss(self) -> float | None:
        """Mean loss on the same validation batches each time (eval mode, no rotation)."""
        if self.vstore is None:
            return None
        r = self.recipe
        t0 = time.perf_counter()
        rng = np.random.default_rng([self.seed, 0x7A11D])
        losses = []
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices), eval_mode(self.raw_model):
            for keys in epoch_batches(rng.permutation(len(self.vs)), r.queries_per_batch):
                if len(losses) >= r.validation_batches:
                    break
                tuples = [sample_tuple(self.vs, int(k), r.positives, r.negatives, rng) for k in keys]
                if any(isinstance(t, str) for t in tuples):
                    continue
                clouds = self.vstore.get(np.concatenate([t.indices() for t in tuples]))
                desc = self.raw_model(clouds.to(self.device))
                losses.append(float(self.loss_fn(*split_descriptors(desc, len(tuples), r.positives,
                                                                    r.negatives))))
        self.stats["validation_seconds"] += time.perf_counter() - t0
        return float(np.mean(losses)) if losses else None

    # -- the loop -------------------------------------------------------------------------------
    def run(self, signals: _Signals) -> TrainResult:
        from tqdm.auto import tqdm

        r = self.recipe
        world, rank = self.dist.world, self.dist.rank
        limit = r.max_queries_per_epoch or None
        per_epoch = len(epoch_batches(epoch_order(len(self.ts), self.seed, 0, limit), r.queries_per_batch)) // world
        if per_epoch == 0:
            raise PrbenchError(f"an epoch has no batch: {len(self.ts)} queries"
                               + (f" (max {limit} per epoch)" if limit else "")
                               + f", {r.queries_per_batch} per batch, {world} rank(s)")
        done = self.epoch * per_epoch + self.iteration
        self.last_checkpoint_time = time.monotonic()
        bar = tqdm(total=r.epochs * per_epoch, initial=min(done, r.epochs * per_epoch), unit="batch",
                   desc=f"train {self.card.name}", disable=not (progress_enabled(self.progress) and self.rank0),
                   dynamic_ncols=True)
        recent: list[float] = []
        no_sync = getattr(self.model, "no_sync", None) if self.dist.enabled else None

        agreed = {"finite": True}

        def agree(ok: bool) -> bool:
            agreed["finite"] = self.dist.sum([0.0 if ok else 1.0], self.device)[0] == 0
            return agreed["finite"]

        try:
            while self.epoch < r.epochs and not (self.max_steps is not None and self.step >= self.max_steps):
                self.scheduler.set_epoch(self.epoch)
                batches = epoch_batches(epoch_order(len(self.ts), self.seed, self.epoch, limit),
                                        r.queries_per_batch)[rank::world][:per_epoch]
                t_epoch = time.perf_counter() - self.stats["seconds"]
                while self.iteration < per_epoch:
                    i = self.iteration
                    t0 = time.perf_counter()
                    self.dist.broadcast_buffers(self.raw_model)  # replicas identical before any use
                    tuples = self.sample_batch(batches[i])
                    faulty = isinstance(tuples, str)
                    if self.dist.sum([1.0 if faulty else 0.0], self.device)[0] > 0:
                        self.stats["skipped_batches"] += 1
                        if faulty:
                            f = self.stats["faulty_tuples"]
                            f[tuples] = f.get(tuples, 0) + 1
                        log.debug("epoch %d iteration %d: batch skipped (%s)", self.epoch, i,
                                  tuples if faulty else "faulty on another rank")
                    else:
                        clouds = self.batch_clouds(tuples, self.store, r.rotation)
                        t1 = time.perf_counter()
                        decay = bn_decay(r, self.step)
                        if hasattr(self.raw_model, "set_bn_decay"):
                            self.raw_model.set_bn_decay(decay)
                        self.model.train()
                        loss = train_step(self.model, self.loss_fn, clouds, len(tuples), r.positives,
                                          r.negatives, accumulate=r.accumulate, agree_finite=agree,
                                          no_sync=no_sync)
                        value = float(loss)
                        if not agreed["finite"]:
                            self.optimizer.zero_grad(set_to_none=True)
                            self._diverged(value, i)
                        self.optimizer.step()
                        self.optimizer.zero_grad(set_to_none=True)
                        self.step += 1
                        t2 = time.perf_counter()
                        s = self.stats
                        s["loss_sum"] += value
                        s["steps"] += 1
                        s["clouds"] += len(clouds)
                        s["data_seconds"] += t1 - t0
                        s["model_seconds"] += t2 - t1
                        recent = (recent + [value])[-50:]
                        self.curve_acc[0] += value
                        self.curve_acc[1] += 1
                        if self.step % CURVE_STEPS == 0:
                            self.curve.append({"step": self.step, "epoch": self.epoch,
                                               "loss": self.curve_acc[0] / self.curve_acc[1]})
                            self.curve_acc = [0.0, 0]
                        if self.miner.due(self.epoch, i):
                            self.refresh_miner()
                        if r.validation_every and self.step % r.validation_every == 0 and self.rank0:
                            v = self.validation_loss()
                            if v is not None:
                                self.validation.append({"epoch": self.epoch, "step": self.step, "loss": v})
                        busy = s["data_seconds"] + s["model_seconds"]
                        bar.set_postfix(epoch=self.epoch, loss=f"{np.mean(recent):.4f}",
                                        clouds_s=f"{s['clouds'] / busy:.1f}" if busy > 0 else "-",
                                        refresh=False)
                    self.iteration = i + 1
                    self.stats["seconds"] = time.perf_counter() - t_epoch
                    bar.update(1)
                    if self._stop_requested(signals):
                        break
                if self.iteration >= per_epoch:
                    self._end_epoch()  # checkpoints
                if self.max_steps is not None and self.step >= self.max_steps:
                    break
            if not self.complete and self.epoch >= r.epochs:  # e.g. epochs: 0
                self.complete = True
            if self.last_checkpoint_step != self.step or self.last_checkpoint is None or (
                    self.complete and not self.last_checkpoint_complete):
                self.checkpoint()
        finally:
            bar.close()
        model = self.raw_model
        model.eval()
        return TrainResult(model, self.last_checkpoint, list(self.history), self.step, self.complete,
                           list(self.validation))

    def _stop_requested(self, signals: _Signals) -> bool:
        """Checkpoint on time or signal; True when max_steps is reached."""
        want_time = self.rank0 and (time.monotonic() - self.last_checkpoint_time) >= self.checkpoint_seconds
        got_signal = signals.received is not None
        flags = self.dist.sum([1.0 if want_time else 0.0, 1.0 if got_signal else 0.0], self.device)
        if flags[1] > 0:
            path = self.checkpoint()
            signum = signals.received or signal.SIGTERM
            if self.rank0:
                log.warning("interrupted: checkpoint %s saved at epoch %d, iteration %d, step %d; "
                            "the same command continues from it", path, self.epoch, self.iteration, self.step)
            raise TrainingInterrupted(int(signum), path)
        if flags[0] > 0:
            self.checkpoint()
        return self.max_steps is not None and self.step >= self.max_steps

    def _end_epoch(self) -> None:
        r = self.recipe
        v = self.validation_loss() if self.rank0 else None
        s = self.stats
        busy = s["data_seconds"] + s["model_seconds"]
        entry = {
            "epoch": self.epoch,
            "train_loss": s["loss_sum"] / s["steps"] if s["steps"] else None,
            "validation_loss": v,
            "steps": s["steps"],
            "clouds": s["clouds"],
            "skipped_batches": s["skipped_batches"],
            "faulty_tuples": dict(s["faulty_tuples"]),
            "lr": self.optimizer.param_groups[0]["lr"],
            "bn_decay": bn_decay(r, self.step),
            "seconds": s["seconds"],
            "clouds_per_second": s["clouds"] / busy if busy > 0 else None,
            "seconds_per_step": busy / s["steps"] if s["steps"] else None,
            "data_seconds": s["data_seconds"],
            "model_seconds": s["model_seconds"],
            "mining_seconds": s["mining_seconds"],
            "mining_refreshes": s["mining_refreshes"],
            "validation_seconds": s["validation_seconds"],
        }
        self.history.append(entry)
        if v is not None:
            self.validation.append({"epoch": self.epoch, "step": self.step, "loss": v})
        if self.rank0:
            share = 100.0 * s["data_seconds"] / busy if busy > 0 else 0.0
            log.info("epoch %d/%d: train loss %s, validation loss %s, %d steps, %d skipped batches%s, "
                     "%.1f clouds/s, data %.1f%% of step time, %.1f s", self.epoch + 1, r.epochs,
                     _fmt(entry["train_loss"]), _fmt(v), s["steps"], s["skipped_batches"],
                     f" ({_faults(s['faulty_tuples'])})" if s["faulty_tuples"] else "",
                     entry["clouds_per_second"] or 0.0, share, s["seconds"])
        self.epoch += 1
        self.iteration = 0
        self.stats = _new_epoch_stats()
        if self.epoch >= r.epochs:
            self.complete = True
        self.checkpoint()

    def _diverged(self, value: float, iteration: int) -> None:
        last = self.last_checkpoint
        raise TrainingDiverged(
            f"training loss is {value} at epoch {self.epoch}, iteration {iteration}, step {self.step} "
            f"of method {self.card.name!r}; stopped before updating the weights. "
            + (f"The last good checkpoint is {last}." if last else "No checkpoint was written yet."),
            hint="lower train.lr (--set train.lr=...), check the data for NaN points, or change the seed")


class _Forward(logging.Handler):
    """Passes records on to the parent logger's handlers (used while propagation is off)."""

    def __init__(self, parent: logging.Logger, level: int):
        super().__init__(level)
        self.parent = parent

    def emit(self, record: logging.LogRecord) -> None:
        self.parent.handle(record)


class _LogFile:
    """``train.log`` receives the engine's INFO records even when the console shows only warnings:
    the engine's logger is lowered to INFO and, if that would make the console chattier, stops
    propagating and forwards to its parent only what the console would have shown."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.file = logging.FileHandler(path, encoding="utf-8")
        self.file.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        self.file.setLevel(logging.INFO)
        self.level, self.propagate = log.level, log.propagate
        self.forward: logging.Handler | None = None
        effective = log.getEffectiveLevel()
        log.addHandler(self.file)
        if effective > logging.INFO:
            log.setLevel(logging.INFO)
            if log.parent is not None and log.propagate:
                self.forward = _Forward(log.parent, effective)
                log.addHandler(self.forward)
                log.propagate = False

    def close(self) -> None:
        log.removeHandler(self.file)
        self.file.close()
        if self.forward is not None:
            log.removeHandler(self.forward)
        log.setLevel(self.level)
        log.propagate = self.propagate


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def _faults(f: dict) -> str:
    return ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in sorted(f.items()))


def train(card: Card, training_set, data_root: str | os.PathLike, out_dir: str | os.PathLike, *,
          validation_set=None, device: str | torch.device | None = None, seed: int = 0,
          resume: bool = True, progress: bool = True, checkpoint_minutes: float = 10.0,
          max_steps: int | None = None, loss: Callable | str | None = None) -> TrainResult:
    """Train the method of ``card`` (resolved: profile and overrides applied) on ``training_set``.

    ``data_root``: the ``benchmark_datasets`` folder the set's files are relative to;
    ``out_dir``: checkpoints (``checkpoints/``), ``history.json`` and ``train.log``;
    ``validation_set``: test_queries_baseline for the validation loss (reported, never used to
    choose a model); ``device``: None/"auto" picks CUDA when present; ``resume``: continue from the
    newest good checkpoint in ``out_dir`` (a finished run returns at once), else start afresh;
    ``checkpoint_minutes``: also checkpoint this often within an epoch; ``max_steps``: stop (with a
    checkpoint) after this many optimiser steps in all; ``loss``: a loss name or callable instead of
    the card's. Raises :class:`TrainingDiverged` on a non-finite loss and
    :class:`TrainingInterrupted` (a ``KeyboardInterrupt``) after SIGINT/SIGTERM, once the checkpoint
    is written.
    """
    engine = _Engine(card, training_set, data_root, out_dir, validation_set=validation_set,
                     device=device, seed=seed, resume=resume, progress=progress,
                     checkpoint_minutes=checkpoint_minutes, max_steps=max_steps, loss=loss)
    log_file = _LogFile(engine.out_dir / "train.log") if engine.rank0 else None
    try:
        engine.setup()
        engine.restore()
        if engine.complete:
            if engine.rank0:
                log.info("%s: training already complete (step %d)", engine.last_checkpoint, engine.step)
            engine.raw_model.eval()
            return TrainResult(engine.raw_model, engine.last_checkpoint, engine.history, engine.step,
                               True, engine.validation)
        if engine.rank0:
            log.info("training %s (profile %s) on %d queries, device %s%s, seed %d, %d epochs",
                     card.name, card.profile, len(training_set), engine.device,
                     f", {engine.dist.world} processes" if engine.dist.enabled else "", seed,
                     engine.recipe.epochs)
        engine.load_clouds()
        with _Signals() as signals:
            return engine.run(signals)
    finally:
        if log_file is not None:
            log_file.close()
        engine.release_model()
        engine.dist.close()
