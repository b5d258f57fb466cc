"""Launchers: where the runs a command is missing are trained (``--launcher``).

``inline`` (the default) trains them in the command's own process, one after another. ``local``
runs up to ``--jobs N`` of them at once, each in a fresh process on this machine; ``slurm``
submits one job per run through submitit (:mod:`prbench._slurm`). A job is :func:`train_cell`: it
takes the command's resolved :class:`~prbench.experiment.Experiment` from its :class:`CellSpec`
(no torch object is pickled), builds a Runner on the spec's data, store, device and threads,
checks that it computes the run id the command planned, trains the run under its lock (resuming
from its last checkpoint) and evaluates it; the command then renders from the stored metrics
exactly as inline does. A run already trained, locked by a
live process, or with a live job recorded in ``<run>/job.json`` is not dispatched again.
"""

from __future__ import annotations

import argparse
import logging
import os
from dataclasses import dataclass, field

from .errors import PrbenchError
from .experiment import Experiment

log = logging.getLogger("prbench.launch")

LAUNCHERS = ("inline", "local", "slurm")


@dataclass(frozen=True)
class CellSpec:
    """What a job needs for one run: the experiment as the command resolved it (pickled with its
    card, recipe, loss and miner: the job reads no YAML and no ``--set`` text), where its data and
    store are, and how it computes (device, threads)."""

    data_root: str
    synthetic: bool
    size: str | None
    results: str
    device: str
    threads: int | None
    experiment: Experiment
    run_id: str                        # what the submitting process planned; the job checks it
    datasets: tuple[str, ...] = ()
    untrained: bool = False            # also the untrained baselines (prbench tables' learning table)
    cards: tuple[str, ...] = ()        # card folders: the evaluation's dataset cards may come from them
    plugins: tuple[str, ...] = ()      # imported first: the model's blocks and the loss are registered names
    continue_shorter: bool = True      # False under --retrain: train from scratch (Runner.continue_shorter)

    @property
    def method(self) -> str:
        return self.experiment.method

    @property
    def protocol(self) -> str:
        return self.experiment.protocol

    @property
    def describe(self) -> str:
        return self.experiment.describe()


def add_launcher_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("launcher (where missing runs are trained)")
    g.add_argument("--launcher", default="inline", metavar="{inline,local,slurm}",
                   help="inline: in this process, one after another (default); local: up to --jobs "
                        "processes on this machine; slurm: one Slurm job per run (pip install 'prbench[slurm]')")
    g.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="--launcher local: runs at once (default 2); the CPU threads of each are the "
                        "profile's (1 for smoke, regress, cpu) or cpu_count // N")
    g.add_argument("--launcher-card", default=None, metavar="FILE",
                   help="a YAML file of Slurm settings: partition, gpus, time, mem, cpus, options: {KEY: VALUE}; "
                        "the --slurm-* options override it")
    g.add_argument("--slurm-partition", default=None, metavar="NAME")
    g.add_argument("--slurm-gpus", type=int, default=None, metavar="N", help="GPUs per job")
    g.add_argument("--slurm-cpus", type=int, default=None, metavar="N", help="CPUs per job")
    g.add_argument("--slurm-time", default=None, metavar="TIME",
                   help="time limit per job, as sbatch --time: minutes, HH:MM:SS or D-HH:MM:SS (default 240 minutes); a job that "
                        "runs out is requeued and resumes from its last checkpoint")
    g.add_argument("--slurm-mem", default=None, metavar="MEM", help="memory per job, as sbatch --mem (e.g. 32G)")
    g.add_argument("--slurm-option", action="append", default=[], metavar="KEY=VALUE",
                   help="an extra sbatch option (e.g. account=proj, qos=normal); repeat")
    g.add_argument("--slurm-executor", default=None, choices=("slurm", "local"),
                   help="submitit's executor (default slurm; local runs the jobs as processes here, "
                        "for a try without a cluster)")
    g.add_argument("--wait", action="store_true",
                   help="--launcher slurm: wait for the jobs (a progress bar), then write the tables; "
                        "without it the command returns after submitting")


