"""``prbench tables``: regenerate the paper's tables from the run store (training what is missing)."""

from __future__ import annotations

import argparse
import logging
import time

from pathlib import Path

from ._common import (add_data_arguments, add_dry_run_argument, add_overrides_argument, add_profile_argument,
                      add_seeds_argument, add_weights_argument, apply_threads, describe_pending, format_plan,
                      open_store, parse_weights, resolve_data, resolve_profile, write_csv)
from ..launch import add_launcher_arguments

HELP = "regenerate the SOE-Net paper's tables (Markdown, CSV) and recall@N figures"
DESCRIPTION = """Regenerate the tables of the SOE-Net paper (baseline, refinement, ablation, loss,
dimension, margin) from stored runs, training (or resuming) the runs that are missing: cells shared
between tables are trained once. Writes <results>/<table>.md and .csv (measured beside the paper's
numbers), <results>/figures/recall_at_n_<protocol>.png, and <results>/learning.md and .csv (each
run of those tables: its untrained and trained recall) with <results>/figures/training_curves.png;
with --tables naming some of the tables, learning-<tables>.md and training_curves-<tables>.png
instead, so the learning table of all of them is not replaced by a part.

examples:
  prbench tables --synthetic --profile smoke
  prbench tables --tables baseline,ablation --synthetic --profile cpu
  prbench tables --data-root /data/benchmark_datasets --profile paper --seeds 3
  prbench tables --tables baseline --profile paper --data-root /data/benchmark_datasets \
      --weights soe=soe.safetensors --weights pn_vlad=pn_vlad.safetensors --stored-only
"""

log = logging.getLogger("prbench.tables")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tables", default=None, help="comma-separated tables (default: all; prbench list tables)")
    add_profile_argument(p)
    add_seeds_argument(p, "seeds per cell (0..N-1)")
    add_overrides_argument(p, "override a card key in every cell, after the table's own settings "
                              "(e.g. --set train.epochs=1); the captions say so")
    add_weights_argument(p, "METHOD[@PROTOCOL]=FILE",
                         "fill the cells of METHOD as published (Table 1/2 rows) with the weights in FILE "
                         "(prbench import of the authors' checkpoint) instead of training it; @baseline or "
                         "@refine for one protocol only; the captions name the source")
    add_dry_run_argument(p, "print the runs to train, resume or reuse with their time estimates, then stop, "
                            "writing nothing (not even the synthetic tree)")
    p.add_argument("--stored-only", action="store_true",
                   help="train nothing: render what the store has (and cells of given --weights), missing cells as '–'")
    add_data_arguments(p)
    add_launcher_arguments(p)


#: the profile of the tables committed in the checkout's results/ (results/README.md)
COMMITTED_PROFILE = "cpu"


def tables_folder(store, profile: str, *, explicit: bool) -> Path:
    """Where the tables go: the results folder itself when it was named (``--results``,
    ``PRBENCH_RESULTS``) or for the profile of the committed tables; else ``<results>/<profile>/``,
    so that a smoke run from a checkout never overwrites the committed tables and figures."""
    import os

    out = store.results_dir
    if explicit or os.environ.get("PRBENCH_RESULTS") or profile == COMMITTED_PROFILE:
        return out
    log.info("profile %s: the tables go to %s/ (%s holds the committed tables, profile %s; "
             "--results DIR to choose)", profile, out / profile, out, COMMITTED_PROFILE)
    return out / profile


