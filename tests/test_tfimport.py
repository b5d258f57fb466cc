"""The authors' TensorFlow checkpoints in prbench's networks (``prbench import``, ``build_model(weights=)``).

Ground truth: ``shared/data/original-graphs/`` holds, for PointNetVLAD, SOE-Net and PCAN, a
checkpoint written by the authors' own model code (seeded weights, the cpu profile's widths, their
variable names and batch-norm storage) and what that graph computed for four clouds. Imported
here, prbench's networks reproduce those descriptors (and the tensors inside the graph) to 1e-5;
negative controls show the comparison fails when the running statistics are dropped or the
epsilon changed. Paper-size checkpoints (19.8 M / 19.4 M / 20.4 M parameters) are made from
prbench networks under the authors' names and imported back; bad checkpoints fail with the file
named and nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import prbench
from prbench.cli import main
from prbench.tfbundle import TensorBundle, write_bundle
from prbench.tfimport import to_tensorflow
from prbench.weights import WeightsError, read_weights

from test_tfbundle import GRAPHS, MODELS, copy_fixture, data_file, needs_graphs

#: what the fixtures' graphs fix that the weights do not: 256 points, and PCAN's set abstraction
#: as the authors wrote it (256 centroids)
FIXTURE_MODEL = {"pn_vlad": {"num_points": 256}, "soe": {"num_points": 256},
                 "pcan": {"num_points": 256, "attention.npoint": 256}}
TOLERANCE = 1e-5
PAPER_PARAMETERS = {"pn_vlad": 19_784_393, "soe": 19_398_209, "pcan": 20_423_774}


def _cli(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """Each fixture imported once with prbench import: {method: weights file}."""
    if GRAPHS is None:
        pytest.skip("the authors' checkpoints are not here (see tests/test_tfbundle.py)")
    out = tmp_path_factory.mktemp("imported")
    files = {}
    for m in MODELS:
        files[m] = out / f"{m}.safetensors"
        assert main(["-q", "import", str(GRAPHS / m), "--method", m, "--out", str(files[m])]) == 0
    return files


def _fixture_net(method: str, weights) -> torch.nn.Module:
    return prbench.build_model(method, weights=weights, **FIXTURE_MODEL[method])


def _descriptors(net, method: str) -> np.ndarray:
    x = torch.from_numpy(np.load(GRAPHS / method / "inputs.npy")[0])
    with torch.no_grad():
        return net(x).numpy()


def _expected(method: str) -> np.ndarray:
    return np.load(GRAPHS / method / "outputs.npy")[0]


@needs_graphs
@pytest.mark.parametrize("method", MODELS)
def test_an_imported_release_reproduces_the_original_graphs_descriptors(method, imported):
    net = _fixture_net(method, imported[method])
    got = _descriptors(net, method)
    err = np.abs(got - _expected(method)).max()
    assert err < TOLERANCE, f"{method}: {err:.2e} from the original graph"
    meta = json.loads((GRAPHS / method / "meta.json").read_text())
    assert sum(p.numel() for p in net.parameters() if p.requires_grad) == meta["trainable_parameters"]
    assert not net.training


@needs_graphs
@pytest.mark.parametrize("method", MODELS)
def test_an_imported_release_matches_the_graph_inside(method, imported):
    """Local features, the attention's output and NetVLAD's output before the FC, as the graph's
    probes recorded them (``intermediates.npz``)."""
    net = _fixture_net(method, imported[method])
    x = torch.from_numpy(np.load(GRAPHS / method / "inputs.npy")[0])
    probes = np.load(GRAPHS / method / "intermediates.npz")
    with torch.no_grad():
        local = net.backbone(x)
        features, weights = net.attention(x, local) if net.attention is not None else (local, None)
        vlad = net.aggregator(features, weights)
    checks = {"local_features": (local.reshape(-1, local.shape[-1]), probes["local_features"]),
              "vlad_pre_fc": (vlad, probes["vlad_pre_fc"])}
    if method == "soe":
        checks["attention_out"] = (features, probes["attention_out"][:, :, 0])
    if method == "pcan":
        checks["point_weight"] = (weights.reshape(-1, 1), probes["point_weight"])
    for name, (mine, theirs) in checks.items():
        err = np.abs(mine.numpy() - theirs).max()
        assert err < TOLERANCE, f"{method} {name}: {err:.2e} from the original graph"


@needs_graphs
@pytest.mark.parametrize("method", MODELS)
@pytest.mark.parametrize("sabotage", ["drop running statistics", "pytorch epsilon"])
def test_the_comparison_fails_without_the_running_statistics_or_with_another_epsilon(method, sabotage, imported):
    """Negative control: the 1e-5 comparison sees what an importer that dropped the batch norms'
    running statistics (or kept PyTorch's epsilon 1e-5 instead of TF's 1e-3) would get wrong."""
    net = _fixture_net(method, imported[method])
    bns = [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    assert bns
    with torch.no_grad():
        for bn in bns:
            if sabotage == "drop running statistics":
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0)
            else:
                assert bn.eps == pytest.approx(1e-3)
                bn.eps = 1e-5
    err = np.abs(_descriptors(net, method) - _expected(method)).max()
    assert err > 10 * TOLERANCE, f"{method} with {sabotage}: only {err:.2e} off; the test could not see it"


@needs_graphs
def test_the_import_report_lists_every_ignored_variable(imported, tmp_path, capsys):
    rc, out, _ = _cli(["import", str(GRAPHS / "soe"), "--method", "soe", "--out", str(tmp_path / "w.safetensors")],
                      capsys)
    assert rc == 0
    assert "103 variables mapped under query_triplets" in out and "626,929 trainable parameters" in out
    assert "ignored 1 variable: 1 step counter" in out and "ignored (step counter): Variable" in out
    w = read_weights(tmp_path / "w.safetensors")
    src = w.meta["source"]
    assert w.method == "soe" and w.meta["profile"] == "paper"
    assert {f["name"] for f in src["files"]} == {"model.ckpt.index", "model.ckpt.data-00000-of-00001"}
    assert all(len(f["sha256"]) == 64 for f in src["files"])
    assert src["variables"] == {"mapped": 103, "ignored": {"step counter": 1}}
    assert w.widths == {"backbone.oe_widths": [64, 64, 128, 256], "backbone.conv_widths": [64, 128, 256],
                        "local_dim": 64, "attention.reduction": 4, "clusters": 8, "output_dim": 32,
                        "gating": True}


# -- paper size -------------------------------------------------------------------------------------

def _randomised_paper_net(method: str) -> torch.nn.Module:
    """The paper-size network with every parameter and running statistic random (seeded)."""
    torch.manual_seed(7)
    net = prbench.build_model(method, "paper")
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("running_var"):
                t.uniform_(0.5, 1.5)
            elif t.is_floating_point():
                t.normal_(0, 0.1)
    return net


@needs_graphs
@pytest.mark.parametrize("method", MODELS)
def test_a_paper_size_checkpoint_with_optimiser_state_imports_exactly(method, tmp_path, capsys):
    """A checkpoint of the authors' full size, under their names and layouts (written from a
    prbench network through the importer's inverse), with Adam slots, beta powers and the step as
    a release holds them: every tensor comes back bit for bit, the optimiser state is ignored and
    listed, and the parameter count is the paper's."""
    net = _randomised_paper_net(method)
    like = {n: e.shape for n, e in TensorBundle(GRAPHS / method).entries.items()}
    tensors = to_tensorflow(net.state_dict(), like)
    first = sorted(tensors)[:3]
    tensors.update({f"{n}/Adam": np.zeros_like(tensors[n]) for n in first})
    tensors.update({f"{n}/Adam_1": np.zeros_like(tensors[n]) for n in first})
    tensors.update({"beta1_power": np.float32(0.9), "beta2_power": np.float32(0.999),
                    "Variable": np.int32(123456)})
    ckpt = tmp_path / "release" / "model.ckpt"
    ckpt.parent.mkdir()
    write_bundle(ckpt, {k: np.asarray(v) for k, v in tensors.items()})
    out = tmp_path / "paper.safetensors"
    rc, text, err = _cli(["import", str(ckpt.parent), "--method", method, "--out", str(out)], capsys)
    assert rc == 0, err
    assert f"{PAPER_PARAMETERS[method]:,} trainable parameters" in text
    assert "ignored 9 variables: 6 optimiser slot, 2 optimiser state, 1 step counter" in text
    for n in first:
        assert f"ignored (optimiser slot): {n}/Adam_1" in text
    back = prbench.build_model(method, weights=out)
    assert sum(p.numel() for p in back.parameters() if p.requires_grad) == PAPER_PARAMETERS[method]
    want = net.state_dict()
    for k, v in back.state_dict().items():
        if k.endswith("transform.bias"):      # the identity subtracted and added back: float32 rounding
            assert torch.allclose(v, want[k], rtol=0, atol=1e-7), k
        elif not k.endswith("num_batches_tracked"):
            assert torch.equal(v, want[k]), k


