"""The spread of the regression check's cells across numeric platforms and seeds (issue 23).

One process per platform (the kernel variables must be set before torch starts), each training
every registered method at a profile (default ``regress``) for the seeds and losses asked, through
the run store as ``prbench regress`` does, and appending one CSV row per cell: the test-set AR@1%
and AR@1, the fit AR@1, the untrained network's fit (with the data's batch-norm statistics) and
the gain, with the platform's fingerprint. The platforms are simulated on one machine::

    python examples/diagnostics/numeric_spread.py --out spread.csv \\
        --platform portable: \\
        --platform native: \\
        --platform aten-default:PRBENCH_NUMERICS=native,ATEN_CPU_CAPABILITY=default \\
        --seeds 0,1,2 --losses lazy_quadruplet,sign_swapped_lazy_quadruplet,constant_lazy_quadruplet

``--platform NAME:VAR=VALUE,...`` names a platform and the environment that makes it (nothing
after the colon: the default environment; a name that starts with ``portable`` adds
``PRBENCH_NUMERICS=portable``). The broken losses come from ``tests/broken_methods.py``.
Results go to a run store per platform under ``--results`` (default a folder beside ``--out``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

COLUMNS = ["platform", "env", "mode", "aten", "probe", "profile", "seed", "loss", "method", "recall_at_1pct",
           "recall_at_1", "fit_recall_at_1", "untrained_fit_recall_at_1", "fit_gain", "objective_trained",
           "objective_untrained", "objective_ratio", "run_id"]


def _child(args: argparse.Namespace) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    import broken_methods  # noqa: F401  (registers the broken losses)

    from prbench.catalog import METHODS
    from prbench.commands._common import apply_threads
    from prbench.data.sources import dataset_names, resolve_source
    from prbench.numerics import fingerprint
    from prbench.regress import DATASET, method_cell
    from prbench.runner import Runner
    from prbench.experiment import experiment
    from prbench.store import RunStore

    threads = apply_threads(1)
    fp = fingerprint()
    source = resolve_source(None, synthetic=True, size="smoke")
    store = RunStore(args.results)
    runner = Runner(source, store, progress=False, threads=threads)
    (dataset,) = dataset_names([DATASET], synthetic=True)
    methods = args.methods.split(",") if args.methods else METHODS.names()
    out = Path(args.out)
    for seed in [int(s) for s in args.seeds.split(",")]:
        for loss in args.losses.split(","):
            for m in methods:
                overrides = ([] if loss == "card" else [f"loss.name={loss}"]) + list(args.set)
                e = experiment(m, "baseline", args.profile, overrides, seed=seed)
                c = method_cell(runner, e, dataset)       # what prbench regress measures
                obj = runner.evaluate_objective(store.find(c.run_id, e.protocol), e)   # stored: read back
                row = {"platform": args.name, "env": args.env, "mode": fp["mode"], "aten": fp["aten"],
                       "probe": fp["probe"], "profile": args.profile, "seed": seed, "loss": loss, "method": m,
                       "recall_at_1pct": f"{c.recall_at_1pct:.2f}", "recall_at_1": f"{c.recall_at_1:.2f}",
                       "fit_recall_at_1": f"{c.fit_recall_at_1:.2f}",
                       "untrained_fit_recall_at_1": f"{c.untrained_fit_recall_at_1:.2f}",
                       "fit_gain": f"{c.fit_recall_at_1 - c.untrained_fit_recall_at_1:.2f}",
                       "objective_trained": f"{obj['trained']:.4f}", "objective_untrained": f"{obj['untrained']:.4f}",
                       "objective_ratio": f"{c.objective_ratio:.4f}", "run_id": c.run_id}
                new = not out.is_file()
                with out.open("a", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=COLUMNS)
                    if new:
                        w.writeheader()
                    w.writerow(row)
                print(json.dumps(row), flush=True)


def summarize(path: str) -> None:
    """The Markdown tables of results/README.md ("Numbers that hold on every machine") from a
    spread CSV: each method's working cells by platform and seed (AR@1 / fit AR@1 / loss ratio),
    the broken losses' cells, and what the check's thresholds follow from (the largest difference
    of a metric between two cells of one method, the loss ratios of working and broken trainings)."""
    from tabulate import tabulate

    rows = list(csv.DictReader(open(path, newline="")))
    working = [r for r in rows if r["loss"] == "card"]
    columns = sorted({(r["platform"], int(r["seed"])) for r in working}, key=lambda c: (c[1], c[0]))
    methods = sorted({r["method"] for r in rows})
    cell = {(r["platform"], int(r["seed"]), r["loss"], r["method"]): r for r in rows}
    table, spread = [], {}
    for m in methods:
        line = [m]
        got = [cell[(p, s, "card", m)] for p, s in columns if (p, s, "card", m) in cell]
        for p, s in columns:
            r = cell.get((p, s, "card", m))
            line.append("–" if r is None else f"{r['recall_at_1']} / {r['fit_recall_at_1']} / {float(r['objective_ratio']):.2f}")
        d = {k: max(float(r[k]) for r in got) - min(float(r[k]) for r in got) for k in ("recall_at_1", "fit_recall_at_1")}
        spread[m] = d
        line.append(f"{d['recall_at_1']:.2f} / {d['fit_recall_at_1']:.2f}")
        table.append(line)
    print("working loss, AR@1 / fit AR@1 / loss ratio:\n")
    print(tabulate(table, headers=["method", *(f"{p} s{s}" for p, s in columns), "spread AR@1 / fit"], tablefmt="github"))
    broken = sorted({(r["platform"], r["loss"]) for r in rows if r["loss"] != "card"}, key=lambda c: (c[1], c[0]))
    if broken:
        print("\nbroken losses (seed 0), loss ratio / fit AR@1:\n")
        print(tabulate([[m, *(("–" if (p, 0, l, m) not in cell else
                                f"{float(cell[(p, 0, l, m)]['objective_ratio']):.2f} / {cell[(p, 0, l, m)]['fit_recall_at_1']}")
                               for p, l in broken)] for m in methods],
                       headers=["method", *(f"{l.split('_')[0]} {p}" for p, l in broken)], tablefmt="github"))
    ratios = [float(r["objective_ratio"]) for r in working]
    sign = [float(r["objective_ratio"]) for r in rows if r["loss"].startswith("sign_swapped")]
    const = [float(r["objective_ratio"]) for r in rows if r["loss"].startswith("constant")]
    top = {k: max(spread.items(), key=lambda kv: kv[1][k]) for k in ("recall_at_1", "fit_recall_at_1")}
    print(f"\n{len(working)} working cells over {len(columns)} platform-seed pairs; largest difference "
          f"AR@1 {top['recall_at_1'][1]['recall_at_1']:.2f} ({top['recall_at_1'][0]}), "
          f"fit {top['fit_recall_at_1'][1]['fit_recall_at_1']:.2f} ({top['fit_recall_at_1'][0]}); "
          f"1.5x: {1.5 * top['recall_at_1'][1]['recall_at_1']:.1f} / {1.5 * top['fit_recall_at_1'][1]['fit_recall_at_1']:.1f}")
    print(f"loss ratio: working {min(ratios):.4f} to {max(ratios):.4f}"
          + (f"; sign-swapped {min(sign):.4f} to {max(sign):.4f}" if sign else "")
          + (f"; constant {min(const):.4f} to {max(const):.4f}" if const else ""))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--platform", action="append", default=[], metavar="NAME:VAR=VALUE,...")
    p.add_argument("--seeds", default="0")
    p.add_argument("--losses", default="card", help="'card' is each method's own loss")
    p.add_argument("--methods", default=None)
    p.add_argument("--profile", default="regress")
    p.add_argument("--results", default=None)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a card override for every cell (e.g. to measure another budget)")
    p.add_argument("--summarize", action="store_true",
                   help="print the Markdown tables and the thresholds' basis from --out, train nothing")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--name", default="", help=argparse.SUPPRESS)
    p.add_argument("--env", default="", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.summarize:
        summarize(args.out)
        return
    if args.child:
        _child(args)
        return
    for spec in args.platform or ["portable:"]:
        name, _, env_text = spec.partition(":")
        env = dict(os.environ)
        for kv in filter(None, env_text.split(",")):
            k, _, v = kv.partition("=")
            env[k] = v
        if name.startswith("portable"):        # a portable platform, whatever else its environment says
            env.setdefault("PRBENCH_NUMERICS", "portable")
        results = args.results or str(Path(args.out).with_suffix("")) + "-runs"
        cmd = [sys.executable, __file__, "--child", "--out", args.out, "--seeds", args.seeds, "--losses",
               args.losses, "--profile", args.profile, "--results", str(Path(results) / name), "--name", name,
               "--env", env_text]
        if args.methods:
            cmd += ["--methods", args.methods]
        for o in args.set:
            cmd += ["--set", o]
        subprocess.run(cmd, env=env, check=True)


if __name__ == "__main__":
    main()
