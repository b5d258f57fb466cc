"""``prbench run``: train what is missing (or reuse it), evaluate, print the table."""

from __future__ import annotations

import argparse
import logging
import time

from ._common import (add_data_arguments, add_dry_run_argument, add_loss_argument, add_overrides_argument,
                      add_profile_argument, add_protocol_argument, add_seeds_argument, add_weights_argument,
                      apply_threads, describe_pending, format_plan, open_store, parse_weights, resolve_data,
                      resolve_profile)
from ..launch import add_launcher_arguments

HELP = "train (or reuse) methods, evaluate them on datasets, print AR@1% and AR@1"
DESCRIPTION = """Train each method on the protocol's training sets, or reuse the finished run with the
same resolved card, data, execution and numerics version (an unfinished one resumes from its last checkpoint);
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


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", required=True, help="comma-separated method cards (prbench list methods)")
    p.add_argument("--datasets", default=None,
                   help="comma-separated evaluation sets (default: the protocol's four); aliases us, ra, bd")
    add_protocol_argument(p)
    add_profile_argument(p)
    add_loss_argument(p, "train every method with this loss (prbench list losses)")
    add_overrides_argument(p, "override a card key for every method, e.g. --set loss.margin=0.6")
    add_seeds_argument(p, "train N seeds (0..N-1) per method")
    add_weights_argument(p, "METHOD=FILE", "evaluate METHOD with the weights in FILE (prbench import / prbench "
                                           "export) instead of training it; repeat for several methods")
    p.add_argument("--retrain", action="store_true",
                   help="train afresh even where a stored run matches: the stored one is set aside "
                        "(renamed <run-id>~1, kept, listed by prbench runs) and a new one trained from "
                        "scratch, not continued from a stored run with fewer epochs")
    add_dry_run_argument(p, "print the plan (train, resume, reuse) with its time estimates and stop, "
                            "writing nothing (not even the synthetic tree)")
    add_data_arguments(p)
    add_launcher_arguments(p)


def _set_aside(runner, store, planned, *, dry_run: bool):
    """--retrain: the stored run of a planned experiment moved aside, the experiment planned anew."""
    from dataclasses import replace

    from ..errors import PrbenchError

    run_ = planned.run
    if run_ is None or planned.experiment.weights:
        return planned
    if dry_run:
        return replace(planned, state=f"train (sets {run_.run_id} aside)", run=None,
                       estimate_s=runner.estimates.timed(planned.experiment, planned.card))
    try:
        with store.lock(run_, wait=False):
            moved = store.set_aside(run_)
    except PrbenchError:
        raise PrbenchError(f"run {run_.run_id} ({planned.experiment.describe()}) is being trained by another "
                           f"prbench process; --retrain cannot set it aside now",
                           hint="wait for it to finish, then run the command again") from None
    log.warning("--retrain: %s set aside as %s", run_.run_id, moved.path)
    return runner.plan(planned.experiment)


def run(args: argparse.Namespace) -> int:
    from ..catalog import DATASETS, METHODS
    from ..data.sources import dataset_names, protocol as get_protocol
    from ..errors import PrbenchError
    from ..runner import Runner
    from ..experiment import experiment
    from ..launch import cell_specs, dispatch, format_jobs, job_threads, launcher_from_args
    from ..store import run_id_of
    from ..tables import Row, summary_table

    # every name first, before any work
    methods = METHODS.resolve_list(args.methods)
    proto = get_protocol(args.protocol)
    if args.seeds < 1:
        raise PrbenchError(f"--seeds must be at least 1, got {args.seeds}")
    launcher = launcher_from_args(args)
    wanted = DATASETS.resolve_list(args.datasets) if args.datasets else list(proto["evaluate"])
    prof = resolve_profile(args.profile, args.device)   # looked up once; its name is in every run id
    profile = prof.name
    given = parse_weights(args.weights, methods)
    exps = [experiment(m, proto["name"], profile, args.overrides, loss=args.loss, seed=s)
            for m in methods if m not in given for s in range(args.seeds)]
    exps += [experiment(m, proto["name"], profile, args.overrides, weights=given[m]) for m in methods if m in given]
    exps.sort(key=lambda e: methods.index(e.method))
    store = open_store(args, dry_run=args.dry_run)
    threads = apply_threads(job_threads(launcher, args.threads, prof), prof, args.device)

    source = resolve_data(args, prof)
    datasets = dataset_names(wanted, synthetic=source.synthetic)
    runner = Runner(source, store, device=args.device, progress=not args.quiet,
                    continue_shorter=not args.retrain,   # --retrain: from scratch, not from a shorter run
                    dry_run=args.dry_run, threads=threads)
    planned = [runner.plan(e, time_steps=args.dry_run) for e in exps]
    if args.retrain:
        planned = [_set_aside(runner, store, p, dry_run=args.dry_run) for p in planned]
    if args.dry_run:
        for p in planned:
            p.evaluate_s = runner.estimates.evaluation(p, datasets, untrained=False)
        if (pending := describe_pending(source, planned)) is not None:
            print(pending)
    print(format_plan(planned))
    needed = {run_id_of(p.identity): (p, set(datasets)) for p in planned}
    if args.dry_run:
        if not launcher.inline:
            todo = [(p, ds) for p, ds in needed.values() if p.state in ("train", "resume")]
            print(format_jobs(cell_specs(args, runner, todo, untrained=False), [p for p, _ in todo], launcher))
        return 0

    t0 = time.perf_counter()
    if not launcher.inline:
        for d in datasets:            # a bad evaluation tree fails now, not after the jobs
            runner.evaluation_set(d)
        if not dispatch(launcher, args, runner, store, source, needed, untrained=False):
            return 0                  # jobs queued or running: the same command again collects them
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
