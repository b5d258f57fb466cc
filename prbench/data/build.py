"""The sets of a validated tree, built as the official ``generating_queries/`` scripts build them.

:func:`build_training_set`: a protocol's training set (the rows of its training runs outside every
test region) or validation set (the rows inside); :func:`build_evaluation_set`: a dataset's
evaluation set (every row of a test run in the database, its in-region rows, or every row, as
queries); :func:`training_places_set`: the evaluation protocol on the places a training set holds.
:func:`input_hash` is the hash of every input of a set (CSV bytes, resolved cards, the protocol,
the prbench and format versions): the set's ``data_hash`` and its cache key. :func:`build_sets`
yields every set ``prbench prepare`` writes.
"""

from __future__ import annotations

import hashlib
import json
import logging
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..errors import PrbenchError
from .neighbours import evaluation_neighbours, in_test_region, training_tuples
from .sets import FORMAT_VERSION, EvaluationSet, TrainingSet

log = logging.getLogger("prbench.data")


def _centres(cards: Iterable[Mapping]) -> tuple[list, list]:
    cs, ws = [], []
    for c in cards:
        region = c.get("test_region") or {}
        for p in region.get("centres") or []:
            cs.append([float(p[0]), float(p[1])])
            ws.append(float(region.get("half_width", 150.0)))
    return cs, ws


def _radius(cards: Sequence[Mapping], key: str, what: str) -> float:
    values = {}
    for c in cards:
        try:
            values[c["name"]] = float(c["radii"][key])
        except (KeyError, TypeError):
            raise PrbenchError(f"datasets/{c['name']}.yaml has no radii.{key} (needed for the {what})") from None
    if len(set(values.values())) > 1:
        raise PrbenchError(f"the datasets of one protocol disagree on radii.{key}: {values}")
    return next(iter(values.values()))


