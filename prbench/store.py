"""The run store: ``results/runs/<method>/<protocol>/<run-id>/``.

A run folder holds what determines a result and what it produced::

    run.json                 manifest: method, protocol, profile, seed, resolved card, data hash,
                             code version, environment, status ("training" -> "trained")
    train.log                the training log
    checkpoints/             written by the training engine (atomic, the last two kept)
    descriptors/<set>.npz    database and query descriptors of one evaluation set
    metrics/<set>.json       the protocol's result on that set (recall@1..25, @1%, per pair)

The run id is a hash of what determines the result (the resolved card's model, loss and train
sections, the profile, the training data hash, the seed, the execution, prbench's numerics version
and the code of the plugins the card uses), so ``prbench run`` reuses a finished run and resumes an
unfinished one, and cells shared between tables are trained once. Every file is written atomically; a metrics file exists only once it is complete, and a run is
"trained" only once the engine has returned. Two processes on one store take a lock per run
(``fcntl.flock``, or with ``PRBENCH_LOCK=file`` an O_EXCL owner file: :mod:`prbench._filelock`), so
no run is trained twice at the same time.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

from . import __version__
from .errors import PrbenchError
from .atomic import atomic_write_json, stable_hash

if TYPE_CHECKING:
    from .weights import Weights

log = logging.getLogger("prbench.store")

#: The version of prbench's numbers. Bump it with any change that can alter a trained weight, a
#: loss value, a descriptor or a recall (a block, a loss, a miner, the engine's order of work, the
#: sets' construction, the evaluation): every stored run is then re-keyed, as a run made by the
#: code before must not pass for one of the code after. Guarded by golden digests
#: (tests/test_golden_digests.py: every built-in method and loss trained a few steps at the smoke
#: size from a fixed seed, its weights, descriptors and recall hashed and compared with
#: tests/golden/digests.json), so a change of a number cannot land without the bump, and a
#: refactor that keeps every digest (a rename, a docstring, a moved function) keeps every stored
#: run. Plugins' code enters the identity of the runs that use it instead
#: (:func:`prbench.provenance.plugin_code`).
#: 1: the first declared version. 2: the authors' Adam arithmetic (``train.optimizer: tf_adam``,
#: prbench/train/optim.py) and each batch norm's running variance as its original feeds it
#: (PointNetVLAD's T-Nets and PCAN's attention fc1: the biased variance; docs/training.md).
NUMERICS_VERSION = 2


def code_identity() -> str:
    """prbench's part of a run identity: its numerics version (not its release, not its bytes)."""
    return f"numerics {NUMERICS_VERSION}"


def code_version() -> str:
    """``<release>+numerics<N>``: what the tables' captions, CSVs and the regression reference say
    made them."""
    return f"{__version__}+numerics{NUMERICS_VERSION}"


STATUS_TRAINING = "training"
STATUS_TRAINED = "trained"
#: a run that evaluates given weights (prbench run --weights): never trained
STATUS_WEIGHTS = "weights"


def run_identity(card_data: dict, *, protocol: str, profile: str | None, data_hash: str, seed: int,
                 code: str | None = None, execution: dict | None = None, plugins: dict | None = None) -> dict:
    """What determines a trained result; its hash is the run id. The card's name, aliases and
    title are not part of it: two cards that resolve to the same configuration share a run.
    ``execution``: :func:`execution` of the process that trains it; ``plugins``: the code of the
    plugins the card's model, loss and miner come from (:func:`prbench.provenance.plugin_code`)."""
    ident = {
        "model": card_data.get("model"),
        "loss": card_data.get("loss"),
        "train": card_data.get("train"),
        "protocol": protocol,
        "profile": profile,
        "data_hash": data_hash,
        "seed": int(seed),
        "code_version": code or code_identity(),
    }
    if execution is not None:
        ident["execution"] = dict(execution)
    if plugins:
        ident["plugins"] = dict(plugins)
    return ident


