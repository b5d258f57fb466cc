"""A loss and a miner are resolved once, against their signatures (prbench.specs): a parameter the
user sets that the target does not take is an error, before any data or run folder exists; what a
card's base chain carries for another loss is left out; the checkpoint and the run record name the
loss that was actually trained."""

from __future__ import annotations

import json

import pytest
import torch

from prbench.catalog import load_card
from prbench.errors import PrbenchError
from prbench.experiment import experiment
from prbench.specs import keyword_parameters, resolve_call
from prbench.train import CheckpointError, latest_checkpoint, loss_spec, miner_spec, train

pytestmark = pytest.mark.usefixtures("one_thread")


def test_keyword_parameters_of_plain_star_kwargs_and_uninspectable_targets():
    def f(a, b=1, *args, c, **kw):
        pass

    def g(a, *, c=2):
        pass

    assert keyword_parameters(g) == ["a", "c"]
    assert keyword_parameters(f) is None                     # takes any keyword
    assert keyword_parameters(f, named=True) == ["a", "b", "c"]


def test_hphn_leaves_out_the_base_cards_second_margin_and_a_swap_takes_it():
    spec = loss_spec(load_card("methods", "soe", profile="smoke"))
    assert spec.name == "hphn_quadruplet"
    assert spec.kwargs == {"margin": 0.5, "positive": "hardest"} and spec.unused == ("second_margin",)
    swapped = loss_spec(load_card("methods", "soe", profile="smoke", overrides=["loss.name=lazy_quadruplet"]))
    assert swapped.kwargs == {"margin": 0.5, "second_margin": 0.2, "positive": "hardest"}
    assert swapped.unused == ()
    # a loss without a second margin under a quadruplet card: the base's beta is not an error
    triplet = experiment("pn_vlad", "baseline", "smoke", loss="triplet").loss
    assert triplet.name == "triplet" and "second_margin" in triplet.unused


@pytest.mark.parametrize("overrides, message", [
    (["loss.second_margin=0.3"], "loss 'hphn_quadruplet' takes no parameter 'second_margin'; it takes margin, positive"),
    (["loss.name=triplet", "loss.second_margin=0.1"], "loss 'triplet' takes no parameter 'second_margin'"),
    (["loss={name: lazy_triplet, second_margin: 0.1}"], "loss 'lazy_triplet' takes no parameter 'second_margin'"),
    (["train.mining.name=none", "train.mining.hard=3"], "miner 'none' takes no parameter 'hard'"),
])
def test_a_parameter_the_target_does_not_take_is_an_error_naming_the_ones_it_does(overrides, message):
    with pytest.raises(PrbenchError, match=message) as e:
        experiment("soe", "baseline", "smoke", overrides)
    assert "drop --set" in (e.value.hint or "")


def test_switching_the_miner_off_leaves_out_the_card_s_mining_parameters():
    spec = miner_spec(load_card("methods", "pn_vlad", profile="smoke", overrides=["train.mining.name=none"]))
    assert spec.name == "none" and spec.kwargs == {}
    assert set(spec.unused) >= {"start_epoch", "refresh_every", "sampled", "hard"}


def test_resolve_call_canonicalises_aliases_and_drops_none_defaults():
    from prbench.catalog import LOSSES

    spec = resolve_call(LOSSES, "loss", {"name": "hphn", "margin": None, "positive": "closest"},
                        where="here", key="loss")
    assert spec.name == "hphn_quadruplet" and spec.kwargs == {"positive": "closest"}
    assert spec.record() == {"name": "hphn_quadruplet", "params": {"positive": "closest"}}


def test_an_experiment_resolves_its_card_once(monkeypatch):
    exp = experiment("pn_vlad", "baseline", "smoke", ["loss.margin=0.4"])
    import prbench.experiment as experiment_module

    def no_more(*a, **k):
        raise AssertionError("the card was resolved again")

    monkeypatch.setattr(experiment_module, "load_card", no_more)
    assert exp.card() is exp.card() and exp.card().get("loss.margin") == 0.4
    assert exp.loss.kwargs["margin"] == 0.4
    # equality and hashing ignore the derived fields
    assert exp == experiment_module.Experiment(exp.method, exp.protocol, exp.profile, exp.overrides, exp.seed)


def _tiny(street, out, **kw):
    root, ts = street
    card = load_card("methods", "pn_vlad", profile="smoke", overrides=["train.epochs=1", "train.max_queries_per_epoch=4"])
    return train(card, ts, root, out, progress=False, **kw)


def test_the_checkpoint_names_the_loss_that_was_trained_and_refuses_another_on_resume(street_tree, tmp_path):
    def pull(q, pos, neg, other):
        return ((pos - q.unsqueeze(1)) ** 2).sum(-1).mean()

    r = _tiny(street_tree, tmp_path / "given", loss=pull)
    _, state = latest_checkpoint(r.checkpoint.parent)
    assert state["loss"]["name"] is None and state["loss"]["callable"].endswith("pull")
    history = json.loads((tmp_path / "given" / "history.json").read_text())
    assert history["loss"]["callable"] == state["loss"]["callable"]

    r = _tiny(street_tree, tmp_path / "card")
    _, state = latest_checkpoint(r.checkpoint.parent)
    assert state["loss"]["name"] == "lazy_quadruplet"
    assert state["loss"]["params"] == {"margin": 0.5, "second_margin": 0.2, "positive": "closest"}
    assert state["miner_spec"]["name"] == "latent_knn"
    # the card's run folder resumed with another loss: refused, not mixed
    with pytest.raises(CheckpointError, match="another loss"):
        _tiny(street_tree, tmp_path / "card", loss="triplet")
    assert torch.is_tensor(next(iter(state["model"].values())))
