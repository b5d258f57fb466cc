"""The training loop (:func:`train`): epochs of batches, mining refreshes, validation, checkpoints
on time, at epoch ends and on SIGINT/SIGTERM, resume bit for bit, the history and the log file."""

from __future__ import annotations

import contextlib
import logging
import os
import random
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from .. import __version__
from ..cards import Card
from ..data.tuples import CloudStore, QueryTuple, epoch_batches, epoch_order, random_angles, rotate_z, sample_tuple
from ..progress import progress_enabled
from ..embed import embed_clouds, eval_mode
from ..errors import PrbenchError
from ..atomic import atomic_write_json, stable_hash

from .checkpoint import (CHECKPOINT_FORMAT, CheckpointError, _build_model, _checkpoint_files,
                         latest_checkpoint, save_checkpoint)
from .distributed import _Dist, _Signals
from .logs import _LogFile
from .optim import build_optimizer
from .recipe import (Recipe, bn_decay, build_card_miner, build_run_loss, learning_rate, model_hash, same_loss,
                     weights_digest)
from .step import _seed_everything, split_descriptors, train_step

log = logging.getLogger("prbench.train")


_KEEP = 2
#: the training curve (history.json "curve"): the mean loss of each block of this many steps
CURVE_STEPS = 32


class TrainingDiverged(PrbenchError):
    """The training loss became NaN or infinite."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; a checkpoint was saved first."""

    def __init__(self, signum: int, checkpoint: Path | None):
        self.signum = signum
        self.checkpoint = checkpoint
        super().__init__(f"interrupted by {signal.Signals(signum).name}; checkpoint {checkpoint}")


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
                 seed, resume, progress, checkpoint_minutes, max_steps, loss, miner=None):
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
        self.loss_fn, self.loss_record = build_run_loss(card, loss)
        self.miner, self.miner_record = build_card_miner(card, miner)
        self.card_hash = stable_hash(card.data, length=16)
        self.data_hash = str(getattr(training_set, "data_hash", ""))
        if len(training_set) < self.recipe.queries_per_batch * self.dist.world:
            raise PrbenchError(f"the training set has {len(training_set)} queries, fewer than one batch "
                               f"({self.recipe.queries_per_batch} per rank x {self.dist.world} ranks)")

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
        self.optimizer = build_optimizer(r.optimizer, params, r.lr)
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
        if not same_loss(state.get("loss"), self.loss_record):
            raise CheckpointError(f"{path} was trained with another loss ({state['loss'].get('repr')}) "
                                  f"than this run's ({self.loss_record.get('repr')})",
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
                "loss": self.loss_record, "miner_spec": self.miner_record,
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
                               "loss": self.loss_record, "miner": self.miner_record,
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

        def agree(ok: bool) -> bool:
            return self.dist.sum([0.0 if ok else 1.0], self.device)[0] == 0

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
                        value = self.train_batch(clouds, len(tuples), agree=agree, no_sync=no_sync,
                                                 diverged=lambda v: self._diverged(v, i))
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

    def train_batch(self, clouds: torch.Tensor, queries: int, *, agree: Callable[[bool], bool] = bool,
                    no_sync: Callable | None = None, diverged: Callable[[float], None] | None = None) -> float:
        """One step of the authors' train op on a batch's clouds: the batch-norm decay of the global
        step, training mode, forward and backward, the optimiser's update; the global step
        advances. Returns the loss (computed before the update). A non-finite loss (``agree``
        decides across ranks) calls ``diverged`` before any update (tests drive this with the
        authors' tuples: tests/test_tf_training_steps.py)."""
        r = self.recipe
        if hasattr(self.raw_model, "set_bn_decay"):
            self.raw_model.set_bn_decay(bn_decay(r, self.step))
        self.model.train()
        finite = [True]

        def agreed(ok: bool) -> bool:
            finite[0] = agree(ok)
            return finite[0]

        loss = train_step(self.model, self.loss_fn, clouds, queries, r.positives, r.negatives,
                          accumulate=r.accumulate, agree_finite=agreed, no_sync=no_sync)
        value = float(loss)
        if not finite[0]:
            self.optimizer.zero_grad(set_to_none=True)
            if diverged is not None:
                diverged(value)
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.step += 1
        return value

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


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def _faults(f: dict) -> str:
    return ", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in sorted(f.items()))


def train(card: Card, training_set, data_root: str | os.PathLike, out_dir: str | os.PathLike, *,
          validation_set=None, device: str | torch.device | None = None, seed: int = 0,
          resume: bool = True, progress: bool = True, checkpoint_minutes: float = 10.0,
          max_steps: int | None = None, loss: Callable | str | None = None, miner: Any = None) -> TrainResult:
    """Train the method of ``card`` (resolved: profile and overrides applied) on ``training_set``.

    ``data_root``: the ``benchmark_datasets`` folder the set's files are relative to;
    ``out_dir``: checkpoints (``checkpoints/``), ``history.json`` and ``train.log``;
    ``validation_set``: test_queries_baseline for the validation loss (reported, never used to
    choose a model); ``device``: None/"auto" picks CUDA when present; ``resume``: continue from the
    newest good checkpoint in ``out_dir`` (a finished run returns at once), else start afresh;
    ``checkpoint_minutes``: also checkpoint this often within an epoch; ``max_steps``: stop (with a
    checkpoint) after this many optimiser steps in all; ``loss``: a loss name or callable instead of
    the card's, or the card's own loss as :func:`prbench.experiment.experiment` resolved it (a
    :class:`~prbench.specs.CallSpec`, built as it is); ``miner``: likewise the card's miner. Raises :class:`TrainingDiverged` on a non-finite loss and
    :class:`TrainingInterrupted` (a ``KeyboardInterrupt``) after SIGINT/SIGTERM, once the checkpoint
    is written.
    """
    engine = _Engine(card, training_set, data_root, out_dir, validation_set=validation_set,
                     device=device, seed=seed, resume=resume, progress=progress,
                     checkpoint_minutes=checkpoint_minutes, max_steps=max_steps, loss=loss, miner=miner)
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
