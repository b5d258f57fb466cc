"""``prbench robust``: robustness curves of stored runs under seeded perturbations."""

from __future__ import annotations

import argparse
import time

from ._common import (add_data_arguments, add_overrides_argument, add_profile_argument, add_protocol_argument,
                      add_weights_argument, apply_threads, open_store, parse_weights, resolve_data, resolve_profile,
                      write_csv)

HELP = "robustness curves: recall of stored runs under rotation, noise, dropout, density, occlusion, a moved window, outliers"
DESCRIPTION = """Evaluate stored runs (nothing is trained) on an evaluation set whose queries are perturbed,
one point per size: AR@1 and AR@1% with their 95 % bootstrap intervals, the paired difference
from the clean evaluation, and per curve the resilience ratio mRR (mean perturbed / clean AR@1,
Robo3D's). Writes <results>/robustness.md and .csv and figures/robustness.png. A point is
stored in its run folder: a sweep resumes, and a second call computes nothing.

perturbations (prbench list perturbations; sizes in the stored clouds' units, about 10 m a unit
for Oxford's 20 m submaps): yaw (degrees), yaw_uniform (±degrees), jitter (sigma), dropout
(fraction), density (points kept), sector (degrees of azimuth removed), block (side of a square
removed at every height), window (shift of the crop window before the centring and scaling),
outliers (count).

examples:
  prbench run --methods pn_vlad,soe --datasets oxford --synthetic --profile smoke    # the runs first
  prbench robust --methods pn_vlad,soe --synthetic --profile smoke --perturb yaw=0,45,90,180
  prbench robust --methods soe --synthetic --profile cpu --perturb dropout=0,0.25,0.5,0.75 --both
  prbench robust --methods soe --weights soe=soe.safetensors --data-root /data/benchmark_datasets --profile paper
"""

#: the sweeps of a call without --perturb
DEFAULT_SWEEPS = ("yaw=0,15,30,45,60,75,90,105,120,135,150,165,180", "dropout=0,0.25,0.5,0.75",
                  "jitter=0,0.001,0.0025,0.005", "sector=0,30,60,90")


def size_label(name: str) -> str:
    """What a perturbation's size is, for the figure's axis: the name of its factory's first
    parameter (``yaw``: degrees, ``window``: shift; a plugin's too)."""
    import inspect

    from ..catalog import PERTURBATIONS

    try:
        first = next(iter(inspect.signature(PERTURBATIONS.get(name)).parameters))
    except (StopIteration, TypeError, ValueError):
        return "size"
    return first.replace("_", " ")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", required=True, help="comma-separated method cards whose runs are stored")
    p.add_argument("--datasets", default="oxford", help="comma-separated evaluation sets (default oxford)")
    add_protocol_argument(p)
    add_profile_argument(p)
    add_overrides_argument(p, "the runs' --set overrides, as they were trained")
    p.add_argument("--perturb", action="append", default=[], metavar="NAME=SIZES",
                   help="a sweep, e.g. yaw=0,30,60,90 (repeat for several; default: "
                        + "; ".join(DEFAULT_SWEEPS) + ")")
    add_weights_argument(p, "METHOD=FILE", "curves of the weights in FILE (prbench import / export) for METHOD "
                                           "instead of its stored run; repeat for several methods")
    p.add_argument("--both", action="store_true", help="perturb the database as well as the queries")
    p.add_argument("--seed", type=int, default=0, help="the runs' training seed (default 0)")
    p.add_argument("--perturb-seed", type=int, default=0, help="the perturbations' seed (default 0)")
    add_data_arguments(p)


def parse_sweeps(items) -> list[tuple[str, list[float]]]:
    from ..catalog import PERTURBATIONS
    from ..errors import PrbenchError

    out = []
    for item in items:
        name, sep, sizes = str(item).partition("=")
        if not sep or not sizes:
            raise PrbenchError(f"--perturb {item!r} is not NAME=SIZES", hint="e.g. --perturb yaw=0,45,90")
        name = PERTURBATIONS.canonical(name.strip())
        try:
            values = [float(v) for v in sizes.split(",") if v.strip()]
        except ValueError:
            raise PrbenchError(f"--perturb {item!r}: the sizes must be numbers", hint="e.g. --perturb yaw=0,45,90") from None
        from ..data.perturb import perturbation

        for v in values:                # a size the perturbation refuses fails now, before any work
            try:
                perturbation(name, v)
            except (TypeError, ValueError) as e:
                raise PrbenchError(f"--perturb {item!r}: {name} refuses the size {v:g}: {e}",
                                   hint=f"prbench list perturbations says what each {name} size means") from None
        out.append((name, sorted(set(values))))
    return out


