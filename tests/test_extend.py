"""A run with more epochs continues a stored run that differs from it only in fewer epochs
(Runner.continue_shorter, RunStore.shorter, prbench.train.continuation): the weights, the
optimiser state and every epoch's loss are bit for bit those of the run trained from scratch, so
the longer run keeps its own run id and says in its manifest which run it continued."""

from __future__ import annotations

import pytest
import torch

from prbench.cli import main


@pytest.fixture(autouse=True)
def one_thread():
    """The smoke profile's thread count, so that the runner's runs are the ones `prbench run` plans
    (the threads are part of a run's identity)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# a third of the smoke profile's epoch, so that the test takes CI seconds (mining still refreshes
# before and after the step the longer run continues from)
SHORT = ["train.max_queries_per_epoch=8"]


def _runner(root, results, **kw):
    from prbench.data.sources import resolve_source
    from prbench.runner import Runner
    from prbench.store import RunStore

    return Runner(resolve_source(root, synthetic=True), RunStore(results), progress=False, **kw)


def _last_state(run):
    from prbench.train import latest_checkpoint

    return latest_checkpoint(run.checkpoint_dir, set_aside=False)[1]


def _same_tensors(a, b, where=""):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), f"{where} differs"
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same_tensors(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _same_tensors(x, y, f"{where}[{k}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


@pytest.mark.parametrize("method", ["pn_vlad", "soe"])
def test_more_epochs_continue_a_shorter_run_bit_for_bit(method, synthetic_smoke_root, tmp_path, capsys):
    from prbench.experiment import experiment

    runner = _runner(synthetic_smoke_root, tmp_path / "a")
    short = runner.ensure_trained(experiment(method, "baseline", "smoke", [*SHORT, "train.epochs=2"]))
    assert short.trained
    longer = experiment(method, "baseline", "smoke", SHORT)        # the smoke profile's 3 epochs
    planned = runner.plan(longer)
    assert planned.state == "resume" and planned.continues == (short.run_id, short.manifest["steps"])
    rc = main(["run", "--methods", method, "--datasets", "oxford", "--synthetic", "--dry-run", "--profile",
               "smoke", "--set", SHORT[0], "--data-root", str(synthetic_smoke_root), "--results", str(tmp_path / "a")])
    assert rc == 0 and f"resume from {short.run_id} (step {short.manifest['steps']:,})" in capsys.readouterr().out

    continued = runner.ensure_trained(longer)
    scratch = _runner(synthetic_smoke_root, tmp_path / "b").ensure_trained(longer)
    assert continued.trained and scratch.trained and continued.run_id == scratch.run_id
    assert continued.manifest["continued_from"]["run_id"] == short.run_id
    assert continued.manifest["continued_from"]["step"] == short.manifest["steps"]
    assert "continued_from" not in scratch.manifest
    a, b = _last_state(continued), _last_state(scratch)
    assert a["step"] == b["step"] > short.manifest["steps"] and a["complete"] and b["complete"]
    _same_tensors(a["model"], b["model"], "model")
    _same_tensors(a["optimizer"], b["optimizer"], "optimizer")
    assert [h["train_loss"] for h in a["history"]] == [h["train_loss"] for h in b["history"]]
    assert len(a["history"]) == 3
    assert _last_state(short)["step"] == short.manifest["steps"], "the shorter run was changed"
    assert main(["runs", "--results", str(tmp_path / "a")]) == 0
    assert f"(from {short.run_id}'s step {short.manifest['steps']})" in capsys.readouterr().out


def test_only_a_run_that_differs_in_epochs_alone_is_continued(synthetic_smoke_root, tmp_path):
    from prbench.experiment import experiment

    runner = _runner(synthetic_smoke_root, tmp_path)
    one = [*SHORT, "train.epochs=1"]
    runner.ensure_trained(experiment("pn_vlad", "baseline", "smoke", [*one, "train.lr=2e-4"]))
    runner.ensure_trained(experiment("pn_vlad", "baseline", "smoke", one, seed=1))
    assert runner.plan(experiment("pn_vlad", "baseline", "smoke", SHORT)).state == "train"
    shorter = runner.ensure_trained(experiment("pn_vlad", "baseline", "smoke", one), max_steps=2)
    assert runner.plan(experiment("pn_vlad", "baseline", "smoke", SHORT)).continues == (shorter.run_id, 2)
    # a longer run continues only a shorter one, and --retrain (continue_shorter=False) none
    assert runner.plan(experiment("pn_vlad", "baseline", "smoke", one)).continues is None
    fresh = _runner(synthetic_smoke_root, tmp_path, continue_shorter=False)
    assert fresh.plan(experiment("pn_vlad", "baseline", "smoke", SHORT)).state == "train"


def test_continue_checkpoint_refuses_another_card_or_no_more_epochs(tmp_path):
    from prbench.experiment import experiment
    from prbench.train import CheckpointError
    from prbench.train.continuation import continue_checkpoint

    card = experiment("pn_vlad", "baseline", "smoke").card()            # 3 epochs
    state = {"card": card.data, "epoch": 1, "step": 12}
    two = dict(card.data, train=dict(card.data["train"], epochs=2))
    for theirs, why in [(card.data, "not short of"), (dict(two, loss=dict(two["loss"], margin=0.9)), "another card")]:
        with pytest.raises(CheckpointError, match=why):
            continue_checkpoint(dict(state, card=theirs), card, tmp_path, source={"run_id": "x"})
    path = continue_checkpoint(dict(state, card=two, complete=True), card, tmp_path / "c", source={"run_id": "x"})
    from prbench.train import read_checkpoint

    out = read_checkpoint(path)
    assert out["card"] == card.data and not out["complete"] and out["continued_from"] == {"run_id": "x"}
