"""``prbench run``: train what is missing (or reuse it), evaluate, print the table."""

from __future__ import annotations

import argparse
import logging
import time

HELP = "train (or reuse) methods, evaluate them on datasets, print AR@1% and AR@1"
DESCRIPTION = """Train each method on the protocol's training sets, or reuse the finished run with the
same resolved card, data and code version (an unfinished one resumes from its last checkpoint);
embed the evaluation sets, evaluate with the PointNetVLAD protocol, store everything under
results/runs/ and print AR@1% and AR@1 per dataset with their mean (and the spread over seeds).

examples:
  prbench run --methods soe,pcan --datasets oxford,bd --synthetic --profile smoke
  prbench run --methods soe,pcan --datasets oxford,bd --data-root /data/benchmark_datasets
  prbench run --methods pn_vlad --loss hphn_quadruplet --seeds 3 --synthetic --dry-run
  prbench run --methods soe,pcan --weights soe=soe.safetensors --weights pcan=pcan.safetensors \
      --datasets oxford,bd --data-root /data/benchmark_datasets --profile paper
"""

log = logging.getLogger("prbench.run")


def add_data_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("data")
    g.add_argument("--synthetic", action="store_true",
                   help="run on the synthetic stand-in (generated on first use; the size follows the "
                        "profile: smoke, cpu, or full for paper); real names map to their twins")
    g.add_argument("--data-root", default=None, metavar="ROOT",
                   help="the real benchmark_datasets folder (default: $PRBENCH_DATA_ROOT, then the data "
                        "home); with --synthetic, a tree written by prbench synth")
    g.add_argument("--results", default=None, metavar="DIR",
                   help="results folder holding the run store (default: results/ of the checkout, or "
                        "$PRBENCH_RESULTS)")
    g.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda or cuda:N")
    g.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch CPU threads (default: $PRBENCH_THREADS, else 1 for the reduced profiles "
                        "smoke, regress and cpu, whose small ops a second thread only slows down, and "
                        "torch's choice, one per core, for paper); part of a CPU run's identity")


#: profiles whose networks are small enough that one intra-op thread is the fastest default on a CPU
#: (results/performance.md, "Threads": a second thread costs more than it gives on an idle machine,
#: and several times more on a busy one)
ONE_THREAD_PROFILES = ("smoke", "regress", "cpu")


def apply_threads(threads: int | None, profile: str | None = None, device: str | None = "auto") -> int:
    """``--threads`` (or ``PRBENCH_THREADS``) for torch's intra-op pool; without either, one thread
    for a reduced profile on the CPU. Returns the thread count now in force."""
    import os

    from ..errors import PrbenchError

    where = "--threads"
    if threads is None and os.environ.get("PRBENCH_THREADS"):
        where = "PRBENCH_THREADS"
        try:
            threads = int(os.environ["PRBENCH_THREADS"])
        except ValueError:
            raise PrbenchError(f"PRBENCH_THREADS={os.environ['PRBENCH_THREADS']!r} is not a whole number",
                               hint="set it to the number of CPU threads torch may use, e.g. 1") from None
    import torch

    if threads is None:
        from ..embed import resolve_device

        if profile not in ONE_THREAD_PROFILES or resolve_device(device).type != "cpu":
            return torch.get_num_threads()
        threads = 1
        log.info("one CPU thread (the default of the %s profile; --threads N to choose)", profile)
    if threads < 1:
        raise PrbenchError(f"{where} must be at least 1, got {threads}")
    torch.set_num_threads(threads)
    return threads


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", required=True, help="comma-separated method cards (prbench list methods)")
    p.add_argument("--datasets", default=None,
                   help="comma-separated evaluation sets (default: the protocol's four); aliases us, ra, bd")
    p.add_argument("--protocol", default="baseline", help="baseline (Oxford) or refine (Oxford, U.S., R.A.)")
    p.add_argument("--profile", default=None,
                   help="paper, cpu or smoke (default: paper with a CUDA device, else cpu)")
    p.add_argument("--loss", default=None, help="train every method with this loss (prbench list losses)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a card key for every method, e.g. --set loss.margin=0.6")
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="train N seeds (0..N-1) per method")
    p.add_argument("--weights", action="append", default=[], metavar="METHOD=FILE",
                   help="evaluate METHOD with the weights in FILE (prbench import / prbench export) "
                        "instead of training it; repeat for several methods")
    p.add_argument("--retrain", action="store_true",
                   help="train afresh even where a stored run matches: the stored one is set aside "
                        "(renamed <run-id>~1, kept, listed by prbench runs) and a new one trained")
    p.add_argument("--dry-run", action="store_true", help="print the plan (train, resume, reuse) and stop")
    add_data_arguments(p)