# -- bad checkpoints ---------------------------------------------------------------------------------

@needs_graphs
@pytest.mark.parametrize("ckpt, method, label, fix", [
    ("pn_vlad", "soe", "PointNetVLAD checkpoint", "--method pn_vlad"),
    ("pcan", "pn_vlad", "PCAN checkpoint", "--method pcan"),
    ("soe", "pcan", "SOE-Net checkpoint", "--method soe"),
])
def test_a_checkpoint_of_another_method_is_refused_with_the_right_one(ckpt, method, label, fix, tmp_path, capsys):
    out = tmp_path / "w.safetensors"
    rc, _, err = _cli(["import", str(GRAPHS / ckpt), "--method", method, "--out", str(out)], capsys)
    assert rc == 2 and label in err and fix in err and str(GRAPHS / ckpt) in err
    assert not out.exists() and not list(tmp_path.iterdir())


def _broken(tmp_path: Path, how: str) -> Path:
    prefix = copy_fixture("pn_vlad", tmp_path / "ckpt")
    if how == "truncated":
        data = data_file(prefix)
        data.write_bytes(data.read_bytes()[:-1000])
    elif how == "missing shard":
        data_file(prefix).unlink()
    elif how == "V1":
        for f in prefix.parent.iterdir():
            f.unlink()
        prefix.write_bytes(b"\x00" * 64)
    elif how == "foreign path":
        (prefix.parent / "checkpoint").write_text('model_checkpoint_path: "/home/author/log/model-99.ckpt"\n')
    return prefix


