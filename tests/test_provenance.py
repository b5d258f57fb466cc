"""A plugin's code is in the identity of the runs that use it (prbench.provenance): edit its loss
and the stored run is no longer reused; a run of built-ins records no plugin code, so installing a
plugin re-keys nothing else."""

from __future__ import annotations

import json
import re
import sys
import textwrap

import pytest
import torch

from prbench.cli import main

PLUGIN = {
    "__init__.py": """
        import torch.nn as nn

        from prbench.catalog import BLOCKS

        from . import loss  # noqa: F401


        @BLOCKS.register("edit_mean")
        class EditMean(nn.Module):
            '''Mean pooling over points (an aggregator block).'''

            def __init__(self, feature_dim=1024, clusters=1):
                super().__init__()
                self.feature_dim = self.out_dim = feature_dim

            def forward(self, features, weights=None):
                return features.mean(1)
    """,
    "loss.py": """
        import torch

        from prbench.catalog import LOSSES


        @LOSSES.register("edit_triplet")
        class EditTriplet:
            def __init__(self, margin=0.5, second_margin=0.2, positive="hardest"):
                self.margin = float(margin)

            def __call__(self, query, positives, negatives, other_negative):
                d_pos = ((positives - query.unsqueeze(1)) ** 2).sum(-1).amax(1)
                d_neg = ((negatives - query.unsqueeze(1)) ** 2).sum(-1).amin(1)
                return torch.clamp(self.margin + d_pos - d_neg, min=0.0).mean()
    """,
}

CARD = """
name: edit_net
title: a plugin's method (test)
base: prbench:methods/_base.yaml
model:
  backbone: {name: pointnet, widths: [16, 16, 16, 32], input_transform: false, feature_transform: false}
  aggregator: {name: edit_mean}
loss: {name: edit_triplet, margin: 0.5}
"""


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    from prbench import provenance
    from prbench.catalog import BLOCKS, LOSSES

    pkg = tmp_path / "src" / "editplug"
    pkg.mkdir(parents=True)
    for name, text in PLUGIN.items():
        (pkg / name).write_text(textwrap.dedent(text))
    cards = tmp_path / "cards" / "methods"
    cards.mkdir(parents=True)
    (cards / "edit_net.yaml").write_text(CARD)
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    threads = torch.get_num_threads()
    yield pkg, tmp_path / "cards"
    torch.set_num_threads(threads)
    for reg, name in ((BLOCKS, "edit_mean"), (LOSSES, "edit_triplet")):
        if name in reg.names():
            reg.unregister(name)
    for mod in [m for m in sys.modules if m == "editplug" or m.startswith("editplug.")]:
        del sys.modules[mod]
    provenance.package_record.cache_clear()
    provenance._PACKAGES.clear()


def _next_process():
    """What a new command sees: prbench reads a plugin's source once per process."""
    from prbench import provenance

    provenance.package_record.cache_clear()
    provenance._PACKAGES.clear()


def test_editing_a_plugins_loss_gives_its_runs_a_new_identity(plugin, synthetic_smoke_root, tmp_path, capsys):
    pkg, cards = plugin
    results = tmp_path / "res"
    cmd = ["-q", "--plugin", "editplug", "--cards", str(cards), "run", "--methods", "edit_net", "--datasets",
           "oxford", "--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results",
           str(results), "--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=8"]
    assert main(cmd) == 0, capsys.readouterr().err
    (run_dir,) = [p for p in (results / "runs").glob("*/*/*") if p.is_dir()]
    plugins = json.loads((run_dir / "run.json").read_text())["identity"]["plugins"]
    assert list(plugins) == ["editplug"] and len(plugins["editplug"]["source"]) == 16

    _next_process()
    capsys.readouterr()
    assert main([*cmd, "--dry-run"]) == 0
    assert re.search(rf"^edit_net .*reuse\s+{run_dir.name}", capsys.readouterr().out, re.M)

    loss = pkg / "loss.py"                       # the hardest negative becomes the mean one
    loss.write_text(loss.read_text().replace(".amin(1)", ".mean(1)"))
    _next_process()
    assert main([*cmd, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^edit_net .*train\s+\(new\)", out, re.M), out


def test_a_run_of_built_ins_records_no_plugin_code():
    from prbench.catalog import load_card
    from prbench.provenance import plugin_code

    assert plugin_code(load_card("methods", "soe", profile="smoke")) == {}
    gem = plugin_code(load_card("methods", "pn_gem", profile="smoke"))     # the example plugin, installed
    assert list(gem) == ["prbench_gem"] and gem["prbench_gem"]["distribution"].startswith("prbench-gem ")
