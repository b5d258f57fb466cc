"""Generating the synthetic tree: same seed same bytes (worker count, CPU features), different
seeds differ, interrupted runs leave nothing that looks complete, errors name the fix, the CLI,
ensure_tree, the preview."""

import hashlib
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from prbench import cli
from prbench.data import synthetic
from prbench.errors import PrbenchError, UnknownNameError


def digests(root: Path, below: str = "") -> dict[str, str]:
    out = {}
    base = root / below if below else root
    for dirpath, _dirs, files in os.walk(base):
        for f in files:
            p = Path(dirpath) / f
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def bd_files(root: Path) -> dict[str, str]:
    return {k: v for k, v in digests(root, "inhouse_datasets").items() if "business_run" in k}


@pytest.fixture
def prbench_cli(capsys):
    """``prbench`` in-process; the logging set-up it does is undone afterwards."""
    log = logging.getLogger("prbench")
    saved = (list(log.handlers), log.level, log.propagate)

    def run(*argv):
        return cli.main(list(argv))

    yield run
    log.handlers[:], log.level, log.propagate = saved


def test_cli_writes_the_same_bytes_as_the_fixture_and_reports_counts(synthetic_smoke_root, tmp_path, capsys,
                                                                     prbench_cli):
    # the fixture ran with one worker per CPU, the CLI runs in-process: the bytes agree
    assert prbench_cli("synth", "--out", str(tmp_path), "--size", "smoke", "--workers", "1", "-q") == 0
    out = capsys.readouterr().out
    assert str(tmp_path / "benchmark_datasets") in out
    for name in ("synth-oxford", "synth-us", "synth-ra", "synth-bd"):
        assert name in out
    assert "submaps" in out and " s\n" in out
    assert digests(tmp_path / "benchmark_datasets") == digests(synthetic_smoke_root)
    # again: already there, nothing to do; another size without --force: an error naming the fix
    assert prbench_cli("synth", "--out", str(tmp_path), "--size", "smoke", "-q", "--preview") == 0
    out = capsys.readouterr().out
    assert "nothing to generate" in out and "preview: " in out
    assert (tmp_path / "synth-preview.png").read_bytes()[:4] == b"\x89PNG"
    assert prbench_cli("synth", "--out", str(tmp_path), "--size", "cpu", "-q") == 2
    err = capsys.readouterr().err
    assert "already exists (made with size smoke, seed 0)" in err and "--force" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("argv,message", [
    (["--size", "tiny"], "unknown synthetic size 'tiny'"),
    (["--dropout", "2"], "dropout is a share in [0, 1]"),
    (["--pose-error", "-1"], "pose_error must be a finite number >= 0"),
    (["--seed", "-3"], "--seed must be >= 0"),
])
def test_cli_refuses_bad_values_before_any_work(tmp_path, capsys, prbench_cli, argv, message):
    assert prbench_cli("synth", "--out", str(tmp_path), *argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "benchmark_datasets").exists()


def test_knob_typos_get_a_close_match():
    with pytest.raises(UnknownNameError, match="did you mean 'pose_error'"):
        synthetic.generate("/nonexistent", "smoke", pose_eror=1.0)


def test_a_different_seed_gives_a_different_tree(synthetic_smoke_root, tmp_path):
    root = synthetic.generate(tmp_path, "smoke", seed=1, progress=False, workers=1, sets=["synth-bd"])
    a, b = bd_files(synthetic_smoke_root), bd_files(root)
    assert {k.split("/")[1] for k in a} == {k.split("/")[1] for k in b}   # the same runs
    assert set(a.values()).isdisjoint(b.values())