def weights_identity(card_data: dict, *, protocol: str, profile: str | None, weights_sha256: str,
                     code: str | None = None, plugins: dict | None = None) -> dict:
    """What determines the result of evaluating given weights: the weights (their file's SHA-256),
    the model they are built into, the profile and the code; no training data, loss or seed."""
    ident = {
        "weights": weights_sha256,
        "model": card_data.get("model"),
        "protocol": protocol,
        "profile": profile,
        "code_version": code or code_identity(),
    }
    if plugins:
        ident["plugins"] = dict(plugins)
    return ident


def run_id_of(identity: dict) -> str:
    return stable_hash(identity, length=12)


def with_epochs(identity: dict, epochs: int) -> dict:
    """``identity`` with another ``train.epochs``: the run that stops elsewhere on the same steps."""
    return dict(identity, train=dict(identity.get("train") or {}, epochs=int(epochs)))


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


@dataclass
class RunFolder:
    """One run's folder in the store (``results/runs/<method>/<protocol>/<run-id>``): its
    manifest, checkpoints, metrics and descriptors. Not to be confused with a :class:`prbench.runner.Runner`
    (what trains and evaluates experiments) or a traversal of the benchmark (a data "run")."""

    path: Path
    manifest: dict = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        return self.path.name

    @property
    def method(self) -> str:
        return self.manifest.get("method", self.path.parent.parent.name)

    @property
    def protocol(self) -> str:
        return self.manifest.get("protocol", self.path.parent.name)

    @property
    def status(self) -> str:
        return self.manifest.get("status", "incomplete")

    @property
    def trained(self) -> bool:
        return self.status == STATUS_TRAINED

    @property
    def given_weights(self) -> bool:
        """A run of given weights (``prbench run --weights``), never trained."""
        return self.status == STATUS_WEIGHTS

    @property
    def ready(self) -> bool:
        """Trained, or holding given weights: it can be evaluated."""
        return self.status in (STATUS_TRAINED, STATUS_WEIGHTS)

    @property
    def weights_path(self) -> Path:
        return self.path / "weights.safetensors"

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / "checkpoints"

    def checkpoint_steps(self) -> list[tuple[int, Path]]:
        """The run's checkpoint files by step, newest first (their names: ``step-<step>.ckpt``)."""
        out = []
        for p in self.checkpoint_dir.glob("step-*.ckpt"):
            try:
                out.append((int(p.stem.split("-", 1)[1]), p))
            except (IndexError, ValueError):
                continue
        return sorted(out, reverse=True)

    def metrics_path(self, dataset: str) -> Path:
        return self.path / "metrics" / f"{dataset}.json"

    def descriptors_path(self, dataset: str) -> Path:
        return self.path / "descriptors" / f"{dataset}.npz"

    def outcomes_path(self, dataset: str) -> Path:
        """Each query's outcome on ``dataset`` (:class:`prbench.evaluate.QueryOutcomes`): what the
        tables' bootstrap intervals resample."""
        return self.path / "metrics" / f"{dataset}.queries.npz"

    def untrained_metrics_path(self, dataset: str) -> Path:
        """Metrics of the network this run started from (before its first step)."""
        return self.path / "untrained" / f"{dataset}.json"

    def untrained_outcomes_path(self, dataset: str) -> Path:
        """Each query's outcome of the network this run started from (the learning table's gain interval)."""
        return self.path / "untrained" / f"{dataset}.queries.npz"

    def metrics(self, dataset: str) -> dict | None:
        p = self.metrics_path(dataset)
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            log.warning("%s is unreadable; it will be recomputed", p)
            return None

    def evaluated(self) -> list[str]:
        d = self.path / "metrics"
        return sorted(p.stem for p in d.glob("*.json")) if d.is_dir() else []

    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())

    def write_manifest(self, **updates: Any) -> None:
        self.manifest.update(updates)
        self.manifest["updated"] = _now()
        atomic_write_json(self.path / "run.json", self.manifest)

    def write_metrics(self, dataset: str, metrics: dict) -> None:
        atomic_write_json(self.metrics_path(dataset), metrics)

    def sweep_temporaries(self) -> list[Path]:
        """Remove what a killed writer left (``.<name>.*.tmp`` files, ``.<name>.partial-*`` folders).
        Only call it holding the run's lock: then no live writer owns them."""
        gone = []
        for p in sorted(self.path.rglob(".*")):
            if p.name in (".lock", ".lock.owner") or not p.exists():
                continue
            if p.is_file() and p.name.endswith(".tmp"):
                p.unlink(missing_ok=True)
                gone.append(p)
            elif p.is_dir() and ".partial-" in p.name:
                shutil.rmtree(p, ignore_errors=True)
                gone.append(p)
        if gone:
            log.info("removed %d temporary file%s left by an interrupted process in %s", len(gone),
                     "s" if len(gone) != 1 else "", self.path)
        return gone


