"""Issue 28: the documented path, followed as written. docs/plugins.md's own snippets (the entry
points of the example plugin, the method card composed of its blocks) are read from the page, so
a page that drifts from the program fails here: the entry points are those the example plugin
declares, and the card, as the page writes it, resolves, keeps the contracts and runs."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest
import yaml

from prbench.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "plugins.md"


def snippets(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", DOC.read_text(), flags=re.S)


def test_the_pages_entry_points_are_the_example_plugins():
    try:
        import tomllib
    except ModuleNotFoundError:          # Python 3.10
        tomllib = pytest.importorskip("tomli")
    (page,) = snippets("toml")
    declared = tomllib.loads((ROOT / "examples" / "plugin" / "pyproject.toml").read_text())["project"]["entry-points"]
    for group, entries in tomllib.loads(page)["project"]["entry-points"].items():
        assert declared[group] == entries, group


def test_the_pages_method_card_runs_and_goes_into_a_table_and_into_regress(tmp_path, synthetic_smoke_root, capsys):
    """The page's card, as written (renamed beside the installed pn_gem), through ``run``, a
    table spec with the page's variant line beside a built-in, and ``regress --update`` then
    ``regress`` with the plugin's own ``--reference``."""
    pytest.importorskip("prbench_gem", reason="the example plugin is not installed (pip install -e ./examples/plugin)")
    (page,) = snippets("yaml")
    card = yaml.safe_load(page)
    assert card["base"] == "prbench:methods/_base.yaml"
    card["name"] = "doc_pn_gem"
    cards = tmp_path / "cards"
    (cards / "methods").mkdir(parents=True)
    (cards / "methods" / "doc_pn_gem.yaml").write_text(yaml.safe_dump(card))
    variant = re.search(r"`(\{label: PN_GeM, method: pn_gem\})`", DOC.read_text()).group(1)
    (cards / "results" / "specs").mkdir(parents=True)          # a card root is laid out like a checkout
    (cards / "results" / "specs" / "doc_table.yaml").write_text(textwrap.dedent(f"""
        name: doc_table
        title: "PN_GeM beside PointNetVLAD"
        protocol: baseline
        datasets: [oxford]
        metrics: [recall_at_1]
        rows: [variant]
        columns: [metric]
        variants:
          - {variant.replace("pn_gem", "doc_pn_gem")}
          - {{label: PN_VLAD, method: pn_vlad}}
    """))
    data = ["--synthetic", "--data-root", str(synthetic_smoke_root)]
    short = ["--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=4"]
    res = tmp_path / "res"
    common = ["-q", "--cards", str(cards)]
    assert main([*common, "run", "--methods", "doc_pn_gem", "--datasets", "oxford", *data, "--profile", "smoke",
                 "--results", str(res), *short]) == 0, capsys.readouterr().err
    assert "doc_pn_gem" in capsys.readouterr().out
    assert main([*common, "tables", "--tables", "doc_table", *data, "--profile", "smoke", "--results", str(res),
                 *short]) == 0, capsys.readouterr().err
    table = (res / "doc_table.md").read_text()
    assert re.search(r"\| PN_GeM +\| \d+\.\d\d \[", table), table              # measured, with its interval
    ref = tmp_path / "regress.csv"                        # the plugin's own reference
    assert main([*common, "regress", "--methods", "doc_pn_gem", "--reference", str(ref), "--update", *data,
                 "--results", str(res)]) == 0, capsys.readouterr().err
    assert "doc_pn_gem/synth-oxford" in ref.read_text()
    capsys.readouterr()
    assert main([*common, "regress", "--methods", "doc_pn_gem", "--reference", str(ref), *data,
                 "--results", str(res)]) == 0
    assert "no regression" in capsys.readouterr().out