@needs_graphs
@pytest.mark.parametrize("how, says", [
    ("truncated", ["truncated", "model.ckpt.data-00000-of-00001"]),
    ("missing shard", ["model.ckpt.data-00000-of-00001"]),
    ("V1", ["V1", "V2"]),
    ("foreign path", ["/home/author/log/model-99.ckpt", "model-99.ckpt"]),
])
def test_a_broken_checkpoint_fails_naming_the_file_and_writes_nothing(how, says, tmp_path, capsys):
    prefix = _broken(tmp_path, how)
    out = tmp_path / "out" / "w.safetensors"
    target = prefix.parent if how == "foreign path" else prefix
    rc, _, err = _cli(["import", str(target), "--method", "pn_vlad", "--out", str(out)], capsys)
    assert rc == 2, err
    for s in says:
        assert s in err, (s, err)
    assert not out.exists() and not out.parent.exists()


@needs_graphs
def test_a_foreign_path_in_the_checkpoint_file_falls_back_to_the_file_beside_it(tmp_path, capsys):
    prefix = copy_fixture("pn_vlad", tmp_path / "ckpt")
    (prefix.parent / "checkpoint").write_text('model_checkpoint_path: "/home/mikacuy/pointnetvlad/log/model.ckpt"\n'
                                              'all_model_checkpoint_paths: "/home/mikacuy/pointnetvlad/log/model.ckpt"\n')
    out = tmp_path / "w.safetensors"
    rc, text, err = _cli(["import", str(prefix.parent), "--method", "pn_vlad", "--out", str(out)], capsys)
    assert rc == 0, err
    assert str(prefix) in text
    assert "/home/mikacuy/pointnetvlad/log/model.ckpt" in err          # the warning says what it did
    assert np.abs(_descriptors(_fixture_net("pn_vlad", out), "pn_vlad") - _expected("pn_vlad")).max() < TOLERANCE


@needs_graphs
def test_a_variable_without_a_place_or_a_parameter_without_a_variable_is_listed(tmp_path, capsys):
    tensors = TensorBundle(GRAPHS / "soe").read_all()
    extra = dict(tensors)
    extra["query_triplets/layer9/conv0/weights"] = np.zeros((1, 1, 4, 4), np.float32)
    write_bundle(tmp_path / "extra" / "model.ckpt", extra)
    rc, _, err = _cli(["import", str(tmp_path / "extra"), "--method", "soe", "--out", str(tmp_path / "a.safetensors")],
                      capsys)
    assert rc == 2 and "1 variable without a place in soe's network" in err
    assert "query_triplets/layer9/conv0/weights" in err

    fewer = {k: v for k, v in tensors.items() if k != "query_triplets/layer0_c1/conv2/bn/moving_variance"}
    write_bundle(tmp_path / "fewer" / "model.ckpt", fewer)
    rc, _, err = _cli(["import", str(tmp_path / "fewer"), "--method", "soe", "--out", str(tmp_path / "b.safetensors")],
                      capsys)
    assert rc == 2 and "parameters of the network without a variable" in err
    assert "backbone.units.1.merge_x.bn.running_var" in err
    assert not list(tmp_path.glob("*.safetensors"))