class RunStore:
    """The run folders under ``<results>/runs``."""

    def __init__(self, results_dir: str | os.PathLike):
        self.results_dir = Path(results_dir)
        self.root = self.results_dir / "runs"

    def check_writable(self) -> None:
        """Fail early, with the fix, if the results folder cannot be written."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            probe = self.root / f".write-test-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as e:
            raise PrbenchError(f"the results folder {self.results_dir} is not writable: {e.strerror or e}",
                               hint="pass --results DIR with a writable folder") from None

    def unwritable(self) -> str | None:
        """Why the results folder could not be written, judged without writing (``--dry-run``):
        the permissions of the folder, or of the nearest one above it that exists; None if it could."""
        from .paths import existing_ancestor

        here = existing_ancestor(self.root)
        if not here.is_dir():
            return f"{here} is not a folder"
        if not os.access(here, os.W_OK | os.X_OK):
            return f"{here} is not writable"
        return None

    def path_for(self, method: str, protocol: str, run_id: str) -> Path:
        return self.root / method / protocol / run_id

    def find(self, run_id: str, protocol: str | None = None) -> RunFolder | None:
        """A run by id, under whatever method name first created it."""
        pattern = f"*/{protocol or '*'}/{run_id}"
        for p in sorted(self.root.glob(pattern)):
            if p.is_dir():
                return self.load(p)
        return None

    def load(self, path: Path) -> RunFolder:
        manifest: dict = {}
        mf = path / "run.json"
        if mf.is_file():
            try:
                manifest = json.loads(mf.read_text())
            except (OSError, json.JSONDecodeError):
                log.warning("%s is unreadable; treating the run as incomplete", mf)
        return RunFolder(path, manifest)

    def open(self, method: str, protocol: str, identity: dict, **manifest: Any) -> RunFolder:
        """The run for ``identity``: the existing one (any method name) or a new folder."""
        run_id = run_id_of(identity)
        existing = self.find(run_id, protocol)
        if existing is not None:
            if not existing.manifest:
                existing.write_manifest(run_id=run_id, method=method, protocol=protocol,
                                        identity=identity, status=STATUS_TRAINING, created=_now(), **manifest)
            return existing
        run = RunFolder(self.path_for(method, protocol, run_id))
        run.path.mkdir(parents=True, exist_ok=True)
        run.write_manifest(run_id=run_id, method=method, protocol=protocol, identity=identity,
                           status=STATUS_TRAINING, created=_now(), **manifest)
        return run

    def runs(self) -> list[RunFolder]:
        if not self.root.is_dir():
            return []
        return [self.load(p) for p in sorted(self.root.glob("*/*/*")) if p.is_dir() and not p.name.startswith(".")]

    def shorter(self, identity: dict) -> list[RunFolder]:
        """The stored runs of ``identity`` but fewer ``train.epochs``, everything else the same
        (code, data, seed, threads): their steps are the first steps of ``identity``'s run, so it
        can continue from their checkpoints. Runs set aside by ``--retrain`` are left out."""
        epochs = (identity.get("train") or {}).get("epochs")
        if not isinstance(epochs, int):
            return []
        want = run_id_of(identity)
        found = []
        for run in self.runs():
            theirs = run.manifest.get("identity")
            if "~" in run.path.name or not isinstance(theirs, dict):
                continue
            e = (theirs.get("train") or {}).get("epochs")
            if isinstance(e, int) and e < epochs and run_id_of(with_epochs(theirs, epochs)) == want:
                found.append(run)
        return found

    @contextlib.contextmanager
    def lock(self, run: RunFolder, *, wait: bool = True, poll: float = 2.0) -> Iterator[None]:
        """Hold the run's lock; a second process waits (saying so) until the first is done.
        ``PRBENCH_LOCK=file``: an ``O_EXCL`` owner file with a heartbeat instead of ``flock``, for
        a shared filesystem whose locks do not reach other nodes (:mod:`prbench._filelock`)."""
        kind = os.environ.get("PRBENCH_LOCK", "flock")
        if kind not in ("flock", "file"):
            raise PrbenchError(f"PRBENCH_LOCK={kind!r} is not a kind of run lock",
                               hint="flock (the default: fcntl.flock on <run>/.lock) or file (an O_EXCL owner "
                                    "file with a heartbeat, for filesystems without cross-node flock)")
        if kind == "file":
            from ._filelock import FileLock

            with FileLock(run.path, run.run_id, wait=wait, poll=poll):
                yield
            return
        lock_path = run.path / ".lock"
        run.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                import fcntl
            except ImportError:  # pragma: no cover - Windows: no advisory locks, single process
                fcntl = None
            if fcntl is not None:
                told = False
                while True:
                    try:
                        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                        break
                    except BlockingIOError:
                        if not wait:
                            raise PrbenchError(f"run {run.run_id} is in use by another prbench process") from None
                        if not told:
                            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
                            log.info("run %s is being worked on by %s; waiting for it", run.run_id, holder)
                            told = True
                        time.sleep(poll)
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"pid {os.getpid()}".encode(), 0)
            yield
        finally:
            os.close(fd)

    def set_aside(self, run: RunFolder) -> RunFolder:
        """Move a run out of the way of a fresh one with the same identity (``prbench run
        --retrain``): renamed ``<run-id>~<k>`` beside it, kept and listed, never reused."""
        k = 1
        while (run.path.parent / f"{run.run_id}~{k}").exists():
            k += 1
        target = run.path.parent / f"{run.run_id}~{k}"
        run.path.rename(target)
        moved = self.load(target)
        moved.write_manifest(set_aside=_now())
        return moved

    def remove(self, run: RunFolder) -> None:
        shutil.rmtree(run.path)
        # drop empty <method>/<protocol> folders
        for parent in (run.path.parent, run.path.parent.parent):
            with contextlib.suppress(OSError):
                parent.rmdir()


# -- handing a run's network on (prbench export) ---------------------------------------------------

def export_run(run: RunFolder, out: str | os.PathLike) -> "Weights":
    """Write the network of a finished run of the store as a weights file (the run's own weights
    file where it evaluated given weights)."""
    import shutil

    from .atomic import atomic_open
    from .weights import WeightsError, infer_widths, read_weights, save_weights

    if run.given_weights:
        with open(run.weights_path, "rb") as src, atomic_open(out, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 22)
        return read_weights(out)
    if not run.trained:
        raise WeightsError(f"run {run.run_id} is {run.status}, not trained: there are no final weights to export",
                           hint="finish it first: prbench runs shows the command that continues it")
    from .train import load_checkpoint

    model, payload = load_checkpoint(run.path)
    card = payload.get("card") or {}
    sd = model.state_dict()
    m = run.manifest
    meta = {
        "method": run.method,
        "widths": infer_widths(sd, card.get("model", {})),
        "profile": m.get("profile"),
        "model": card.get("model"),
        "parameters": sum(p.numel() for p in model.parameters() if p.requires_grad),
        "source": {"kind": "run", "run_id": run.run_id, "protocol": run.protocol, "profile": m.get("profile"),
                   "seed": m.get("seed"), "overrides": m.get("overrides"), "steps": m.get("steps"),
                   "checkpoint": Path(str(m.get("checkpoint", ""))).name, "identity": m.get("identity"),
                   "environment": m.get("environment"), "data": m.get("data"),
                   "exported_by": code_version()},
    }
    save_weights(out, sd, meta)
    return read_weights(out)
