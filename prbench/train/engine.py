"""The training loop (:func:`train`): epochs of batches, mining refreshes, validation, checkpoints
on time, at epoch ends and on SIGINT/SIGTERM, resume bit for bit, the history and the log file.

The loop's parts, each a method a reader finds by name: :meth:`_Engine.train_epoch` (the epoch's
batches), :meth:`~_Engine.iteration` (one batch: sampled, skipped or trained, then what follows a
step), :meth:`~_Engine.train_batch` (the authors' train op), :meth:`~_Engine.after_step` (the
curve, the miner's refresh, the validation loss), :meth:`~_Engine.end_epoch` and
:meth:`~_Engine.checkpoint`; what they record is typed (:mod:`prbench.train.records`)."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from .. import __version__
from ..cards import Card
from ..data.tuples import CloudStore, QueryTuple, epoch_batches, epoch_order, random_angles, rotate_z, sample_tuple
from ..progress import progress_enabled
from ..embed import embed_clouds
from ..contracts import naming_plugin_code
from ..errors import PrbenchError
from ..atomic import atomic_write_json, stable_hash

from .checkpoint import (CHECKPOINT_FORMAT, _build_model, _checkpoint_files, check_owner, latest_checkpoint,
                         save_checkpoint)
from .distributed import _Dist, _Signals
from .logs import _LogFile
from .optim import build_optimizer
from .recipe import EpochSchedule, Recipe, bn_decay, build_card_miner, build_run_loss, model_hash, weights_digest
from .records import (CURVE_STEPS, EpochStats, TrainingCurve, TrainingDiverged, TrainingInterrupted, TrainResult,
                      rng_states, set_rng_states)
from .step import _seed_everything, train_step, validation_loss

log = logging.getLogger("prbench.train")

_KEEP = 2


class _Engine:
    def __init__(self, card: Card, training_set, data_root, out_dir, *, validation_set, device,
                 seed, resume, progress, checkpoint_minutes, max_steps, loss, miner=None,
                 recipe: Recipe | None = None):
        self.card = card
        self.recipe = recipe if recipe is not None else Recipe.from_card(card)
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
        self.miner, self.miner_record = build_card_miner(card, miner, self.device)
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
        the two-rank torchrun of ``tests/test_gpucheck.py`` hung at exit).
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
        self.model = self.dist.wrap(self.raw_model, self.device)
        params = [p for p in self.raw_model.parameters() if p.requires_grad]
        self.optimizer = build_optimizer(r.optimizer, params, r.lr)
        self.scheduler = EpochSchedule(self.optimizer, r)
        self.epoch, self.iteration, self.step = 0, 0, 0
        self.history: list[dict] = []        # history.json's epochs (EpochStats.entry)
        self.validation: list[dict] = []     # {"epoch", "step", "loss"}
        self.curve = TrainingCurve()
        self.stats = EpochStats()
        self.complete = False
        self.last_checkpoint: Path | None = None
        self.last_checkpoint_step, self.last_checkpoint_complete = -1, False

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
        check_owner(path, state, card=self.card, card_hash=self.card_hash, data_hash=self.data_hash,
                    loss_record=self.loss_record, seed=self.seed, out_dir=self.out_dir)
        self.raw_model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.miner.load_state_dict(state["miner"]) if hasattr(self.miner, "load_state_dict") else None
        self.epoch, self.iteration, self.step = state["epoch"], state["iteration"], state["step"]
        self.history = list(state["history"])
        self.validation = list(state.get("validation", []))
        self.curve = TrainingCurve.from_state(state)
        self.stats = EpochStats.from_state(state["epoch_stats"])
        self.complete = bool(state.get("complete"))
        rng = state["rng"]
        if len(rng) == self.dist.world:
            set_rng_states(rng[self.dist.rank], self.device, self.sampler)
        else:
            log.warning("%s was written by %d process(es), this run has %d: continuing with fresh "
                        "random states (not bit for bit the uninterrupted run)", path, len(rng), self.dist.world)
            self.sampler = np.random.default_rng([self.seed, 0x5A3D1E, self.dist.rank, self.step])
        self._mark_checkpoint(path)
        if self.rank0:
            log.info("resuming from %s (epoch %d, iteration %d, step %d)", path.name, self.epoch,
                     self.iteration, self.step)
        return True

    # -- checkpoints ----------------------------------------------------------------------------
    def checkpoint(self) -> Path:
        """Write a checkpoint of the step now (rank 0; every rank takes part) and history.json."""
        self.dist.broadcast_buffers(self.raw_model)
        rng = self.dist.gather_objects(rng_states(self.device, self.sampler))
        # every rank's weights must be the same under DDP: record each replica's digest
        digests = self.dist.gather_objects(weights_digest(self.raw_model))
        path = self.ckpt_dir / f"step-{self.step:09d}.ckpt"
        if self.rank0:
            save_checkpoint(path, {**self.payload(), "rng": rng, "replica_digests": digests, "saved_at": time.time()})
            for old in _checkpoint_files(self.ckpt_dir)[_KEEP:]:
                with contextlib.suppress(OSError):
                    old.unlink()
            atomic_write_json(self.out_dir / "history.json",
                              {"card": self.card.name, "profile": self.card.profile, "step": self.step,
                               "loss": self.loss_record, "miner": self.miner_record,
                               "complete": self.complete, "epochs": self.history,
                               "validation": self.validation, "curve": self.curve.points,
                               "curve_steps": CURVE_STEPS})
        if self.dist.enabled:
            self.dist.sum([0], self.device)  # nobody runs ahead of a checkpoint being written
        self._mark_checkpoint(path)
        return path

    def _mark_checkpoint(self, path: Path) -> None:
        """``path`` holds the state now (written or resumed from); the time checkpoints count from."""
        self.last_checkpoint, self.last_checkpoint_step = path, self.step
        self.last_checkpoint_complete = self.complete
        self.last_checkpoint_time = time.monotonic()

    def payload(self) -> dict:
        """A checkpoint's contents but the random states: what it belongs to (card, data, seed,
        loss, miner), the state of the model, optimiser, schedule and miner, and the loop's place
        and records (format CHECKPOINT_FORMAT; :meth:`restore` reads it back)."""
        card = self.card
        return {
            "format": CHECKPOINT_FORMAT, "prbench_version": __version__,
            "card": card.data, "card_name": card.name, "card_path": str(card.path),
            "profile": card.profile, "overrides": list(card.overrides),
            "card_hash": self.card_hash, "model_hash": model_hash(card.data),
            "data_hash": self.data_hash, "seed": self.seed, "world_size": self.dist.world,
            "loss": self.loss_record, "miner_spec": self.miner_record,
            "model": self.raw_model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "miner": self.miner.state_dict() if hasattr(self.miner, "state_dict") else {},
            "epoch": self.epoch, "iteration": self.iteration, "step": self.step,
            "history": self.history, "validation": self.validation, "epoch_stats": self.stats.state_dict(),
            **self.curve.state_dict(), "complete": self.complete,
        }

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
        self.stats.mining_seconds += time.perf_counter() - t0
        self.stats.mining_refreshes += 1
        if self.rank0:
            log.info("mining: re-embedded %d training submaps (epoch %d, iteration %d)", len(self.store),
                     self.epoch, self.iteration)

    def validation_loss(self) -> float | None:
        """Mean loss on the same validation batches each time (:func:`~prbench.train.step.validation_loss`)."""
        if self.vstore is None:
            return None
        t0 = time.perf_counter()
        v = validation_loss(self.raw_model, self.loss_fn, self.vs, self.vstore, self.recipe, self.seed, self.device)
        self.stats.validation_seconds += time.perf_counter() - t0
        return v

    # -- the loop -------------------------------------------------------------------------------
    def run(self, signals: _Signals) -> TrainResult:
        """Epochs until the recipe's (or ``max_steps``), then a last checkpoint if the newest is
        not of this step."""
        from tqdm.auto import tqdm

        r = self.recipe
        self.limit = r.max_queries_per_epoch or None
        self.per_epoch = len(epoch_batches(epoch_order(len(self.ts), self.seed, 0, self.limit),
                                           r.queries_per_batch)) // self.dist.world
        if self.per_epoch == 0:
            raise PrbenchError(f"an epoch has no batch: {len(self.ts)} queries"
                               + (f" (max {self.limit} per epoch)" if self.limit else "")
                               + f", {r.queries_per_batch} per batch, {self.dist.world} rank(s)")
        total = r.epochs * self.per_epoch
        self.last_checkpoint_time = time.monotonic()
        self.bar = tqdm(total=total, initial=min(self.epoch * self.per_epoch + self.iteration, total), unit="batch",
                        desc=f"train {self.card.name}", disable=not (progress_enabled(self.progress) and self.rank0),
                        dynamic_ncols=True)
        self.recent: list[float] = []        # the bar's running loss
        try:
            while self.epoch < r.epochs and not self.reached_max_steps():
                if self.train_epoch(signals):
                    self.end_epoch()             # checkpoints
            if not self.complete and self.epoch >= r.epochs:  # e.g. epochs: 0
                self.complete = True
            if self.last_checkpoint_step != self.step or self.last_checkpoint is None or (
                    self.complete and not self.last_checkpoint_complete):
                self.checkpoint()
        finally:
            self.bar.close()
        model = self.raw_model
        model.eval()
        return TrainResult(model, self.last_checkpoint, list(self.history), self.step, self.complete,
                           list(self.validation))

    def reached_max_steps(self) -> bool:
        return self.max_steps is not None and self.step >= self.max_steps

    def train_epoch(self, signals: _Signals) -> bool:
        """The current epoch's batches from the current iteration on (this rank's share of the
        epoch's query order, at the epoch's learning rate); True when the epoch is through, False
        when ``max_steps`` stopped it first."""
        r, world = self.recipe, self.dist.world
        self.scheduler.set_epoch(self.epoch)
        batches = epoch_batches(epoch_order(len(self.ts), self.seed, self.epoch, self.limit),
                                r.queries_per_batch)[self.dist.rank::world][:self.per_epoch]
        start = time.perf_counter() - self.stats.seconds
        while self.iteration < self.per_epoch:
            self.iteration_on(batches[self.iteration])
            self.iteration += 1
            self.stats.seconds = time.perf_counter() - start
            self.bar.update(1)
            if self._stop_requested(signals):
                break
        return self.iteration >= self.per_epoch

    def iteration_on(self, keys: np.ndarray) -> None:
        """One batch of query indices: its tuples sampled (with mining), then skipped (a faulty
        tuple on any rank) or trained on, and what follows a step."""
        t0 = time.perf_counter()
        self.dist.broadcast_buffers(self.raw_model)  # replicas identical before any use
        tuples = self.sample_batch(keys)
        faulty = isinstance(tuples, str)
        if self.dist.sum([1.0 if faulty else 0.0], self.device)[0] > 0:
            self.stats.skipped(tuples if faulty else None)
            log.debug("epoch %d iteration %d: batch skipped (%s)", self.epoch, self.iteration,
                      tuples if faulty else "faulty on another rank")
            return
        clouds = self.batch_clouds(tuples, self.store, self.recipe.rotation)
        t1 = time.perf_counter()
        i = self.iteration
        value = self.train_batch(clouds, len(tuples), agree=self._agree, no_sync=self._no_sync(),
                                 diverged=lambda v: self._diverged(v, i))
        self.stats.stepped(value, len(clouds), t1 - t0, time.perf_counter() - t1)
        self.after_step(value)

    def after_step(self, value: float) -> None:
        """After the optimiser's update: the curve, the miner's refresh when due, the validation
        loss when due (rank 0), the bar's figures."""
        r, s = self.recipe, self.stats
        self.recent = (self.recent + [value])[-50:]
        self.curve.add(value, self.step, self.epoch)
        if self.miner.due(self.epoch, self.iteration):
            self.refresh_miner()
        if r.validation_every and self.step % r.validation_every == 0 and self.rank0:
            v = self.validation_loss()
            if v is not None:
                self.validation.append({"epoch": self.epoch, "step": self.step, "loss": v})
        rate = s.clouds_per_second
        self.bar.set_postfix(epoch=self.epoch, loss=f"{np.mean(self.recent):.4f}",
                             clouds_s=f"{rate:.1f}" if rate is not None else "-", refresh=False)

    def _agree(self, ok: bool) -> bool:
        """Whether every rank's loss is finite (one allreduce)."""
        return self.dist.sum([0.0 if ok else 1.0], self.device)[0] == 0

    def _no_sync(self) -> Callable | None:
        return getattr(self.model, "no_sync", None) if self.dist.enabled else None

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

        with naming_plugin_code(lambda: f"training method card {self.card.name!r}, step {self.step}"):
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

    def end_epoch(self) -> None:
        """The epoch's entry in the history (with the validation loss, rank 0), its log line, the
        next epoch, and a checkpoint."""
        r, s = self.recipe, self.stats
        v = self.validation_loss() if self.rank0 else None
        entry = s.entry(self.epoch, validation_loss=v, lr=self.optimizer.param_groups[0]["lr"],
                        bn_decay=bn_decay(r, self.step))
        self.history.append(entry)
        if v is not None:
            self.validation.append({"epoch": self.epoch, "step": self.step, "loss": v})
        if self.rank0:
            share = 100.0 * s.data_seconds / s.busy if s.busy > 0 else 0.0
            log.info("epoch %d/%d: train loss %s, validation loss %s, %d steps, %d skipped batches%s, "
                     "%.1f clouds/s, data %.1f%% of step time, %.1f s", self.epoch + 1, r.epochs,
                     _fmt(entry["train_loss"]), _fmt(v), s.steps, s.skipped_batches,
                     f" ({s.faults()})" if s.faulty_tuples else "",
                     entry["clouds_per_second"] or 0.0, share, s.seconds)
        self.epoch += 1
        self.iteration = 0
        self.stats = EpochStats()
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


