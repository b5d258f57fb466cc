"""A dry run reads and plans, and writes nothing: no synthetic tree is generated (it says what it
would generate, how large and how long), no prepared set is cached, no points check is stamped, no
results folder is made; every row has an estimate of the same kind, and the plan has its totals."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from prbench.cli import main


def _cli(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _listing(*roots: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``roots`` with its size and modification time."""
    out = {}
    for root in roots:
        if root.exists():
            for dirpath, dirs, files in os.walk(root):
                for name in dirs + files:
                    p = Path(dirpath) / name
                    st = p.stat()
                    out[str(p)] = (st.st_size, st.st_mtime_ns)
    return out


#: a duration as the plan prints it
D = r"(under 1 s|\d+(\.\d)? (s|min|h))"


def _rows(text: str, prefix=("pn_", "pnpp", "pcan", "soe")) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith(prefix)]


@pytest.fixture
def fresh_home(tmp_path, monkeypatch):
    home = tmp_path / "home"
    monkeypatch.setenv("PRBENCH_HOME", str(home))
    monkeypatch.delenv("PRBENCH_DATA_ROOT", raising=False)
    monkeypatch.delenv("PRBENCH_RESULTS", raising=False)
    return home


def test_a_dry_run_on_a_fresh_machine_generates_nothing_and_says_what_it_would(fresh_home, tmp_path, capsys):
    from prbench.data.synthetic.footprint import footprint

    results = tmp_path / "res"
    rc, text, err = _cli(["-q", "tables", "--tables", "baseline", "--synthetic", "--profile", "smoke", "--results",
                          str(results), "--dry-run"], capsys)
    assert rc == 0, err
    assert not fresh_home.exists() and not results.exists(), sorted(_listing(tmp_path))
    fp = footprint("smoke")
    assert fp is not None, "no footprint for the smoke size of this generator (examples/diagnostics/synth_footprint.py)"
    assert "is not generated yet" in text and f"about {fp['bytes'] / 1e6:,.0f} MB" in text, text
    assert "each is planned to train" in text
    rows = _rows(text)
    assert len(rows) == 3, text
    # every run to train has a training and an evaluation estimate (three passes: the tables'
    # trained, untrained and untrained-with-data-statistics numbers)
    assert all(re.search(rf"train\s+\(new\)\s+{D}\s+{D}\s*$", r) for r in rows), text
    assert re.search(rf"^plan: 3 to train \(about {D}\); evaluations (about )?{D}; in all about", text, re.M), text


def test_a_dry_run_with_given_weights_estimates_the_evaluation_without_the_tree(fresh_home, tmp_path, capsys):
    """The paper profile's tree is 4.5 GB: a dry run of given weights generates none of it and
    says how long embedding the evaluation sets would take."""
    from prbench.models import build_model
    from prbench.weights import infer_widths, save_weights

    model = build_model("pn_vlad", "smoke")
    sd = model.state_dict()
    weights = tmp_path / "pn_vlad.safetensors"
    save_weights(weights, sd, {"method": "pn_vlad", "profile": "smoke", "widths": infer_widths(sd, {}),
                               "source": {"kind": "test"}})
    results = tmp_path / "res"
    rc, text, err = _cli(["-q", "run", "--methods", "pn_vlad", "--weights", f"pn_vlad={weights}", "--datasets",
                          "oxford,bd", "--synthetic", "--profile", "smoke", "--results", str(results), "--dry-run"],
                         capsys)
    assert rc == 0, err
    assert not fresh_home.exists() and not results.exists()
    assert "is not generated yet" in text and "planned to train" not in text    # weights: no training
    (row,) = _rows(text)
    assert re.search(rf"evaluate\s+\(new\)\s+–\s+{D}\s*$", row), text
    assert re.search(r"^plan: 1 to evaluate; evaluations (about|under)", text, re.M), text


def test_a_dry_run_on_an_existing_tree_caches_nothing_and_finds_the_stored_run(
        synthetic_smoke_root, fresh_home, tmp_path, capsys):
    """The plan's run ids need the training set's hash: built in memory from the CSVs, so that
    the dry run still finds the stored run, without a cache file or a points stamp."""
    results = tmp_path / "res"
    common = ["-q", "run", "--methods", "pn_mean", "--datasets", "oxford", "--synthetic", "--data-root",
              str(synthetic_smoke_root), "--profile", "smoke", "--results", str(results), "--set", "train.epochs=1"]
    rc, _, err = _cli(common, capsys)
    assert rc == 0, err
    (run_dir,) = [p for p in (results / "runs").glob("*/*/*") if p.is_dir()]
    prepared = fresh_home / "prepared"
    assert any(prepared.glob("*.npz"))
    import shutil

    shutil.rmtree(prepared)                     # as on a machine that has the tree and the store only
    before = _listing(fresh_home, results, synthetic_smoke_root)
    rc, text, err = _cli([*common, "--dry-run"], capsys)
    assert rc == 0, err
    assert _listing(fresh_home, results, synthetic_smoke_root) == before
    (row,) = _rows(text)
    assert re.search(rf"reuse\s+{run_dir.name}\s+–\s+stored\s*$", row), text
    assert re.search(r"^plan: 1 reused$", text, re.M), text


def test_the_estimates_of_one_dry_run_are_of_one_kind(synthetic_smoke_root, fresh_home, tmp_path, capsys):
    """Every row of a dry run is estimated from its network timed on this machine, each network
    once: the four SOE-Net cells of the margin table, which differ only in the loss's margin, get
    one estimate (two timings of one network differed by 10-20 % before)."""
    results = tmp_path / "res"
    rc, text, err = _cli(["-q", "tables", "--tables", "margin", "--synthetic", "--data-root", str(synthetic_smoke_root),
                          "--profile", "smoke", "--results", str(results), "--dry-run"], capsys)
    assert rc == 0, err
    rows = _rows(text)
    estimates = {re.split(r"\s{2,}", r.strip())[3] for r in rows}
    assert len(rows) == 4 and len(estimates) == 1, text
