"""Bad cards and flags through the CLI: one clear message, exit 2, before any data is read."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from prbench.cli import main


def card(folder: Path, name: str, data: dict) -> None:
    (folder / "methods").mkdir(parents=True, exist_ok=True)
    (folder / "methods" / f"{name}.yaml").write_text(yaml.safe_dump({"name": name, **data}))


@pytest.mark.parametrize("cards, method, expected", [
    ({"typo_block": {"base": "prbench:methods/_base.yaml", "model": {"backbone": {"name": "pointnett"}}}},
     "typo_block", "did you mean 'pointnet'"),
    ({"bad_param": {"base": "prbench:methods/_base.yaml",
                    "model": {"backbone": {"name": "pointnet", "width": [64]}}}},
     "bad_param", "model.backbone.widths"),
    ({"loop_a": {"base": "loop_b.yaml"}, "loop_b": {"base": "loop_a.yaml"}}, "loop_a", "cycle"),
    ({"bad_loss": {"base": "prbench:methods/_base.yaml", "model": {"backbone": {"name": "pointnet"}},
                   "loss": {"name": "quadruplett"}}}, "bad_loss", "did you mean 'quadruplet'"),
])
def test_a_bad_card_fails_before_any_data_is_read(cards, method, expected, tmp_path, capsys):
    for name, data in cards.items():
        card(tmp_path / "cards", name, data)
    rc = main(["--cards", str(tmp_path / "cards"), "run", "--methods", method, "--profile", "smoke",
               "--data-root", str(tmp_path / "nowhere"), "--results", str(tmp_path / "results")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert expected in err and "Traceback" not in err and "nowhere" not in err
    assert not (tmp_path / "results").exists()


def test_contradicting_flags_and_an_unusable_results_folder(tmp_path, capsys):
    assert main(["run", "--methods", "soe", "-q", "-v"]) == 2
    assert "contradict" in capsys.readouterr().err
    blocker = tmp_path / "results"
    blocker.write_text("a file, not a folder")
    rc = main(["run", "--methods", "soe", "--profile", "smoke", "--synthetic", "--results", str(blocker / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and str(blocker) in err and "--results" in err and "Traceback" not in err


def test_train_under_torchrun_without_out_is_refused(monkeypatch, capsys):
    monkeypatch.setenv("WORLD_SIZE", "2")
    assert main(["train", "--method", "pn_vlad", "--profile", "smoke", "--synthetic"]) == 2
    err = capsys.readouterr().err
    assert "needs --out DIR" in err and "Traceback" not in err


@pytest.mark.parametrize("command", sorted(__import__("prbench.cli", fromlist=["COMMANDS"]).COMMANDS))
def test_every_commands_help_renders(command, capsys):
    # argparse formats help lazily: a stray "%" in an option's text only fails here
    from prbench import cli

    with pytest.raises(SystemExit) as e:
        cli.main([command, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: prbench " + command)
    if command == "synth":
        from prbench.data.synthetic.knobs import KNOBS
        assert all("--" + k.replace("_", "-") in out for k in KNOBS)


def test_the_words_match_the_program(synthetic_smoke_root, tmp_path, capsys):
    """Issue 24, item 7: what the README and the hints say, run as written."""
    # `prbench card soe --profile cpu` (README): the kind is found from the name
    assert main(["card", "soe", "--profile", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "methods/soe.yaml  (profile cpu)" in out and "num_points: 512" in out
    assert main(["card", "tables", "baseline"]) == 0 and "name: baseline" in capsys.readouterr().out
    assert main(["card", "sooe"]) == 2 and "unknown card 'sooe'; did you mean 'soe'" in capsys.readouterr().err
    # `prbench list` alone lists the kinds with their counts, and says how to list one
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert all(k in out for k in ("methods", "losses", "datasets", "tables", "blocks", "miners", "profiles"))
    assert "prbench list KIND" in out
    # --synthetic with a missing --data-root: the hint is for a synthetic tree, not "pass --synthetic"
    missing = tmp_path / "nonexistent"
    rc = main(["run", "--methods", "pn_vlad", "--datasets", "oxford", "--synthetic", "--data-root", str(missing),
               "--profile", "smoke", "--results", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and "or pass --synthetic" not in err and f"prbench synth --out {missing}" in err
    # regress with a scratch --results finds the committed reference; without one the hint is not --update
    from prbench.commands.regress import _reference_path
    from prbench.store import RunStore
    import argparse

    args = argparse.Namespace(reference=None, profile="regress", update=False)
    assert _reference_path(args, RunStore(tmp_path / "scratch")) == \
        Path(__file__).resolve().parents[1] / "results" / "reference" / "regress.csv"
    rc = main(["regress", "--profile", "smoke", "--methods", "pn_vlad", "--synthetic", "--data-root",
               str(synthetic_smoke_root), "--results", str(tmp_path / "scratch")])
    err = capsys.readouterr().err
    assert rc == 2 and "no regression reference at" in err and "--reference" in err
    assert "record one with prbench regress --update" not in err


def test_the_synthetic_tree_is_announced_once(tmp_path, monkeypatch, caplog):
    """ensure_tree leaves the announcement to generate(): "generating the synthetic benchmark" was
    printed twice on first use."""
    import logging

    import prbench.data.synthetic as synthetic

    made = []
    monkeypatch.setenv("PRBENCH_HOME", str(tmp_path))
    monkeypatch.setattr(synthetic, "generate", lambda out, size, seed, **kw: made.append((out, size, seed)) or out)
    with caplog.at_level(logging.INFO, logger="prbench"):
        synthetic.ensure_tree("smoke", seed=7, progress=False)
    assert made and made[0][1:] == ("smoke", 7)
    assert not any("generating" in r.getMessage() for r in caplog.records)
