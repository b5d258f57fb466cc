"""``PRBENCH_LOCK=file``: the run lock as an O_EXCL owner file with a heartbeat (prbench/_filelock.py),
for shared filesystems whose flock does not reach other nodes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from prbench._filelock import OWNER_FILE, FileLock
from prbench.errors import PrbenchError
from prbench.store import RunFolder, RunStore


def test_a_held_lock_excludes_and_is_released(tmp_path):
    with FileLock(tmp_path, "r1"):
        owner = json.loads((tmp_path / OWNER_FILE).read_text())
        assert owner["pid"] == os.getpid() and owner["host"]
        with pytest.raises(PrbenchError, match="in use by another prbench process"):
            with FileLock(tmp_path, "r1", wait=False):
                pass
    assert not (tmp_path / OWNER_FILE).exists()
    with FileLock(tmp_path, "r1", wait=False):           # free again
        pass


def test_the_lock_of_a_dead_process_on_this_host_is_taken_over(tmp_path):
    import socket

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / OWNER_FILE).write_text(json.dumps({"host": socket.gethostname(), "pid": dead.pid, "since": 0}))
    with FileLock(tmp_path, "r1", wait=False):
        assert json.loads((tmp_path / OWNER_FILE).read_text())["pid"] == os.getpid()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_another_hosts_lock_is_taken_over_only_once_its_heartbeat_is_stale(tmp_path):
    (tmp_path / OWNER_FILE).write_text(json.dumps({"host": "elsewhere", "pid": 1, "since": 0}))
    with pytest.raises(PrbenchError):                    # fresh: in use
        with FileLock(tmp_path, "r1", wait=False, stale=60):
            pass
    old = time.time() - 120
    os.utime(tmp_path / OWNER_FILE, (old, old))
    with FileLock(tmp_path, "r1", wait=False, stale=60):
        assert json.loads((tmp_path / OWNER_FILE).read_text())["host"] != "elsewhere"


def test_the_heartbeat_keeps_a_long_hold_fresh(tmp_path):
    with FileLock(tmp_path, "r1", heartbeat=0.05):
        first = (tmp_path / OWNER_FILE).stat().st_mtime_ns
        time.sleep(0.4)
        assert (tmp_path / OWNER_FILE).stat().st_mtime_ns > first


def test_run_store_uses_it_across_processes(tmp_path, monkeypatch):
    monkeypatch.setenv("PRBENCH_LOCK", "file")
    store = RunStore(tmp_path)
    run = RunFolder(tmp_path / "runs" / "m" / "baseline" / "abc")
    code = ("import sys, time; from prbench.store import RunStore, RunFolder; from pathlib import Path\n"
            f"s = RunStore({str(tmp_path)!r}); r = RunFolder(Path({str(run.path)!r}))\n"
            "with s.lock(r):\n    print('held', flush=True); time.sleep(30)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "held"
        assert not (run.path / ".lock").exists()          # no flock file: the owner file only
        with pytest.raises(PrbenchError, match="in use"):
            with store.lock(run, wait=False):
                pass
    finally:
        holder.kill()
        holder.wait()
    with store.lock(run, wait=False):                    # its owner is dead: taken over
        pass
    monkeypatch.setenv("PRBENCH_LOCK", "nfs")
    with pytest.raises(PrbenchError, match="PRBENCH_LOCK='nfs' is not a kind of run lock"):
        with store.lock(run):
            pass
