"""Issue 28: a plugin's mistakes are one message naming the part, where it comes from, what was
expected and what came, exit 2, before any data is read (prbench.contracts). Each broken plugin
is a package on sys.path imported with ``--plugin``, its card in a ``--cards`` folder, run as a
researcher would (``prbench run --dry-run``)."""

from __future__ import annotations

import sys
import textwrap

import pytest

from prbench.cli import main

HEADER = """
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    from prbench.catalog import BLOCKS, LOSSES
"""

BLOCKS_SRC = """
    @BLOCKS.register("plug_bad_backbone")
    class BadBackbone(nn.Module):
        '''A backbone that breaks its contract: features 37 wide whatever local_dim says
        (wrong_width), or one vector a cloud instead of per-point features (global_vector).'''
        def __init__(self, out_dim=32, returns="wrong_width"):
            super().__init__()
            self.returns = returns
            self.fc = nn.Linear(3, 37 if returns == "wrong_width" else out_dim)
        def forward(self, points):
            x = self.fc(points)
            return x if self.returns == "wrong_width" else x.amax(1)
"""

CLASSES_SRC = """
    class NotNormalised(nn.Module):
        def __init__(self, output_dim=16):
            super().__init__()
            self.fc = nn.Linear(3, output_dim)
        def forward(self, points):
            return self.fc(points).amax(1) * 3.0

    class FailsInTraining(nn.Module):
        def __init__(self, output_dim=16):
            super().__init__()
            self.fc = nn.Linear(3, output_dim)
        def forward(self, points):
            if self.training:
                raise ValueError("boom in training mode")
            return F.normalize(self.fc(points).amax(1), dim=1)

    class NineteenWide(nn.Module):
        def __init__(self, output_dim=16):
            super().__init__()
            self.fc = nn.Linear(3, 19)
        def forward(self, points):
            return F.normalize(self.fc(points).amax(1), dim=1)
"""

LOSSES_SRC = """
    @LOSSES.register("plug_three_arguments")
    class ThreeArguments:
        def __init__(self, margin=0.5):
            self.margin = margin
        def __call__(self, query, positives, negatives):
            return (positives - query[:, None]).pow(2).sum(-1).mean()

    @LOSSES.register("plug_plain_function")
    def plain_function(query, positives, negatives, other_negative):
        return (positives - query[:, None]).pow(2).sum(-1).mean()

    @LOSSES.register("plug_detached")
    class Detached:
        def __init__(self, margin=0.5):
            self.margin = margin
        def __call__(self, query, positives, negatives, other_negative):
            return (positives.detach() - query.detach()[:, None]).pow(2).sum(-1).mean().requires_grad_()

    @LOSSES.register("plug_scaled_default")
    class ScaledDefault:
        def __init__(self, margin=0.5, scale=1.0):
            self.margin, self.scale = margin, scale
        def __call__(self, query, positives, negatives, other_negative):
            return self.scale * (positives - query[:, None]).pow(2).sum(-1).mean()

    @LOSSES.register("plug_per_query")
    class PerQuery:
        def __init__(self, margin=0.5):
            self.margin = margin
        def __call__(self, query, positives, negatives, other_negative):
            return (positives - query[:, None]).pow(2).sum(-1).mean(1)
"""

SMALL = """
name: {name}
base: prbench:methods/_base.yaml
model:
  num_points: 64
  local_dim: 32
  clusters: 4
  output_dim: 16
{model}
loss: {loss}
"""

POINTNET = "  backbone: {name: pointnet, widths: [16, 16, 16, 32], input_transform: false, feature_transform: false}"


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    from prbench import contracts
    from prbench.catalog import BLOCKS, LOSSES

    pkg = tmp_path / "src" / "brokenplug"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("".join(textwrap.dedent(part) for part in (HEADER, BLOCKS_SRC, CLASSES_SRC,
                                                                                LOSSES_SRC)))
    cards = tmp_path / "cards" / "methods"
    cards.mkdir(parents=True)
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    contracts._checked.clear()
    yield cards
    for reg in (BLOCKS, LOSSES):
        for name in [n for n in reg.names() if n.startswith("plug_")]:
            reg.unregister(name)
    for mod in [m for m in sys.modules if m == "brokenplug" or m.startswith("brokenplug.")]:
        del sys.modules[mod]
    contracts._checked.clear()


