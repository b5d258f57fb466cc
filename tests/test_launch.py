"""``--launcher local --jobs N``: the same runs and tables as inline, trained by N processes at once;
the launcher options refuse bad values with the fix (prbench/launch.py)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from prbench.cli import main

# shorter than the smoke profile's schedule, so that the test takes CI seconds
SHORT = ["--set", "train.epochs=1", "--set", "train.max_queries_per_epoch=8"]
OUTPUTS = ["baseline.md", "baseline.csv", "learning-baseline.md", "learning-baseline.csv"]   # a part of the tables: its own learning table


def _tables(root, results, *extra):
    return ["-q", "tables", "--tables", "baseline", "--profile", "smoke", "--synthetic", "--data-root", str(root),
            "--results", str(results), *SHORT, *extra]


def _run_ids(results: Path) -> set[str]:
    return {p.name for p in (results / "runs").glob("*/*/*") if p.is_dir()}


@pytest.mark.slow
def test_local_launcher_writes_the_inline_tables(synthetic_smoke_root, tmp_path, capsys):
    inline, local = tmp_path / "inline", tmp_path / "local"
    assert main(_tables(synthetic_smoke_root, inline)) == 0
    assert main(_tables(synthetic_smoke_root, local, "--launcher", "local", "--jobs", "2")) == 0
    out = capsys.readouterr().out
    assert "training 3 runs, up to 2 at once (1 CPU thread each)" in out
    assert _run_ids(inline) == _run_ids(local) and len(_run_ids(local)) == 3   # the same identities: 1 thread
    for name in OUTPUTS:
        assert (local / name).read_text() == (inline / name).read_text(), name
    # a second call dispatches nothing: every run is stored
    assert main(_tables(synthetic_smoke_root, local, "--launcher", "local", "--jobs", "2")) == 0
    out = capsys.readouterr().out
    assert "training 3 runs" not in out and out.count("  reuse  ") == 3


def test_an_interrupted_job_says_where_its_run_continues(synthetic_smoke_root, tmp_path, capsys, monkeypatch):
    """A job stopped by SIGTERM writes its checkpoint; the launching command names the run, the
    step and how to continue, instead of the pool's "terminated abruptly"."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    rc = main(["-q", "--plugin", "broken_methods", "run", "--methods", "pn_vlad", "--datasets", "oxford",
               "--profile", "smoke", "--synthetic", "--data-root", str(synthetic_smoke_root), "--results",
               str(tmp_path), "--set", "loss.name=interrupting_lazy_quadruplet", "--launcher", "local"])
    err = capsys.readouterr().err
    (run,) = [p for p in (tmp_path / "runs").glob("*/*/*") if p.is_dir()]
    (ckpt,) = run.glob("checkpoints/step-*.ckpt")
    step = int(ckpt.stem.split("-")[1])
    assert rc != 0 and "1 of 1 runs did not finish" in err and "terminated abruptly" not in err
    assert f"(run {run.name}): interrupted; its checkpoint at step {step:,} is kept" in err
    assert "run the same command again" in err and 3 <= step < 36


def test_launcher_dry_run_lists_the_jobs(synthetic_smoke_root, tmp_path, capsys):
    assert main(_tables(synthetic_smoke_root, tmp_path, "--launcher", "local", "--jobs", "3", "--dry-run")) == 0
    out = capsys.readouterr().out
    assert "--launcher local: 3 jobs, up to 3 at once" in out and "1 thread" in out
    assert not (tmp_path / "runs").exists() or not _run_ids(tmp_path)