def augmentation(exp) -> str:
    r = exp.training_recipe()
    return "yaw U(-90°, 90°) per cloud" if r.rotation else "none"


def run(args: argparse.Namespace) -> int:
    from tabulate import tabulate
    from tqdm.auto import tqdm

    from ..atomic import atomic_write_text
    from ..catalog import METHODS
    from ..data.sources import dataset_names
    from ..errors import PrbenchError
    from ..experiment import experiment
    from ..intervals import difference, interval
    from ..robust import Point, resilience, robust_point
    from ..runner import Runner
    from ..store import code_version
    from ..tables import made_on

    methods = METHODS.resolve_list(args.methods)
    sweeps = parse_sweeps(args.perturb or DEFAULT_SWEEPS)
    prof = resolve_profile(args.profile, args.device)
    given = parse_weights(args.weights, methods)
    exps = [experiment(m, args.protocol, prof.name, args.overrides, weights=given[m]) if m in given else
            experiment(m, args.protocol, prof.name, args.overrides, seed=args.seed) for m in methods]
    store = open_store(args)
    threads = apply_threads(args.threads, prof, args.device)
    source = resolve_data(args, prof)
    datasets = dataset_names(args.datasets, synthetic=source.synthetic)
    runner = Runner(source, store, device=args.device, progress=not args.quiet, threads=threads)
    runs = {}
    for e in exps:
        if e.weights:                  # given weights: their run folder, evaluated, never trained
            runs[e] = runner.ensure_trained(e)
            continue
        plan = runner.plan(e)
        if plan.state != "reuse":
            raise PrbenchError(f"{e.describe()} has no finished run in {store.results_dir}: prbench robust trains "
                               f"nothing", hint=f"train it first: prbench run --methods {e.method} --protocol "
                                                f"{e.protocol} --profile {prof.name} (with the same data options)")
        runs[e] = plan.run
    points = [(e, d, Point(name, size, args.both, args.perturb_seed))
              for e in exps for d in datasets for name, sizes in sweeps for size in sizes]
    t0 = time.perf_counter()
    got = {}
    for e, d, pt in tqdm(points, desc="robust", unit="point", disable=args.quiet):
        got[(e, d, pt)] = robust_point(runner, runs[e], e, d, pt)
    seconds = time.perf_counter() - t0
    rows, summary, curves = [], [], []
    for e in exps:
        for d in datasets:
            clean = robust_point(runner, runs[e], e, d, Point(sweeps[0][0], 0.0, args.both, args.perturb_seed))
            for name, sizes in sweeps:
                perturbed = []
                for size in sizes:
                    m = got[(e, d, Point(name, size, args.both, args.perturb_seed))]
                    iv1, ivp = interval(m["outcomes"], "recall_at_1"), interval(m["outcomes"], "recall_at_1pct")
                    diff = difference(m["outcomes"], clean["outcomes"], "recall_at_1")
                    rows.append({"method": e.method, "run_id": runs[e].run_id, "dataset": d, "perturbation": name,
                                 "size": size, "side": "both" if args.both else "queries",
                                 "recall_at_1": round(m["recall_at_1"], 4), "low": round(iv1.low, 4),
                                 "high": round(iv1.high, 4), "recall_at_1pct": round(m["recall_at_1pct"], 4),
                                 "low_1pct": round(ivp.low, 4), "high_1pct": round(ivp.high, 4),
                                 "difference": round(diff.value, 4), "difference_low": round(diff.low, 4),
                                 "difference_high": round(diff.high, 4), "outside_noise": diff.outside_noise,
                                 "seconds": m.get("seconds"), "augmentation": augmentation(e)})
                    curves.append({"method": e.method, "dataset": d, "perturbation": name, "size": size,
                                   "recall": m["recall_at_1"], "low": iv1.low, "high": iv1.high})
                    if size != 0:
                        perturbed.append(m["recall_at_1"])
                mrr = resilience(clean["recall_at_1"], perturbed)
                summary.append([e.method, d, name, augmentation(e), f"{clean['recall_at_1']:.2f}",
                                "–" if mrr is None else f"{mrr:.1f}"])
    out = store.results_dir
    made = made_on(store, [(runs[e].run_id, e.protocol) for e in exps])
    caption = (f"*Profile `{prof.name}`, data: {source.describe()}, protocol `{args.protocol}`, training seed "
               f"{args.seed}, perturbation seed {args.perturb_seed}, {'queries and database' if args.both else 'queries'} "
               f"perturbed, code {code_version()}{f', runs made on {made}' if made else ''}; [low, high]: 95 % "
               f"bootstrap interval over the queries; Δ: the paired difference from the clean AR@1 (bold where "
               f"outside the noise).*")
    body = [[r["method"], r["dataset"], r["perturbation"], f"{r['size']:g}",
             f"{r['recall_at_1']:.2f} [{r['low']:.1f}, {r['high']:.1f}]",
             f"{r['recall_at_1pct']:.2f} [{r['low_1pct']:.1f}, {r['high_1pct']:.1f}]",
             ("**{:+.2f}**" if r["outside_noise"] else "{:+.2f}").format(r["difference"])] for r in rows]
    md = "\n".join(["### Robustness: recall under perturbed queries", "", caption, "",
                    tabulate(body, headers=["method", "dataset", "perturbation", "size", "AR@1", "AR@1%", "Δ AR@1"],
                             tablefmt="github", disable_numparse=True), "",
                    "Resilience (mRR: mean of perturbed / clean AR@1 over the non-zero sizes, %), with each "
                    "method's training augmentation:", "",
                    tabulate(summary, headers=["method", "dataset", "perturbation", "trained with", "clean AR@1",
                                               "mRR"], tablefmt="github", disable_numparse=True), ""])
    atomic_write_text(out / "robustness.md", md + "\n")
    write_csv(out / "robustness.csv", rows, list(rows[0]) if rows else [],
               {"profile": prof.name, "code_version": code_version()})
    _figure(curves, out / "figures" / "robustness.png", f"AR@1 under perturbed queries, profile {prof.name}")
    per = seconds / max(1, sum(1 for _, _, pt in points if pt.size != 0))
    print(f"wrote {out / 'robustness.md'}, .csv and figures/robustness.png "
          f"({len(points)} points, {seconds:.1f} s, {per:.2f} s a perturbed point computed or read)")
    return 0