@needs_graphs
def test_import_refuses_to_overwrite_and_wants_a_safetensors_name(imported, tmp_path, capsys):
    out = tmp_path / "w.safetensors"
    out.write_bytes(b"keep me")
    rc, _, err = _cli(["import", str(GRAPHS / "soe"), "--method", "soe", "--out", str(out)], capsys)
    assert rc == 2 and "--force" in err and out.read_bytes() == b"keep me"
    rc, _, err = _cli(["import", str(GRAPHS / "soe"), "--method", "soe", "--out", str(tmp_path / "w.pt")], capsys)
    assert rc == 2 and "w.safetensors" in err


# -- weights files ----------------------------------------------------------------------------------

@needs_graphs
def test_build_model_takes_the_widths_from_the_file_and_refuses_what_does_not_fit(imported, tmp_path):
    net = prbench.build_model(weights=imported["soe"])          # the method from the file, paper profile
    assert net.card["name"] == "soe" and net.embed_dim == 32
    assert net.weights_provenance["source"]["kind"] == "tensorflow"
    # a method of the same network (another loss) takes them; one of another network does not
    prbench.build_model("pn_vlad_soe", weights=imported["soe"])
    with pytest.raises(prbench.errors.PrbenchError, match="are for soe"):
        prbench.build_model("pn_vlad", weights=imported["soe"])
    with pytest.raises(prbench.errors.PrbenchError, match="fixed by the weights"):
        prbench.build_model("soe", weights=imported["soe"], output_dim=256)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}     ")
    with pytest.raises(WeightsError, match=str(bad)):
        prbench.build_model("soe", weights=bad)
    with pytest.raises(WeightsError, match="does not exist"):
        prbench.build_model("soe", weights=tmp_path / "nowhere.safetensors")


def test_a_trained_run_exports_weights_that_rebuild_its_network(synthetic_smoke_root, tmp_path, capsys):
    """prbench export of a trained run, evaluated again with prbench run --weights: the same
    network (descriptors identical) and the same recall, in a run of its own that says so."""
    from prbench.store import RunStore
    from prbench.train import load_checkpoint

    results = tmp_path / "results"
    common = ["--datasets", "oxford", "--synthetic", "--data-root", str(synthetic_smoke_root),
              "--profile", "smoke", "--results", str(results)]
    assert main(["-q", "run", "--methods", "pn_vlad", *common]) == 0
    (trained,) = RunStore(results).runs()
    out = tmp_path / "pn_vlad.safetensors"
    rc, text, err = _cli(["export", trained.run_id, "--results", str(results), "--out", str(out)], capsys)
    assert rc == 0, err
    assert "wrote" in text and trained.run_id in text
    w = read_weights(out)
    assert w.meta["source"]["run_id"] == trained.run_id and w.meta["profile"] == "smoke"
    original, _ = load_checkpoint(trained.path)
    rebuilt = prbench.build_model("pn_vlad", "smoke", weights=out)
    x = torch.rand(3, 256, 3) * 2 - 1
    with torch.no_grad():
        assert torch.equal(original(x), rebuilt(x))

    assert main(["-q", "run", "--methods", "pn_vlad", "--weights", f"pn_vlad={out}", *common]) == 0
    runs = {r.run_id: r for r in RunStore(results).runs()}
    assert len(runs) == 2
    (given,) = [r for r in runs.values() if r.run_id != trained.run_id]
    assert given.status == "weights" and not given.trained and given.ready
    assert given.metrics("synth-oxford")["recall_at_n"] == trained.metrics("synth-oxford")["recall_at_n"]
    rc, text, _ = _cli(["runs", "--results", str(results)], capsys)
    assert f"given: prbench run {trained.run_id}" in text and "trained here" in text
    # issue 24: what a weights run was made on is said as such, not as an older run's missing record
    assert "older run" not in text and "weights given, not trained here; evaluated on cpu, torch" in text


