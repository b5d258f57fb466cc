"""Options and steps that several commands share (``run``, ``train``, ``tables``, ``regress``): the
data and device options, the profile, ``--set``, seeds, weights, and what they resolve to.

A command adds the option groups it takes and resolves them with the functions below, so an
option means the same in every command. Profiles (their names, the synthetic tree and the CPU
threads that go with each) come from the catalog (``methods/_profiles.yaml``).
"""

from __future__ import annotations

import argparse
import logging
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..cards import Profile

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

def resolve_profile(profile: str | None, device: str) -> "Profile":
    """The profile (:class:`prbench.cards.Profile`: its name, synthetic tree and CPU threads),
    looked up once here, and the device checked with it: both before any data is made or read.
    Without one: ``paper`` with a CUDA device, else ``cpu`` (:func:`prbench.experiment.default_profile`)."""
    from ..catalog import profile as get_profile
    from ..embed import resolve_device
    from ..experiment import default_profile

    resolve_device(device)          # --device cuda without CUDA fails here, not after the plan

    if profile is None:
        profile, why = default_profile(device)
        log.info("profile %s: %s (choose with --profile)", profile, why)
    return get_profile(profile)     # an unknown profile fails here, with the valid ones


def resolve_data(args: argparse.Namespace, profile: "Profile"):
    """The benchmark of ``--data-root``/``--synthetic``; the synthetic tree, when none is named, of
    the profile's ``synthetic_size`` (under ``--dry-run`` not generated: a pending source)."""
    from ..data.sources import resolve_source
    from ..errors import CardError

    size = profile.synthetic_size
    if size is None and args.synthetic and not args.data_root:
        raise CardError(f"profile {profile.name!r} ({profile.path}) names no synthetic_size, so --synthetic does "
                        f"not know which tree to use",
                        hint="add synthetic_size: smoke, cpu or full to the profile, or pass --data-root "
                             "with a tree written by prbench synth")
    source = resolve_source(args.data_root, synthetic=args.synthetic, size=size,
                            generate=not getattr(args, "dry_run", False))
    log.info("data: %s", source.describe())
    return source


def apply_threads(threads: int | None, profile: "Profile | None" = None, device: str | None = "auto") -> int:
    """``--threads`` (or ``PRBENCH_THREADS``) for torch's intra-op pool; without either, the
    profile's ``cpu_threads`` on the CPU (one for the reduced profiles: results/performance.md,
    "Threads"). Set here, once per command; returns the count now in force, which the command
    hands on as a value (the Runner's run identities, the launchers' jobs)."""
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

        default = profile.cpu_threads if profile is not None else None
        if default is None or resolve_device(device).type != "cpu":
            return torch.get_num_threads()
        threads = default
        log.info("%s CPU thread%s (the default of the %s profile; --threads N to choose)",
                 "one" if threads == 1 else threads, "" if threads == 1 else "s", profile.name)
    if threads < 1:
        raise PrbenchError(f"{where} must be at least 1, got {threads}")
    torch.set_num_threads(threads)
    return threads


def open_store(args: argparse.Namespace, *, dry_run: bool = False):
    """The run store of ``--results``, checked to be writable (by a write, or for a dry run, which
    writes nothing, by its permissions: a warning)."""
    from ..paths import default_results_dir
    from ..store import RunStore

    store = RunStore(args.results or default_results_dir())
    if not dry_run:
        store.check_writable()
    elif (why := store.unwritable()) is not None:
        log.warning("the results folder %s is not writable (%s): the command without --dry-run would "
                    "stop there; pass --results DIR with a writable folder", store.results_dir, why)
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


def _duration(seconds: float) -> str:
    if seconds >= 7200:
        return f"{seconds / 3600:.1f} h"
    if seconds >= 600:
        return f"{seconds / 60:.0f} min"
    if seconds < 0.5:
        return "under 1 s"
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def _about(seconds: float) -> str:
    text = _duration(seconds)
    return text if text.startswith("under") else f"about {text}"


