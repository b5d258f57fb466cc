"""Job records: ``<run>/job.json``, the batch job a launcher submitted for a run.

Written atomically by the submitting command (job id, cluster, submitit folder, host, time); read
by the next command on the same store, which submits nothing for a run whose recorded job is still
queued or running, and by ``prbench runs``. Whether a job is alive: Slurm's word through submitit
(``sacct``) for Slurm jobs; for submitit's local executor (a controller process on this machine),
whether that process still runs.
"""

from __future__ import annotations

import json
import logging
import socket
from pathlib import Path

from ._filelock import pid_alive

log = logging.getLogger("prbench.launch")

JOB_FILE = "job.json"
#: Slurm states of a job that may still train its run
ACTIVE = {"PENDING", "RUNNING", "REQUEUED", "REQUEUE_FED", "REQUEUE_HOLD", "CONFIGURING", "COMPLETING",
          "RESIZING", "SUSPENDED", "SIGNALING", "STAGE_OUT", "UNKNOWN"}


def read_job(run_path: Path) -> dict | None:
    p = Path(run_path) / JOB_FILE
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        log.warning("%s is unreadable; treating the run as having no job", p)
        return None


def write_job(run_path: Path, record: dict) -> None:
    from .atomic import atomic_write_json

    atomic_write_json(Path(run_path) / JOB_FILE, record)


def mark_ended(run_path: Path, trained: bool) -> None:
    """Record in ``job.json`` (if any, and not yet recorded) that its job is over."""
    import datetime as _dt

    rec = read_job(run_path)
    if rec is not None and rec.get("state") not in ("finished", "failed"):
        write_job(run_path, {**rec, "state": "finished" if trained else "failed",
                             "ended": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})


def job_state(record: dict) -> str:
    """``RUNNING``, ``PENDING``, ... (Slurm's names), or ``GONE`` for a local job no longer running."""
    if record.get("cluster") == "local":
        if record.get("host") != socket.gethostname():
            return "UNKNOWN"
        return "RUNNING" if pid_alive(int(record["job_id"])) else "GONE"
    try:
        import submitit

        return str(submitit.SlurmJob(record["folder"], str(record["job_id"])).state).split()[0]
    except ImportError:
        log.warning("cannot ask Slurm about job %s: submitit is not installed (pip install 'prbench[slurm]')",
                    record.get("job_id"))
        return "UNKNOWN"
    except Exception as e:        # noqa: BLE001 - sacct missing or failing: say so, assume it may run
        log.warning("cannot ask Slurm about job %s: %s", record.get("job_id"), e)
        return "UNKNOWN"


def job_active(run_path: Path) -> bool:
    rec = read_job(run_path)
    return rec is not None and rec.get("state") not in ("finished", "failed") and job_state(rec) in ACTIVE
