"""``prbench run``, ``prbench runs`` and ``prbench tables`` end to end on the synthetic smoke tree:
train, store, evaluate, print; reuse a finished run; resume an interrupted one; typos fail first."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from prbench.cli import main


def _run(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _runs(results: Path) -> list[Path]:
    return sorted(p for p in (results / "runs").glob("*/*/*") if p.is_dir())


@pytest.fixture(scope="module")
def smoke_results(synthetic_smoke_root, tmp_path_factory):
    """A results folder where `prbench run --methods pn_vlad --datasets oxford,bd` has run once."""
    results = tmp_path_factory.mktemp("results")
    rc = main(["-q", "run", "--methods", "pn_vlad", "--datasets", "oxford,bd", "--synthetic",
               "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results", str(results)])
    assert rc == 0
    return results


def test_run_trains_stores_and_evaluates_every_dataset(smoke_results):
    (run,) = _runs(smoke_results)
    manifest = json.loads((run / "run.json").read_text())
    assert manifest["status"] == "trained" and manifest["method"] == "pn_vlad" and manifest["profile"] == "smoke"
    assert manifest["identity"]["data_hash"] and manifest["identity"]["code_version"]
    assert manifest["environment"]["torch"]
    for d in ("synth-oxford", "synth-bd"):
        m = json.loads((run / "metrics" / f"{d}.json").read_text())
        assert len(m["recall_at_n"]) == 25 and 0.0 <= m["recall_at_1"] <= m["recall_at_1pct"] <= 100.0
        assert m["checkpoint"] == manifest["checkpoint"] and m["pairs"]
        assert (run / "descriptors" / f"{d}.npz").is_file()
    assert not list(run.rglob("*.tmp*")), "a temporary file was left behind"


def test_run_again_reuses_the_finished_run(smoke_results, synthetic_smoke_root, capsys):
    (run,) = _runs(smoke_results)
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file() and p.name != ".lock"}
    rc, out, _ = _run(["-q", "run", "--methods", "pointnetvlad", "--datasets", "oxford,bd", "--synthetic",
                       "--data-root", str(synthetic_smoke_root), "--profile", "smoke",
                       "--results", str(smoke_results)], capsys)
    assert rc == 0
    assert "reuse" in out and run.name in out
    after = {p: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == before, "a reused run was rewritten"
    stored = json.loads((run / "metrics" / "synth-oxford.json").read_text())
    assert f"{stored['recall_at_1pct']:.2f}" in out and f"{stored['recall_at_1']:.2f}" in out


def test_runs_lists_what_is_stored(smoke_results, capsys):
    (run,) = _runs(smoke_results)
    rc, out, _ = _run(["runs", "--results", str(smoke_results)], capsys)
    assert rc == 0 and run.name in out and "trained" in out and "synth-oxford" in out


def test_an_interrupted_run_resumes_where_it_stopped(synthetic_smoke_root, tmp_path, capsys):
    from prbench.data.sources import resolve_source
    from prbench.runner import Runner
    from prbench.experiment import experiment
    from prbench.store import RunStore

    store = RunStore(tmp_path)
    runner = Runner(resolve_source(synthetic_smoke_root, synthetic=True), store, progress=False)
    exp = experiment("pn_vlad", "baseline", "smoke")
    run = runner.ensure_trained(exp, max_steps=5)          # stopped after 5 steps, as if killed
    assert not run.trained and runner.plan(exp).state == "resume"
    rc, out, _ = _run(["run", "--methods", "pn_vlad", "--datasets", "oxford", "--synthetic",
                       "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results", str(tmp_path)],
                      capsys)
    assert rc == 0 and "resume" in out
    done = store.load(run.path)
    assert done.trained
    log = (run.path / "train.log").read_text()
    assert "resum" in log.lower() and "step 5" in log
    # `runs --prune` keeps a finished run, and removes an unfinished one only with --yes
    other = runner.ensure_trained(experiment("pn_vlad", "baseline", "smoke", ["loss.margin=0.3"]), max_steps=2)
    rc, out, _ = _run(["runs", "--results", str(tmp_path), "--prune"], capsys)
    assert rc == 0 and f"would remove {other.run_id}" in out and other.path.is_dir()
    rc, out, _ = _run(["runs", "--results", str(tmp_path), "--prune", "--yes"], capsys)
    assert rc == 0 and not other.path.exists() and run.path.is_dir()


@pytest.mark.parametrize("args, expected", [
    (["run", "--methods", "soe,pcann"], "did you mean 'pcan'"),
    (["run", "--methods", "soe", "--datasets", "oxfrd"], "did you mean 'oxford'"),
    (["run", "--methods", "soe", "--profile", "smok"], "did you mean 'smoke'"),
    (["run", "--methods", "soe", "--loss", "tripplet"], "did you mean 'triplet'"),
    (["run", "--methods", "soe", "--protocol", "refin"], "did you mean 'refine'"),
    (["run", "--methods", "soe", "--set", "model.clusterz=8"], "clusters"),
    (["run", "--methods", "soe", "--set", "model.clusters=many"], "many"),
    (["tables", "--tables", "baselin"], "did you mean 'baseline'"),
    (["tables", "--profile", "gpu"], "paper"),
    (["runs", "--method", "soe-nett"], "soe"),
])
def test_a_typo_fails_at_once_with_the_valid_choices(args, expected, tmp_path, capsys):
    # the data root does not exist: the typo must be reported before anything looks at data
    rc, out, err = _run([*args, "--results", str(tmp_path / "results"),
                         *(["--synthetic", "--data-root", str(tmp_path / "nowhere")] if args[0] != "runs" else [])],
                        capsys)
    assert rc == 2, (out, err)
    assert expected in err and "Traceback" not in err
    assert "nowhere" not in err
    assert not (tmp_path / "results" / "runs").exists()


def test_a_missing_data_root_says_where_it_looked(tmp_path, capsys):
    rc, _, err = _run(["run", "--methods", "pn_vlad", "--profile", "smoke", "--data-root", str(tmp_path / "nowhere"),
                       "--results", str(tmp_path / "r")], capsys)
    assert rc == 2 and "nowhere" in err and "Traceback" not in err


def test_tables_stored_only_shows_no_number_that_no_run_produced(synthetic_smoke_root, tmp_path, capsys):
    rc, out, err = _run(["-q", "tables", "--tables", "loss,margin", "--profile", "smoke", "--stored-only",
                         "--synthetic", "--data-root", str(synthetic_smoke_root), "--results", str(tmp_path)], capsys)
    assert rc == 0, err
    md = (tmp_path / "margin.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| ")][2:]
    assert rows and all("–" in line for line in rows)
    assert "not trained yet" in md
    assert "96.40" in (tmp_path / "loss.md").read_text() or "96.4" in (tmp_path / "loss.md").read_text()
    assert not _runs(tmp_path)


def test_train_writes_the_run_that_run_then_reuses(synthetic_smoke_root, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PRBENCH_RESULTS", str(tmp_path))
    train = ["train", "--method", "pn_vlad_s", "--profile", "smoke", "--synthetic", "--data-root",
             str(synthetic_smoke_root), "--threads", "1"]
    rc, out, _ = _run(train, capsys)
    assert rc == 0 and "trained; 72 steps" in out
    (run,) = _runs(tmp_path)
    rc, out, _ = _run(["run", "--methods", "pn_vlad_s", "--datasets", "oxford", "--synthetic", "--data-root",
                       str(synthetic_smoke_root), "--profile", "smoke", "--results", str(tmp_path)], capsys)
    assert rc == 0 and "reuse" in out and run.name in out
    rc, out, _ = _run(train, capsys)
    assert rc == 0 and "already trained" in out and str(run) in out


def test_a_corrupt_evaluation_bin_fails_before_any_training(synthetic_smoke_root, tmp_path, prbench_home, capsys):
    from fixtures_data import clone_tree, replace_bytes

    root = clone_tree(synthetic_smoke_root, tmp_path / "benchmark_datasets")
    bad = sorted(root.glob("oxford/*/pointcloud_20m/*.bin"))[0]     # a test submap, not a training one
    replace_bytes(bad, bad.read_bytes()[:1000])
    rc, _, err = _run(["run", "--methods", "pn_vlad", "--datasets", "oxford", "--synthetic", "--data-root", str(root),
                       "--profile", "smoke", "--results", str(tmp_path / "results")], capsys)
    assert rc == 2 and bad.name in err and "wrong size" in err and "Traceback" not in err
    assert not list((tmp_path / "results").glob("runs/*/*/*")), "a run was started before the data was checked"


def test_train_chooses_the_profile_as_run_does(monkeypatch, capsys):
    from prbench.experiment import default_profile

    monkeypatch.setenv("WORLD_SIZE", "2")     # refused after the names and the profile, before any data
    assert main(["train", "--method", "pn_vlad", "--synthetic"]) == 2
    err = capsys.readouterr().err
    profile, why = default_profile("auto")
    assert f"profile {profile}: {why} (choose with --profile)" in err and "needs --out DIR" in err


def test_the_synthetic_tree_follows_the_profile(monkeypatch):
    """run, train, tables and regress take the tree of the profile's synthetic_size
    (methods/_profiles.yaml) when --synthetic names none."""
    import argparse

    import prbench.data.sources as sources
    from prbench.catalog import profile as get_profile
    from prbench.commands._common import resolve_data

    sizes = []
    monkeypatch.setattr(sources, "resolve_source",
                        lambda root, synthetic, size, generate: sizes.append(size) or sources.Source(Path("x"), synthetic, size))
    for profile in ("paper", "cpu", "smoke", "regress"):
        resolve_data(argparse.Namespace(data_root=None, synthetic=True), get_profile(profile))
    assert sizes == ["full", "cpu", "smoke", "smoke"]
