"""``prbench runs``: what the run store holds, and removal of stale or unwanted runs."""

from __future__ import annotations

import argparse

HELP = "list the stored runs (status, metrics, size) and remove stale ones"
DESCRIPTION = """List the runs under results/runs/: method, protocol, profile, seed, status, where
the weights come from (trained here, or given to prbench run --weights: the TensorFlow checkpoint
or run they were imported from), the AR@1% of each evaluated set, size, and whether the run is
stale (made by another code version: prbench run will not reuse it).

examples:
  prbench runs
  prbench runs --prune            # show what --prune would remove (stale and unfinished runs)
  prbench runs --prune --yes      # remove them
  prbench runs --remove 3f2a9c1d0b4e --yes
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--results", default=None, metavar="DIR", help="results folder (default: results/)")
    p.add_argument("--method", default=None, help="only runs of this method")
    p.add_argument("--prune", action="store_true",
                   help="remove stale runs (another code version) and runs that are not trained and not in use")
    p.add_argument("--remove", nargs="+", default=[], metavar="RUN_ID", help="remove these runs")
    p.add_argument("--yes", action="store_true", help="really remove (without it, only say what would go)")


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"


def run(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from ..errors import PrbenchError, UnknownNameError
    from ..paths import default_results_dir
    from ..registry import METHODS
    from ..store import RunStore, code_version

    store = RunStore(args.results or default_results_dir())
    method = METHODS.canonical(args.method) if args.method else None
    current = code_version()
    runs = [r for r in store.runs() if method is None or r.method == method]
    by_id = {r.run_id: r for r in store.runs()}
    for rid in args.remove:
        if rid not in by_id:
            raise UnknownNameError("run id", rid, by_id, hint="prbench runs lists the stored runs")

    def stale(r) -> bool:
        return r.manifest.get("identity", {}).get("code_version") not in (None, current)

    rows = []
    for r in runs:
        metrics = []
        for d in r.evaluated():
            m = r.metrics(d)
            if m:
                metrics.append(f"{d} {m.get('recall_at_1pct', float('nan')):.1f}")
        if r.given_weights:
            w = r.manifest.get("weights") or {}
            origin = f"given: {w.get('describe', '?')}"
        else:
            origin = f"trained here, {r.manifest['steps']} steps" if r.manifest.get("steps") else "trained here"
        seed = r.manifest.get("seed", "?")
        rows.append([r.run_id, r.method, r.protocol, r.manifest.get("profile", "?"), "–" if seed is None else seed,
                     r.status + (" (stale)" if stale(r) else ""), origin, ", ".join(metrics) or "–",
                     _size(r.size_bytes())])
    if rows:
        print(tabulate(rows, headers=["run", "method", "protocol", "profile", "seed", "status", "weights",
                                      "AR@1% per set", "size"]))
    else:
        print(f"no runs in {store.root}")

    doomed = [by_id[rid] for rid in args.remove]
    if args.prune:
        for r in runs:
            if r in doomed:
                continue
            if stale(r):
                doomed.append(r)
            elif not r.ready:
                try:  # an unfinished run that another process is training is not removed
                    with store.lock(r, wait=False):
                        pass
                    doomed.append(r)
                except PrbenchError:
                    pass
    if not doomed:
        if args.prune:
            print("nothing to prune")
        return 0
    verb = "removing" if args.yes else "would remove"
    for r in doomed:
        print(f"{verb} {r.run_id} ({r.method} {r.protocol}, {r.status}{', stale' if stale(r) else ''}, "
              f"{_size(r.size_bytes())})")
        if args.yes:
            store.remove(r)
    if not args.yes:
        print("pass --yes to remove them")
    return 0