def format_plan(planned) -> str:
    """The plan table and its totals; an estimate is from the store's finished runs, or, under
    ``--dry-run``, from timed passes of each network on this machine (with a column for the
    evaluations), one after the other in one process."""
    from tabulate import tabulate

    evaluations = any(p.evaluate_s is not None for p in planned)
    rows = []
    for p in planned:
        row = [p.experiment.describe(), p.action, p.run.run_id if p.run else "(new)",
               "–" if p.estimate_s is None else _duration(p.estimate_s)]
        if evaluations:
            row.append("–" if p.evaluate_s is None else "stored" if p.evaluate_s == 0 else _duration(p.evaluate_s))
        rows.append(row)
    headers = ["experiment", "action", "run", "training time (estimate)"] + (["evaluation (estimate)"] if evaluations else [])
    return tabulate(rows, headers=headers) + "\n" + plan_totals(planned)


def plan_totals(planned) -> str:
    """One line: how many runs each action takes and the time of those with an estimate."""
    groups: dict[str, list] = {}
    for p in planned:
        kind = p.state.split(" ")[0]
        groups.setdefault({"skip": "skipped"}.get(kind, kind), []).append(p)
    words = {"train": "to train", "resume": "to resume", "reuse": "reused", "evaluate": "to evaluate",
             "skipped": "skipped (--stored-only)"}
    parts = []
    for kind in ("train", "resume", "evaluate", "reuse", "skipped"):
        ps = groups.get(kind, [])
        if not ps:
            continue
        part = f"{len(ps)} {words[kind]}"
        if kind in ("train", "resume"):
            known = [p.estimate_s for p in ps if p.estimate_s is not None]
            if known:
                part += f" ({_about(sum(known))}" + ("" if len(known) == len(ps)
                                                      else f" for the {len(known)} with an estimate") + ")"
        parts.append(part)
    line = "plan: " + (", ".join(parts) if parts else "nothing to do")
    evals = [p.evaluate_s for p in planned if p.evaluate_s is not None]
    if any(evals):
        missing = sum(p.evaluate_s is None for p in planned)
        line += f"; evaluations {_about(sum(evals))}" + (f" ({missing} without an estimate)" if missing else "")
    known = [p.estimate_s for p in planned if p.estimate_s is not None and p.state.split(" ")[0] in ("train", "resume")]
    if known or any(evals):
        line += f"; in all {_about(sum(known) + sum(evals))}, one run after another"
    return line


def _size(n: float) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:,.0f} MB"


def describe_pending(source, planned=()) -> str | None:
    """For a dry run on a synthetic tree not generated yet: what the command would generate first,
    with its size, time and the free space there, and what that means for the ``planned`` runs;
    None for any other source."""
    import shutil

    if not getattr(source, "pending", False):
        return None
    from ..data.synthetic import default_workers, knob_defaults
    from ..data.synthetic.footprint import footprint, generation_seconds
    from ..data.synthetic.sets import SETS, run_plans

    fp = footprint(source.size)
    text = (f"the synthetic tree (size {source.size}, seed {source.seed}) is not generated yet: the command "
            f"without --dry-run generates it first, into {source.root}")
    if fp is None:
        return text + " (its size and time are not measured for this generator)"
    jobs = sum(len(run_plans(spec, source.size, knob_defaults()["partial_runs"])) for spec in SETS.values())
    workers = default_workers(jobs)
    text += (f", about {_size(fp['bytes'])} in about {_duration(generation_seconds(fp, workers))} "
             f"with {workers} worker process{'es' if workers != 1 else ''}")
    from ..paths import existing_ancestor

    free = shutil.disk_usage(existing_ancestor(source.root)).free
    if free < fp["bytes"] * 1.1:
        text += f"; only {_size(free)} are free there (PRBENCH_HOME=DIR puts the data home elsewhere)"
    if any(not p.experiment.weights for p in planned):
        text += ("; until it exists no trained run of the store can match (a run's identity holds the "
                 "tree's hash), so each is planned to train, for the steps of the measured tree")
    return text


def write_csv(path, rows, columns, extra: dict) -> None:
    """``rows`` (dicts with ``columns``) and the ``extra`` columns on every row, written atomically;
    an empty file when there are no rows."""
    import csv
    import io

    from ..atomic import atomic_write_text

    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(columns) + list(extra))
        w.writeheader()
        for r in rows:
            w.writerow({**r, **extra})
    atomic_write_text(path, buf.getvalue())
