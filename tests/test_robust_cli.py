"""``prbench robust``: curves of stored runs, nothing trained; the zero-size point is the clean
evaluation to the last digit; a second call computes nothing; a method without a run says how to
make one; a plugin's perturbation is one more sweep."""

from __future__ import annotations

import csv
import json

from prbench.cli import main

SHORT = ["--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=4"]


def test_robust_curves_of_stored_runs(synthetic_smoke_root, tmp_path, capsys):
    data = ["--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results", str(tmp_path)]
    assert main(["-q", "robust", "--methods", "pn_vlad", *data, *SHORT, "--perturb", "yaw=0,90"]) == 2
    err = capsys.readouterr().err
    assert "has no finished run" in err and "prbench run --methods pn_vlad" in err
    assert main(["-q", "robust", "--methods", "pn_vlad", *data, "--perturb", "dropout=0,1.5"]) == 2
    assert "dropout refuses the size 1.5" in capsys.readouterr().err       # before any work
    assert main(["-q", "run", "--methods", "pn_vlad", "--datasets", "oxford", *data, *SHORT]) == 0
    capsys.readouterr()
    args = ["-q", "robust", "--methods", "pn_vlad", *data, *SHORT, "--perturb", "yaw=0,90", "--perturb",
            "dropout=0,0.5"]
    assert main(args) == 0
    (run_dir,) = [p for p in (tmp_path / "runs").glob("*/*/*") if p.is_dir()]
    clean = json.loads((run_dir / "metrics" / "synth-oxford.json").read_text())
    rows = list(csv.DictReader((tmp_path / "robustness.csv").open()))
    assert {(r["perturbation"], float(r["size"])) for r in rows} == {("yaw", 0), ("yaw", 90), ("dropout", 0),
                                                                      ("dropout", 0.5)}
    for r in rows:
        if float(r["size"]) == 0:       # the clean evaluation, to the last digit
            point = json.loads((run_dir / "robust" / "synth-oxford" / f"{r['perturbation']}-0-queries-seed0.json")
                               .read_text())
            assert point["recall_at_1"] == clean["recall_at_1"] and point["recall_at_n"] == clean["recall_at_n"]
            assert point["recall_at_1pct"] == clean["recall_at_1pct"]
            assert float(r["difference"]) == 0
        assert float(r["low"]) <= float(r["recall_at_1"]) <= float(r["high"])
        assert r["augmentation"] == "none"                 # PointNetVLAD trains without rotation
    yaw90 = next(r for r in rows if r["perturbation"] == "yaw" and float(r["size"]) == 90)
    assert float(yaw90["recall_at_1"]) < float(clean["recall_at_1"]) - 10     # the curve moves
    md = (tmp_path / "robustness.md").read_text()
    assert "mRR" in md and "pn_vlad" in md
    from prbench.numerics import fingerprint                      # the caption names the platform
    assert ", runs made on cpu x1 thread, torch " in md and f"kernel probe {fingerprint()['probe']})" in md
    assert (tmp_path / "figures" / "robustness.png").read_bytes()[:4] == b"\x89PNG"
    # a second call reads every point back
    stamps = {p: p.stat().st_mtime_ns for p in (run_dir / "robust").rglob("*.json")}
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert (tmp_path / "robustness.md").read_text() == md
    # the same network as a weights file: the same curve
    w = tmp_path / "pn_vlad.safetensors"
    assert main(["-q", "export", run_dir.name, "--out", str(w), "--results", str(tmp_path)]) == 0
    assert main(["-q", "robust", "--methods", "pn_vlad", "--weights", f"pn_vlad={w}", *data, "--perturb",
                 "yaw=0,90"]) == 0
    by_weights = {(r["perturbation"], r["size"]): r["recall_at_1"]
                  for r in csv.DictReader((tmp_path / "robustness.csv").open())}
    assert by_weights == {(r["perturbation"], r["size"]): r["recall_at_1"] for r in rows if r["perturbation"] == "yaw"}
