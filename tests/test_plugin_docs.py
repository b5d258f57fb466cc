"""Issue 28: the documented path, followed as written. docs/plugins.md's own snippets (the entry
points of the example plugin, the method card composed of its blocks) are read from the page, so
a page that drifts from the program fails here: the entry points are those the example plugin
declares, and the card, as the page writes it, resolves, keeps the contracts and runs."""

from __future__ import annotations

import re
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


def test_the_pages_method_card_resolves_keeps_the_contracts_and_runs(tmp_path, synthetic_smoke_root, capsys):
    pytest.importorskip("prbench_gem", reason="the example plugin is not installed (pip install -e ./examples/plugin)")
    (page,) = snippets("yaml")
    card = yaml.safe_load(page)
    assert card["base"] == "prbench:methods/_base.yaml"
    card["name"] = "doc_pn_gem"                  # beside the installed pn_gem, under another name
    cards = tmp_path / "cards" / "methods"
    cards.mkdir(parents=True)
    (cards / "doc_pn_gem.yaml").write_text(yaml.safe_dump(card))
    rc = main(["--cards", str(tmp_path / "cards"), "run", "--methods", "doc_pn_gem", "--datasets", "oxford",
               "--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--dry-run"])
    assert rc == 0, capsys.readouterr().err
    assert "doc_pn_gem" in capsys.readouterr().out
