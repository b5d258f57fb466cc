"""``prbench train``: train one method on one protocol with the training engine."""

from __future__ import annotations

import argparse
import logging
import os
import time

HELP = "train one method on one protocol (checkpoints, resume, any registered loss)"
DESCRIPTION = """Train a method card's recipe on the baseline or refine protocol.

Checkpoints go to the run store (results/runs/<method>/<protocol>/<run-id>/) unless --out names a
folder; an interrupted run (Ctrl-C, SIGTERM, a crash) continues where it stopped when started
again with the same arguments. Several processes (DDP): torchrun --nproc_per_node N -m prbench.cli train ... --out DIR

examples:
  prbench train --method soe --protocol baseline --synthetic --profile cpu
  prbench train --method pointnetvlad --loss hphn_quadruplet --set train.epochs=2 --synthetic
  prbench train --method pcan --data-root /data/benchmark_datasets --device cuda
"""

log = logging.getLogger("prbench.train")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", required=True, help="a method card (prbench list methods)")
    p.add_argument("--protocol", default="baseline", help="baseline (Oxford) or refine (Oxford, U.S., R.A.)")
    p.add_argument("--profile", default="paper", help="paper, cpu or smoke (prbench list profiles)")
    p.add_argument("--loss", default=None, help="train with this loss instead of the card's (prbench list losses)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a card key, e.g. --set train.epochs=2 (repeatable)")
    p.add_argument("--synthetic", action="store_true",
                   help="use the synthetic benchmark: the tree at --data-root if given (written by "
                        "prbench synth), else the one of --size, generated on first use")
    p.add_argument("--data-root", default=None, metavar="ROOT",
                   help="the benchmark_datasets folder (default: $PRBENCH_DATA_ROOT or the data home)")
    p.add_argument("--size", default="cpu", help="synthetic benchmark size: smoke, cpu or full (with --synthetic)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the run store)")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="results folder of the run store (default: results/ of the checkout, or $PRBENCH_RESULTS)")
    p.add_argument("--device", default="auto", help="auto (CUDA when present), cpu, cuda or cuda:N")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch CPU threads (default: torch's choice, one per core); on a machine "
                        "whose cores are busy with other work, 1 is often several times faster")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="continue from the newest good checkpoint (default); --no-resume starts afresh")
    p.add_argument("--checkpoint-minutes", type=float, default=10.0, metavar="M",
                   help="also checkpoint every M minutes within an epoch (default 10)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="stop after N optimiser steps in all (with a checkpoint), e.g. to time a step")


def run(args: argparse.Namespace) -> int:
    from ..data.sources import resolve_source
    from ..embed import resolve_device
    from ..errors import PrbenchError
    from ..runner import Runner, experiment
    from ..train import train
    from .run import apply_threads

    # every name first, before any work (the card, its blocks and its loss: runner.experiment)
    exp = experiment(args.method, args.protocol, args.profile, args.overrides, loss=args.loss, seed=args.seed)
    method, proto, card = exp.method, exp.protocol, exp.card()
    if args.max_steps is not None and args.max_steps < 1:
        raise PrbenchError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.checkpoint_minutes <= 0:
        raise PrbenchError(f"--checkpoint-minutes must be positive, got {args.checkpoint_minutes}")
    if args.out is None and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        # every rank would take the run's lock in turn while rank 0 waits for the others to join
        raise PrbenchError("prbench train under torchrun needs --out DIR (the run store's lock admits one process)",
                           hint="torchrun --nproc_per_node N -m prbench.cli train ... --out DIR")
    apply_threads(args.threads, args.profile, args.device)

    device = resolve_device(args.device)
    progress = not args.quiet
    source = resolve_source(args.data_root, synthetic=args.synthetic, size=args.size, seed=0)
    store = None
    if args.out is None:                  # the run store, exactly as prbench run trains (and reuses) it
        from ..paths import default_results_dir
        from ..store import RunStore

        store = RunStore(args.results or default_results_dir())
        store.check_writable()
    runner = Runner(source, store, device=str(device), progress=progress,
                    checkpoint_minutes=args.checkpoint_minutes)

    # SIGINT/SIGTERM: the engine saves a checkpoint first; prbench.cli says where it is
    t0 = time.perf_counter()
    if store is None:                     # a plain folder: checkpoints and the log, no run store
        result = train(card, runner.training_set(proto), source.root, args.out,
                       validation_set=runner.validation_set(proto), device=device, seed=args.seed,
                       resume=args.resume, progress=progress, checkpoint_minutes=args.checkpoint_minutes,
                       max_steps=args.max_steps)
    else:
        run_ = runner.ensure_trained(exp, max_steps=args.max_steps, resume=args.resume)
        result = runner.last_result
        if result is None:                # stored and finished: nothing to do
            print(f"{method} ({card.profile}) on {proto}: already trained in {run_.path} "
                  f"(prbench runs lists it; --out DIR trains a fresh copy elsewhere)")
            return 0
    wall = time.perf_counter() - t0
    last = result.history[-1] if result.history else {}
    loss = last.get("train_loss")
    state = "trained" if result.complete else f"stopped after {result.steps} steps (--max-steps)"
    print(f"{method} ({card.profile}) on {proto}: {state}; {result.steps} steps"
          + (f", last epoch's train loss {loss:.4f}" if isinstance(loss, float) else "")
          + f", {wall:.1f} s\ncheckpoint: {result.checkpoint}")
    return 0