def train(card: Card, training_set, data_root: str | os.PathLike, out_dir: str | os.PathLike, *,
          validation_set=None, device: str | torch.device | None = None, seed: int = 0,
          resume: bool = True, progress: bool = True, checkpoint_minutes: float = 10.0,
          max_steps: int | None = None, loss: Callable | str | None = None, miner: Any = None,
          recipe: Recipe | None = None) -> TrainResult:
    """Train the method of ``card`` (resolved: profile and overrides applied) on ``training_set``.

    ``data_root``: the ``benchmark_datasets`` folder the set's files are relative to;
    ``out_dir``: checkpoints (``checkpoints/``), ``history.json`` and ``train.log``;
    ``validation_set``: test_queries_baseline for the validation loss (reported, never used to
    choose a model); ``device``: None/"auto" picks CUDA when present; ``resume``: continue from the
    newest good checkpoint in ``out_dir`` (a finished run returns at once), else start afresh;
    ``checkpoint_minutes``: also checkpoint this often within an epoch; ``max_steps``: stop (with a
    checkpoint) after this many optimiser steps in all; ``loss``: a loss name or callable instead of
    the card's, or the card's own loss as :func:`prbench.experiment.experiment` resolved it (a
    :class:`~prbench.specs.CallSpec`, built as it is); ``miner``: likewise the card's miner;
    ``recipe``: the card's training recipe as the experiment checked it (else read from the card).
    Raises :class:`TrainingDiverged` on a non-finite loss and :class:`TrainingInterrupted` (a
    ``KeyboardInterrupt``) after SIGINT/SIGTERM, once the checkpoint is written.
    """
    engine = _Engine(card, training_set, data_root, out_dir, validation_set=validation_set,
                     device=device, seed=seed, resume=resume, progress=progress,
                     checkpoint_minutes=checkpoint_minutes, max_steps=max_steps, loss=loss, miner=miner,
                     recipe=recipe)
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
