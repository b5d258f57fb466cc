"""What training is measured against, per run (``Runner.evaluate_untrained``, ``_fit``,
``evaluate_objective``): the network the run starts from, evaluated as the trained one is (and with
its batch norms' statistics averaged over training batches: the network the first step sees), and
a fixed loss on fixed training tuples before and after (:mod:`prbench.train.objective`). Each is
stored in the run folder for its checkpoint and evaluation set."""

from __future__ import annotations

import logging

import numpy as np

from .experiment import Experiment

log = logging.getLogger("prbench.run")

#: training batches whose statistics the "data statistics" untrained baseline averages
CALIBRATION_BATCHES = 20


class Baselines:
    """The baselines of one :class:`~prbench.runner.Runner`'s runs (its store, data and device);
    the runner makes its own, so this module does not import it."""

    def __init__(self, runner):
        self.runner = runner

    def objective(self, run, exp: Experiment) -> dict:
        """``objective.json``: the fixed loss of the trained and the initial network, their ratio."""
        import json

        from .atomic import atomic_write_json
        from .embed import resolve_device
        from .train import initial_model
        from .train.objective import TUPLES, fixed_tuple_loss

        path = run.path / "objective.json"
        ts = self.runner.training_set(exp.protocol)
        key = {"checkpoint": run.manifest.get("checkpoint"), "data_hash": ts.data_hash, "tuples": TUPLES}
        if path.is_file():
            try:
                stored = json.loads(path.read_text())
                if all(stored.get(k) == v for k, v in key.items()):
                    return stored
            except (OSError, json.JSONDecodeError):
                log.warning("%s is unreadable; it will be recomputed", path)
        card, r = exp.card(), exp.training_recipe()
        kw = dict(num_points=r.num_points, positives=r.positives, negatives=r.negatives,
                  queries_per_batch=r.queries_per_batch, device=resolve_device(self.runner.device))
        with self.runner.store.lock(run):
            trained = fixed_tuple_loss(self.runner._model(self.runner.store.load(run.path), card), ts, self.runner.source.root, **kw)
        untrained = fixed_tuple_loss(initial_model(card, exp.seed), ts, self.runner.source.root, **kw)
        out = {**key, "loss": "lazy_quadruplet(margin=0.5, second_margin=0.2), training mode",
               "trained": trained, "untrained": untrained,
               "ratio": trained / untrained if untrained > 0 else float("nan")}
        atomic_write_json(path, out)
        return out

    def untrained(self, run, exp: Experiment, es) -> dict:
        """The untrained network's metrics on ``es`` (and with data statistics), stored in
        ``untrained/<set>.json``, each query's outcome beside them (``.queries.npz``)."""
        import json

        from .embed import resolve_device
        from .atomic import atomic_save, atomic_write_json
        from .train import calibrate_batch_norms, initial_model

        path = run.untrained_metrics_path(es.dataset)
        if path.is_file():
            try:
                stored = json.loads(path.read_text())
                if stored.get("evaluation_hash") == es.data_hash and "data_statistics" in stored:
                    return stored
            except (OSError, json.JSONDecodeError):
                log.warning("%s is unreadable; it will be recomputed", path)
        card = exp.card()
        metrics, _, _, outcomes = self.runner._measure(initial_model(card, exp.seed), card, es)
        metrics["untrained"] = "initial running statistics"
        dev = resolve_device(self.runner.device)
        batches = [b.to(dev) for b in self.calibration_batches(exp)]
        # the calibration passes run in training mode, so a dropout (PCAN's attention) draws from
        # torch's global generator: seeded here, the numbers do not depend on what this process
        # ran before (another table's runs, or none in a launcher's job)
        import torch

        with torch.random.fork_rng(devices=[dev] if dev.type == "cuda" else []):
            torch.manual_seed(int(exp.seed))
            calibrated_net = calibrate_batch_norms(initial_model(card, exp.seed).to(dev), batches)
        calibrated, _, _, _ = self.runner._measure(calibrated_net, card, es)
        metrics["data_statistics"] = {k: calibrated[k] for k in ("recall_at_1", "recall_at_1pct", "recall_at_n")}
        atomic_save(run.untrained_outcomes_path(es.dataset), outcomes.save)
        atomic_write_json(path, metrics)
        return metrics

    def calibration_batches(self, exp: Experiment) -> list:
        """20 batches of one training step's size, drawn from the training set with the run's seed."""
        from .data.tuples import CloudStore

        ts = self.runner.training_set(exp.protocol)
        recipe = exp.training_recipe()
        per_batch = recipe.queries_per_batch * recipe.clouds_per_tuple
        n = min(len(ts.files), per_batch * CALIBRATION_BATCHES)
        pick = np.random.default_rng([int(exp.seed), 0xCA11B]).permutation(len(ts.files))[:n]
        store = CloudStore(self.runner.source.root, [ts.files[i] for i in pick], recipe.num_points, workers=0, progress=False)
        clouds = store.get(np.arange(n))
        return [clouds[i:i + per_batch] for i in range(0, n, per_batch) if n - i >= 2]