def _card(cards, name, *, model=POINTNET + "\n  aggregator: {name: netvlad}\n  head: {name: loupe_head}",
          loss="{name: lazy_quadruplet}"):
    (cards / f"{name}.yaml").write_text(SMALL.format(name=name, model=model, loss=loss))


def _dry_run(cards, method, synthetic_smoke_root, capsys) -> tuple[int, str]:
    rc = main(["--plugin", "brokenplug", "--cards", str(cards.parent), "run", "--methods", method, "--datasets",
               "oxford", "--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--dry-run"])
    return rc, capsys.readouterr().err


CASES = {
    # name: (card model section, card loss, what the message must say)
    "backbone_wrong_width": (
        "  backbone: {name: plug_bad_backbone, returns: wrong_width}\n  aggregator: {name: netvlad}\n"
        "  head: {name: loupe_head}", None,
        ["the aggregator block 'netvlad' (built-in) failed on its input of shape (2, 256, 37), the output of the "
         "backbone 'plug_bad_backbone'", "local_dim=32"]),
    "backbone_global_vector": (
        "  backbone: {name: plug_bad_backbone, returns: global_vector}\n  aggregator: {name: netvlad}\n"
        "  head: {name: loupe_head}", None,
        ["the aggregator block 'netvlad' (built-in) failed on its input of shape (2, 32), the output of the "
         "backbone 'plug_bad_backbone'", "per-point features (B, N, local_dim=32)"]),
    "class_not_normalised": (
        "  class: brokenplug:NotNormalised\n  backbone: null\n  aggregator: null\n  head: null\n  attention: null",
        None, ["model.class 'brokenplug:NotNormalised'", "not L2-normalised", "normalize(x, dim=1)"]),
    "class_nineteen_wide": (
        "  class: brokenplug:NineteenWide\n  backbone: null\n  aggregator: null\n  head: null\n  attention: null",
        None, ["19 dimensions, the card's model.output_dim is 16"]),
    "loss_three_arguments": (None, "{name: plug_three_arguments}",
                             ["the loss 'plug_three_arguments' (plugin", "module brokenplug", "cannot be called as the engine calls it",
                              "other_negative (B, D)"]),
    "loss_plain_function": (None, "{name: plug_plain_function}",
                            ["the loss 'plug_plain_function' (plugin", "could not be made from the card's parameters",
                             "register a factory"]),
    "loss_detached": (None, "{name: plug_detached}",
                      ["the loss 'plug_detached' (plugin", "no gradient reaches the descriptors"]),
    "loss_per_query": (None, "{name: plug_per_query}",
                       ["the loss 'plug_per_query' (plugin", "returned shape (2,), not a scalar"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_broken_plugin_part_is_one_message_naming_it(case, plugin, synthetic_smoke_root, capsys):
    model, loss, says = CASES[case]
    kw = {}
    if model is not None:
        kw["model"] = model
    if loss is not None:
        kw["loss"] = loss
    _card(plugin, case, **kw)
    rc, err = _dry_run(plugin, case, synthetic_smoke_root, capsys)
    assert rc == 2, err
    assert "Traceback" not in err
    for text in says:
        assert text in err, err
    assert f"method card '{case}'" in err


def test_a_plugin_that_keeps_the_contracts_passes(plugin, synthetic_smoke_root, capsys):
    _card(plugin, "fine_net")
    rc, err = _dry_run(plugin, "fine_net", synthetic_smoke_root, capsys)
    assert rc == 0, err


def test_the_checks_leave_torchs_random_state_alone(plugin):
    import torch

    from prbench.experiment import experiment

    _card(plugin, "fine_net")
    from prbench.catalog import rescan_cards
    from prbench.paths import add_card_root

    from prbench.paths import remove_card_root

    add_card_root(plugin.parent)
    rescan_cards()
    try:
        torch.manual_seed(123)
        before = torch.get_rng_state()
        experiment("fine_net", "baseline", "smoke")
        assert torch.equal(torch.get_rng_state(), before)
    finally:
        remove_card_root(plugin.parent)
        rescan_cards()


def test_set_reaches_a_plugin_losss_own_parameter(plugin, tmp_path):
    """Issue 28: ``--set loss.scale=2`` said "unknown key 'loss.scale'" for a plugin loss that
    takes ``scale``; it now reaches the loss, checked against its signature."""
    from prbench.catalog import rescan_cards
    from prbench.errors import PrbenchError
    from prbench.experiment import experiment
    from prbench.paths import add_card_root, remove_card_root

    import brokenplug  # noqa: F401  (registers its losses, plug_scaled_default with its scale among them)

    _card(plugin, "scaled_net", loss="{name: plug_scaled_default}")
    add_card_root(plugin.parent)
    rescan_cards()
    try:
        exp = experiment("scaled_net", "baseline", "smoke", ["loss.scale=2.5"])
        assert exp.loss.kwargs["scale"] == 2.5 and exp.card().get("loss.scale") == 2.5
        with pytest.raises(PrbenchError, match="loss.scal"):
            experiment("scaled_net", "baseline", "smoke", ["loss.scal=2.5"])      # a typo is still one
        # a built-in loss's parameters are the card's keys, as before
        assert experiment("soe", "baseline", "smoke", ["loss.margin=0.3"]).loss.kwargs["margin"] == 0.3
    finally:
        remove_card_root(plugin.parent)
        rescan_cards()


def test_plugin_check_passes_on_the_example_plugin(capsys):
    pytest.importorskip("prbench_gem", reason="the example plugin is not installed (pip install -e ./examples/plugin)")
    assert main(["plugin", "check", "prbench-gem"]) == 0
    out = capsys.readouterr().out
    assert "method pn_gem" in out and "loss batch_hard_triplet" in out and "FAILED" not in out
    assert "checks passed" in out


def test_plugin_check_fails_on_a_model_that_is_not_normalised(plugin, capsys):
    model, _, _ = CASES["class_not_normalised"]
    _card(plugin, "unnormalised_net", model=model)
    _card(plugin, "fine_net")
    rc = main(["--plugin", "brokenplug", "--cards", str(plugin.parent), "plugin", "check", "brokenplug"])
    out = capsys.readouterr().out
    assert rc == 1, out
    line = next(ln for ln in out.splitlines() if "unnormalised_net" in ln and "FAILED" in ln)
    assert "not L2-normalised" in line
    assert "loss plug_per_query" in out and "not a scalar" in out          # its losses are checked too
    assert not [ln for ln in out.splitlines() if "fine_net" in ln and "FAILED" in ln]


def test_an_error_raised_later_in_plugin_code_names_the_plugin(plugin, synthetic_smoke_root, tmp_path, capsys):
    """A forward that keeps the contracts in eval mode and raises in training mode: the error at
    the first step names the plugin's module, function and line, and what prbench was doing; -v
    keeps the traceback."""
    _card(plugin, "fails_later", model="  class: brokenplug:FailsInTraining\n  backbone: null\n  aggregator: null\n"
                                        "  head: null\n  attention: null")
    args = ["--plugin", "brokenplug", "--cards", str(plugin.parent), "run", "--methods", "fails_later", "--datasets",
            "oxford", "--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results",
            str(tmp_path / "res"), "--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=4"]
    assert main(["-q", *args]) == 2
    err = capsys.readouterr().err
    assert "training method card 'fails_later', step 0: the plugin code in brokenplug (forward, " in err, err
    assert "raised ValueError: boom in training mode" in err and "Traceback" not in err
    assert main(["-v", *args]) == 2
    assert "Traceback" in capsys.readouterr().err


def test_regress_update_does_not_record_a_plugin_authors_cell_into_prbenchs_reference(plugin, tmp_path, capsys,
                                                                                        monkeypatch):
    """Issue 28: a plugin repository's ``regress --update`` wrote its cell into the prbench
    checkout's reference unless --reference was given. (A stand-in checkout here: nothing is
    written into the real one even if the refusal failed.)"""
    import prbench.commands.regress
    import prbench.paths

    checkout = tmp_path / "checkout"
    (checkout / "results" / "reference").mkdir(parents=True)
    monkeypatch.setattr(prbench.commands.regress, "_prbench_checkout", lambda: checkout)
    monkeypatch.setattr(prbench.paths, "default_results_dir", lambda: checkout / "results")
    monkeypatch.delenv("PRBENCH_RESULTS", raising=False)
    _card(plugin, "fine_net")                                   # built-in blocks, its card outside prbench
    _card(plugin, "plug_net", loss="{name: plug_scaled_default}")   # a plugin's loss
    rc = main(["--plugin", "brokenplug", "--cards", str(plugin.parent), "regress", "--methods", "fine_net,plug_net",
               "--update"])
    err = capsys.readouterr().err
    assert rc == 2 and "into prbench's own reference" in err, err
    assert "fine_net (card " in err and "plug_net (" in err
    assert "--reference PATH" in err
    assert not list((checkout / "results" / "reference").iterdir())