@pytest.mark.parametrize("extra, message, hint", [
    (["--launcher", "local", "--jobs", "0"], "--jobs must be at least 1, got 0", "--jobs 2"),
    (["--jobs", "2"], "--jobs 2 is for --launcher local", "add --launcher local"),
    (["--launcher", "pbs"], "pbs", "inline"),
    (["--slurm-gpus", "1"], "--slurm-gpus is for --launcher slurm", "add --launcher slurm"),
    (["--launcher", "slurm", "--slurm-time", "soon"], "--slurm-time 'soon' is not a time", "HH:MM:SS"),
    (["--launcher", "slurm", "--slurm-option", "account"], "--slurm-option 'account' is not KEY=VALUE",
     "account=proj"),
])
def test_launcher_options_refuse_bad_values(tmp_path, capsys, extra, message, hint):
    pytest.importorskip("submitit") if "slurm" in extra else None
    assert main(["tables", "--tables", "baseline", "--profile", "smoke", "--synthetic", "--data-root",
                 str(tmp_path / "none"), "--results", str(tmp_path), *extra]) != 0
    err = capsys.readouterr().err
    assert message in err and hint in err


def test_slurm_launcher_without_submitit_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "submitit", None)       # import submitit -> ImportError
    assert main(["tables", "--tables", "baseline", "--profile", "smoke", "--synthetic", "--results", str(tmp_path),
                 "--launcher", "slurm"]) != 0
    assert "pip install 'prbench[slurm]'" in capsys.readouterr().err


def _wait_for(predicate, timeout: float, what: str) -> None:
    import time

    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.2)