@dataclass
class Launcher:
    kind: str = "inline"
    jobs: int = 1
    slurm: dict = field(default_factory=dict)   # partition, gpus, cpus, time (minutes), mem, options, executor
    wait: bool = False

    @property
    def inline(self) -> bool:
        return self.kind == "inline"


def launcher_from_args(args: argparse.Namespace) -> Launcher:
    """The launcher of ``args``, every value checked (before any data is read)."""
    kind = args.launcher
    if kind not in LAUNCHERS:
        from .errors import UnknownNameError

        raise UnknownNameError("launcher", kind, list(LAUNCHERS), where="in --launcher")
    if args.jobs is not None and args.jobs < 1:
        raise PrbenchError(f"--jobs must be at least 1, got {args.jobs}", hint="for example --jobs 2")
    if args.jobs is not None and kind != "local":
        raise PrbenchError(f"--jobs {args.jobs} is for --launcher local (this is --launcher {kind})",
                           hint="add --launcher local, or drop --jobs")
    slurm_given = [o for o in ("slurm_partition", "slurm_gpus", "slurm_cpus", "slurm_time", "slurm_mem",
                               "slurm_executor", "launcher_card") if getattr(args, o) is not None]
    if (slurm_given or args.slurm_option or args.wait) and kind != "slurm":
        first = (slurm_given or (["slurm_option"] if args.slurm_option else ["wait"]))[0]
        raise PrbenchError(f"--{first.replace('_', '-')} is for --launcher slurm (this is --launcher {kind})",
                           hint="add --launcher slurm, or drop the option")
    if kind == "slurm":
        return Launcher("slurm", 1, slurm_settings(args), args.wait)
    return Launcher(kind, args.jobs or (2 if kind == "local" else 1))


def slurm_settings(args: argparse.Namespace) -> dict:
    """The card's Slurm settings with the options over them; submitit checked to be importable."""
    try:
        import submitit  # noqa: F401
    except ImportError:
        raise PrbenchError("--launcher slurm needs submitit, which is not installed",
                           hint="pip install 'prbench[slurm]' (or pip install submitit)") from None
    card: dict = {}
    if args.launcher_card:
        import yaml

        try:
            card = yaml.safe_load(open(args.launcher_card)) or {}
        except OSError as e:
            raise PrbenchError(f"--launcher-card {args.launcher_card}: {e.strerror or e}",
                               hint="name an existing YAML file") from None
        except yaml.YAMLError as e:
            raise PrbenchError(f"--launcher-card {args.launcher_card} is not valid YAML: {e}") from None
        known = {"partition", "gpus", "cpus", "time", "mem", "options", "executor"}
        if not isinstance(card, dict) or set(card) - known:
            bad = sorted(set(card) - known) if isinstance(card, dict) else card
            raise PrbenchError(f"--launcher-card {args.launcher_card}: unknown keys {bad}",
                               hint=f"the keys are {', '.join(sorted(known))}")
    options = dict((card.get("options") or {}))
    for item in args.slurm_option:
        k, sep, v = str(item).partition("=")
        if not sep or not k:
            raise PrbenchError(f"--slurm-option {item!r} is not KEY=VALUE", hint="for example --slurm-option account=proj")
        options[k.lstrip("-").replace("-", "_")] = v
    out = {"partition": args.slurm_partition or card.get("partition"),
           "gpus": args.slurm_gpus if args.slurm_gpus is not None else card.get("gpus"),
           "cpus": args.slurm_cpus if args.slurm_cpus is not None else card.get("cpus"),
           "time": parse_minutes(args.slurm_time if args.slurm_time is not None else card.get("time", 240)),
           "mem": args.slurm_mem or card.get("mem"), "options": options,
           "executor": args.slurm_executor or card.get("executor") or "slurm"}
    for k in ("gpus", "cpus"):
        if out[k] is not None and (not isinstance(out[k], int) or out[k] < 0):
            raise PrbenchError(f"--slurm-{k} must be a whole number >= 0, got {out[k]!r}")
    if out["executor"] not in ("slurm", "local"):
        raise PrbenchError(f"launcher card executor {out['executor']!r} is not slurm or local")
    return out