def run(args: argparse.Namespace) -> int:
    from ..catalog import TABLES
    from ..data.sources import dataset_names
    from ..errors import PrbenchError
    from ..atomic import atomic_write_text
    from ..launch import cell_specs, dispatch, format_jobs, job_threads, launcher_from_args
    from ..runner import Runner
    from ..store import code_version, run_id_of
    from ..comparisons import COLUMNS, compare, comparisons_markdown
    from ..figures import recall_curves_figure
    from ..tables import caption_for, collect, experiments, load_spec, made_on, measured_lookup, render, weights_notes

    names = TABLES.resolve_list(args.tables) if args.tables else TABLES.names()
    if args.seeds < 1:
        raise PrbenchError(f"--seeds must be at least 1, got {args.seeds}")
    launcher = launcher_from_args(args)
    if args.stored_only and not launcher.inline:
        raise PrbenchError(f"--stored-only trains nothing, so --launcher {launcher.kind} has nothing to launch",
                           hint="drop one of them")
    prof = resolve_profile(args.profile, args.device)   # looked up once; its name is in every run id
    profile = prof.name
    seeds = list(range(args.seeds))
    specs = [load_spec(n) for n in names]
    given = parse_weights(args.weights, protocols=True)
    per_table = {s.name: experiments(s, profile, seeds, args.overrides, given)      # every card checked here
                 for s in specs}
    used = {(e.method, e.weights) for t in per_table.values() for exps in t.values() for e in exps if e.weights}
    for (method, proto), path in given.items():
        if not any(m == method and w == str(Path(path).resolve()) for m, w in used):
            raise PrbenchError(f"--weights {method}{'@' + proto if proto else ''}={path}: no cell of the tables "
                               f"{', '.join(names)} is {method} as published"
                               + (f" under the {proto} protocol" if proto else ""),
                               hint="the weights fill the rows of the published methods (Table 1 baseline, "
                                    "Table 2 refinement); prbench list tables")
    store = open_store(args, dry_run=args.dry_run)
    threads = apply_threads(job_threads(launcher, args.threads, prof), prof, args.device)
    source = resolve_data(args, prof)
    runner = Runner(source, store, device=args.device, progress=not args.quiet, dry_run=args.dry_run, threads=threads)

    # one entry per distinct run (identity), with the union of datasets it is evaluated on
    needed: dict[str, tuple] = {}
    run_of: dict = {}                 # experiment -> its run id
    for spec in specs:
        stored = dict(zip(spec.datasets, dataset_names(spec.datasets, synthetic=source.synthetic)))
        for exps in per_table[spec.name].values():
            for e in exps:
                if e not in run_of:
                    plan = runner.plan(e, time_steps=args.dry_run and not args.stored_only)
                    run_of[e] = run_id_of(plan.identity)
                    needed.setdefault(run_of[e], (plan, set()))
                needed[run_of[e]][1].update(stored.values())
    plans = [p for p, _ in needed.values()]
    if args.stored_only:              # say what this command will do, not what a full one would
        from dataclasses import replace

        shown = [p if p.state in ("reuse", "evaluate") else replace(p, state="skip (--stored-only)", estimate_s=None)
                 for p in plans]
    else:
        shown = plans
    if args.dry_run:
        for p in shown:
            if not p.state.startswith("skip"):
                p.evaluate_s = runner.estimates.evaluation(p, sorted(needed[run_id_of(p.identity)][1]), untrained=True)
        if (pending := describe_pending(source, shown)) is not None:
            print(pending)
    print(format_plan(shown))
    print(f"{len(plans)} distinct runs for {len(specs)} table{'s' if len(specs) != 1 else ''}")
    if args.dry_run:
        if not launcher.inline:
            todo = [(p, ds) for p, ds in needed.values() if p.state in ("train", "resume")]
            print(format_jobs(cell_specs(args, runner, todo, untrained=True), [p for p, _ in todo], launcher))
        return 0

    t0 = time.perf_counter()
    for d in sorted(set().union(*(ds for _, ds in needed.values()))):
        runner.evaluation_set(d)      # a bad evaluation tree fails now, not after hours of training
    if not launcher.inline and not dispatch(launcher, args, runner, store, source, needed, untrained=True):
        return 0                      # jobs queued or running: the same command again collects them
    metrics: dict = {}
    for plan, datasets in needed.values():
        exp = plan.experiment
        if args.stored_only and plan.state not in ("reuse", "evaluate"):   # given weights train nothing
            for d in datasets:
                metrics[(exp, d)] = f"not trained yet: {exp.describe()} (run without --stored-only)"
            continue
        run_ = runner.ensure_trained(exp)
        for d in sorted(datasets):
            m = dict(runner.evaluate(run_, exp, d))
            m["run_id"] = run_.run_id
            m["outcomes"] = runner.query_outcomes(run_, d)      # the intervals' and comparisons' data
            metrics[(exp, d)] = m
    # experiments that resolve to the same run (across tables) share its metrics
    for e, rid in run_of.items():
        plan, datasets = needed[rid]
        for d in datasets:
            metrics.setdefault((e, d), metrics.get((plan.experiment, d)))

    out = tables_folder(store, profile, explicit=bool(args.results))
    data_desc = (f"synthetic stand-in ({source.size or 'custom'} size), not the real benchmark"
                 if source.synthetic else f"real benchmark at {source.root}")
    if args.overrides:
        data_desc += f", every cell with --set {' '.join(args.overrides)}"
    code = code_version()
    curves: dict[str, list] = {}
    for spec in specs:
        dmap = dict(zip(spec.datasets, dataset_names(spec.datasets, synthetic=source.synthetic)))
        cells = collect(spec, measured_lookup(per_table[spec.name], metrics, dmap))
        table_runs = {(run_of[e], e.protocol) for exps in per_table[spec.name].values() for e in exps if e in run_of}
        caption = caption_for(spec, profile=profile, data=data_desc, seeds=seeds, code=code,
                              made_on=made_on(store, table_runs))
        notes = weights_notes(per_table[spec.name])
        if notes:
            caption += "\n\n" + "\n".join(f"*Given weights: {n}.*" for n in notes)
        pairs = compare(spec, cells)
        md, rows = render(spec, cells, caption, after=comparisons_markdown(pairs) if pairs else "")
        atomic_write_text(out / f"{spec.name}.md", md)
        meta = {"profile": profile, "data": data_desc, "code_version": code,
                **({"given_weights": "; ".join(notes)} if notes else {})}
        write_csv(out / f"{spec.name}.csv", rows, list(rows[0]) if rows else [], meta)
        write_csv(out / f"{spec.name}.comparisons.csv", pairs, COLUMNS, meta)
        print(f"wrote {out / (spec.name + '.md')}, .csv and .comparisons.csv")
        if spec.name in ("baseline", "refinement"):
            for v, exps in per_table[spec.name].items():
                for e in exps:
                    for d, stored in dmap.items():
                        m = metrics.get((e, stored))
                        if isinstance(m, dict):
                            curves.setdefault(spec.protocol, []).append(
                                {"dataset": stored, "method": v.key, "recall_at_n": m["recall_at_n"],
                                 "outcomes": m.get("outcomes")})
    for protocol, cs in curves.items():
        path = out / "figures" / f"recall_at_n_{protocol}.png"
        recall_curves_figure(cs, path, f"Average recall @N, {protocol} protocol, profile {profile}, {data_desc}")
        print(f"wrote {path}")
    _write_learning(runner, store, needed, per_table, specs, out, profile, data_desc, code, seeds)
    print(f"{time.perf_counter() - t0:.1f} s")
    return 0


