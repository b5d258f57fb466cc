"""How long a plan would take: the training and evaluation time of each planned run.

Two sources, one per plan: the store's finished runs of the same method and profile
(:meth:`Estimates.stored`, what ``prbench run`` prints before it trains), or, for ``--dry-run``,
each network's passes timed on this machine now (:meth:`Estimates.timed`,
:meth:`Estimates.evaluation`) times the engine's overhead measured on the store's runs, so that
the rows of one plan compare (results/performance.md, "Dry-run estimates"). Before a synthetic tree
exists the counts come from its measured footprint (:mod:`prbench.data.synthetic.footprint`).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from .cards import Card
from .experiment import Experiment, Planned


class Estimates:
    """The estimates of one :class:`~prbench.runner.Runner`'s plans (its store, data and device)."""

    def __init__(self, runner):
        """``runner``: the :class:`~prbench.runner.Runner` whose plans these are (its source, store,
        device and sets); the runner makes its own, so this module does not import it."""
        self.runner = runner
        self._rates: dict | None = None   # (method, profile) -> seconds per step of stored runs
        self._timed: dict = {}            # network, mode, device, threads -> seconds per cloud
        self._overhead: dict | None = None

    def _footprint(self) -> dict | None:
        from .data.synthetic.footprint import footprint

        return footprint(self.runner.source.size) if self.runner.source.size else None

    def training_queries(self, protocol: str) -> int | None:
        """The training queries of ``protocol``: of the training set, or, for a pending source, of
        the footprint measured for its size (None where none is)."""
        if not getattr(self.runner.source, "pending", False):
            return len(self.runner.training_set(protocol))
        fp = self._footprint()
        return None if fp is None else fp["training_queries"].get(protocol)

    def evaluation_clouds(self, dataset: str) -> int | None:
        """The submaps an evaluation on ``dataset`` embeds (as :meth:`training_queries`)."""
        if not getattr(self.runner.source, "pending", False):
            es = self.runner.evaluation_set(dataset)
            n = sum(map(len, es.database_files))
            if any((rows < 0).any() for rows in es.query_rows):   # queries outside the database
                n += sum(map(len, es.query_files))
            return n
        fp = self._footprint()
        entry = None if fp is None else fp["evaluation"].get(dataset)
        return None if entry is None else int(entry["database"])

    def left(self, exp: Experiment, card: Card, done: int, estimate=None) -> float | None:
        """The estimate of the steps after ``done``: the share left of ``estimate`` (:meth:`stored`
        or :meth:`timed`, default the stored one)."""
        est, steps = (estimate or self.stored)(exp, card), self.steps(exp, card)
        return None if est is None or not steps else est * max(0.0, 1.0 - done / steps)

    def stored(self, exp: Experiment, card: Card) -> float | None:
        """Seconds to train, from finished runs of the same method and profile in the store."""
        if self._rates is None:          # seconds per step of the stored runs, read once per runner
            self._rates = {}
            for r in self.runner.store.runs():
                m = r.manifest
                if r.trained and m.get("train_seconds") and m.get("steps"):
                    self._rates.setdefault((m.get("method"), m.get("profile")), []).append(
                        float(m["train_seconds"]) / float(m["steps"]))
        rates = self._rates.get((exp.method, exp.profile))
        if not rates:
            return None
        steps = self.steps(exp, card)
        return None if steps is None else float(np.median(rates)) * steps

    #: seconds of a whole training run per second of its network's passes (forward, backward and
    #: the optimiser step: what :meth:`timed` times), for a profile with no finished run in
    #: the store to measure it from: start-up, mining, data loading and validation. 1.40-1.75
    #: (median 1.48) over the nine methods' regress runs on a 2-core machine, each run's
    #: ``train_seconds`` over its epochs' ``model_seconds``.
    ENGINE_OVERHEAD = 1.5

    def engine_overhead(self, profile: str) -> float:
        """:data:`ENGINE_OVERHEAD`, measured on the store's finished runs of ``profile`` where it has
        some (their median): a ratio of two times of one run, so it holds whatever load it ran under."""
        if self._overhead is None:
            self._overhead = {}
            for r in self.runner.store.runs() if self.runner.store is not None else []:
                epochs = r.manifest.get("history") if r.trained else None
                try:                   # the run's wall time (start-up included) over its passes' time
                    total = float(r.manifest["train_seconds"])
                    model = sum(float(e["model_seconds"]) for e in epochs)
                except (KeyError, TypeError, ValueError):    # no history, or one of another version
                    continue
                if model > 0 and total >= model:
                    self._overhead.setdefault(r.manifest.get("profile"), []).append(total / model)
        measured = self._overhead.get(profile)
        return float(np.median(measured)) if measured else self.ENGINE_OVERHEAD

    def timed_pass(self, exp: Experiment, card: Card, *, training: bool) -> float:
        """Seconds per cloud of ``exp``'s network on this machine now: a training pass (forward,
        backward, an Adam step; training mode) or an evaluation pass (eval mode, no gradients), on
        random clouds (no data read, nothing stored). The faster of two passes after a warm-up,
        over one training step's clouds (or one evaluation batch), or as many as fit in about a
        second where that is fewer; timed once per network, mode and device."""
        import json

        import torch

        from .embed import resolve_device
        from .train import initial_model
        from .train.optim import build_optimizer

        recipe = exp.training_recipe()
        dev = resolve_device(self.runner.device)
        most = recipe.queries_per_batch * recipe.clouds_per_tuple if training else int(card.get("eval.batch_size", 16))
        key = (json.dumps(card.data.get("model"), sort_keys=True, default=str), recipe.num_points, most,
               training, str(dev), torch.get_num_threads())
        if key in self._timed:
            return self._timed[key]
        net = initial_model(card, exp.seed).to(dev).train(training)
        opt = build_optimizer(recipe.optimizer, net.parameters(), 1e-6)
        gen = torch.Generator().manual_seed(0)

        def timed(n: int) -> float:
            x = (torch.rand(n, recipe.num_points, 3, generator=gen) * 2 - 1).to(dev)
            t0 = time.perf_counter()
            if training:
                opt.zero_grad(set_to_none=True)
                net(x).sum().backward()
                opt.step()
            else:
                with torch.no_grad():
                    net(x)
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
            return time.perf_counter() - t0

        n = min(2, most)
        timed(n)                                      # warm-up: the first pass allocates
        probe = timed(n) / n
        # the whole step (or batch) where it takes at most a second: fewer clouds cost more per cloud
        n = most if probe * most <= 1.0 else max(n, int(1.0 / probe))
        self._timed[key] = min(timed(n), timed(n)) / n
        return self._timed[key]

    def timed(self, exp: Experiment, card: Card) -> float | None:
        """Seconds to train ``exp`` on this machine: its network's timed training pass
        (:meth:`timed_pass`) times the clouds of a step, the steps of the run and the engine's
        overhead (:meth:`engine_overhead`). None where the steps are unknown."""
        steps = self.steps(exp, card)
        if not steps:
            return None
        recipe = exp.training_recipe()
        per_cloud = self.timed_pass(exp, card, training=True)
        return per_cloud * recipe.queries_per_batch * recipe.clouds_per_tuple * steps * self.engine_overhead(exp.profile)

    def evaluation(self, planned: Planned, datasets: Sequence[str], *, untrained: bool) -> float | None:
        """Seconds to evaluate ``planned`` on the ``datasets`` whose metrics its run does not store
        yet: the submaps each embeds times the network's timed evaluation pass, three times over
        with ``untrained`` (``prbench tables``: the trained network, the untrained one and the
        untrained one with data statistics), each pass counted only where its metrics are not
        stored. 0 when every one is stored; None where a count is unknown."""
        exp, run = planned.experiment, planned.run
        untrained = untrained and not exp.weights       # given weights have no untrained network
        passes = {}
        for d in datasets:
            n = 0 if run is not None and run.ready and run.metrics(d) is not None else 1
            if untrained and not (run is not None and run.untrained_metrics_path(d).is_file()):
                n += 2
            if n:
                passes[d] = n
        if not passes:
            return 0.0
        counts = {d: self.evaluation_clouds(d) for d in passes}
        if any(c is None for c in counts.values()):
            return None
        per_cloud = self.timed_pass(exp, planned.card, training=False)
        return per_cloud * sum(counts[d] * n for d, n in passes.items())

    def steps(self, exp: Experiment, card: Card) -> int | None:
        """The optimiser steps of training ``exp`` (its recipe's epochs of whole batches)."""
        r = exp.training_recipe()
        n = self.training_queries(exp.protocol)
        if n is None:
            return None
        per_epoch = min(n, r.max_queries_per_epoch or n) // r.queries_per_batch
        return int(per_epoch * r.epochs)
