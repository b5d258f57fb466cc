"""What training adds (issue 11): chance recall, the untrained baselines, the training-places set,
the training curve and the float accuracy of training-mode batch norm."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from prbench.catalog import load_card
from prbench.data.sets import EvaluationSet
from prbench.data.neighbours import evaluation_neighbours
from prbench.data.build import training_places_set
from prbench.evaluate import average_recall, chance_recall

pytestmark = pytest.mark.usefixtures("one_thread")


def _hand_set(seed=3, runs=3, n=40):
    rng = np.random.default_rng(seed)
    coords = [np.c_[np.linspace(0, 300, n) + rng.normal(0, 2, n), rng.normal(0, 2, n)] for _ in range(runs)]
    rows = [np.flatnonzero(c[:, 0] > 150) for c in coords]
    ptr, idx = evaluation_neighbours(coords, rows, 25.0)
    names = [f"r{k}" for k in range(runs)]
    return EvaluationSet("hand", names, [[f"{k}/{i}.bin" for i in range(n)] for k in names], coords, rows,
                         ptr, idx, "h")


def test_chance_recall_is_the_expectation_of_random_descriptors():
    es = _hand_set()
    lens = [len(f) for f in es.database_files]
    chance = chance_recall(lens, es, [len(r) for r in es.query_rows])
    rng = np.random.default_rng(0)
    at1, at1p = [], []
    for _ in range(400):                       # descriptors that carry no information
        db = [rng.normal(size=(n, 8)) for n in lens]
        r = average_recall(db, [db[k][es.query_rows[k]] for k in range(len(lens))], es)
        at1.append(r.recall_at_1)
        at1p.append(r.recall_at_1pct)
    for exact, draws in ((chance["recall_at_1"], at1), (chance["recall_at_1pct"], at1p)):
        se = np.std(draws) / np.sqrt(len(draws))
        assert abs(np.mean(draws) - exact) < 4 * se, (exact, np.mean(draws), se)
    # about 25 m of 300 m holds ~6 of 40 submaps: far from 0 and 100, so the check has teeth
    assert 5 < chance["recall_at_1"] < 40


def test_the_training_places_set_scores_perfect_descriptors_at_100(synthetic_smoke_root, tmp_path):
    from prbench.data.prepare import training_set

    ts = training_set(synthetic_smoke_root, "baseline", synthetic=True, cache_dir=tmp_path, progress=False)
    es = training_places_set(ts)
    assert es.dataset.endswith("-training-places") and len(es.runs) >= 2
    assert sum(len(f) for f in es.database_files) <= len(ts.files)
    # every training submap of the set is a query of its own run
    assert all(len(r) == len(f) for r, f in zip(es.query_rows, es.database_files))
    db = [np.asarray(c, dtype=np.float64) for c in es.database_coords]     # position = a perfect descriptor
    r = average_recall(db, [db[k][es.query_rows[k]] for k in range(len(db))], es)
    assert r.recall_at_1 == pytest.approx(100.0)
    with pytest.raises(Exception, match="two"):
        training_places_set(ts, dataset="no-such-set")


def test_initial_model_is_the_network_a_run_starts_from(tmp_path):
    from prbench.train import initial_model, read_checkpoint, train
    from fixtures_train import hand_set, write_place_clouds

    card = load_card("methods", "pn_vlad", profile="smoke", overrides=["train.epochs=1"])
    coords = np.c_[np.arange(40) * 4.0, np.zeros(40)]
    files = [f"run{k // 20}/pointcloud/{k}.bin" for k in range(40)]
    write_place_clouds(tmp_path / "root", files, coords)
    ts = hand_set(coords, files)
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    model = initial_model(card, seed=0)
    assert torch.equal(torch.random.get_rng_state(), before)     # the caller's random state untouched
    assert not model.training
    result = train(card, ts, tmp_path / "root", tmp_path / "run", progress=False, max_steps=0)
    assert result.steps == 0
    start = read_checkpoint(result.checkpoint)["model"]
    mine = model.state_dict()
    assert set(start) == set(mine)
    assert all(torch.equal(start[k], mine[k]) for k in start)


def test_calibrated_batch_norms_hold_the_average_of_the_batch_statistics():
    from prbench.nn.layers import BatchNorm
    from prbench.train import calibrate_batch_norms

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.bn = BatchNorm(3)

        def forward(self, x):
            return self.bn(x)

    net = Net()
    rng = np.random.default_rng(1)
    batches = [torch.tensor(rng.normal(5.0 * k, 1.0 + k, (2, 50, 3)), dtype=torch.float32) for k in range(4)]
    momentum = net.bn.momentum
    calibrate_batch_norms(net, batches)
    assert not net.training and net.bn.momentum == momentum
    rows = [b.reshape(-1, 3).double() for b in batches]
    mean = torch.stack([r.mean(0) for r in rows]).mean(0)
    var = torch.stack([r.var(0, unbiased=net.bn.bessel) for r in rows]).mean(0)
    np.testing.assert_allclose(net.bn.running_mean.numpy(), mean.numpy(), rtol=1e-5)
    np.testing.assert_allclose(net.bn.running_var.numpy(), var.numpy(), rtol=1e-4)


def test_training_mode_batch_norm_statistics_are_accurate_at_a_large_mean():
    """Issue 11, item 6: 12,288 rows whose |mean|/std is 18 (SOE-Net's first OE unit on seeded
    weights). torch.native_batch_norm's one-pass float32 mean errs by ~6e-5 std here; the
    two-pass statistics by a few 1e-6, as TensorFlow's kernel (3.2e-6)."""
    from prbench.nn.layers import BatchNorm

    rng = np.random.default_rng(0)
    x64 = rng.normal(18.0, 1.0, (12288, 64))
    bn = BatchNorm(64).train()
    with torch.no_grad():
        y = bn(torch.tensor(x64, dtype=torch.float32)).double().numpy()
    x32 = x64.astype(np.float32).astype(np.float64)           # the float32 input, exactly
    ref = (x32 - x32.mean(0)) / np.sqrt(x32.var(0) + bn.eps)
    assert np.abs(y - ref).max() < 2e-5
    native, _, _ = torch.native_batch_norm(torch.tensor(x64, dtype=torch.float32), None, None, None, None,
                                           True, 0.0, bn.eps)
    # what the test would catch: the one-pass kernel's error is several times larger
    assert np.abs(native.double().numpy() - ref).max() > 2 * np.abs(y - ref).max()