def _write_learning(runner, store, needed, per_table, specs, out, profile, data_desc, code, seeds) -> None:
    """results/learning.md and .csv (every distinct run: untrained and trained recall on each set it
    is evaluated on) and figures/training_curves.png (each run's training and validation loss)."""
    import json

    from ..atomic import atomic_write_text
    from ..store import run_id_of
    from ..figures import training_curves_figure
    from ..intervals import difference, read_outcomes
    from ..tables import LEARNING_COLUMNS, learning_row, made_on, render_learning

    labels: dict[str, str] = {}     # run id -> the first table label that names it
    for spec in specs:
        for v, exps in per_table[spec.name].items():
            for e in exps:
                rid = run_id_of(runner.identity(e))
                labels.setdefault(rid, v.key if not e.overrides else f"{v.key} ({spec.name})")
    rows, histories = [], []
    for rid, (plan, datasets) in needed.items():
        run_ = store.find(rid, plan.experiment.protocol)
        if run_ is None or not run_.trained:
            continue
        exp = plan.experiment
        label = labels.get(rid, exp.describe())
        for d in sorted(datasets):
            trained = run_.metrics(d)
            if trained is None:
                continue
            untrained = runner.evaluate_untrained(run_, exp, d)
            before = read_outcomes(run_.untrained_outcomes_path(d), untrained.get("evaluation_hash", ""))
            after = runner.query_outcomes(run_, d)
            gain = difference(after, before, "recall_at_1") if before is not None and after is not None else None
            rows.append(learning_row(label, exp, d, trained, untrained, rid, run_.manifest.get("steps"), gain))
        hist = run_.path / "history.json"
        if hist.is_file():
            histories.append((f"{label} [{rid[:6]}]", json.loads(hist.read_text())))
    order = {"oxford": 0, "synth-oxford": 0}
    rows.sort(key=lambda r: (r["protocol"], order.get(r["dataset"], 1), r["dataset"], r["variant"]))
    where = made_on(store, [(rid, plan.experiment.protocol) for rid, (plan, _) in needed.items()])
    caption = (f"*Profile `{profile}`, data: {data_desc}, {len(seeds)} seed{'s' if len(seeds) != 1 else ''}, "
               f"code {code}{f', made on {where}' if where else ''}; every distinct run of the tables "
               f"{', '.join(s.name for s in specs)}.*")
    from ..catalog import TABLES

    part = "" if {s.name for s in specs} == set(TABLES.names()) else "-" + "-".join(s.name for s in specs)
    atomic_write_text(out / f"learning{part}.md", render_learning(rows, caption))
    write_csv(out / f"learning{part}.csv", rows, LEARNING_COLUMNS, {"data": data_desc, "code_version": code})
    print(f"wrote {out / f'learning{part}.md'} and .csv")
    if histories:
        path = out / "figures" / f"training_curves{part}.png"
        training_curves_figure(histories, path, f"Training curves, profile {profile}, {data_desc}")
        print(f"wrote {path}")
