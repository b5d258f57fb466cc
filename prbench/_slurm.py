"""The Slurm launcher: one submitit job per run (``prbench tables --launcher slurm``).

:class:`CellJob` is submitit-checkpointable: on preemption or time-out Slurm sends SIGUSR2, the job
turns it into the training engine's SIGTERM (finish the step, write a checkpoint), and submitit
requeues ``CellJob(cell)(spec)``, which resumes from that checkpoint (``train()`` resumes by default).
:func:`submit_and_collect` submits the runs not yet queued, records each job in ``<run>/job.json``,
and returns at once (printing the job ids) or waits with a progress bar (``--wait``).
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import os
import shutil
import signal
import socket
import time
from pathlib import Path

import submitit

from .errors import PrbenchError
from ._jobs import job_active, mark_ended, read_job, write_job

log = logging.getLogger("prbench.launch")

#: seconds between two looks at the jobs while --wait waits (PRBENCH_POLL_SECONDS)
POLL_SECONDS = 5.0


class CellJob(submitit.helpers.Checkpointable):
    """One run trained and evaluated by ``cell`` (the launcher hands it :func:`prbench.launch.train_cell`:
    pickled by name, so the job imports it; this module never imports the launcher), requeued on
    preemption."""

    def __init__(self, cell):
        self.cell = cell

    def __call__(self, spec):
        from .train import TrainingInterrupted
        from .train.distributed import _Signals

        usr = submitit.JobEnvironment._usr_sig()      # SIGUSR2 unless SUBMITIT_PREEMPT_SIGNAL says otherwise
        requeue = signal.getsignal(usr)          # submitit's: checkpoint(), requeue, exit
        asked: list[int] = []

        def preempted(signum, frame):
            training = isinstance(getattr(signal.getsignal(signal.SIGTERM), "__self__", None), _Signals)
            if training and not asked:          # the engine finishes its step and writes a checkpoint
                asked.append(signum)
                os.kill(os.getpid(), signal.SIGTERM)
            elif callable(requeue):             # not training (data, evaluation): nothing to save
                requeue(signum, frame)

        signal.signal(usr, preempted)
        try:
            return self.cell(spec)
        except TrainingInterrupted:
            if asked and callable(requeue):
                requeue(usr, None)
            raise
        finally:
            signal.signal(usr, requeue)

    def checkpoint(self, spec):
        """Requeue the same job: the run folder holds the checkpoint it resumes from."""
        return submitit.helpers.DelayedSubmission(CellJob(self.cell), spec)


def executor(launcher, folder: Path):
    sl = launcher.slurm
    if sl["executor"] == "slurm" and shutil.which("sbatch") is None:
        raise PrbenchError("--launcher slurm: there is no sbatch on this machine",
                           hint="run the command on the cluster's login node (or try the path here with "
                                "--slurm-executor local)")
    ex = submitit.AutoExecutor(folder=str(folder), cluster=sl["executor"])
    params = {"timeout_min": int(math.ceil(sl["time"])), "nodes": 1, "tasks_per_node": 1}
    if sl.get("gpus") is not None:
        params["gpus_per_node"] = sl["gpus"]
    if sl.get("cpus") is not None:
        params["cpus_per_task"] = sl["cpus"]
    if sl["executor"] == "slurm":
        params.update({"slurm_partition": sl.get("partition"), "slurm_mem": sl.get("mem"),
                       "slurm_additional_parameters": dict(sl["options"])})
        params = {k: v for k, v in params.items() if v is not None}
    ex.update_parameters(**params)
    return ex


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def submit_and_collect(launcher, args, store, runner, pairs, busy, cell) -> bool:
    """Submit a job running ``cell`` for each (spec, plan) of ``pairs``; True when nothing is left to wait for."""
    from tqdm.auto import tqdm

    folder = store.results_dir / "jobs"
    watch = [p.run.path for p in busy]
    submitted = []
    if pairs:
        ex = executor(launcher, folder)
        for spec, plan in pairs:
            e = plan.experiment
            run_ = plan.run if plan.run is not None else runner.open(e, e.card(), plan.identity)
            ex.update_parameters(name=f"prbench-{spec.method}-{spec.run_id[:6]}")
            job = ex.submit(CellJob(cell), spec)
            write_job(run_.path, {"job_id": str(job.job_id), "cluster": launcher.slurm["executor"],
                                  "folder": str(folder), "host": socket.gethostname(), "submitted": _now(),
                                  "state": "submitted", "cell": spec.describe, "run_id": spec.run_id})
            submitted.append((spec, job, run_.path))
            watch.append(run_.path)
            print(f"submitted job {job.job_id}: {spec.describe} (run {spec.run_id})")
    if not watch:
        return True
    ids = [str(j.job_id) for _, j, _ in submitted] + [str((read_job(p) or {}).get("job_id", "?")) for p in watch[:len(busy)]]
    if not launcher.wait:
        how = f"squeue -j {','.join(ids)}" if launcher.slurm["executor"] == "slurm" else f"logs in {folder}"
        print(f"{len(watch)} job{'s' if len(watch) != 1 else ''} queued or running ({how}; prbench runs --results "
              f"{store.results_dir}); run the same command again to collect the tables once they finish")
        return False
    left = set(watch)
    with tqdm(total=len(watch), desc="waiting for jobs", unit="job", disable=args.quiet) as bar:
        while left:
            for p in sorted(left):
                if not _in_use(store, p):
                    left.discard(p)
                    bar.update(1)
            if left:
                time.sleep(float(os.environ.get("PRBENCH_POLL_SECONDS", POLL_SECONDS)))
    failed = []
    for p in watch:
        run_ = store.load(p)
        rec = read_job(p)
        mark_ended(p, run_.trained)
        if not run_.trained:
            log_file = submitit.core.utils.JobPaths(folder, str((rec or {}).get("job_id")), 0).stderr
            failed.append(f"{(rec or {}).get('cell', p.name)} (job {(rec or {}).get('job_id')}, log {log_file})")
    if failed:
        raise PrbenchError(f"{len(failed)} job{'s' if len(failed) != 1 else ''} ended without a trained run: "
                           + "; ".join(failed), hint="read the log; run the same command again to submit them anew")
    return True


def _in_use(store, path: Path) -> bool:
    run_ = store.load(path)
    try:
        with store.lock(run_, wait=False):
            pass
    except PrbenchError:
        return True
    return job_active(path)
