"""A run lock that needs no ``flock``: ``<run>/.lock.owner`` created with ``O_EXCL`` (``PRBENCH_LOCK=file``).

For a shared filesystem whose advisory locks do not reach other nodes (an NFS mount with
``nolock``/``local_lock=all``, Lustre with ``localflock``): creating a file with ``O_EXCL`` is
atomic there (NFSv3 and later). The file holds the owner's host, pid and start time; a thread
touches it every ``HEARTBEAT_S`` seconds. A waiter takes a lock over when its owner is a dead
process of the same host, or when its heartbeat is older than ``STALE_S`` (clocks kept in step
by NTP, as on any cluster); the take-over renames the stale file aside first, so two waiters
cannot both take it.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
from pathlib import Path

from .errors import PrbenchError

log = logging.getLogger("prbench.store")

HEARTBEAT_S = 30.0
STALE_S = 300.0
OWNER_FILE = ".lock.owner"


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host still runs (a zombie has exited; a process of another
    user counts as alive)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return not Path("/proc").is_dir()


class FileLock:
    """``with FileLock(run_path, run_id, wait=...)``: the run's lock, as :meth:`RunStore.lock`."""

    def __init__(self, run_path: Path, run_id: str, *, wait: bool = True, poll: float = 2.0,
                 heartbeat: float | None = None, stale: float | None = None):
        self.path = Path(run_path) / OWNER_FILE
        self.run_id, self.wait, self.poll = run_id, wait, poll
        self.heartbeat = float(os.environ.get("PRBENCH_LOCK_HEARTBEAT_S", heartbeat or HEARTBEAT_S))
        self.stale = float(os.environ.get("PRBENCH_LOCK_STALE_S", stale or STALE_S))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ino: int | None = None

    def holder(self) -> dict | None:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None

    def _is_stale(self) -> os.stat_result | None:
        """The stat of the owner file when its owner is gone, else None."""
        try:
            st = self.path.stat()
        except FileNotFoundError:
            return None
        info = self.holder() or {}
        if info.get("host") == socket.gethostname() and isinstance(info.get("pid"), int) \
                and info["pid"] != os.getpid() and not pid_alive(info["pid"]):
            return st
        return st if time.time() - st.st_mtime > self.stale else None

    def _take_over(self, st: os.stat_result) -> None:
        aside = self.path.with_name(f"{OWNER_FILE}.stale-{socket.gethostname()}-{os.getpid()}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return                                   # its owner released it meanwhile
        if os.stat(aside).st_ino != st.st_ino:       # another waiter's fresh lock: put it back
            try:
                os.link(aside, self.path)
            except FileExistsError:
                log.warning("run %s: two processes took over a stale lock at once", self.run_id)
        else:
            log.warning("run %s: taking over the lock of %s (gone or silent for %.0f s)", self.run_id,
                        self.holder() or "an unknown owner", time.time() - st.st_mtime)
        os.unlink(aside)

    def __enter__(self) -> "FileLock":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        told = False
        while True:
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                st = self._is_stale()
                if st is not None:
                    self._take_over(st)
                    continue
                if not self.wait:
                    raise PrbenchError(f"run {self.run_id} is in use by another prbench process") from None
                if not told:
                    log.info("run %s is being worked on by %s; waiting for it", self.run_id,
                             self.holder() or "another process")
                    told = True
                time.sleep(self.poll)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump({"host": socket.gethostname(), "pid": os.getpid(), "since": time.time()}, f)
                f.flush()
                os.fsync(f.fileno())
            self._ino = self.path.stat().st_ino
            break
        self._thread = threading.Thread(target=self._beat, name=f"prbench-lock-{self.run_id}", daemon=True)
        self._thread.start()
        return self

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat):
            try:
                os.utime(self.path)
            except OSError:
                pass

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        try:
            if self.path.stat().st_ino == self._ino:   # still ours (not taken over as stale)
                self.path.unlink()
        except FileNotFoundError:
            pass
