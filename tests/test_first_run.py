"""A first run that goes right: bad values fail before any data is made or a run folder exists, a
run that never trained leaves nothing behind, an interrupted run is shown with the command that
continues it (and that command works), the thread count is part of what a run is, and --retrain
trains afresh beside a stored run."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from prbench.cli import main


def _cli(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _run_dirs(results: Path) -> list[Path]:
    return sorted(p for p in (results / "runs").glob("*/*/*") if p.is_dir())


def _bad_device() -> list[str]:
    import torch

    return ["--device", "cuda:7" if torch.cuda.is_available() else "cuda"]


@pytest.mark.parametrize("bad, says", [
    (["--set", "train.lr=-1"], "train.lr must be greater than 0"),
    (["--set", "train.lr=0"], "train.lr must be greater than 0"),
    (["--set", "train.epochs=0"], "train.epochs must be at least 1"),
    (["--set", "loss.margin=-0.5"], "margin must be at least 0"),
    (["--set", "train.negatives=0"], "train.negatives must be at least 1"),
    ("device", "--device cuda"),
])
@pytest.mark.parametrize("command", ["run", "tables"])
def test_a_bad_value_fails_before_any_data_or_run_folder(command, bad, says, tmp_path, monkeypatch, capsys):
    """On a fresh machine (an empty data home): no synthetic tree is generated, nothing is
    prepared, no run folder is made."""
    home = tmp_path / "home"
    monkeypatch.setenv("PRBENCH_HOME", str(home))
    monkeypatch.delenv("PRBENCH_DATA_ROOT", raising=False)
    bad = _bad_device() if bad == "device" else bad
    which = ["--methods", "pn_vlad"] if command == "run" else ["--tables", "baseline"]
    rc, _, err = _cli([command, *which, "--synthetic", "--profile", "smoke", "--results", str(tmp_path / "res"),
                       *bad], capsys)
    assert rc == 2 and says in err, err
    assert not home.exists() or not any(home.rglob("*")), sorted(home.rglob("*"))
    assert not _run_dirs(tmp_path / "res")


def test_a_run_whose_training_fails_before_its_first_checkpoint_leaves_no_folder(
        synthetic_smoke_root, tmp_path, monkeypatch):
    import prbench.train
    from prbench.data.sources import resolve_source
    from prbench.runner import Runner
    from prbench.experiment import experiment
    from prbench.store import RunStore

    def broken(*args, **kwargs):
        raise RuntimeError("out of memory (simulated)")

    monkeypatch.setattr(prbench.train, "train", broken)
    store = RunStore(tmp_path / "res")
    runner = Runner(resolve_source(str(synthetic_smoke_root), synthetic=True, size="smoke"), store, progress=False)
    with pytest.raises(RuntimeError, match="simulated"):
        runner.ensure_trained(experiment("pn_vlad", "baseline", "smoke"))
    assert store.runs() == [] and not _run_dirs(tmp_path / "res")


def test_an_interrupted_run_is_listed_with_the_command_that_continues_it(synthetic_smoke_root, tmp_path, capsys):
    results = tmp_path / "res"
    data = ["--synthetic", "--data-root", str(synthetic_smoke_root)]
    rc, _, err = _cli(["-q", "train", "--method", "pn_vlad", "--profile", "smoke", "--threads", "1",
                       "--results", str(results), "--max-steps", "2", *data], capsys)
    assert rc == 0, err
    (run_dir,) = _run_dirs(results)
    rc, text, _ = _cli(["runs", "--results", str(results)], capsys)
    assert "interrupted" in text and "training" not in text.split("\n")[2]
    line = next(ln.strip() for ln in text.splitlines() if ln.strip().startswith("prbench train"))
    assert f"prbench runs --remove {run_dir.name} --yes --results {results}" in text
    # the suggested command works: it continues the run to the end
    rc, out, err = _cli(["-q", *shlex.split(line)[1:], "--threads", "1"], capsys)
    assert rc == 0, err
    assert json.loads((run_dir / "run.json").read_text())["status"] == "trained"
    rc, text, _ = _cli(["runs", "--results", str(results)], capsys)
    assert "interrupted" not in text and "trained" in text
    rc, text, _ = _cli(["runs", "--results", str(results), "--show", run_dir.name], capsys)
    assert rc == 0 and "cpu x1 thread" in text and "train loss" in text
    # the numeric platform it was made on: in its identity and in words, with the kernel probe
    from prbench.numerics import fingerprint

    probe = json.loads((run_dir / "run.json").read_text())["identity"]["execution"]["numerics"]["probe"]
    assert probe == fingerprint()["probe"] and f"kernel probe {probe}" in text
    assert f"{fingerprint()['mode']}, ATen {fingerprint()['aten']}" in text
    # the loss that was trained, as checked: pn_vlad's lazy quadruplet with its closest positive
    assert "lazy_quadruplet(margin=0.5, second_margin=0.2, positive='closest')" in text
    assert "AR@1 by chance" not in text          # prbench train evaluates nothing: no metrics table
    assert (run_dir / "training_curves.png").stat().st_size > 1000


def test_runs_with_different_thread_counts_are_different_runs_and_retrain_sets_one_aside(
        synthetic_smoke_root, tmp_path, capsys):
    """The thread count changes a CPU run's trajectory (measured: PCAN synth-oxford AR@1% 56.10 on
    two threads against 33.48 on one), so it is part of the run identity: the second command
    trains its own run instead of reusing the first as its result."""
    results = tmp_path / "res"
    # a short schedule: the test is about identities, not training (three runs of it; 29 s of CI at
    # the smoke profile's whole schedule)
    common = ["-q", "run", "--methods", "pn_vlad", "--datasets", "oxford", "--synthetic", "--data-root",
              str(synthetic_smoke_root), "--profile", "smoke", "--results", str(results),
              "--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=8"]
    assert main([*common, "--threads", "1"]) == 0
    assert main([*common, "--threads", "2"]) == 0
    runs = {json.loads((d / "run.json").read_text())["identity"]["execution"]["threads"]: d for d in _run_dirs(results)}
    assert sorted(runs) == [1, 2]
    rc, text, _ = _cli(["runs", "--results", str(results)], capsys)
    assert "cpu x1 thread, torch" in text and "cpu x2 threads, torch" in text

    assert main([*common, "--threads", "1"]) == 0            # the same command again: reused
    assert len(_run_dirs(results)) == 2
    rc, text, err = _cli([*common, "--threads", "1", "--retrain"], capsys)
    assert rc == 0, err
    dirs = [d.name for d in _run_dirs(results)]
    assert f"{runs[1].name}~1" in dirs and runs[1].name in dirs and len(dirs) == 3
    assert json.loads((runs[1] / "run.json").read_text())["status"] == "trained"
    rc, text, _ = _cli(["runs", "--results", str(results)], capsys)
    assert "set aside by --retrain" in text


def test_dry_run_estimates_a_first_run_from_timed_steps(synthetic_smoke_root, tmp_path, capsys):
    rc, text, err = _cli(["-q", "run", "--methods", "pn_vlad,soe", "--synthetic", "--data-root", str(synthetic_smoke_root),
                          "--profile", "smoke", "--results", str(tmp_path / "res"), "--dry-run"], capsys)
    assert rc == 0, err
    rows = [ln for ln in text.splitlines() if ln.startswith(("pn_vlad", "soe"))]
    assert len(rows) == 2 and all(ln.rstrip().endswith((" s", " min")) for ln in rows), text
    assert not _run_dirs(tmp_path / "res")
