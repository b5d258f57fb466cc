"""``--set loss.margin=0.6`` is parsed and checked once (prbench.experiment.experiment) and reaches the
engine's loss as a value: nothing below the experiment resolves the loss, the miner or the
training recipe again."""

from __future__ import annotations

import json

import torch

from prbench.cli import main


def test_a_set_loss_value_is_resolved_once_and_reaches_the_loss(synthetic_smoke_root, tmp_path, monkeypatch):
    import prbench.losses
    import prbench.mining
    import prbench.specs
    import prbench.train.recipe

    calls: list[tuple[str, dict]] = []
    real = prbench.specs.resolve_call

    def counting(registry, kind, section, *args, **kwargs):
        calls.append((kind, dict(section)))
        return real(registry, kind, section, *args, **kwargs)

    for module in (prbench.specs, prbench.train.recipe, prbench.losses, prbench.mining):
        monkeypatch.setattr(module, "resolve_call", counting)
    built = []
    real_build = prbench.train.recipe.LOSSES.build

    def recording_build(name, **params):
        built.append((name, params))
        return real_build(name, **params)

    monkeypatch.setattr(prbench.train.recipe.LOSSES, "build", recording_build)
    recipes = []
    real_recipe = prbench.train.recipe.Recipe.from_card.__func__

    def counting_recipe(cls, card):
        recipes.append(card.name)
        return real_recipe(cls, card)

    monkeypatch.setattr(prbench.train.recipe.Recipe, "from_card", classmethod(counting_recipe))
    threads = torch.get_num_threads()
    try:
        results = tmp_path / "res"
        rc = main(["-q", "run", "--methods", "pn_vlad", "--datasets", "oxford", "--synthetic", "--data-root",
                   str(synthetic_smoke_root), "--profile", "smoke", "--results", str(results), "--set", "loss.margin=0.6",
                   "--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=8"])
    finally:
        torch.set_num_threads(threads)
    assert rc == 0
    losses = [section for kind, section in calls if kind == "loss"]
    assert len(losses) == 1 and losses[0]["margin"] == 0.6, calls
    assert len([k for k, _ in calls if k == "miner"]) == 1, calls
    assert recipes == ["pn_vlad"], recipes       # the recipe: read once, by experiment()
    # built twice from the one resolution: checked before any data, then the engine's
    assert [p["margin"] for _, p in built] == [0.6, 0.6], built
    (run_dir,) = [p for p in (results / "runs").glob("*/*/*") if p.is_dir()]
    assert json.loads((run_dir / "run.json").read_text())["loss"]["params"]["margin"] == 0.6
    assert json.loads((run_dir / "history.json").read_text())["loss"]["params"]["margin"] == 0.6
