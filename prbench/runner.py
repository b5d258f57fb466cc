"""Experiments: train what is missing, reuse what is stored, evaluate, collect.

The :class:`Runner` maps an :class:`~prbench.experiment.Experiment` (one trained model, resolved
once) to a run of the store (the run id hashes everything that determines the result), trains it
under the run's lock when it is not finished (resuming from its last checkpoint, else continuing a
stored run that differs only in having fewer epochs), and evaluates it, storing descriptors and
metrics atomically. ``prbench run``, ``train`` and ``tables`` all go through here, so a cell shared
between tables is trained once; what a plan would take is :mod:`prbench.estimates`.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .cards import Card
from .errors import PrbenchError
from .experiment import Experiment, Planned
from .atomic import atomic_save
from .provenance import environment, execution
from .store import (STATUS_TRAINED, STATUS_WEIGHTS, RunFolder, RunStore, run_identity,
                    weights_identity)

log = logging.getLogger("prbench.run")

#: the data hash of a run planned on a synthetic tree not generated yet (``--dry-run``): it
#: matches no stored run, as the tree's own hash is not known before its CSVs exist
PENDING_DATA = "synthetic tree not generated yet"


class Runner:
    """Trains and evaluates experiments on one benchmark tree, into one run store."""

    def __init__(self, source, store: RunStore | None, *, device: str | None = "auto", progress: bool = True,
                 checkpoint_minutes: float = 10.0, continue_shorter: bool = True, dry_run: bool = False,
                 threads: int | None = None):
        """``store`` may be None for a runner that only serves the data sets (``prbench train --out``).
        ``continue_shorter``: a run not yet started continues from the newest checkpoint of a stored
        run that differs from it only in fewer ``train.epochs`` (:meth:`RunStore.shorter`), the same
        steps it would take from scratch; False trains from scratch (``--retrain``).
        ``dry_run``: plans only: the sets are built in memory from the CSVs (no cache file, no points
        check), and a ``pending`` source (a synthetic tree not generated yet) is planned from its
        measured footprint (:mod:`prbench.data.synthetic.footprint`).
        ``threads``: the CPU threads the command set (``apply_threads``), carried into every run
        identity and every launcher job as a value (torch's count now, if None)."""
        self.source = source
        self.dry_run = dry_run
        self.continue_shorter = continue_shorter
        self.store = store
        self.device = device
        if not dry_run:          # a CUDA run's kernels set before its identity records them
            from . import cuda_mode
            from .embed import resolve_device

            cuda_mode.configure(resolve_device(device))
        self.progress = progress
        self.checkpoint_minutes = checkpoint_minutes
        if threads is None:
            import torch

            threads = torch.get_num_threads()
        self.threads = int(threads)
        self.last_result = None       # the TrainResult of the last training ensure_trained did
        self._training: dict[str, Any] = {}
        self._validation: dict[str, Any] = {}
        self._evaluation: dict[str, Any] = {}
        from .baselines import Baselines
        from .estimates import Estimates

        self.estimates = Estimates(self)
        self.baselines = Baselines(self)

    # -- data ---------------------------------------------------------------------------------
    def _set_options(self) -> dict:
        if getattr(self.source, "pending", False):
            raise PrbenchError(f"{self.source.describe()}: a dry run has no sets to read",
                               hint="run the command without --dry-run to generate it")
        return {"progress": self.progress, **({"cache_write": False, "check_points": False} if self.dry_run else {})}

    def training_set(self, protocol: str):
        if protocol not in self._training:
            from .data.prepare import training_set

            self._training[protocol] = training_set(self.source, protocol, **self._set_options())
        return self._training[protocol]

    def validation_set(self, protocol: str):
        if protocol not in self._validation:
            from .data.prepare import validation_set

            try:
                vs = validation_set(self.source, protocol, **self._set_options())
            except PrbenchError as e:
                log.warning("no validation loss for %s: %s", protocol, e.message)
                vs = None
            self._validation[protocol] = vs if vs is not None and len(vs) else None
        return self._validation[protocol]

    def evaluation_set(self, dataset: str):
        if dataset not in self._evaluation:
            from .data.prepare import evaluation_set

            self._evaluation[dataset] = evaluation_set(self.source, dataset, **self._set_options())
        return self._evaluation[dataset]

    # -- planning -----------------------------------------------------------------------------
    def identity(self, exp: Experiment, card: Card | None = None) -> dict:
        from .provenance import plugin_code

        card = card or exp.card()
        if exp.weights:
            return weights_identity(card.data, protocol=exp.protocol, profile=exp.profile,
                                    weights_sha256=exp.weights_sha256, plugins=plugin_code(card, exp.loss, exp.miner))
        # a pending tree has no hash yet: an identity that matches no stored run
        data_hash = PENDING_DATA if getattr(self.source, "pending", False) else self.training_set(exp.protocol).data_hash
        return run_identity(card.data, protocol=exp.protocol, profile=exp.profile, data_hash=data_hash,
                            seed=exp.seed, execution=execution(self.device, self.threads),
                            plugins=plugin_code(card, exp.loss, exp.miner))

    def plan(self, exp: Experiment, *, time_steps: bool = False) -> Planned:
        """What running ``exp`` would do, with a training-time estimate: from the store's finished
        runs of the same method and profile, or (``time_steps``, for ``--dry-run``) for every run
        alike from its network's timed passes on this machine (:meth:`Estimates.timed`), so that the
        estimates of one plan compare."""
        from .store import run_id_of

        estimate = self.estimates.timed if time_steps else self.estimates.stored
        card = exp.card()
        ident = self.identity(exp, card)
        run = self.store.find(run_id_of(ident), exp.protocol)
        if exp.weights:
            return Planned(exp, card, ident, run, "reuse" if run is not None and run.ready else "evaluate", None)
        if run is not None and run.trained:
            state = "reuse"
        elif run is not None and (own := run.checkpoint_steps()):
            return Planned(exp, card, ident, run, "resume", self.estimates.left(exp, card, own[0][0], estimate))
        elif (prior := self._shorter_checkpoint(ident)) is not None:
            return Planned(exp, card, ident, run, "resume", self.estimates.left(exp, card, prior[2], estimate),
                           (prior[0].run_id, prior[2]))
        else:
            state = "train"
        return Planned(exp, card, ident, run, state, None if state == "reuse" else estimate(exp, card))

    def _shorter_checkpoint(self, ident: dict) -> tuple[RunFolder, Path, int] | None:
        """The newest checkpoint among the stored shorter runs of ``ident`` (run, file, step)."""
        if not self.continue_shorter or self.store is None:
            return None
        best = None
        for prior in self.store.shorter(ident):
            newest = prior.checkpoint_steps()[:1]
            if newest and (best is None or newest[0][0] > best[2]):
                best = (prior, newest[0][1], newest[0][0])
        return best

    def _continue_shorter(self, card: Card, run: RunFolder) -> None:
        """Seed the empty checkpoint folder of ``run`` with a shorter run's newest checkpoint,
        re-keyed to ``card`` (:func:`prbench.train.continuation.continue_checkpoint`); the manifest says which."""
        from .train import CheckpointError, read_checkpoint
        from .train.continuation import continue_checkpoint

        prior = self._shorter_checkpoint(run.manifest.get("identity") or {})
        if prior is None:
            return
        old, path, step = prior
        try:
            state = read_checkpoint(path)
        except CheckpointError as e:       # pruned or damaged meanwhile: train from scratch
            log.warning("not continuing run %s: %s", old.run_id, e.message)
            return
        epochs = int(old.manifest["identity"]["train"]["epochs"])
        source = {"run_id": old.run_id, "epochs": epochs, "step": step, "checkpoint": path.name}
        continue_checkpoint(state, card, run.checkpoint_dir, source=source)
        # the time of the steps taken over, when the shorter run's manifest records it for them
        seconds = old.manifest.get("train_seconds") if old.manifest.get("steps") == step else None
        run.write_manifest(continued_from=dict(source, train_seconds=seconds), train_seconds=seconds)
        log.info("%s continues run %s (%d epochs) from its step %d", run.run_id, old.run_id, epochs, step)

    # -- training -----------------------------------------------------------------------------
    def open(self, exp: Experiment, card: Card, ident: dict) -> RunFolder:
        """The run folder of ``exp`` (made if new), its manifest saying how it is made."""
        common = dict(profile=exp.profile, overrides=list(exp.overrides), card=card.data, data=self.source.describe(),
                      data_root=str(self.source.root), synthetic=self.source.synthetic,
                      environment=environment(str(self.device)))
        if exp.weights:
            return self.store.open(exp.method, exp.protocol, ident, seed=None, **common)
        from .train import loss_spec

        spec = exp.loss if exp.loss is not None else loss_spec(card)
        return self.store.open(exp.method, exp.protocol, ident, seed=exp.seed, loss=spec.record(),
                               data_hash=self.training_set(exp.protocol).data_hash, **common)

    def ensure_trained(self, exp: Experiment, *, max_steps: int | None = None, resume: bool = True) -> RunFolder:
        """The finished run of ``exp``: stored, or trained now (resuming an interrupted one)."""
        card = exp.card()
        run = self.open(exp, card, self.identity(exp, card))
        with self.store.lock(run):
            return self._ensure_trained(exp, card, run, max_steps=max_steps, resume=resume)

    def _ensure_trained(self, exp: Experiment, card: Card, run: RunFolder, *, max_steps: int | None = None,
                        resume: bool = True) -> RunFolder:
        from .train import train

        run = self.store.load(run.path)  # another process may have finished it meanwhile
        run.sweep_temporaries()
        self.last_result = None
        if exp.weights:
            return self._take_weights(exp, run)
        if run.trained and max_steps is None:
            log.info("reusing %s (%s)", exp.describe(), run.path)
            return run
        if resume and not run.checkpoint_steps():
            self._continue_shorter(card, run)
        self._check_threads()
        log.info("training %s -> %s", exp.describe(), run.path)
        t0 = time.perf_counter()
        try:
            result = train(card, self.training_set(exp.protocol), self.source.root, run.path,
                           validation_set=self.validation_set(exp.protocol), device=self.device,
                           seed=exp.seed, resume=resume, progress=self.progress,
                           checkpoint_minutes=self.checkpoint_minutes, max_steps=max_steps,
                           loss=exp.loss, miner=exp.miner, recipe=exp.training_recipe())   # resolved once
        except PrbenchError as e:      # e.g. a full disk: say what the run folder holds now
            self._discard_unstarted(run)
            saved = run.checkpoint_steps()
            if not saved:
                raise
            raise PrbenchError(e.message, hint=(f"{e.hint}; " if e.hint else "") +
                               f"the run keeps its checkpoint of step {saved[0][0]} ({saved[0][1]}): "
                               "free space and run the same command again to continue from it") from e
        except BaseException:
            self._discard_unstarted(run)
            raise
        wall = time.perf_counter() - t0
        if result.complete:
            clouds = sum(h.get("clouds", 0) for h in result.history)
            run.write_manifest(status=STATUS_TRAINED, checkpoint=str(result.checkpoint),
                               steps=result.steps, history=result.history,
                               train_seconds=round(wall, 2) if not run.manifest.get("train_seconds")
                               else run.manifest["train_seconds"] + round(wall, 2),
                               clouds_per_second=round(clouds / wall, 2) if wall > 0 and clouds else None)
        else:
            run.write_manifest(checkpoint=str(result.checkpoint), steps=result.steps,
                               train_seconds=round(wall + float(run.manifest.get("train_seconds") or 0), 2))
        self._model_cache = (run.path, result.model)
        self.last_result = result
        return run

    def _check_threads(self) -> None:
        """The run's identity says ``self.threads``: a CPU run trains on exactly that many."""
        import torch

        from .embed import resolve_device

        if resolve_device(self.device).type == "cpu" and torch.get_num_threads() != self.threads:
            raise PrbenchError(f"this Runner's runs are identified as trained on {self.threads} CPU thread(s), "
                               f"but torch uses {torch.get_num_threads()} now",
                               hint=f"torch.set_num_threads({self.threads}) first, or make the Runner with "
                                    f"threads={torch.get_num_threads()}")

    def _discard_unstarted(self, run: RunFolder) -> None:
        """A run whose training failed before its first checkpoint holds nothing to resume: its
        folder goes (the caller holds the run's lock), so that runs lists no run that never was."""
        if run.ready or run.checkpoint_steps():
            return
        log.info("removing %s: its training stopped before the first checkpoint", run.path)
        try:
            self.store.remove(run)
        except OSError as e:           # never hide the error that brought us here
            log.warning("could not remove %s: %s", run.path, e)

    def _take_weights(self, exp: Experiment, run: RunFolder) -> RunFolder:
        """A weights run: the file copied into the run folder (the run stands on its own), its
        provenance in the manifest; nothing is trained."""
        import hashlib

        from .atomic import atomic_open
        from .weights import parse_weights

        if run.ready and run.weights_path.is_file():
            return run
        data = Path(exp.weights).read_bytes()         # read once: checked, copied and parsed
        if hashlib.sha256(data).hexdigest() != exp.weights_sha256:
            raise PrbenchError(f"weights file {exp.weights} changed since this command read it",
                               hint="run the command again")
        with atomic_open(run.weights_path, "wb") as dst:
            dst.write(data)
        w = parse_weights(data, run.weights_path)
        run.write_manifest(status=STATUS_WEIGHTS, checkpoint=run.weights_path.name,
                           weights={**w.provenance(), "file": str(exp.weights),
                                    "describe": w.describe_source(), "widths": w.widths})
        log.info("evaluating given weights %s (%s) in %s", exp.weights, w.describe_source(), run.path)
        return run

    # -- evaluation ---------------------------------------------------------------------------
    def _model(self, run: RunFolder, card: Card):
        cached = getattr(self, "_model_cache", None)
        if cached is not None and cached[0] == run.path:
            return cached[1]
        if run.given_weights:
            from .models import build_model

            model = build_model(card.data, None, weights=run.weights_path)
            self._model_cache = (run.path, model)
            return model
        from .train import load_checkpoint

        model, _ = load_checkpoint(run.checkpoint_dir, card)
        self._model_cache = (run.path, model)
        return model

    def evaluate(self, run: RunFolder, exp: Experiment, dataset: str) -> dict:
        """Metrics of a trained run on one evaluation set (stored, or computed now)."""
        with self.store.lock(run):
            return self._evaluate(self.store.load(run.path), exp, dataset)

    def _evaluate(self, run: RunFolder, exp: Experiment, dataset: str) -> dict:
        return self._evaluate_on(run, exp, self.evaluation_set(dataset), keep_descriptors=True)

    def evaluate_fit(self, run: RunFolder, exp: Experiment) -> dict:
        """Metrics of a trained run on the places it was trained on
        (:func:`prbench.data.build.training_places_set`), stored in the run's metrics."""
        from .data.build import training_places_set

        with self.store.lock(run):
            es = training_places_set(self.training_set(exp.protocol))
            return self._evaluate_on(self.store.load(run.path), exp, es, keep_descriptors=False)

    def _evaluate_on(self, run: RunFolder, exp: Experiment, es, *, keep_descriptors: bool) -> dict:
        """The stored metrics of ``run`` on ``es`` when they are of this set and checkpoint, else
        computed and stored (with the descriptors when ``keep_descriptors``)."""
        stored = run.metrics(es.dataset)
        if stored is not None and stored.get("evaluation_hash") == es.data_hash \
                and stored.get("checkpoint") == run.manifest.get("checkpoint"):
            return stored
        if not run.ready:
            raise PrbenchError(f"run {run.run_id} ({exp.describe()}) is not trained yet")
        card = exp.card()
        metrics, desc, lens, outcomes = self._measure(self._model(run, card), card, es)
        if keep_descriptors:
            atomic_save(run.descriptors_path(es.dataset),
                        lambda f: np.savez_compressed(f, descriptors=desc, run_lengths=np.asarray(lens),
                                                      runs=np.asarray(es.runs)))
            atomic_save(run.outcomes_path(es.dataset), outcomes.save)
        metrics["checkpoint"] = run.manifest.get("checkpoint")
        run.write_metrics(es.dataset, metrics)
        return metrics

    def evaluate_untrained(self, run: RunFolder, exp: Experiment, dataset: str) -> dict:
        """Metrics of the network ``exp``'s training starts from (:func:`prbench.train.initial_model`:
        the same seed, weights and running statistics, no step taken), stored beside the run's own:
        the baseline that says what training added. ``["data_statistics"]``: the same weights with
        every batch norm's statistics averaged over 20 training batches
        (:func:`prbench.train.calibrate_batch_norms`), the network a training step actually sees."""
        return self.baselines.untrained(run, exp, self.evaluation_set(dataset))

    def evaluate_untrained_fit(self, run: RunFolder, exp: Experiment) -> dict:
        """:meth:`evaluate_untrained` on the places ``exp`` trains on (the untrained side of
        :meth:`evaluate_fit`): what the fit would be if training did nothing. ``prbench regress``
        fails a cell whose fit does not rise above it (:data:`prbench.regress.MIN_FIT_GAIN`)."""
        from .data.build import training_places_set

        with self.store.lock(run):
            return self.baselines.untrained(run, exp, training_places_set(self.training_set(exp.protocol)))

    def evaluate_objective(self, run: RunFolder, exp: Experiment) -> dict:
        """The fixed measuring loss on fixed training tuples (:mod:`prbench.train.objective`) of the
        trained network and of the network it started from, and their ratio (``ratio`` 1: the
        weights did not move; below 1: training lowered the objective). Stored in the run folder
        (``objective.json``) for its checkpoint."""
        return self.baselines.objective(run, exp)

    def _measure(self, model, card: Card, es) -> tuple[dict, np.ndarray, list[int], Any]:
        """Embed ``es``'s submaps with ``model`` and evaluate them: (metrics, descriptors, run
        lengths, each query's outcome)."""
        from .embed import embed
        from .evaluate import average_recall, chance_recall

        t0 = time.perf_counter()
        files = [f for run_files in es.database_files for f in run_files]
        log.info("embedding %s: %d submaps", es.dataset, len(files))
        desc = embed(model, self.source.root, files, batch_size=int(card.get("eval.batch_size", 16)),
                     device=self.device, progress=self.progress)
        lens = [len(f) for f in es.database_files]
        # the queries are rows of their own run's database: same clouds, same descriptors (eval mode)
        if any((rows < 0).any() for rows in es.query_rows):
            qfiles = [f for qf in es.query_files for f in qf]
            qdesc = embed(model, self.source.root, qfiles, batch_size=int(card.get("eval.batch_size", 16)),
                          device=self.device, progress=self.progress)
            qoff = np.concatenate([[0], np.cumsum([len(q) for q in es.query_files])])
            queries = [qdesc[qoff[n]:qoff[n + 1]] for n in range(len(es.query_files))]
            database = np.split(desc, np.cumsum(lens)[:-1]) if lens else []
        else:
            database, queries = es.runs_of(desc)
        seconds = time.perf_counter() - t0
        result = average_recall(database, queries, es)
        chance = chance_recall(lens, es, [len(q) for q in queries])
        metrics = {
            "dataset": es.dataset, "evaluation_hash": es.data_hash,
            "num_database": int(sum(lens)),
            "num_queries": int(es.num_queries), "embed_seconds": round(seconds, 2),
            "clouds_per_second": round(len(files) / seconds, 2) if seconds > 0 else None,
            "chance_recall_at_1": round(chance["recall_at_1"], 4),
            "chance_recall_at_1pct": round(chance["recall_at_1pct"], 4),
            **result.to_dict(),
        }
        return metrics, desc, lens, result.outcomes

    def query_outcomes(self, run: RunFolder, dataset: str):
        """Each query's outcome of ``run`` on ``dataset``, for the tables' intervals
        (:func:`prbench.intervals.stored_outcomes`); None where the run keeps neither them nor
        the descriptors they follow from."""
        from .intervals import stored_outcomes

        return stored_outcomes(run, self.evaluation_set(dataset))

    def run(self, exp: Experiment, datasets: Sequence[str]) -> tuple[RunFolder, dict[str, dict]]:
        """Train (or reuse) and evaluate ``exp`` under one hold of the run's lock: a second process
        on the same results folder waits, then finds everything stored."""
        for d in datasets:       # a bad evaluation tree fails now, not after the training
            self.evaluation_set(d)
        card = exp.card()
        run = self.open(exp, card, self.identity(exp, card))
        with self.store.lock(run):
            run = self._ensure_trained(exp, card, run)
            return run, {d: self._evaluate(run, exp, d) for d in datasets}
