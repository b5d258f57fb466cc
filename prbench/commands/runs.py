"""``prbench runs``: what the run store holds, and removal of stale or unwanted runs."""

from __future__ import annotations

import argparse

HELP = "list the stored runs (status, metrics, size) and remove stale ones"
DESCRIPTION = """List the runs under results/runs/: method, protocol, profile, seed, status, where
the weights come from (trained here, or given to prbench run --weights: the TensorFlow checkpoint
or run they were imported from), the AR@1% of each evaluated set, size, and whether the run is
stale (made by another numerics version of prbench: prbench run will not reuse it); a run that a job of
--launcher slurm will train is "queued" or "training now", with the job id.

examples:
  prbench runs
  prbench runs --prune            # show what --prune would remove (stale and unfinished runs)
  prbench runs --prune --yes      # remove them
  prbench runs --remove 3f2a9c1d0b4e --yes
  prbench runs --show 3f2a9c1d0b4e    # identity, epochs, recall; <run>/training_curves.png
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--results", default=None, metavar="DIR", help="results folder (default: results/)")
    p.add_argument("--method", default=None, help="only runs of this method")
    p.add_argument("--prune", action="store_true",
                   help="remove stale runs (another numerics version) and runs that are not trained and not in use")
    p.add_argument("--remove", nargs="+", default=[], metavar="RUN_ID", help="remove these runs")
    p.add_argument("--yes", action="store_true", help="really remove (without it, only say what would go)")
    p.add_argument("--show", default=None, metavar="RUN_ID",
                   help="one run in full: how it was made, its epochs, its recall per set; writes its "
                        "training curves to <run>/training_curves.png")


def _size(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"


def live_status(store, r) -> str:
    """A run's status as ``runs``, ``runs --show`` and ``--prune`` all say it: the manifest's for a
    finished run; for an unfinished one what is happening to it now (``training now`` while a
    process holds its lock, ``queued`` while a Slurm job will train it, else ``interrupted``)."""
    from .._jobs import job_active, read_job
    from ..errors import PrbenchError

    status = r.status
    if r.manifest.get("set_aside"):
        return status + " (set aside by --retrain)"
    if r.ready:
        return status
    job = read_job(r.path)
    where = f" (job {job['job_id']}, {job.get('cluster')})" if job else ""
    try:
        with store.lock(r, wait=False):
            pass
    except PrbenchError:
        return "training now" + where
    return ("queued" + where) if job_active(r.path) else "interrupted"


def _show(store, r, results: str | None) -> int:
    """``runs --show``: the manifest's facts, the per-epoch history, the metrics, the curves figure."""
    import json

    from tabulate import tabulate

    from ..numerics import describe
    from ..provenance import describe as plugin_describe
    from ..provenance import describe_run_execution

    m = r.manifest
    status = live_status(store, r)
    steps = m.get("steps")
    saved = r.checkpoint_steps() if not r.ready else []
    if saved and (steps is None or saved[0][0] > steps):   # an unfinished run: its newest checkpoint
        steps = f"{saved[0][0]} (checkpoint {saved[0][1].name})"
    ident = m.get("identity") or {}
    facts = [("run", f"{r.run_id} ({r.path})"), ("method", r.method), ("protocol", r.protocol),
             ("profile", m.get("profile")), ("seed", m.get("seed")), ("status", status),
             ("made on", describe_run_execution(r)),
             ("numerics", describe((m.get("environment") or {}).get("numerics"))),
             ("code", ident.get("code_version")),
             ("plugin code", plugin_describe(ident.get("plugins"))
              if str(ident.get("code_version", "")).startswith("numerics") else "not recorded (older run)"),
             ("overrides", " ".join(m.get("overrides") or []) or "–"), ("data", m.get("data")),
             ("steps", steps), ("train seconds", m.get("train_seconds"))]
    if r.given_weights:
        facts.append(("weights", (m.get("weights") or {}).get("describe")))
    elif m.get("loss"):   # what was trained: the checked loss (prbench.specs), not the card's section
        loss = m["loss"]
        facts.insert(5, ("loss", f"{loss['name']}({', '.join(f'{k}={v!r}' for k, v in loss['params'].items())})"))
    print(tabulate([[k, "–" if v is None else v] for k, v in facts], tablefmt="plain"))
    hist_path = r.path / "history.json"
    history = json.loads(hist_path.read_text()) if hist_path.is_file() else {}
    epochs = history.get("epochs") or []
    if epochs:
        print()
        print(tabulate([[e.get("epoch"), e.get("steps"), e.get("train_loss"), e.get("validation_loss"),
                         e.get("seconds")] for e in epochs],
                       headers=["epoch", "steps", "train loss", "validation loss", "seconds"], floatfmt=".4f"))
    metrics = [(d, r.metrics(d)) for d in r.evaluated()]
    if metrics:
        print()
        print(tabulate([[d, f"{x['recall_at_1pct']:.2f}", f"{x['recall_at_1']:.2f}",
                         f"{x.get('chance_recall_at_1', float('nan')):.2f}"] for d, x in metrics if x],
                       headers=["set", "AR@1%", "AR@1", "AR@1 by chance"]))
    if history:
        from ..figures import training_curves_figure

        out = r.path / "training_curves.png"
        training_curves_figure([(f"{r.method} [{r.run_id[:6]}]", history)], out,
                               f"{r.method}, {r.protocol}/{m.get('profile')}, seed {m.get('seed')}")
        if out.is_file():
            print(f"\ntraining curves: {out}")
    if status == "interrupted":
        print(f"\ncontinue it with\n  {resume_command(r, results)}")
    return 0


