"""``prbench tables --profile smoke --synthetic``: all six tables and the recall@N figures, every
measured number from a stored run, shared cells trained once, a second call trains nothing."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from prbench.cli import main
from prbench.data.sources import dataset_names

TABLES = ["ablation", "baseline", "dimension", "loss", "margin", "refinement"]
# a shorter training than the smoke profile's, so that the 15 runs of the six tables take CI seconds
SHORT = ["--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=4"]


def torch_version() -> str:
    import torch

    return torch.__version__.split("+")[0]


def test_tables_writes_the_six_tables_and_the_figures(synthetic_smoke_root, tmp_path, capsys):
    args = ["-q", "tables", "--profile", "smoke", "--synthetic", "--data-root", str(synthetic_smoke_root),
            "--results", str(tmp_path), "--threads", "1", *SHORT]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "15 distinct runs for 6 tables" in out        # shared cells (e.g. SOE-Net D = 256) once
    runs = sorted(p for p in (tmp_path / "runs").glob("*/*/*") if p.is_dir())
    assert len(runs) == 15
    by_id = {p.name: p for p in runs}

    for name in TABLES:
        md = (tmp_path / f"{name}.md").read_text()
        assert "profile `smoke`" in md and "synthetic" in md and "--set train.epochs=1" in md
        rows = list(csv.DictReader((tmp_path / f"{name}.csv").open()))
        assert rows and {r["table"] for r in rows} == {name}
        for r in rows:
            if r["measured"] == "":
                # a cell without a run is reported-only (DAGC, DH3D, LPD) and says so
                assert r["missing"].startswith("reported only")
                continue
            # the number is the stored metric of the run it names
            (rid,) = r["run_ids"].split(";")
            (twin,) = dataset_names([r["dataset"]], synthetic=True)     # stored under the stand-in's name
            stored = json.loads((by_id[rid] / "metrics" / f"{twin}.json").read_text())
            assert abs(float(r["measured"]) - stored[r["metric"]]) < 1e-3
            assert f"{stored[r['metric']]:.2f}" in md
            # its 95 % interval over the queries, from the outcomes its evaluation stored
            assert (by_id[rid] / "metrics" / f"{twin}.queries.npz").is_file()
            assert float(r["low"]) - 1e-9 <= float(r["measured"]) <= float(r["high"]) + 1e-9
            assert f"[{float(r['low']):.1f}, {float(r['high']):.1f}]" in md
        # every comparison the table makes, a paired bootstrap on the same queries
        pairs = list(csv.DictReader((tmp_path / f"{name}.comparisons.csv").open()))
        assert pairs and all(p["missing"] == "" for p in pairs), pairs
        for p in pairs:
            assert abs(float(p["difference"]) - (float(p["a_value"]) - float(p["b_value"]))) < 1e-3
            assert float(p["low"]) <= float(p["high"]) and 0 <= float(p["p"]) <= 1
            assert p["outside_noise"] == str(float(p["low"]) > 0 or float(p["high"]) < 0)
        assert "Paired comparisons" in md
    baseline = (tmp_path / "baseline.md").read_text()
    assert "96.40" in baseline and "DH3D" in baseline                 # the paper's numbers beside
    # the caption names the numeric platform its runs were made on (one here: this process's)
    from prbench.numerics import fingerprint

    assert f"made on cpu x1 thread, torch {torch_version()}, numerics {fingerprint()['mode']} (ATen " in baseline
    assert f"kernel probe {fingerprint()['probe']})" in baseline
    assert f"kernel probe {fingerprint()['probe']})" in (tmp_path / "learning.md").read_text()
    for protocol in ("baseline", "refine"):
        png = tmp_path / "figures" / f"recall_at_n_{protocol}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # what training adds: every run beside its untrained network, on every set it is evaluated on
    learning = list(csv.DictReader((tmp_path / "learning.csv").open()))
    assert {"method", "dataset", "profile", "untrained_recall_at_1", "trained_recall_at_1",
            "run_id"} <= set(learning[0])
    assert {r["run_id"] for r in learning} == set(by_id)
    for r in learning:
        (twin,) = dataset_names([r["dataset"]], synthetic=True)
        trained = json.loads((by_id[r["run_id"]] / "metrics" / f"{twin}.json").read_text())
        untrained = json.loads((by_id[r["run_id"]] / "untrained" / f"{twin}.json").read_text())
        assert float(r["trained_recall_at_1"]) == round(trained["recall_at_1"], 2)
        assert float(r["untrained_recall_at_1"]) == round(untrained["recall_at_1"], 2)
        assert 0 < float(r["chance_recall_at_1"]) < 50          # about 1 in the submaps of a run
        # the gain as a paired bootstrap of the trained against the untrained network, same queries
        assert float(r["gain_low"]) <= float(r["gain_recall_at_1"]) + 1e-9 <= float(r["gain_high"]) + 2e-9
    assert "What training adds" in (tmp_path / "learning.md").read_text()
    assert (tmp_path / "figures" / "training_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # a second call reuses every run and writes the same tables; runs evaluated before the
    # per-query outcomes were kept get them from their stored descriptors, the same
    before = {n: (tmp_path / f"{n}.md").read_text() for n in [*TABLES, "learning"]}
    for f in tmp_path.glob("runs/*/*/*/metrics/*.queries.npz"):
        f.unlink()
    mtimes = {p: p.stat().st_mtime_ns for r in runs for p in (r / "checkpoints").glob("*.ckpt")}
    assert main([*args, "--stored-only"]) == 0
    plan = capsys.readouterr().out.split("distinct runs")[0]
    assert plan.count("  reuse  ") == 15 and "(new)" not in plan
    assert {n: (tmp_path / f"{n}.md").read_text() for n in [*TABLES, "learning"]} == before
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert not [p for p in Path(tmp_path).rglob("*.tmp")]


def test_smoke_tables_from_a_checkout_leave_the_committed_tables_alone(synthetic_smoke_root, tmp_path, monkeypatch,
                                                                      capsys):
    """Issue 24: the README's smoke tables command, run from a checkout, overwrote the committed
    results/baseline.md, learning.md and figures. A profile other than the committed tables'
    writes into results/<profile>/ of the default folder; --results or PRBENCH_RESULTS is used
    as given."""
    import prbench.paths
    from prbench.commands.tables import COMMITTED_PROFILE

    monkeypatch.delenv("PRBENCH_RESULTS", raising=False)
    checkout_results = tmp_path / "checkout" / "results"
    monkeypatch.setattr(prbench.paths, "default_results_dir", lambda: checkout_results)
    args = ["tables", "--tables", "baseline", "--synthetic", "--data-root", str(synthetic_smoke_root),
            "--profile", "smoke", "--stored-only"]
    assert COMMITTED_PROFILE == "cpu"
    assert main(args) == 0
    out = capsys.readouterr().out
    assert (checkout_results / "smoke" / "baseline.md").is_file()
    # a part of the tables writes its own learning table, never over the one of all six
    assert (checkout_results / "smoke" / "learning-baseline.md").is_file()
    assert not (checkout_results / "smoke" / "learning.md").exists()
    assert not (checkout_results / "baseline.md").exists() and not (checkout_results / "learning.md").exists()
    assert f"wrote {checkout_results / 'smoke' / 'baseline.md'}" in out
    assert main([*args, "--results", str(tmp_path / "mine")]) == 0
    assert (tmp_path / "mine" / "baseline.md").is_file()