def resolve_profile(profile: str | None, device: str) -> str:
    """The profile, and the device checked with it: both before any data is made or read."""
    from ..embed import resolve_device
    from ..errors import UnknownNameError
    from ..runner import PROFILES, default_profile

    resolve_device(device)          # --device cuda without CUDA fails here, not after the plan

    if profile is None:
        profile, why = default_profile(device)
        log.info("profile %s: %s (choose with --profile)", profile, why)
        return profile
    if profile not in PROFILES:
        raise UnknownNameError("profile", profile, PROFILES)
    return profile


def resolve_data(args: argparse.Namespace, profile: str):
    from ..data.sources import resolve_source
    from ..runner import PROFILE_SYNTHETIC_SIZE

    source = resolve_source(args.data_root, synthetic=args.synthetic, size=PROFILE_SYNTHETIC_SIZE[profile])
    log.info("data: %s", source.describe())
    return source


def open_store(args: argparse.Namespace):
    from ..paths import default_results_dir
    from ..store import RunStore

    store = RunStore(args.results or default_results_dir())
    store.check_writable()
    return store


def parse_weights(items, methods=None, *, protocols: bool = False) -> dict:
    """``--weights METHOD=FILE`` (``METHOD@PROTOCOL=FILE`` where ``protocols``) -> {method or
    (method, protocol): FILE}, every name resolved and every file checked to exist."""
    from pathlib import Path

    from ..catalog import METHODS
    from ..data.sources import protocol as get_protocol
    from ..errors import PrbenchError, UnknownNameError

    out: dict = {}
    for item in items:
        name, sep, path = str(item).partition("=")
        if not sep or not name or not path:
            form = "METHOD[@PROTOCOL]=FILE" if protocols else "METHOD=FILE"
            raise PrbenchError(f"--weights {item!r} is not {form}", hint="for example --weights soe=soe.safetensors")
        name, at, proto = name.partition("@")
        if at and not protocols:
            raise PrbenchError(f"--weights {item!r}: prbench run takes the protocol from --protocol",
                               hint=f"--weights {name}={path}")
        method = METHODS.canonical(name)
        if methods is not None and method not in methods:
            raise UnknownNameError("method", name, methods, where="in --weights (not among --methods)",
                                   hint="name the method in --methods too")
        key = (method, get_protocol(proto)["name"] if at else None) if protocols else method
        if key in out:
            raise PrbenchError(f"--weights names {name}{at}{proto} twice ({out[key]} and {path})")
        if not Path(path).is_file():
            raise PrbenchError(f"--weights {item}: {path} does not exist",
                               hint="make it with prbench import CHECKPOINT --method "
                                    f"{method} --out {path}")
        out[key] = path
    return out