def _figure(curves: list[dict], path, title: str) -> None:
    """AR@1 against the size, one panel per perturbation, one line per method, its bootstrap band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import pandas as pd
    import seaborn as sns

    from ..atomic import atomic_save

    df = pd.DataFrame(curves)
    methods = list(dict.fromkeys(df["method"]))
    palette = dict(zip(methods, sns.color_palette(n_colors=len(methods))))
    sns.set_theme(style="whitegrid", context="paper")
    g = sns.relplot(data=df, x="size", y="recall", hue="method", col="perturbation", row="dataset", kind="line",
                    marker="o", markersize=3, errorbar=None, palette=palette, height=2.6, aspect=1.1,
                    facet_kws={"sharex": False, "sharey": True})
    for (dataset, pert), ax in g.axes_dict.items():
        part = df[(df["dataset"] == dataset) & (df["perturbation"] == pert)]
        for m, rows in part.groupby("method"):
            rows = rows.sort_values("size")
            ax.fill_between(np.asarray(rows["size"]), rows["low"], rows["high"], color=palette[m], alpha=0.2,
                            linewidth=0)
    g.set(ylim=(0, 100))
    g.set_axis_labels("size", "AR@1 (%)")
    g.set_titles("{row_name}: {col_name}")          # the default's "dataset = ... | perturbation = ..." overlap
    for (dataset, pert), ax in g.axes_dict.items():
        ax.set_xlabel(size_label(pert))
    g.figure.suptitle(title, y=1.03, fontsize=9)
    atomic_save(path, lambda f: g.figure.savefig(f, format="png", dpi=130, bbox_inches="tight"))
    plt.close(g.figure)
