"""A method card that names its own model class (``model.class``), as a plugin's card may."""

from __future__ import annotations

import pytest
import torch
import yaml

from prbench.cli import main
from prbench.errors import CardError, PrbenchError
from prbench.models import build_model, count_parameters

CARD = {"name": "toy_class", "base": "prbench:methods/_base.yaml",
        "model": {"class": "model_classes:ToyNet", "hidden": 16}}


class_source = '''
import torch, torch.nn as nn, torch.nn.functional as F

class ToyNet(nn.Module):
    def __init__(self, output_dim=256, hidden=8):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(3, hidden), nn.ReLU(), nn.Linear(hidden, output_dim))

    def forward(self, points):
        return F.normalize(self.mlp(points).amax(1), dim=1)
'''


@pytest.fixture
def class_module(tmp_path, monkeypatch):
    (tmp_path / "model_classes.py").write_text(class_source)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_card_builds_its_own_model_class_with_its_keys(class_module):
    card = {**CARD, "model": {**CARD["model"], "num_points": 64, "local_dim": 32, "clusters": 4,
                              "output_dim": 12, "gating": True, "backbone": None, "attention": None,
                              "aggregator": None, "head": None}}
    model = build_model(card)
    assert type(model).__name__ == "ToyNet" and model.embed_dim == 12
    assert model.mlp[0].out_features == 16                     # its own key reached it
    assert model.card["model"]["class"] == "model_classes:ToyNet"
    out = model(torch.rand(3, 64, 3))
    assert out.shape == (3, 12) and torch.allclose(out.norm(dim=1), torch.ones(3))
    assert count_parameters(card) == sum(p.numel() for p in model.parameters())


def test_bad_model_classes_are_clear_errors(class_module):
    with pytest.raises(CardError, match="cannot import 'no_such_module'"):
        build_model({**CARD, "model": {"class": "no_such_module:Net", "output_dim": 8}})
    with pytest.raises(CardError, match="has no 'Missing'"):
        build_model({**CARD, "model": {"class": "model_classes:Missing", "output_dim": 8}})
    with pytest.raises(PrbenchError, match="model.hidden"):
        build_model({**CARD, "model": {"class": "model_classes:ToyNet", "output_dim": 8, "hiden": 3}})
    with pytest.raises(CardError, match="not a torch.nn.Module"):
        build_model({**CARD, "model": {"class": "model_classes:F", "output_dim": 8}})


def test_a_class_card_trains_and_evaluates_through_run(class_module, synthetic_smoke_root, tmp_path, capsys):
    cards = tmp_path / "cards" / "methods"
    cards.mkdir(parents=True)
    (cards / "toy_class.yaml").write_text(yaml.safe_dump(CARD))
    rc = main(["-q", "--cards", str(tmp_path / "cards"), "run", "--methods", "toy_class", "--datasets", "oxford",
               "--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke",
               "--results", str(tmp_path / "results"), "--threads", "1"])
    out = capsys.readouterr().out
    assert rc == 0 and "| toy_class" in out