def parse_minutes(value) -> float:
    """A Slurm time limit in minutes: ``MM``, ``MM:SS``, ``HH:MM:SS``, ``D-HH``, ``D-HH:MM``,
    ``D-HH:MM:SS`` (sbatch --time's forms)."""
    text = str(value).strip()
    try:
        days, dash, rest = text.partition("-") if "-" in text else ("", "", text)
        parts = [float(x) for x in rest.split(":")]
        if dash:                              # D-HH[:MM[:SS]]
            if len(parts) > 3:
                raise ValueError
            h, m, sec = (parts + [0.0, 0.0])[:3]
            minutes = float(days) * 1440 + h * 60 + m + sec / 60
        elif len(parts) == 1:
            minutes = parts[0]
        elif len(parts) == 2:
            minutes = parts[0] + parts[1] / 60
        elif len(parts) == 3:
            minutes = parts[0] * 60 + parts[1] + parts[2] / 60
        else:
            raise ValueError
    except ValueError:
        raise PrbenchError(f"--slurm-time {value!r} is not a time",
                           hint="minutes (240), HH:MM:SS (4:00:00) or D-HH:MM:SS (1-00:00:00), as sbatch --time") from None
    if minutes <= 0:
        raise PrbenchError(f"--slurm-time must be positive, got {value!r}")
    return minutes