@needs_graphs
def test_run_with_imported_weights_evaluates_without_training_and_says_where_they_came_from(
        imported, synthetic_smoke_root, tmp_path, capsys):
    results = tmp_path / "results"
    args = ["run", "--methods", "soe", "--weights", f"soe={imported['soe']}", "--datasets", "oxford,bd",
            "--synthetic", "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results", str(results)]
    rc, text, err = _cli(["-q", *args], capsys)
    assert rc == 0, err
    assert "evaluate" in text and "soe (weights" in text and "TensorFlow checkpoint soe/model.ckpt" in text
    (run_dir,) = [p for p in (results / "runs").glob("*/*/*")]
    manifest = json.loads((run_dir / "run.json").read_text())
    assert manifest["status"] == "weights" and "steps" not in manifest and not (run_dir / "checkpoints").exists()
    assert manifest["identity"]["weights"] == read_weights(imported["soe"]).sha256
    assert "data_hash" not in manifest["identity"] and "seed" not in manifest["identity"]
    assert (run_dir / "weights.safetensors").read_bytes() == Path(imported["soe"]).read_bytes()
    for d in ("synth-oxford", "synth-bd"):
        m = json.loads((run_dir / "metrics" / f"{d}.json").read_text())
        assert 0.0 <= m["recall_at_1"] <= m["recall_at_1pct"] <= 100.0
    rc, text, _ = _cli(["-q", *args], capsys)           # a second call reuses it
    assert rc == 0 and "reuse" in text
    rc, text, _ = _cli(["runs", "--results", str(results)], capsys)
    assert "weights" in text and "given: TensorFlow checkpoint soe/model.ckpt" in text

    rc, _, err = _cli(["run", "--methods", "soe", "--weights", f"pcan={imported['pcan']}", "--synthetic",
                       "--profile", "smoke", "--data-root", str(synthetic_smoke_root), "--results", str(results),
                       "--dry-run"], capsys)
    assert rc == 2 and "not among --methods" in err
    rc, _, err = _cli(["run", "--methods", "soe", "--weights", "soe", "--synthetic", "--profile", "smoke",
                       "--data-root", str(synthetic_smoke_root), "--results", str(results), "--dry-run"], capsys)
    assert rc == 2 and "METHOD=FILE" in err
    rc, _, err = _cli(["run", "--methods", "pn_vlad", "--weights", f"pn_vlad={imported['soe']}", "--synthetic",
                       "--profile", "smoke", "--data-root", str(synthetic_smoke_root), "--results", str(results),
                       "--dry-run"], capsys)
    assert rc == 2 and "are for soe" in err


@needs_graphs
def test_tables_fill_the_published_rows_from_given_weights_and_name_the_source(
        imported, synthetic_smoke_root, tmp_path, capsys):
    results = tmp_path / "results"
    rc, text, err = _cli(["-q", "tables", "--tables", "baseline", "--stored-only", "--synthetic",
                          "--data-root", str(synthetic_smoke_root), "--profile", "smoke", "--results", str(results),
                          "--weights", f"soe={imported['soe']}", "--weights", f"pcan@baseline={imported['pcan']}"],
                         capsys)
    assert rc == 0, err
    md = (results / "baseline.md").read_text()
    assert "Given weights: SOE: given weights soe.safetensors (TensorFlow checkpoint soe/model.ckpt" in md
    assert "Given weights: PCAN: given weights pcan.safetensors (TensorFlow checkpoint pcan/model.ckpt" in md
    lines = [[c.strip() for c in line.strip("|").split("|")] for line in md.splitlines() if line.startswith("|")]
    oxford = dict(zip(lines[0], lines[2]))
    for cell in (oxford["SOE measured"], oxford["PCAN measured"]):     # measured numbers, with their interval
        value, interval = cell.split(" [")
        float(value.strip("*")), [float(x) for x in interval.rstrip("]").split(", ")]
    assert oxford["PN_VLAD measured"].startswith("–")       # not given, not trained: --stored-only
    csv = (results / "baseline.csv").read_text()
    assert "given_weights" in csv.splitlines()[0]
    rc, _, err = _cli(["tables", "--tables", "baseline", "--synthetic", "--profile", "smoke", "--dry-run",
                       "--data-root", str(synthetic_smoke_root), "--results", str(results),
                       "--weights", f"soe@refine={imported['soe']}"], capsys)
    assert rc == 2 and "no cell of the tables baseline" in err
