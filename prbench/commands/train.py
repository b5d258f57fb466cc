"""``prbench train``: train one method on one protocol with the training engine."""

from __future__ import annotations

import argparse
import logging
import os
import time

from ._common import (add_data_arguments, add_loss_argument, add_overrides_argument, add_profile_argument,
                      add_protocol_argument, apply_threads, open_store, resolve_data, resolve_profile)

HELP = "train one method on one protocol (checkpoints, resume, any registered loss)"
DESCRIPTION = """Train a method card's recipe on the baseline or refine protocol.

The profile is chosen as prbench run chooses it: paper with a CUDA device, else cpu (--profile to
choose); with --synthetic and no --data-root, the synthetic tree is the profile's size (smoke, cpu,
or full for paper), generated on first use.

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
    add_protocol_argument(p)
    add_profile_argument(p)
    add_loss_argument(p, "train with this loss instead of the card's (prbench list losses)")
    add_overrides_argument(p, "override a card key, e.g. --set train.epochs=2 (repeatable)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the run store)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="continue from the newest good checkpoint (default); --no-resume starts afresh")
    p.add_argument("--checkpoint-minutes", type=float, default=10.0, metavar="M",
                   help="also checkpoint every M minutes within an epoch (default 10)")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="stop after N optimiser steps in all (with a checkpoint), e.g. to time a step")
    add_data_arguments(p)


def run(args: argparse.Namespace) -> int:
    from ..embed import resolve_device
    from ..errors import PrbenchError
    from ..runner import Runner
    from ..experiment import experiment
    from ..train import train

    # every name first, before any work (the card, its blocks and its loss: prbench.experiment.experiment)
    prof = resolve_profile(args.profile, args.device)   # looked up once; its name is in every run id
    profile = prof.name
    exp = experiment(args.method, args.protocol, profile, args.overrides, loss=args.loss, seed=args.seed)
    method, proto, card = exp.method, exp.protocol, exp.card()
    if args.max_steps is not None and args.max_steps < 1:
        raise PrbenchError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.checkpoint_minutes <= 0:
        raise PrbenchError(f"--checkpoint-minutes must be positive, got {args.checkpoint_minutes}")
    if args.out is None and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        # every rank would take the run's lock in turn while rank 0 waits for the others to join
        raise PrbenchError("prbench train under torchrun needs --out DIR (the run store's lock admits one process)",
                           hint="torchrun --nproc_per_node N -m prbench.cli train ... --out DIR")
    threads = apply_threads(args.threads, prof, args.device)

    device = resolve_device(args.device)
    progress = not args.quiet
    source = resolve_data(args, prof)
    store = None
    if args.out is None:                  # the run store, exactly as prbench run trains (and reuses) it
        store = open_store(args)
    runner = Runner(source, store, device=str(device), progress=progress,
                    checkpoint_minutes=args.checkpoint_minutes, threads=threads)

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