def test_the_training_curve_is_recorded_every_curve_steps(tmp_path):
    from prbench.train import CURVE_STEPS, train
    from fixtures_train import hand_set, write_place_clouds

    card = load_card("methods", "pn_vlad", profile="smoke", overrides=["train.epochs=2"])
    coords = np.c_[np.arange(80) * 4.0, np.zeros(80)]
    files = [f"run{k // 40}/pointcloud/{k}.bin" for k in range(80)]
    write_place_clouds(tmp_path / "root", files, coords)
    result = train(card, hand_set(coords, files), tmp_path / "root", tmp_path / "run", progress=False)
    import json

    h = json.loads((tmp_path / "run" / "history.json").read_text())
    assert h["curve_steps"] == CURVE_STEPS
    assert [c["step"] for c in h["curve"]] == list(range(CURVE_STEPS, result.steps + 1, CURVE_STEPS))
    assert all(np.isfinite(c["loss"]) for c in h["curve"])


def test_a_run_with_dropout_is_the_same_with_a_cold_and_a_warm_point_cache(tmp_path, monkeypatch):
    from prbench.train import read_checkpoint, train
    from fixtures_train import hand_set, write_place_clouds

    monkeypatch.setenv("PRBENCH_HOME", str(tmp_path / "home"))
    card = load_card("methods", "pcan", profile="regress", overrides=["train.epochs=1"])
    coords = np.c_[np.arange(40) * 4.0, np.zeros(40)]
    files = [f"run{k // 20}/pointcloud/{k}.bin" for k in range(40)]
    write_place_clouds(tmp_path / "root", files, coords)
    ts = hand_set(coords, files)
    weights = []
    for k in range(2):                      # the first run fills the point cache, the second reads it
        r = train(card, ts, tmp_path / "root", tmp_path / f"run{k}", progress=False, max_steps=6)
        weights.append(read_checkpoint(r.checkpoint)["model"])
    assert any((tmp_path / "home").rglob("*.npz"))
    assert all(torch.equal(weights[0][n], weights[1][n]) for n in weights[0])