def _set_aside(runner, store, planned, *, dry_run: bool):
    """--retrain: the stored run of a planned experiment moved aside, the experiment planned anew."""
    from dataclasses import replace

    from ..errors import PrbenchError

    run_ = planned.run
    if run_ is None or planned.experiment.weights:
        return planned
    if dry_run:
        return replace(planned, state=f"train (sets {run_.run_id} aside)", run=None)
    try:
        with store.lock(run_, wait=False):
            moved = store.set_aside(run_)
    except PrbenchError:
        raise PrbenchError(f"run {run_.run_id} ({planned.experiment.describe()}) is being trained by another "
                           f"prbench process; --retrain cannot set it aside now",
                           hint="wait for it to finish, then run the command again") from None
    log.warning("--retrain: %s set aside as %s", run_.run_id, moved.path)
    return runner.plan(planned.experiment)


def format_plan(planned) -> str:
    """The plan table; an estimate is from the store's finished runs, or from timed steps
    (``--dry-run``) where there are none."""
    from tabulate import tabulate

    rows = []
    for p in planned:
        est = "–" if p.estimate_s is None else (f"{p.estimate_s / 60:.1f} min" if p.estimate_s >= 60
                                                 else f"{p.estimate_s:.0f} s")
        rows.append([p.experiment.describe(), p.state, p.run.run_id if p.run else "(new)", est])
    return tabulate(rows, headers=["experiment", "action", "run", "training time (estimate)"])


def run(args: argparse.Namespace) -> int:
    from ..catalog import DATASETS, METHODS
    from ..data.sources import dataset_names, protocol as get_protocol
    from ..errors import PrbenchError
    from ..runner import Row, Runner, experiment, summary_table

    # every name first, before any work
    methods = METHODS.resolve_list(args.methods)
    proto = get_protocol(args.protocol)
    if args.seeds < 1:
        raise PrbenchError(f"--seeds must be at least 1, got {args.seeds}")
    wanted = DATASETS.resolve_list(args.datasets) if args.datasets else list(proto["evaluate"])
    profile = resolve_profile(args.profile, args.device)
    given = parse_weights(args.weights, methods)
    exps = [experiment(m, proto["name"], profile, args.overrides, loss=args.loss, seed=s)
            for m in methods if m not in given for s in range(args.seeds)]
    exps += [experiment(m, proto["name"], profile, args.overrides, weights=given[m]) for m in methods if m in given]
    exps.sort(key=lambda e: methods.index(e.method))
    store = open_store(args)
    apply_threads(args.threads, profile, args.device)

    source = resolve_data(args, profile)
    datasets = dataset_names(wanted, synthetic=source.synthetic)
    runner = Runner(source, store, device=args.device, progress=not args.quiet)
    planned = [runner.plan(e, time_steps=args.dry_run) for e in exps]
    if args.retrain:
        planned = [_set_aside(runner, store, p, dry_run=args.dry_run) for p in planned]
    print(format_plan(planned))
    if args.dry_run:
        return 0

    t0 = time.perf_counter()
    rows: dict[str, Row] = {}
    given_notes: list[str] = []
    for e in exps:
        run_, metrics = runner.run(e, datasets)
        if e.weights:
            given_notes.append(f"{e.method}: weights {e.weights} ({run_.manifest.get('weights', {}).get('describe')}), "
                               f"not trained here; run {run_.run_id}")
        label = f"{e.method} (weights {e.weights_sha256[:8]})" if e.weights else e.method
        row = rows.setdefault(label, Row(label))
        for d in datasets:
            m = metrics[d]
            row.per_dataset.setdefault(d, []).append((m["recall_at_1pct"], m["recall_at_1"]))
    print()
    print(f"protocol {proto['name']}, profile {profile}, {source.describe()}, "
          f"{args.seeds} seed{'s' if args.seeds > 1 else ''}" + (f", --set {' '.join(args.overrides)}" if args.overrides else "")
          + (f", loss {args.loss}" if args.loss else ""))
    print(summary_table(list(rows.values()), datasets))
    for line in given_notes:
        print(line)
    print(f"\n{time.perf_counter() - t0:.1f} s; runs in {store.root}")
    return 0