def job_threads(launcher: Launcher, threads: int | None, profile) -> int | None:
    """The ``--threads`` a command applies (in itself and in its jobs, so that the run ids agree):
    the given one, else for ``local`` the profile's ``cpu_threads`` or cpu_count // jobs (the
    jobs do not oversubscribe the cores), for ``slurm`` the profile's or ``--slurm-cpus``.
    ``profile``: the command's :class:`prbench.cards.Profile`."""
    if threads is not None or launcher.inline or os.environ.get("PRBENCH_THREADS"):
        return threads
    if profile.cpu_threads is not None:
        return None                    # apply_threads uses the profile's
    if launcher.kind == "local":
        return max(1, (os.cpu_count() or 1) // launcher.jobs)
    return launcher.slurm.get("cpus") or None


def cell_specs(args: argparse.Namespace, runner, plans, *, untrained: bool) -> list[CellSpec]:
    """One :class:`CellSpec` per (plan, datasets) to train (weights cells stay in the command), on
    ``runner``'s data, store, device and threads."""
    from .store import run_id_of

    source = runner.source
    return [CellSpec(str(source.root), bool(source.synthetic), source.size, str(runner.store.results_dir),
                     str(args.device), runner.threads, plan.experiment, run_id_of(plan.identity),
                     tuple(sorted(datasets)), untrained, tuple(getattr(args, "cards", ()) or ()),
                     tuple(getattr(args, "plugin", ()) or ()), not getattr(args, "retrain", False))
            for plan, datasets in plans]


def train_cell(spec: CellSpec) -> dict:
    """A job: the run of ``spec`` trained (or resumed) under its lock, then evaluated."""
    import torch

    from .data.sources import resolve_source
    from .runner import Runner
    from .provenance import execution
    from .store import RunStore, run_id_of

    if spec.threads:
        torch.set_num_threads(spec.threads)     # the job's one setting of its threads
    if spec.cards:
        from .catalog import rescan_cards
        from .paths import add_card_root

        for d in spec.cards:
            add_card_root(d)
        rescan_cards()
    if spec.plugins:
        from .plugins import import_plugin_modules

        import_plugin_modules(spec.plugins)
    source = resolve_source(spec.data_root, synthetic=spec.synthetic, size=spec.size or "cpu")
    store = RunStore(spec.results)
    runner = Runner(source, store, device=spec.device, progress=False, continue_shorter=spec.continue_shorter,
                    threads=spec.threads)
    exp = spec.experiment
    rid = run_id_of(runner.identity(exp))
    if rid != spec.run_id:
        raise PrbenchError(f"the job for {spec.describe} computes run {rid}, the command planned {spec.run_id}: "
                           f"it computes otherwise ({execution(spec.device, spec.threads)}) than the submitting process",
                           hint="pass --device and --threads explicitly, or submit from a machine of the "
                                "jobs' kind (the device and CPU threads are part of a run's identity)")
    run_ = runner.ensure_trained(exp)
    for d in spec.datasets:
        runner.evaluate(run_, exp, d)
        if spec.untrained:
            runner.evaluate_untrained(run_, exp, d)
    return {"run_id": rid, "steps": run_.manifest.get("steps"), "path": str(run_.path)}


class JobInterrupted(Exception):
    """A job whose training was stopped by SIGINT/SIGTERM once its checkpoint was written. The
    engine's ``TrainingInterrupted`` cannot travel back to the launching process (its constructor
    takes the signal and the path, so unpickling it fails and the pool reports the process as
    "terminated abruptly"); this carries its message."""


def failure_line(store, spec: CellSpec, error: BaseException) -> str:
    """What stopped a job, and where its run continues from."""
    from concurrent.futures.process import BrokenProcessPool

    if isinstance(error, (JobInterrupted, KeyboardInterrupt)):
        what = "interrupted"
    elif isinstance(error, BrokenProcessPool):
        what = "its process ended without a result (killed by a signal or out of memory)"
    else:
        what = str(error) if isinstance(error, PrbenchError) else f"{type(error).__name__}: {error}"
    run = store.find(spec.run_id, spec.protocol)
    newest = run.checkpoint_steps()[:1] if run is not None else []
    step = newest[0][0] if newest else None
    where = (f"its checkpoint at step {step:,} is kept and the same command continues from it" if step
             else "it wrote no checkpoint and starts from step 0 again")
    return f"{spec.describe} (run {spec.run_id}): {what}; {where}"


def _spawn_cell(spec: CellSpec) -> dict:
    """The local launcher's process: quiet, one run."""
    import multiprocessing

    from .progress import ENV_VAR

    os.environ[ENV_VAR] = "1"
    # a spawned process inherits "spawn" as its default start method; the data loader's workers
    # want the platform's own (as in a command started from the shell)
    multiprocessing.set_start_method(None, force=True)
    try:
        return train_cell(spec)
    except KeyboardInterrupt as e:
        raise JobInterrupted(str(e)) from None


def run_local(specs: list[CellSpec], jobs: int, *, progress: bool = True) -> list[tuple[CellSpec, BaseException]]:
    """Train ``specs`` in up to ``jobs`` fresh processes at once; the failures, after all are done."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm.auto import tqdm

    failures = []
    ctx = multiprocessing.get_context("spawn")     # no fork of a process that holds torch's threads
    with ProcessPoolExecutor(max_workers=min(jobs, len(specs)), mp_context=ctx, max_tasks_per_child=1) as pool:
        futures = {pool.submit(_spawn_cell, s): s for s in specs}
        for f in tqdm(as_completed(futures), total=len(futures), desc=f"training ({jobs} at once)", unit="run",
                      disable=not progress):
            try:
                f.result()
            except BaseException as e:     # noqa: BLE001 - reported with the cell, after the others finish
                failures.append((futures[f], e))
    return failures


def dispatch(launcher: Launcher, args, runner, store, source, needed, *, untrained: bool) -> bool:
    """Train the runs of ``needed`` (run id -> (plan, datasets)) that are missing with ``launcher``.
    True when every run is now trained (the command goes on and renders), False when jobs are
    still queued or running (a Slurm launch without ``--wait``: the command stops there)."""
    from ._jobs import mark_ended

    for p, _ in needed.values():       # a job that finished since the last command: say so in its job.json
        if p.state == "reuse" and p.run is not None:
            mark_ended(p.run.path, True)
    todo = [(p, ds) for p, ds in needed.values() if p.state in ("train", "resume")]
    busy = [p for p, _ in todo if run_in_use(store, p)]
    if busy:
        for p in busy:
            print(f"not dispatched: {p.experiment.describe()} (run {p.run.run_id}) is being worked on: {busy_reason(p.run)}")
    todo = [(p, ds) for p, ds in todo if p not in busy]
    # the longest first, so that the last job to start is a short one (the jobs end closer
    # together); one with no estimate (no finished run of its method) counts as the longest
    todo.sort(key=lambda t: -(float("inf") if t[0].estimate_s is None else t[0].estimate_s))
    specs = cell_specs(args, runner, todo, untrained=untrained)
    if launcher.kind == "local":
        if specs:
            print(f"training {len(specs)} run{'s' if len(specs) != 1 else ''}, up to {launcher.jobs} at once "
                  f"({specs[0].threads} CPU thread{'s' if specs[0].threads != 1 else ''} each)")
            failures = run_local(specs, launcher.jobs, progress=not args.quiet)
            if failures:
                lines = "\n  ".join(failure_line(store, s, e) for s, e in failures)
                raise PrbenchError(f"{len(failures)} of {len(specs)} runs did not finish:\n  {lines}",
                                   hint="run the same command again: each run continues from its last checkpoint "
                                        "(--launcher inline shows the whole error of one that failed)")
        return True                    # a busy run: the command's own loop waits for its lock
    from . import _slurm

    return _slurm.submit_and_collect(launcher, args, store, runner, list(zip(specs, [p for p, _ in todo])), busy,
                                     train_cell)


def run_in_use(store, plan) -> bool:
    """Whether another live process holds the run's lock (checked without waiting), or a job
    recorded in its ``job.json`` is still queued or running."""
    if plan.run is None:
        return False
    try:
        with store.lock(plan.run, wait=False):
            pass
    except PrbenchError:
        return True
    from ._jobs import job_active

    return job_active(plan.run.path)


def busy_reason(run) -> str:
    from ._jobs import read_job

    rec = read_job(run.path)
    if rec:
        return f"job {rec['job_id']} ({rec.get('cluster')}, submitted {rec.get('submitted')})"
    for name in (".lock.owner", ".lock"):       # PRBENCH_LOCK=file, else flock's
        try:
            return (run.path / name).read_text().strip() or "another process"
        except OSError:
            pass
    return "another process"


def format_jobs(specs: list[CellSpec], plans, launcher: Launcher) -> str:
    """``--dry-run``: the jobs a launcher would start, with their resources and time estimates."""
    from tabulate import tabulate

    est = {id(p): p.estimate_s for p in plans}
    rows = []
    for s, p in zip(specs, plans):
        e = est.get(id(p))
        res = f"{s.threads} thread{'s' if s.threads != 1 else ''}, {s.device}"
        if launcher.kind == "slurm":
            sl = launcher.slurm
            res += ", " + ", ".join(f"{k} {sl[k]}" for k in ("partition", "gpus", "cpus", "mem") if sl.get(k) is not None)
            res += f", time {sl['time']:.0f} min" + "".join(f", --{k}={v}" for k, v in sl["options"].items())
        rows.append([s.describe, s.run_id, res, "–" if e is None else f"{e / 60:.1f} min" if e >= 60 else f"{e:.0f} s"])
    head = (f"--launcher {launcher.kind}: {len(rows)} job{'s' if len(rows) != 1 else ''}"
            + (f", up to {launcher.jobs} at once" if launcher.kind == "local" else ""))
    return head + "\n" + tabulate(rows, headers=["job", "run", "resources", "training time (estimate)"])


__all__ = ["CellSpec", "Launcher", "LAUNCHERS", "add_launcher_arguments", "launcher_from_args", "job_threads",
           "cell_specs", "train_cell", "run_local", "dispatch", "format_jobs"]