def resume_command(r, results: str | None) -> str:
    """The ``prbench train`` command that continues an interrupted run (the run store, its card,
    profile, seed and data)."""
    import shlex

    m = r.manifest
    parts = ["prbench", "train", "--method", r.method, "--protocol", r.protocol,
             "--profile", str(m.get("profile", "cpu")), "--seed", str(m.get("seed", 0))]
    for o in m.get("overrides") or []:
        parts += ["--set", o]
    if m.get("synthetic"):
        parts.append("--synthetic")
    if m.get("data_root"):
        parts += ["--data-root", str(m["data_root"])]
    if results:
        parts += ["--results", results]
    return " ".join(shlex.quote(p) for p in parts)


def run(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from ..catalog import METHODS
    from ..errors import UnknownNameError
    from ..paths import default_results_dir
    from ..provenance import describe_run_execution
    from ..store import RunStore, code_identity

    store = RunStore(args.results or default_results_dir())
    method = METHODS.canonical(args.method) if args.method else None
    current = code_identity()
    runs = [r for r in store.runs() if method is None or r.method == method]
    by_id = {r.run_id: r for r in store.runs()}
    for rid in args.remove:
        if rid not in by_id:
            raise UnknownNameError("run id", rid, by_id, hint="prbench runs lists the stored runs")

    if args.show:
        if args.show not in by_id:
            raise UnknownNameError("run id", args.show, by_id, hint="prbench runs lists the stored runs")
        return _show(store, by_id[args.show], args.results)

    def stale(r) -> bool:
        return r.manifest.get("identity", {}).get("code_version") not in (None, current)

    statuses: dict[str, str] = {}

    def status_of(r) -> str:     # one lock probe per run and command
        if r.run_id not in statuses:
            statuses[r.run_id] = live_status(store, r)
        return statuses[r.run_id]

    rows, stopped = [], []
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
            prior = r.manifest.get("continued_from")
            if prior:
                origin += f" (from {prior.get('run_id')}'s step {prior.get('step')})"
        seed = r.manifest.get("seed", "?")
        status = status_of(r)
        if status == "interrupted":
            stopped.append(r)
        rows.append([r.run_id, r.method, r.protocol, r.manifest.get("profile", "?"), "–" if seed is None else seed,
                     status + (" (stale)" if stale(r) else ""), origin, describe_run_execution(r), ", ".join(metrics) or "–",
                     _size(r.size_bytes())])
    if rows:
        print(tabulate(rows, headers=["run", "method", "protocol", "profile", "seed", "status", "weights",
                                      "made on", "AR@1% per set", "size"]))
    else:
        print(f"no runs in {store.root}")
    for r in stopped:
        if not stale(r):
            print(f"\n{r.run_id} was interrupted; continue it with\n  {resume_command(r, args.results)}\n"
                  f"or remove it with\n  prbench runs --remove {r.run_id} --yes"
                  + (f" --results {args.results}" if args.results else ""))

    doomed = [by_id[rid] for rid in args.remove]
    if args.prune:
        for r in runs:
            if r in doomed:
                continue
            if stale(r):
                doomed.append(r)
            elif status_of(r) == "interrupted":   # not one in training now or queued
                doomed.append(r)
    if not doomed:
        if args.prune:
            print("nothing to prune")
        return 0
    verb = "removing" if args.yes else "would remove"
    for r in doomed:
        print(f"{verb} {r.run_id} ({r.method} {r.protocol}, {status_of(r)}{', stale' if stale(r) else ''}, "
              f"{_size(r.size_bytes())})")
        if args.yes:
            store.remove(r)
    if not args.yes:
        print("pass --yes to remove them")
    return 0