@pytest.mark.slow
def test_slurm_launcher_through_submitits_local_executor(synthetic_smoke_root, tmp_path, capsys, monkeypatch):
    """Submit (no Slurm here: submitit's local executor), submit nothing again for running cells,
    preempt one job mid-training as Slurm does (SIGUSR2): it checkpoints, is requeued and resumes
    from that checkpoint; --wait then collects every run and writes the tables."""
    import json
    import os
    import re
    import signal

    pytest.importorskip("submitit")
    monkeypatch.setenv("PRBENCH_POLL_SECONDS", "0.5")
    args = ["-q", "tables", "--tables", "baseline", "--profile", "smoke", "--synthetic", "--data-root",
            str(synthetic_smoke_root), "--results", str(tmp_path), "--set", "train.epochs=4",
            "--launcher", "slurm", "--slurm-executor", "local", "--slurm-time", "10"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("submitted job ") == 3 and "run the same command again" in out
    assert not (tmp_path / "baseline.md").exists()
    (run,) = (tmp_path / "runs" / "pn_vlad" / "baseline").iterdir()
    job = json.loads((run / "job.json").read_text())
    assert job["cluster"] == "local" and job["state"] == "submitted"

    # the same command while the jobs run: nothing submitted twice
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "submitted job" not in out and out.count("not dispatched: ") == 3
    assert main(["runs", "--results", str(tmp_path)]) == 0
    listing = capsys.readouterr().out
    assert listing.count(" (job ") == 3 and ("queued (job" in listing or "training now (job" in listing)

    # preempt pn_vlad once it has a checkpoint: SIGUSR2 to the process that holds the run's lock
    _wait_for(lambda: any((run / "checkpoints").glob("step-*.ckpt")), 240, "pn_vlad's first checkpoint")
    pid = int(re.search(r"pid (\d+)", (run / ".lock").read_text()).group(1))
    assert not json.loads((run / "run.json").read_text()).get("status") == "trained"
    os.kill(pid, signal.SIGUSR2)

    assert main([*args, "--wait"]) == 0
    out = capsys.readouterr().out
    assert "submitted job" not in out and "wrote " in out and (tmp_path / "baseline.md").is_file()
    log = (run / "train.log").read_text()
    resumed = re.findall(r"resuming from step-\d+\.ckpt \(epoch \d+, iteration \d+, step (\d+)\)", log)
    assert len(resumed) == 1 and int(resumed[0]) > 0, log        # kept its steps, not from step 0
    manifest = json.loads((run / "run.json").read_text())
    assert manifest["status"] == "trained" and manifest["steps"] == 4 * 12      # 4 epochs of 12 steps
    assert json.loads((run / "job.json").read_text())["state"] == "finished"
    err = (tmp_path / "jobs" / f"{job['job_id']}_0_log.err").read_text()
    assert "Caught signal SIGUSR2" in err and "saving a checkpoint" in err     # then requeued: resumed above
    # and a last call trains and submits nothing
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("  reuse  ") == 3 and "submitted job" not in out


def test_slurm_dry_run_and_launcher_card(synthetic_smoke_root, tmp_path, capsys, monkeypatch):
    """The card's resources, the options over them, in the --dry-run job list; without sbatch,
    --slurm-executor slurm says where to run it."""
    pytest.importorskip("submitit")
    card = tmp_path / "slurm.yaml"
    card.write_text("partition: gpu\ngpus: 1\ntime: '2:00:00'\nmem: 16G\noptions: {account: proj}\n")
    base = _tables(synthetic_smoke_root, tmp_path, "--launcher", "slurm", "--launcher-card", str(card))
    assert main([*base, "--slurm-mem", "32G", "--slurm-option", "qos=low", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "--launcher slurm: 3 jobs" in out
    assert "partition gpu, gpus 1, mem 32G, time 120 min, --account=proj, --qos=low" in out
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))        # no sbatch
    assert main(base) == 2
    err = capsys.readouterr().err
    assert "there is no sbatch on this machine" in err and "--slurm-executor local" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("partitions: gpu\n")
    assert main([*base[:-1], str(bad)]) == 2
    assert "unknown keys ['partitions']" in capsys.readouterr().err


def test_a_job_that_would_make_another_run_than_planned_stops_at_once(synthetic_smoke_root, tmp_path):
    """A job computes its run id again (its device and threads are part of it); where it differs
    from the submitting command's, it trains nothing and says why."""
    from prbench.experiment import experiment
    from prbench.launch import CellSpec, train_cell

    exp = experiment("pn_vlad", "baseline", "smoke", ["train.epochs=1"])
    spec = CellSpec(str(synthetic_smoke_root), True, "smoke", str(tmp_path), "cpu", 1, exp, "000000000000",
                    ("synth-oxford",))
    import torch

    threads = torch.get_num_threads()
    try:
        with pytest.raises(Exception) as e:
            train_cell(spec)
    finally:
        torch.set_num_threads(threads)       # a job sets its own; this test runs it in-process
    assert "computes run" in str(e.value) and "000000000000" in str(e.value) and "--threads" in e.value.hint
    assert not (tmp_path / "runs").exists() or not _run_ids(tmp_path)


@pytest.mark.parametrize("text, minutes", [("90", 90), (45, 45), ("1:30", 1.5), ("4:00:00", 240),
                                           ("1-00:00:00", 1440), ("2-12", 3600), ("0-1:30", 90)])
def test_slurm_time_reads_sbatchs_forms(text, minutes):
    from prbench.launch import parse_minutes

    assert parse_minutes(text) == pytest.approx(minutes)


def test_the_sbatch_script_carries_the_resources(tmp_path, monkeypatch):
    """What submitit would hand to sbatch (a stand-in srun on PATH; nothing is submitted)."""
    pytest.importorskip("submitit")
    from prbench._slurm import executor
    from prbench.launch import Launcher

    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for tool in ("srun", "sbatch"):
        (bin_ / tool).write_text("#!/bin/sh\necho 'Submitted batch job 1'\n")
        (bin_ / tool).chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_}{os.pathsep}{os.environ['PATH']}")
    sl = {"partition": "gpu", "gpus": 1, "cpus": 8, "time": 720.0, "mem": "32G",
          "options": {"account": "proj"}, "executor": "slurm"}
    text = executor(Launcher("slurm", 1, sl), tmp_path / "jobs")._executor._make_submission_file_text("cmd", "u")
    for line in ("--partition=gpu", "--gpus-per-node=1", "--cpus-per-task=8", "--time=720", "--mem=32G",
                 "--account=proj", "--signal=USR2@"):
        assert f"#SBATCH {line}" in text