def test_other_simd_code_paths_give_the_same_bytes(synthetic_smoke_root, tmp_path):
    """A stand-in for "another machine": numpy with its CPU-specific (AVX2/AVX-512) kernels off."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    found = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    if not found:
        pytest.skip("this CPU has no dispatchable SIMD features to switch off")
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(found), "PRBENCH_NO_PROGRESS": "1"}
    code = ("import sys; from prbench.data import synthetic; "
            "synthetic.generate(sys.argv[1], 'smoke', 0, workers=1, sets=['synth-bd'])")
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env, check=True, timeout=300)
    assert bd_files(tmp_path / "benchmark_datasets") == bd_files(synthetic_smoke_root)


def test_an_interrupted_generation_leaves_no_tree(tmp_path, monkeypatch):
    from prbench.data.synthetic import pipeline

    real, calls = pipeline.run_job, []

    def flaky(job):
        calls.append(job.plan.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(pipeline, "run_job", flaky)
    with pytest.raises(KeyboardInterrupt):
        synthetic.generate(tmp_path, "smoke", workers=1, progress=False, sets=["synth-bd"])
    assert os.listdir(tmp_path) == []          # no benchmark_datasets, no partial folder


def test_an_existing_tree_is_kept_unless_overwrite(tmp_path):
    (tmp_path / "benchmark_datasets").mkdir()
    with pytest.raises(PrbenchError, match="benchmark_datasets already exists") as e:
        synthetic.generate(tmp_path, "smoke")
    assert "--force" in str(e.value)


def test_ensure_tree_generates_once_under_the_data_home(tmp_path, monkeypatch):
    monkeypatch.setenv("PRBENCH_HOME", str(tmp_path))
    made = []

    def fake_generate(out_dir, size, seed, *, progress=True, overwrite=False, **knobs):
        made.append((size, seed, overwrite))
        root = Path(out_dir) / "benchmark_datasets"
        root.mkdir(parents=True, exist_ok=True)
        info = {"generator_version": synthetic.GENERATOR_VERSION, "size": size, "seed": seed,
                "knobs": synthetic._check_knobs(knobs)}
        (root / synthetic.MANIFEST).write_text(json.dumps(info))
        return root

    monkeypatch.setattr(synthetic, "generate", fake_generate)
    root = synthetic.ensure_tree("smoke", seed=3)
    assert root == tmp_path / "synthetic" / "smoke-seed3" / "benchmark_datasets"
    assert synthetic.ensure_tree("smoke", seed=3) == root
    assert made == [("smoke", 3, False)]
    # a tree from an older generator is regenerated in place
    info = json.loads((root / synthetic.MANIFEST).read_text())
    (root / synthetic.MANIFEST).write_text(json.dumps({**info, "generator_version": 0}))
    assert synthetic.ensure_tree("smoke", seed=3) == root
    assert made[-1] == ("smoke", 3, True)
    # non-default knobs get their own folder
    other = synthetic.ensure_tree("smoke", seed=3, pose_error=2.0)
    assert other.parent.name.startswith("smoke-seed3-") and other != root
    from prbench.atomic import stable_hash
    assert other.parent.name == "smoke-seed3-" + stable_hash(
        {**synthetic.knob_defaults(), "pose_error": 2.0}, 8)
    # a tree of generator 1, made before the relief knob existed (no "relief" in its manifest),
    # reads as made without relief, and is regenerated in place: relief is on since generator 2
    n = len(made)
    info = json.loads((root / synthetic.MANIFEST).read_text())
    del info["knobs"]["relief"]
    (root / synthetic.MANIFEST).write_text(json.dumps({**info, "generator_version": 1}))
    assert synthetic.tree_info(root)["knobs"]["relief"] == 0.0
    assert synthetic.ensure_tree("smoke", seed=3) == root and made[-1] == ("smoke", 3, True)
    assert synthetic.tree_info(root)["knobs"]["relief"] == 1.0
    # generator 1's plain world is still there, in a folder of its own
    plain = synthetic.ensure_tree("smoke", seed=3, relief=0.0)
    assert plain.parent.name not in (root.parent.name, other.parent.name) and len(made) == n + 2


def test_preview_renders_a_png(synthetic_smoke_root, tmp_path):
    from prbench.data.synthetic.preview import render_preview

    png = render_preview(synthetic_smoke_root, tmp_path / "p.png", dpi=40)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
