"""Faults with nothing lost: ``prbench run`` killed with SIGKILL at random points, two processes on
one results folder, a disk that fills up while results are written."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from prbench.cli import main

METHOD = "pn_vlad_s"          # the quickest method at the smoke profile


def _cmd(root: Path, results: Path) -> list[str]:
    return [sys.executable, "-m", "prbench.cli", "-q", "run", "--methods", METHOD, "--datasets", "oxford,bd",
            "--synthetic", "--data-root", str(root), "--profile", "smoke", "--results", str(results),
            "--threads", "1"]


ENV = {**os.environ, "PRBENCH_NO_PROGRESS": "1", "PRBENCH_DISABLE_PLUGINS": "1"}


def _run_dirs(results: Path) -> list[Path]:
    return sorted(p for p in (results / "runs").glob("*/*/*") if p.is_dir())


def _metrics(results: Path) -> dict:
    (run,) = _run_dirs(results)
    return {p.stem: json.loads(p.read_text()) for p in sorted((run / "metrics").glob("*.json"))}


def check_complete_or_absent(results: Path) -> None:
    """Every file of the store that looks finished is whole and consistent."""
    from prbench.train import load_checkpoint

    for run in _run_dirs(results):
        manifest = json.loads((run / "run.json").read_text())          # never a torn run.json
        if manifest.get("status") == "trained":
            ckpt = Path(manifest["checkpoint"])
            assert ckpt.is_file(), f"{run}: trained, but its checkpoint {ckpt} is missing"
            load_checkpoint(ckpt)
        for ck in (run / "checkpoints").glob("step-*.ckpt") if (run / "checkpoints").is_dir() else []:
            load_checkpoint(ck)                                       # a published checkpoint loads
        for m in (run / "metrics").glob("*.json") if (run / "metrics").is_dir() else []:
            data = json.loads(m.read_text())
            assert len(data["recall_at_n"]) == 25 and data["checkpoint"] == manifest["checkpoint"]
            assert manifest.get("status") == "trained"
            with np.load(run / "descriptors" / f"{m.stem}.npz") as d:   # metrics only after descriptors
                assert len(d["descriptors"]) == data["num_database"]


def test_sigkill_at_random_points_then_run_again(synthetic_smoke_root, tmp_path):
    ref = tmp_path / "uninterrupted"
    t0 = time.perf_counter()
    subprocess.run(_cmd(synthetic_smoke_root, ref), env=ENV, check=True, capture_output=True, timeout=600)
    duration = time.perf_counter() - t0
    expected = _metrics(ref)

    results = tmp_path / "killed"
    rng = np.random.default_rng(7)
    killed = 0
    for delay in rng.uniform(0.15, 0.6, size=4) * duration:    # start-up, training, embedding, writing
        proc = subprocess.Popen(_cmd(synthetic_smoke_root, results), env=ENV, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(delay)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            killed += 1
        proc.wait(timeout=120)
        if results.exists():
            check_complete_or_absent(results)
    assert killed >= 2, "the kills came too late to interrupt anything"
    res = subprocess.run(_cmd(synthetic_smoke_root, results), env=ENV, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    check_complete_or_absent(results)
    got = _metrics(results)
    assert set(got) == set(expected) == {"synth-oxford", "synth-bd"}
    for d in expected:       # resumed from its checkpoints: the same weights, the same numbers
        assert got[d]["recall_at_n"] == expected[d]["recall_at_n"]
    (run,) = _run_dirs(results)
    assert not [p for p in run.rglob(".*") if p.name != ".lock"], "temporaries of the killed runs were left"


def test_two_processes_on_one_results_folder_train_once(synthetic_smoke_root, tmp_path):
    procs = [subprocess.Popen(_cmd(synthetic_smoke_root, tmp_path), env=ENV, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [e for _, e in outs]
    (run,) = _run_dirs(tmp_path)
    log = (run / "train.log").read_text()
    assert log.count(f"training {METHOD} (profile smoke)") == 1, log
    history = json.loads((run / "history.json").read_text())
    assert len(history["epochs"]) == 3
    check_complete_or_absent(tmp_path)
    # both printed the same stored numbers
    m = _metrics(tmp_path)["synth-oxford"]
    assert all(f"{m['recall_at_1']:.2f}" in out for out, _ in outs)


def _full_disk(monkeypatch, fails):
    """The disk is full for the files whose path ``fails(path)``: their fsync raises ENOSPC (the
    atomic writer's last step before publishing); ``monkeypatch.undo()`` frees it."""
    import prbench.atomic

    real_fsync = os.fsync

    def fsync(fd):
        if fails(os.readlink(f"/proc/self/fd/{fd}")):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_fsync(fd)

    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc/self/fd to tell which file is written")
    monkeypatch.setattr(prbench.atomic.os, "fsync", fsync)


def _run_args(root: Path, results: Path) -> list[str]:
    return ["run", "--methods", METHOD, "--datasets", "oxford", "--synthetic", "--data-root", str(root),
            "--profile", "smoke", "--results", str(results), "--threads", "1"]


def test_a_full_disk_while_writing_results_leaves_nothing_half_written(synthetic_smoke_root, tmp_path,
                                                                      monkeypatch, capsys):
    _full_disk(monkeypatch, lambda path: "/descriptors/" in path)
    args = _run_args(synthetic_smoke_root, tmp_path)
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2 and "No space left on device" in err and "descriptors" in err and "Traceback" not in err
    (run,) = _run_dirs(tmp_path)
    assert not (run / "metrics").exists() or not list((run / "metrics").iterdir())
    assert not list((run / "descriptors").glob("*")), "a partial descriptors file was left"
    assert json.loads((run / "run.json").read_text())["status"] == "trained"     # training was kept
    monkeypatch.undo()                      # space again
    assert main(args) == 0
    check_complete_or_absent(tmp_path)
    assert (run / "metrics" / "synth-oxford.json").is_file()


def test_a_full_disk_after_a_checkpoint_says_the_run_keeps_it(synthetic_smoke_root, tmp_path, monkeypatch, capsys):
    """Issue 24: the disk fills up when the run already holds a checkpoint. The message says what
    is on disk (the checkpoint kept, the command that continues from it), not "nothing was
    written"; the run is listed as interrupted and the same command finishes it."""
    checkpoints = []

    def second_checkpoint(path):           # the first checkpoint is written, the disk fills after it
        if "/checkpoints/" not in path:
            return False
        checkpoints.append(path)
        return len(checkpoints) > 1

    _full_disk(monkeypatch, second_checkpoint)
    args = _run_args(synthetic_smoke_root, tmp_path)
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2 and "No space left on device" in err and "Traceback" not in err
    assert "nothing was written" not in err
    (run,) = _run_dirs(tmp_path)
    (ckpt,) = (run / "checkpoints").glob("step-*.ckpt")
    assert f"the run keeps its checkpoint of step {int(ckpt.stem.split('-')[1])} ({ckpt})" in err
    assert "run the same command again to continue" in err
    assert main(["runs", "--results", str(tmp_path)]) == 0
    assert "interrupted" in capsys.readouterr().out
    # --show and --prune say the same of it as the list (they said "training", steps "–")
    assert main(["runs", "--results", str(tmp_path), "--show", run.name]) == 0
    shown = capsys.readouterr().out
    assert "interrupted" in shown and "training" not in shown.split("steps")[0]
    assert f"{int(ckpt.stem.split('-')[1])} (checkpoint {ckpt.name})" in shown
    assert "continue it with\n  prbench train --method " + METHOD in shown
    assert main(["runs", "--results", str(tmp_path), "--prune"]) == 0
    assert f"would remove {run.name} ({METHOD} baseline, interrupted" in capsys.readouterr().out
    monkeypatch.undo()                      # space again
    assert main(args) == 0
    check_complete_or_absent(tmp_path)
    assert json.loads((run / "run.json").read_text())["status"] == "trained"
