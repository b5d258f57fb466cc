"""``prbench regress``: cells compared with a reference; a deliberately broken method is caught."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from prbench.cli import main
from prbench.errors import PrbenchError
from prbench.regress import Cell, compare, read_reference, write_reference


def cell(name, a1p, a1, kind="method", source="built-in", method=None):
    return Cell(name, kind, method or name.split("/")[0], "synth-oxford", "baseline", "smoke", 0, source, a1p, a1)


def test_compare_classifies_every_cell():
    ref = {c.cell: c for c in [cell("a/x", 50.0, 40.0), cell("b/x", 50.0, 40.0), cell("c/x", 50.0, 40.0),
                               cell("d/x", 50.0, 40.0), cell("e/x", 50.0, 40.0), cell("g/x", 50.0, 40.0)]}
    got = {c.cell: c for c in [cell("a/x", 48.0, 35.0),     # both drop by at most the tolerance: ok
                               cell("b/x", 50.0, 34.99),    # AR@1 drops by 5.01 > 5: regressed
                               cell("c/x", 56.0, 40.0),     # up by 6: improved, not failed
                               cell("f/x", 10.0, 10.0)]}    # not in the reference: new
    out = {o.cell: o for o in compare(ref, got, {"e/x": "plugin method not installed (plugin p)"}, tolerance=5.0)}
    assert out["a/x"].status == "ok" and out["a/x"].diffs == {"recall_at_1pct": -2.0, "recall_at_1": -5.0}
    assert out["b/x"].status == "REGRESSED" and "AR@1 -5.01" in out["b/x"].reason and out["b/x"].failed
    assert out["c/x"].status == "improved" and not out["c/x"].failed
    assert out["d/x"].status == "MISSING" and out["d/x"].failed
    assert out["e/x"].status == "skipped" and not out["e/x"].failed
    assert out["f/x"].status == "new" and not out["f/x"].failed
    assert out["g/x"].status == "MISSING"


def test_a_cell_that_did_not_train_fails_whatever_its_reference_and_the_platform_is_named():
    def measured(name, a1, ratio, platform="cpu/1t/torch2.13.0/portable/AVX2/aaaa"):
        c = cell(name, a1, a1)
        c.fit_recall_at_1, c.objective_ratio, c.platform = 90.0, ratio, platform
        return c

    ref = {c.cell: c for c in [measured("a/x", 50.0, 0.5), measured("b/x", 50.0, 0.5), measured("c/x", 50.0, 0.5),
                               measured("d/x", 50.0, 0.5)]}
    got = {c.cell: c for c in [measured("a/x", 50.0, 0.5),                    # same platform, same numbers
                               measured("b/x", 52.0, 1.0),                    # weights that never moved
                               measured("c/x", 50.0, float("nan")),           # no measurable objective
                               measured("d/x", 47.0, 0.96, "cpu/1t/torch2.13.0/native/AVX2/bbbb"),
                               measured("n/x", 50.0, 1.3)]}                   # new, and trained backwards
    out = {o.cell: o for o in compare(ref, got, {}, tolerance=5.0)}
    assert out["a/x"].status == "ok" and out["a/x"].platform == "exact"
    assert out["b/x"].status == "NOT TRAINED" and out["b/x"].failed and "ratio 1.000" in out["b/x"].reason
    assert out["b/x"].platform == "moved"
    # on the reference's own platform a cell that moves fails, however little; on another it may
    # move within the tolerance
    moved = measured("a/x", 49.99, 0.5)
    (o,) = compare({"a/x": ref["a/x"]}, {"a/x": moved}, {}, tolerance=5.0)
    assert o.status == "MOVED" and o.failed and "AR@1 -0.01" in o.reason and "--update" in o.reason
    moved.platform = "cpu/1t/torch2.13.0/native/AVX2/bbbb"
    (o,) = compare({"a/x": ref["a/x"]}, {"a/x": moved}, {}, tolerance=5.0)
    assert o.status == "ok" and o.platform == "other"
    assert out["c/x"].status == "NOT TRAINED"
    assert out["d/x"].status == "ok" and out["d/x"].platform == "other"     # 0.96 is under the 0.97 bar
    assert out["n/x"].status == "NOT TRAINED" and out["n/x"].failed
    # per-metric tolerances (another platform than the reference's)
    ref2 = {"e/x": measured("e/x", 50.0, 0.5)}
    drop = measured("e/x", 40.0, 0.5, "cpu/1t/torch2.13.0/native/AVX2/bbbb")
    drop.fit_recall_at_1 = 80.0
    (o,) = compare(ref2, {"e/x": drop}, {}, {"recall_at_1pct": 12.0, "recall_at_1": 12.0, "fit_recall_at_1": 8.0})
    assert o.status == "REGRESSED" and o.reason == "fit AR@1 -10.00"


def test_reference_round_trip_and_bad_files(tmp_path):
    path = tmp_path / "ref.csv"
    cells = [cell("soe/synth-oxford", 12.345, 6.0), Cell("released/pcan/business", "released", "pcan",
                                                           "business", source="released",
                                                           recall_at_1pct=66.82, recall_at_1=58.15)]
    write_reference(path, cells)
    back = read_reference(path)
    assert back["soe/synth-oxford"].recall_at_1pct == 12.35 and back["released/pcan/business"].kind == "released"
    with pytest.raises(PrbenchError, match="prbench regress --update"):
        read_reference(tmp_path / "none.csv")
    (tmp_path / "bad.csv").write_text("cell,foo\nx,1\n")
    with pytest.raises(PrbenchError, match="no column recall_at_1pct"):
        read_reference(tmp_path / "bad.csv")
    # a reference from before the fit metric still reads: its cells have no fit to compare
    (tmp_path / "old.csv").write_text("cell,recall_at_1pct,recall_at_1\nsoe/synth-oxford,12.35,10.00\n")
    old = read_reference(tmp_path / "old.csv")["soe/synth-oxford"]
    assert old.recall_at_1 == 10.0 and old.fit_recall_at_1 is None
    (outcome,) = compare({"soe/synth-oxford": old}, {"soe/synth-oxford": Cell(
        "soe/synth-oxford", "method", "soe", "synth-oxford", "baseline", "regress", 0, "built-in", 12.35, 10.0,
        fit_recall_at_1=3.0)}, {}, 10.0)
    assert outcome.status == "ok" and set(outcome.diffs) == {"recall_at_1pct", "recall_at_1"}
    (tmp_path / "nan.csv").write_text("cell,recall_at_1pct,recall_at_1\nx,high,1\n")
    with pytest.raises(PrbenchError, match="line 2"):
        read_reference(tmp_path / "nan.csv")


def _regress(capsys, root, results, ref, *extra):
    # the smoke profile: this test is about recording, passing and skipping; catching a broken
    # training is test_a_sign_swapped_loss_regresses_every_built_in_method's, at the regress profile
    rc = main(["-q", "regress", "--profile", "smoke", "--methods", "pn_vlad_s", "--reference", str(ref), "--synthetic",
               "--data-root", str(root), "--results", str(results), *extra])
    return rc, capsys.readouterr().out


def test_regress_records_passes_and_skips(synthetic_smoke_root, tmp_path, capsys):
    ref = tmp_path / "reference" / "smoke.csv"
    rc, out = _regress(capsys, synthetic_smoke_root, tmp_path, ref, "--update")
    assert rc == 0 and ref.is_file() and "pn_vlad_s/synth-oxford" in out
    rows = {r["cell"]: r for r in csv.DictReader(ref.open())}
    recorded = float(rows["pn_vlad_s/synth-oxford"]["recall_at_1"])
    # a plugin method recorded elsewhere but not installed here is skipped, not failed
    with ref.open("a") as f:
        f.write("pn_ghost/synth-oxford,method,pn_ghost,synth-oxford,baseline,smoke,0,plugin prbench-ghost,"
                "50.00,40.00,,\n")

    rc, out = _regress(capsys, synthetic_smoke_root, tmp_path, ref)
    assert rc == 0 and "no regression" in out
    assert f"{recorded:.2f}" in out and "plugin method not installed" in out

    # --update refuses to record a modified method
    rc = main(["regress", "--methods", "pn_vlad_s", "--reference", str(ref), "--synthetic", "--data-root",
               str(synthetic_smoke_root), "--results", str(tmp_path), "--update", "--set", "loss.margin=0.3"])
    assert rc == 2 and "--update with --set" in capsys.readouterr().err


REFERENCE = Path(__file__).resolve().parents[1] / "results" / "reference" / "regress.csv"


# The sign-swapped loss trains one of the profile's eight epochs (24 steps): its ratio is then
# 1.11-2.62 natively and in the portable mode on a 2-core AMD EPYC and 1.21-2.62 on a simulated
# platform (MKL_CBWR=COMPATIBLE ATEN_CPU_CAPABILITY=default ONEDNN_MAX_CPU_ISA=AVX2), all seven
# methods (pnpp_vlad the lowest), against 0.97 for NOT TRAINED; at two epochs the test took 125 s
# of CI beside the check. A
# constant loss's weights cannot move however long it trains (its ratio is exactly 1 at any
# length): one epoch of 4 queries (2 to 4 steps) of two methods shows it. At 192 steps each the two took 213 s
# and 135 s of CI beside the check. The timeout: loaded cores.
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("loss", ["sign_swapped_lazy_quadruplet", "constant_lazy_quadruplet"])
def test_a_broken_loss_fails_every_built_in_method(loss, synthetic_smoke_root, tmp_path, capsys):
    """Issue 23: at the regress profile (shortened, above), training with the lazy
    quadruplet loss of swapped sign, or with one that is a constant to the network
    (tests/broken_methods.py), fails every built-in method's cell, on whichever numeric platform this
    process computes (the test runs in the default native
    mode, the reference was made in the portable one). What catches both on every platform is the
    loss ratio (a fixed loss on fixed tuples after training over before, measured against the
    same network untrained on this machine): 1 for a constant loss, above 1 for a backwards one, at
    most 0.77 for every method's working training on the platforms and seeds measured
    (results/README.md, "Numbers that hold on every machine")."""
    from prbench.regress import method_source
    from prbench.catalog import METHODS

    reference = read_reference(REFERENCE)
    built_in = sorted(n for n in METHODS.names() if method_source(n) == "built-in")
    assert len(built_in) == 7
    recorded = sorted(c.method for c in reference.values() if c.kind == "method" and c.source == "built-in")
    assert built_in == recorded, "results/reference/regress.csv lacks a built-in method: prbench regress --update"
    assert all(reference[f"{m}/synth-oxford"].objective_ratio is not None for m in built_in)
    shorter = ["--set", "train.epochs=1"] if loss.startswith("sign") else \
        ["--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=4"]
    # the constant loss on two methods: its weights cannot move in any network (a zero gradient; the
    # optimiser's update of a zero gradient is zero), so its ratio is 1 by construction and the
    # check's verdict does not depend on the method; pcan's dropout (drawn from a fixed seed by
    # the objective) and pn_vlad's T-Net batch norms are the paths that could still move it
    checked = built_in if loss.startswith("sign") else ["pcan", "pn_vlad"]
    rc = main(["-q", "regress", "--methods", ",".join(checked), "--reference", str(REFERENCE), "--synthetic",
               "--data-root", str(synthetic_smoke_root), "--results", str(tmp_path), "--plugin", "broken_methods",
               "--set", f"loss.name={loss}", *shorter])
    out = capsys.readouterr().out
    assert rc == 1
    for m in checked:
        line = next(line for line in out.splitlines() if line.startswith(f"| {m}/synth-oxford "))
        assert "NOT TRAINED" in line, line
        ratio = float(line.split("|")[11])
        assert ratio == 1.0 if loss.startswith("constant") else ratio > 1.0, line
    assert f"FAILED: {len(checked)} cells" in out
