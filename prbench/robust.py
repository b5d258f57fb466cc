"""Robustness curves: a stored run's recall on an evaluation set whose queries (or both sides) are
perturbed (:mod:`prbench.data.perturb`), one point a size, evaluation only.

A point keeps the database descriptors the run's evaluation stored (the map is the map) and
embeds the perturbed query clouds, unless ``both``; a zero-size point is the clean evaluation
itself (the same stored descriptors and protocol, so the same numbers to the last digit). Each
point is stored in the run folder (``robust/<set>/<point>.json`` and its per-query outcomes), so
a sweep resumes where it stopped and a second call computes nothing. The summary of a curve is
Robo3D's resilience ratio, mRR: the mean over the non-zero sizes of perturbed / clean AR@1.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["Point", "robust_point", "resilience"]


@dataclass(frozen=True)
class Point:
    perturbation: str
    size: float
    both: bool = False                 # the database perturbed too (else the queries only)
    seed: int = 0

    @property
    def key(self) -> str:
        return f"{self.perturbation}-{self.size:g}-{'both' if self.both else 'queries'}-seed{self.seed}"


def _identity(point: Point) -> bool:
    return float(point.size) == 0.0


def robust_point(runner, run, exp, dataset: str, point: Point) -> dict:
    """The metrics (and ``outcomes``, each query's) of ``run`` on ``dataset`` under ``point``:
    stored, or computed now and stored."""
    from .atomic import atomic_save, atomic_write_json
    from .data.perturb import perturb_clouds
    from .data.tuples import load_clouds
    from .embed import embed_clouds
    from .errors import PrbenchError
    from .evaluate import average_recall
    from .intervals import read_outcomes

    es = runner.evaluation_set(dataset)
    if any((rows < 0).any() for rows in es.query_rows):
        raise PrbenchError(f"{es.dataset}: its queries are not rows of its database (separate query files), which "
                           f"prbench robust does not perturb", hint="evaluate a set prepared by prbench")
    folder = run.path / "robust" / es.dataset
    path, opath = folder / f"{point.key}.json", folder / f"{point.key}.queries.npz"
    checkpoint = run.manifest.get("checkpoint")
    if path.is_file():
        try:
            stored = json.loads(path.read_text())
            outcomes = read_outcomes(opath, es.data_hash)
            if stored.get("evaluation_hash") == es.data_hash and stored.get("checkpoint") == checkpoint \
                    and outcomes is not None:
                return {**stored, "outcomes": outcomes}
        except (OSError, json.JSONDecodeError):
            pass                                    # recomputed
    runner.evaluate(run, exp, dataset)              # the clean evaluation and its descriptors, stored
    with np.load(run.descriptors_path(es.dataset)) as z:
        desc, lens = z["descriptors"], z["run_lengths"].tolist()
    database, queries = es.runs_of(desc)
    t0 = time.perf_counter()
    clouds = 0
    if not _identity(point):
        card = exp.card()
        model = runner._model(run, card)
        recipe = exp.training_recipe()
        offsets = np.concatenate([[0], np.cumsum(lens)]).astype(int)
        # the clouds to perturb, one load and one embedding a point; a cloud's draw is keyed by its
        # place in the set's database order, so a query is perturbed alike as a query or (both) as
        # a database row
        keys = [offsets[n] + int(r) for n, rows in enumerate(es.query_rows) for r in rows]
        if point.both:
            keys += list(range(offsets[-1]))
        files = [f for run_files in es.database_files for f in run_files]
        raw = load_clouds(runner.source.root, [files[k] for k in keys], recipe.num_points, progress=False)
        moved = perturb_clouds(raw, point.perturbation, point.size, seed=point.seed, indices=keys)
        emb = embed_clouds(model, moved, batch_size=recipe.eval_batch_size, device=runner.device)
        counts = [len(rows) for rows in es.query_rows]
        queries = np.split(emb[:sum(counts)], np.cumsum(counts)[:-1])
        if point.both:
            database, _ = es.runs_of(emb[sum(counts):])
        clouds = len(keys)
    result = average_recall(database, queries, es)
    metrics = {"dataset": es.dataset, "evaluation_hash": es.data_hash, "checkpoint": checkpoint,
               "perturbation": point.perturbation, "size": point.size, "both": point.both, "seed": point.seed,
               "clouds_embedded": clouds, "seconds": round(time.perf_counter() - t0, 3),
               "recall_at_1": result.recall_at_1, "recall_at_1pct": float(result.recall_at_1pct),
               "recall_at_n": [float(x) for x in result.recall_at_n]}
    with runner.store.lock(run):
        atomic_save(opath, result.outcomes.save)
        atomic_write_json(path, metrics)
    return {**metrics, "outcomes": result.outcomes}


def resilience(clean: float, perturbed: list[float]) -> float | None:
    """Robo3D's resilience ratio: the mean of perturbed / clean (percent), over the non-zero sizes."""
    if not perturbed or clean <= 0:
        return None
    return float(np.mean([p / clean for p in perturbed]) * 100)