def _hash(obj) -> str:
    from .. import __version__

    blob = json.dumps({"prbench": __version__, "format": FORMAT_VERSION, **obj}, sort_keys=True,
                      default=str, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _protocol_datasets(proto: Mapping, synthetic: bool) -> list[str]:
    from .sources import dataset_names

    return dataset_names(proto["train"], synthetic=synthetic)


def build_training_set(report, proto: Mapping, train_datasets: Sequence[str], kind: str = "training") -> TrainingSet:
    """The training (rows outside every box) or validation (rows inside, ``kind="validation"``)
    set of a protocol, from a validated tree (:func:`prbench.data.validate.validate_tree`)."""
    cards = [report.cards[d] for d in train_datasets]
    centres, widths = _centres(cards)
    pos_r = _radius(cards, proto["positive_radius"], f"{proto['name']} positives")
    neg_r = _radius(cards, proto["negative_radius"], f"{proto['name']} negatives")
    files: list[str] = []
    coords: list[np.ndarray] = []
    parts = []
    for d in train_datasets:
        for table in report.tables.get((d, "train"), []):
            inside = in_test_region(table.coords, centres, widths) if centres else np.zeros(len(table), bool)
            keep = inside if kind == "validation" else ~inside
            rows = np.flatnonzero(keep)
            start = len(files)
            tf = table.files
            files.extend(tf[r] for r in rows)
            coords.append(table.coords[rows])
            parts.append((d, table.run, start, len(files)))
    xy = np.concatenate(coords) if coords else np.zeros((0, 2))
    data_hash = input_hash(report, proto, train_datasets, kind)
    log.info("%s %s: %d submaps (positives within %g m, negatives beyond %g m)",
             proto["name"], kind, len(files), pos_r, neg_r)
    pos_ptr, pos_idx, nn_ptr, nn_idx = training_tuples(xy, pos_r, neg_r)
    return TrainingSet(proto["name"], files, xy, pos_ptr, pos_idx, nn_ptr, nn_idx, data_hash, kind=kind,
                       parts=parts, radii={"positive": pos_r, "negative": neg_r})


def _queries_rule(card: Mapping) -> str:
    rule = card.get("queries")
    if rule is None:
        return "all" if not (card.get("test_region") or {}).get("centres") else "in_test_region"
    if rule not in ("all", "in_test_region"):
        raise PrbenchError(f"datasets/{card['name']}.yaml: queries: {rule!r} must be all or in_test_region")
    return rule


def training_places_set(ts: "TrainingSet", dataset: str | None = None, radius: float = 25.0) -> EvaluationSet:
    """The evaluation protocol applied to the places a training set holds (``prbench regress``'s
    *fit* metric): one "run" per run of the training set (of ``dataset``, default its first),
    every training submap of it both database and query, true neighbours the submaps of another
    run within ``radius`` (25 m, the evaluation radius). What it measures is how well a network
    retrieves the places it was trained on, which a broken training loop or loss ruins even at a
    budget too small to change the recall of unseen places."""
    parts = [p for p in ts.parts if dataset is None or p[0] == dataset]
    if dataset is None and parts:
        parts = [p for p in parts if p[0] == parts[0][0]]
    if len(parts) < 2:
        raise PrbenchError(f"the {ts.protocol} {ts.kind} set has {len(parts)} run(s) of "
                           f"{dataset or 'its first dataset'}: the training-places recall needs two")
    name = parts[0][0]
    db_files = [ts.files[s:e] for _, _, s, e in parts]
    db_coords = [ts.coords[s:e] for _, _, s, e in parts]
    q_rows = [np.arange(e - s) for _, _, s, e in parts]
    ptr, idx = evaluation_neighbours(db_coords, q_rows, radius)
    data_hash = _hash({"training_places": ts.data_hash, "dataset": name, "radius": float(radius)})
    return EvaluationSet(f"{name}-training-places", [run for _, run, _, _ in parts], db_files, db_coords,
                         q_rows, ptr, idx, data_hash, radius=radius)


def build_evaluation_set(report, dataset: str) -> EvaluationSet:
    """The evaluation set of one dataset from a validated tree."""
    card = report.cards[dataset]
    tables = report.tables.get((dataset, "test"), [])
    rule = _queries_rule(card)
    centres, widths = _centres([card])
    radius = float(card["radii"]["evaluation"])
    db_files, db_coords, q_rows = [], [], []
    for t in tables:
        db_files.append(t.files)
        db_coords.append(t.coords)
        mask = np.ones(len(t), bool) if rule == "all" else in_test_region(t.coords, centres, widths)
        q_rows.append(np.flatnonzero(mask))
    ptr, idx = evaluation_neighbours(db_coords, q_rows, radius)
    data_hash = input_hash(report, None, [dataset], "evaluation")
    es = EvaluationSet(dataset, [t.run for t in tables], db_files, db_coords, q_rows, ptr, idx, data_hash,
                       radius=radius)
    log.info("%s evaluation: %d runs, %d database and %d query submaps, %d pairs",
             dataset, len(es.runs), sum(map(len, db_files)), es.num_queries, es.num_pairs)
    for run, rows in zip(es.runs, q_rows):
        if len(rows) == 0:
            log.warning("warning: %s run %s has no query inside the test region (the official "
                        "script fails here with 'X is an empty array')", dataset, run)
    return es


def input_hash(report, proto: Mapping | None, datasets: Sequence[str], kind: str) -> str:
    """The input hash of a set, computed before building it (the cache key)."""
    if kind == "evaluation":
        (d,) = datasets
        card = report.cards[d]
        return _hash({"kind": "evaluation", "card": card,
                      "runs": [[t.run, t.csv, t.csv_sha256] for t in report.tables.get((d, "test"), [])]})
    return _hash({"kind": kind, "protocol": dict(proto), "cards": {d: report.cards[d] for d in datasets},
                  "runs": [[d, t.run, t.csv, t.csv_sha256] for d in datasets
                           for t in report.tables.get((d, "train"), [])]})


def build_sets(report, protos: Sequence[Mapping], train_of: Mapping[str, Sequence[str]], eval_names: Sequence[str]):
    """Yield ``(kind, name, set, official file names)`` for every set ``prepare`` writes, from a
    validated tree: each protocol's training set (and its own validation set), then each dataset's
    evaluation set. Everything ``prepare`` computes, without the file I/O."""
    for p in protos:
        official = p.get("official_files") or {}
        yield ("training", p["name"], build_training_set(report, p, train_of[p["name"]], "training"),
               (official.get("train") or f"training_queries_{p['name']}.pickle",))
        if (p.get("validation") or p["name"]) == p["name"]:
            yield ("validation", p["name"], build_training_set(report, p, train_of[p["name"]], "validation"),
                   (official.get("validation") or f"test_queries_{p['name']}.pickle",))
    for d in eval_names:
        oname = report.cards[d].get("official_name") or d
        yield ("evaluation", d, build_evaluation_set(report, d),
               (f"{oname}_evaluation_database.pickle", f"{oname}_evaluation_query.pickle"))
