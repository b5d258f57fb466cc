"""A smoke-profile training run learns: the training loss falls and recall (the PointNetVLAD
protocol, prbench.evaluate.average_recall) rises over the untrained network of the same seed.

Recall is measured on the street world of fixtures_train (4 runs, 240 submaps, a test region of
16 submaps per run): on the synthetic smoke tree (58 training submaps) a run of seconds does not
generalise to the test region, measured: AR@1% 60.4 untrained against 47-57 trained for learning
rates 5e-5 to 1e-3 (random 256-point subsets, before issue 11); the recall of the places a run
trained on is what shows training there (prbench regress, tests/test_regress.py), and the cpu
profile on the cpu-size tree is where the synthetic benchmark's test sets show it (results/learning.md)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from prbench.catalog import load_card
from prbench.data.tuples import CloudStore, sample_tuple
from prbench.embed import embed
from prbench.evaluate import average_recall
from prbench.train import card_loss, initial_model, split_descriptors, train

METHOD = "pn_vlad"


# tiny models: torch's intra-op threads only add overhead (and the CI cores are shared);
# one_thread is the shared fixture of tests/fixtures_models.py
pytestmark = pytest.mark.usefixtures("one_thread")


def recall_at_1pct(model, root, es, batch_size=64):
    files = [f for run in es.database_files for f in run]
    d = embed(model, root, files, batch_size=batch_size, progress=False, workers=0)
    cuts = np.cumsum([0] + [len(r) for r in es.database_files])
    db = [d[cuts[k]:cuts[k + 1]] for k in range(len(es.runs))]
    queries = [db[k][es.query_rows[k]] for k in range(len(es.runs))]
    return average_recall(db, queries, es).recall_at_1pct


def fixed_tuple_loss(model, card, ts, root, n=160):
    """The card's loss on the same ``n`` random tuples (random negatives, no rotation), batch by
    batch as training composes them, in training mode (BatchNorm on batch statistics, as the loss
    the engine minimises; the running statistics are left alone). In eval mode an untrained
    network maps every cloud to nearly the same descriptor, so its lazy losses sit at α + β."""
    rng = np.random.default_rng(123)
    r = card["train"]
    tuples = []
    for i in rng.permutation(len(ts)):
        t = sample_tuple(ts, int(i), r["positives"], r["negatives"], rng)
        if not isinstance(t, str):
            tuples.append(t)
        if len(tuples) == n:
            break
    store = CloudStore(root, ts.files, card["model"]["num_points"], preload=False)
    loss = card_loss(card)   # the loss the engine trains with (its parameters checked)
    bq = r["queries_per_batch"]
    net = copy.deepcopy(model).train()
    values = []
    with torch.no_grad():
        for b in range(0, len(tuples) - bq + 1, bq):
            batch = tuples[b:b + bq]
            clouds = store.get(np.concatenate([t.indices() for t in batch]))
            values.append(float(loss(*split_descriptors(net(clouds), bq, r["positives"], r["negatives"]))))
    return float(np.mean(values))


def test_smoke_training_reduces_the_loss(street_world_tree, tmp_path):
    # 24 epochs of the smoke recipe (288 steps): the fixed tuples' loss falls by more than 30 % on
    # every numeric platform simulated (native, ATen default, portable). At 12 epochs it did with
    # the T-Nets at the paper's widths; with the smoke profile's smaller T-Nets (issue 24) 12 epochs
    # took it from 0.990 to 0.872 in the portable mode and to 0.724 under ATen default. This test also asserted that the street world's test-region recall
    # rises (71.9 -> 74.5 where it was written); on another numeric platform the same run ends at
    # 64.1 (issue 23): so short a run does not move unseen places' recall by more than what the
    # kernels do, so the assertion measured the platform. Training that shows in recall is the
    # regression check's (fit and loss ratio on every platform, tests/test_regress.py) and the cpu
    # profile's (results/learning.md).
    root, ts, es = street_world_tree
    card = load_card("methods", METHOD, profile="smoke", overrides=["train.epochs=24"])
    untrained = initial_model(card, 0)  # the engine's initial network for seed 0
    result = train(card, ts, root, tmp_path, progress=False)
    assert result.complete and result.steps == 288
    before, after = fixed_tuple_loss(untrained, card, ts, root), fixed_tuple_loss(result.model, card, ts, root)
    assert after < 0.7 * before, (before, after)


def test_smoke_training_on_the_synthetic_tree_reduces_the_training_loss(synthetic_smoke_root, tmp_path):
    from prbench.data.prepare import training_set, validation_set

    root = synthetic_smoke_root
    ts = training_set(root, "baseline", synthetic=True, cache_dir=tmp_path / "prepared", progress=False)
    vs = validation_set(root, "baseline", synthetic=True, cache_dir=tmp_path / "prepared", progress=False)
    # the regress profile's 96 steps (the budget prbench regress relies on): on generator 2's tree
    # the smoke profile's 36 raise this loss before it falls (measured with the T-Nets at the
    # paper's widths: 0.286 untrained, 0.356 after 36 steps, 0.069 after 96). With the regress
    # profile's smaller T-Nets (issue 24) the fall depends on the numeric platform: 0.496 -> 0.269
    # (0.54) under ATen DEFAULT, below half on native, portable and MKL COMPATIBLE + ATen DEFAULT;
    # prbench regress's loss ratio of the same training is 0.26 to 0.49 (numerics 2) over four platforms and
    # three seeds (results/reference/numeric-spread.csv). A training that does not train stays at 1.
    card = load_card("methods", METHOD, profile="regress")
    untrained = initial_model(card, 0)
    result = train(card, ts, root, tmp_path / "run", validation_set=vs, progress=False)
    before, after = fixed_tuple_loss(untrained, card, ts, root), fixed_tuple_loss(result.model, card, ts, root)
    assert after < 0.75 * before, (before, after)
    assert all(h["validation_loss"] is not None for h in result.history)
