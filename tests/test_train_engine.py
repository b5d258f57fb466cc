"""The training engine on a small prepared tree (the street of fixtures_train): determinism,
resume to the same weights, corrupt checkpoints, NaN losses, skipped batches, mining, signals and
the command line. The smoke profile of PointNetVLAD (the fastest method) throughout."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from prbench.catalog import load_card
from prbench.data.tuples import epoch_batches, epoch_order
from prbench.train import (CheckpointError, TrainingDiverged, latest_checkpoint, load_checkpoint,
                           read_checkpoint, train, weights_digest)

METHOD = "pn_vlad"


# tiny models: torch's intra-op threads only add overhead (and the CI cores are shared);
# one_thread is the shared fixture of tests/fixtures_models.py
pytestmark = pytest.mark.usefixtures("one_thread")


def smoke(*overrides):
    return load_card("methods", METHOD, profile="smoke", overrides=list(overrides))


def run(card, street, out, **kw):
    root, ts = street
    kw.setdefault("progress", False)
    return train(card, ts, root, out, **kw)


def same_weights(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# mining from epoch 1, refreshed at iterations 1 and 4 of each epoch: a resumed run must carry the
# descriptor cache; 3 epochs of 6 batches
CARD = ("train.epochs=3", "train.max_queries_per_epoch=12", "train.mining.start_epoch=1",
        "train.mining.refresh_every=3", "train.mining.refresh_offset=1", "train.mining.sampled=20")


@pytest.fixture(scope="module")
def reference(street_tree, tmp_path_factory):
    """One uninterrupted run that the resume tests compare against."""
    out = tmp_path_factory.mktemp("reference")
    torch.set_num_threads(1)
    return run(smoke(*CARD), street_tree, out, validation_set=street_tree[1])


def test_the_reference_run(reference):
    r = reference
    assert r.complete and r.steps == 3 * 6 and len(r.history) == 3
    assert not r.model.training
    assert [h["steps"] for h in r.history] == [6, 6, 6]
    assert [h["mining_refreshes"] for h in r.history] == [0, 2, 2]  # iterations 1 and 4 from epoch 1
    assert [h["clouds"] for h in r.history] == [6 * 2 * 8] * 3        # B_q 2 of 1 + 2 + 4 + 1
    # the smoke profile's train.bn_decay.unscheduled = 0.9 reaches the loupe batch norms (0.999 in
    # the paper profile); the scheduled ones follow the TF schedule (0.5 at these steps)
    assert {round(m.decay, 6) for m in r.model.batch_norms(scheduled=False)} == {0.9}
    assert {round(m.decay, 6) for m in r.model.batch_norms(scheduled=True)} == {0.5}
    assert all(h["validation_loss"] is not None for h in r.history)
    assert r.checkpoint.name == "step-000000018.ckpt"
    state = read_checkpoint(r.checkpoint)
    assert state["complete"] and state["epoch"] == 3 and state["miner"]["cache"].shape[0] == 48
    assert (r.checkpoint.parent.parent / "train.log").read_text().count("epoch ") >= 3
    # the two newest checkpoints are kept
    assert sorted(p.name for p in r.checkpoint.parent.glob("*.ckpt")) == ["step-000000012.ckpt",
                                                                        "step-000000018.ckpt"]


def test_same_seed_same_weights_other_seed_other_weights(street_tree, tmp_path):
    card = smoke("train.epochs=1", "train.max_queries_per_epoch=8")
    a = run(card, street_tree, tmp_path / "a")
    b = run(card, street_tree, tmp_path / "b")
    c = run(card, street_tree, tmp_path / "c", seed=1)
    assert same_weights(a.model, b.model)
    assert not same_weights(a.model, c.model)


def test_stopping_mid_epoch_and_resuming_gives_the_same_weights(street_tree, reference, tmp_path):
    card = smoke(*CARD)
    part = run(card, street_tree, tmp_path, validation_set=street_tree[1], max_steps=9)  # epoch 1, iteration 3
    assert not part.complete and part.steps == 9
    state = read_checkpoint(part.checkpoint)
    assert (state["epoch"], state["iteration"]) == (1, 3) and state["miner"]["cache"] is not None
    done = run(card, street_tree, tmp_path, validation_set=street_tree[1])
    assert done.complete and done.steps == 18
    assert same_weights(done.model, reference.model)
    assert [h["train_loss"] for h in done.history] == [h["train_loss"] for h in reference.history]
    # a finished run returns at once
    again = run(card, street_tree, tmp_path)
    assert again.steps == 18 and same_weights(again.model, reference.model)


def test_a_corrupt_last_checkpoint_falls_back_to_the_previous_one(street_tree, reference, tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="prbench.train")
    card = smoke(*CARD)
    run(card, street_tree, tmp_path, validation_set=street_tree[1], max_steps=9)
    ckpts = sorted((tmp_path / "checkpoints").glob("*.ckpt"))
    assert [p.name for p in ckpts] == ["step-000000006.ckpt", "step-000000009.ckpt"]
    last = ckpts[-1]
    last.write_bytes(last.read_bytes()[:-4096])  # truncated
    done = run(card, street_tree, tmp_path, validation_set=street_tree[1])
    assert "step-000000009.ckpt is truncated" in caplog.text
    assert "resuming from step-000000006.ckpt" in caplog.text
    assert (tmp_path / "checkpoints" / "step-000000009.corrupt").exists()
    assert same_weights(done.model, reference.model)


def test_a_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(street_tree, tmp_path):
    card = smoke("train.epochs=2", "train.max_queries_per_epoch=8")
    calls = {"n": 0}

    def poisoned(q, pos, neg, other):
        calls["n"] += 1
        d = ((pos - q.unsqueeze(1)) ** 2).sum(-1).mean()
        return d * float("nan") if calls["n"] == 6 else d  # the 2nd step of epoch 2

    with pytest.raises(TrainingDiverged, match=r"training loss is nan at epoch 1, iteration 1, step 5") as e:
        run(card, street_tree, tmp_path, loss=poisoned)
    assert "step-000000004.ckpt" in str(e.value)
    found = latest_checkpoint(tmp_path / "checkpoints")
    assert found is not None and found[0].name == "step-000000004.ckpt" and found[1]["step"] == 4
    assert all(torch.isfinite(v).all() for v in found[1]["model"].values() if v.is_floating_point())


def test_faulty_tuples_skip_the_whole_batch(street_tree, tmp_path):
    root, ts = street_tree
    # 3 positives per tuple: the two ends of the street (x = 0 and x = 235) have only 2 within 10 m
    card = smoke("train.positives=3", "train.epochs=1", "train.mining.start_epoch=5")
    r = run(card, street_tree, tmp_path)
    faulty = {q for q in range(len(ts)) if len(ts.positives(q)) < 3}
    assert faulty == {0, len(ts) - 1}
    batches = epoch_batches(epoch_order(len(ts), 0, 0, 24), 2)  # B_q = 2, 24 queries per epoch
    expected = sum(any(int(k) in faulty for k in b) for b in batches)
    h = r.history[0]
    assert h["skipped_batches"] == expected and h["steps"] == len(batches) - expected
    assert h["faulty_tuples"] == ({"few_positives": expected} if expected else {})


def test_accumulation_trains_and_the_loader_is_measured(street_tree, tmp_path):
    r = run(smoke("train.epochs=1", "train.accumulate=4"), street_tree, tmp_path)
    h = r.history[0]
    assert h["steps"] == 12 and np.isfinite(h["train_loss"])
    # loading and the model are timed separately, and together within the epoch's wall time
    assert h["data_seconds"] > 0 and h["model_seconds"] > 0 and h["clouds_per_second"] > 0
    assert h["data_seconds"] + h["model_seconds"] <= h["seconds"]


def test_checkpoints_refuse_another_card(street_tree, reference, tmp_path):
    other = smoke(*CARD, "model.output_dim=8")
    with pytest.raises(CheckpointError, match="another model configuration"):
        load_checkpoint(reference.checkpoint, other)
    model, state = load_checkpoint(reference.checkpoint)  # the card stored in the checkpoint
    assert same_weights(model, reference.model) and not model.training
    model, _ = load_checkpoint(reference.checkpoint.parent.parent, smoke(*CARD))  # a run folder
    assert weights_digest(model) == weights_digest(reference.model)
    # resuming a folder with another card's checkpoints is refused, not mixed
    with pytest.raises(CheckpointError, match="belongs to a run with another card"):
        run(smoke(*CARD, "train.lr=0.5"), street_tree, reference.checkpoint.parent.parent)


# -- processes -------------------------------------------------------------------------------------

def _env():
    env = dict(os.environ, PRBENCH_NO_PROGRESS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env.pop("WORLD_SIZE", None)
    return env


def _cli(*args):
    return [sys.executable, "-m", "prbench.cli", *args]


def _train_args(root, out, *extra):
    return ["train", "--method", METHOD, "--profile", "smoke", "--synthetic", "--data-root", str(root),
            "--out", str(out), "--device", "cpu", "--threads", "1", *extra]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_saves_a_checkpoint_before_exiting(synthetic_smoke_root, tmp_path, signum):
    out = tmp_path / "run"
    proc = subprocess.Popen(_cli(*_train_args(synthetic_smoke_root, out, "--set", "train.epochs=200")),
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list((out / "checkpoints").glob("*.ckpt")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stdout.read()
            time.sleep(0.2)
        proc.send_signal(signum)
        text, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signum, text
    assert "checkpoint" in text and "saved" in text
    path, state = latest_checkpoint(out / "checkpoints")
    assert not state["complete"] and state["step"] >= 1 and state["epoch"] < 200
    # the same command continues from it (here: one more step)
    res = subprocess.run(_cli(*_train_args(synthetic_smoke_root, out, "--set", "train.epochs=200",
                                           "--max-steps", str(state["step"] + 1))),
                         env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"resuming from {path.name}" in res.stderr
    assert read_checkpoint(latest_checkpoint(out / "checkpoints")[0])["step"] == state["step"] + 1


def test_ctrl_c_through_a_pipe_whose_reader_is_gone_keeps_the_work_and_exits_130(synthetic_smoke_root, tmp_path):
    """Issue 24: ``prbench train ... 2>&1 | tee log`` and Ctrl-C. The terminal's SIGINT reaches
    ``tee`` too, so prbench's next write (a progress bar refresh, the signal's own warning) meets a
    closed pipe. That loses output, never the work: the checkpoint is saved, the run folder kept,
    the exit status is the signal's (it was 0, with the folder deleted)."""
    import select

    out = tmp_path / "run"
    env = _env()
    env.pop("PRBENCH_NO_PROGRESS")        # the bars on: they write at every step
    proc = subprocess.Popen(_cli(*_train_args(synthetic_smoke_root, out, "--set", "train.epochs=200")),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        seen, deadline = b"", time.monotonic() + 180
        while b"train pn_vlad" not in seen and time.monotonic() < deadline:   # the training's bar
            assert proc.poll() is None, seen.decode(errors="replace")
            if select.select([proc.stdout], [], [], 0.2)[0]:
                seen += os.read(proc.stdout.fileno(), 65536)
        assert b"train pn_vlad" in seen, seen.decode(errors="replace")
        proc.stdout.close()                # the reader goes, as tee does
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGINT
    path, state = latest_checkpoint(out / "checkpoints")
    assert not state["complete"] and state["step"] >= 1


def test_cli_resolves_every_name_before_work(capsys):
    from prbench.cli import main

    assert main(["train", "--method", "pn_vlda", "--synthetic"]) == 2
    assert "unknown method 'pn_vlda'; did you mean 'pn_vlad'" in capsys.readouterr().err
    assert main(["train", "--method", METHOD, "--loss", "triplett", "--synthetic"]) == 2
    assert "did you mean 'triplet'" in capsys.readouterr().err
    assert main(["train", "--method", METHOD, "--protocol", "basline", "--synthetic"]) == 2
    assert "did you mean 'baseline'" in capsys.readouterr().err
    assert main(["train", "--method", METHOD, "--set", "train.epoch=3", "--synthetic"]) == 2
    assert "train.epochs" in capsys.readouterr().err
    assert main(["train", "--method", METHOD, "--profile", "smoek", "--synthetic"]) == 2
    assert "did you mean 'smoke'" in capsys.readouterr().err


def test_mined_negatives_are_nearer_than_random_ones_in_the_trained_networks_space(street_tree, reference):
    from prbench.mining import LatentKNNMiner

    _, ts = street_tree
    state = read_checkpoint(reference.checkpoint)
    cache = state["miner"]["cache"].numpy()  # descriptors of every training submap, eval mode
    miner = LatentKNNMiner(start_epoch=0, refresh_every=1, refresh_offset=0, sampled=20, hard=2)
    miner.refresh(cache)
    rng = np.random.default_rng(0)
    mined, rand = [], []
    for i in range(len(ts)):
        negs = miner.negatives(ts, i, cache[i], 4, rng)
        d = ((cache[negs] - cache[i]) ** 2).sum(axis=1)
        mined.append(d[:2].mean())
        rand.append(d[2:].mean())
    assert np.mean(mined) < np.mean(rand)
