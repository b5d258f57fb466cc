"""Options and steps that several commands share (``run``, ``train``, ``tables``, ``regress``): the
data and device options, the profile, ``--set``, seeds, weights, and what they resolve to.

A command adds the option groups it takes and resolves them with the functions below, so an
option means the same in every command. Profiles (their names, the synthetic tree and the CPU
threads that go with each) come from the catalog (``methods/_profiles.yaml``).
"""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger("prbench.run")

PROFILE_HELP = "paper, cpu or smoke (default: paper with a CUDA device, else cpu; prbench list profiles)"


# -- option groups ----------------------------------------------------------------------------------

def add_data_arguments(p: argparse.ArgumentParser) -> None:
    """Where the data comes from and where the runs go, the device and the CPU threads."""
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


def add_protocol_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--protocol", default="baseline", help="baseline (Oxford) or refine (Oxford, U.S., R.A.)")


def add_profile_argument(p: argparse.ArgumentParser, *, default: str | None = None,
                         help: str = PROFILE_HELP) -> None:
    """``--profile``; without a default, :func:`resolve_profile` picks it from the device."""
    p.add_argument("--profile", default=default, help=help)


def add_loss_argument(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--loss", default=None, help=help)


def add_overrides_argument(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help)


def add_seeds_argument(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--seeds", type=int, default=1, metavar="N", help=help)


def add_weights_argument(p: argparse.ArgumentParser, metavar: str, help: str) -> None:
    p.add_argument("--weights", action="append", default=[], metavar=metavar, help=help)


def add_dry_run_argument(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--dry-run", action="store_true", help=help)


# -- what they resolve to ---------------------------------------------------------------------------

def resolve_profile(profile: str | None, device: str) -> str:
    """The profile, and the device checked with it: both before any data is made or read.
    Without one: ``paper`` with a CUDA device, else ``cpu`` (:func:`prbench.runner.default_profile`)."""
    from ..catalog import profile as get_profile
    from ..embed import resolve_device
    from ..runner import default_profile

    resolve_device(device)          # --device cuda without CUDA fails here, not after the plan

    if profile is None:
        profile, why = default_profile(device)
        log.info("profile %s: %s (choose with --profile)", profile, why)
        return profile
    get_profile(profile)            # an unknown profile fails here, with the valid ones
    return profile


def resolve_data(args: argparse.Namespace, profile: str):
    """The benchmark of ``--data-root``/``--synthetic``; the synthetic tree, when none is named, of
    the profile's ``synthetic_size``."""
    from ..catalog import profile as get_profile
    from ..data.sources import resolve_source
    from ..errors import CardError

    prof = get_profile(profile)
    size = prof.synthetic_size
    if size is None and args.synthetic and not args.data_root:
        raise CardError(f"profile {profile!r} ({prof.path}) names no synthetic_size, so --synthetic does "
                        f"not know which tree to use",
                        hint="add synthetic_size: smoke, cpu or full to the profile, or pass --data-root "
                             "with a tree written by prbench synth")
    source = resolve_source(args.data_root, synthetic=args.synthetic, size=size)
    log.info("data: %s", source.describe())
    return source


def apply_threads(threads: int | None, profile: str | None = None, device: str | None = "auto") -> int:
    """``--threads`` (or ``PRBENCH_THREADS``) for torch's intra-op pool; without either, the
    profile's ``cpu_threads`` on the CPU (one for the reduced profiles: results/performance.md,
    "Threads"). Returns the thread count now in force."""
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
        from ..catalog import profile as get_profile
        from ..embed import resolve_device

        default = get_profile(profile).cpu_threads if profile is not None else None
        if default is None or resolve_device(device).type != "cpu":
            return torch.get_num_threads()
        threads = default
        log.info("%s CPU thread%s (the default of the %s profile; --threads N to choose)",
                 "one" if threads == 1 else threads, "" if threads == 1 else "s", profile)
    if threads < 1:
        raise PrbenchError(f"{where} must be at least 1, got {threads}")
    torch.set_num_threads(threads)
    return threads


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


def format_plan(planned) -> str:
    """The plan table; an estimate is from the store's finished runs, or from timed steps
    (``--dry-run``) where there are none."""
    from tabulate import tabulate

    rows = []
    for p in planned:
        est = "–" if p.estimate_s is None else (f"{p.estimate_s / 60:.1f} min" if p.estimate_s >= 60
                                                 else f"{p.estimate_s:.0f} s")
        rows.append([p.experiment.describe(), p.action, p.run.run_id if p.run else "(new)", est])
    return tabulate(rows, headers=["experiment", "action", "run", "training time (estimate)"])
