"""The figures of a results folder, drawn with seaborn: the recall@N curves of a table's runs with
their bootstrap bands (:func:`recall_curves_figure`) and the training curves of runs (:func:`training_curves_figure`,
the grid behind it :func:`training_curves_grid`). Each is written atomically beside its table."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def recall_curves_figure(curves: list[dict], path, title: str) -> None:
    """Recall@N for N = 1..25 per dataset, one line per method (the paper's Fig. 5), seaborn; a
    band around each line: the 95 % bootstrap interval over the queries
    (:func:`prbench.intervals.curve_band`) where every curve of the line brings its ``outcomes``,
    else the spread of its seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    import seaborn as sns

    from .atomic import atomic_save

    rows = [{"dataset": c["dataset"], "method": c["method"], "N": n + 1, "recall": r}
            for c in curves for n, r in enumerate(c["recall_at_n"])]
    df = pd.DataFrame(rows)
    methods = list(dict.fromkeys(c["method"] for c in curves))
    palette = dict(zip(methods, sns.color_palette(n_colors=len(methods))))
    bands = _bands(curves)
    sns.set_theme(style="whitegrid", context="paper")
    g = sns.relplot(data=df, x="N", y="recall", hue="method", col="dataset", kind="line", marker="o",
                    markersize=3, errorbar=None if bands else "sd", palette=palette, height=2.8, aspect=1.0,
                    facet_kws={"sharey": True})
    for (dataset, method), (low, high) in bands.items():
        ax = g.axes_dict.get(dataset)
        if ax is not None:
            ax.fill_between(np.arange(1, len(low) + 1), low, high, color=palette[method], alpha=0.2, linewidth=0)
    g.set(ylim=(0, 100))           # one scale for every panel: datasets compare at a glance
    g.set_axis_labels("N (top-N retrieved)", "average recall @N (%)")
    g.set_titles("{col_name}")
    g.figure.suptitle(title, y=1.04, fontsize=9)
    atomic_save(path, lambda f: g.figure.savefig(f, format="png", dpi=130, bbox_inches="tight"))
    plt.close(g.figure)


def _bands(curves: list[dict]) -> dict:
    """(dataset, method) -> the bootstrap band of its seeds' mean curve; empty unless every curve
    has its per-query outcomes."""
    from .intervals import curve_band

    if not curves or any(c.get("outcomes") is None for c in curves):
        return {}
    groups: dict = {}
    for c in curves:
        groups.setdefault((c["dataset"], c["method"]), []).append(c)
    return {k: curve_band([c["outcomes"] for c in cs], len(cs[0]["recall_at_n"])) for k, cs in groups.items()}


def training_curves_figure(histories: Sequence[tuple[str, dict]], path, title: str) -> None:
    """Training loss (mean of each block of steps) and validation loss (epoch ends) of each run,
    one panel per run (seaborn)."""
    from .atomic import atomic_save

    g = training_curves_grid(histories, title)
    if g is None:
        return
    import matplotlib.pyplot as plt

    atomic_save(path, lambda f: g.figure.savefig(f, format="png", dpi=110, bbox_inches="tight"))
    plt.close(g.figure)


def training_curves_grid(histories: Sequence[tuple[str, dict]], title: str):
    """The seaborn grid behind :func:`training_curves_figure` (None without any loss recorded):
    at most four panels a row and no more columns than runs, every point marked (a series of one
    point, a 36-step smoke run's curve, is a marker, not an invisible line) and the title wrapped
    to the grid's width (a long title had widened a one-panel figure to 70 % white space)."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd
    import seaborn as sns

    rows = []
    for label, h in histories:
        curve = h.get("curve") or []
        if curve:
            rows += [{"run": label, "step": c["step"], "loss": c["loss"], "series": "training"} for c in curve]
        else:  # runs from before the curve was recorded: the epoch means
            steps = 0
            for e in h.get("epochs", []):
                steps += int(e.get("steps") or 0)
                if e.get("train_loss") is not None:
                    rows.append({"run": label, "step": steps, "loss": e["train_loss"], "series": "training"})
        rows += [{"run": label, "step": v["step"], "loss": v["loss"], "series": "validation"}
                 for v in h.get("validation", []) if v.get("loss") is not None]
    if not rows:
        return None
    df = pd.DataFrame(rows)
    runs = df["run"].nunique()
    sns.set_theme(style="whitegrid", context="paper")
    series = [s for s in ("training", "validation") if (df["series"] == s).any()]
    palette = dict(zip(series, sns.color_palette(n_colors=len(series))))
    # legend=False and one figure legend drawn here: seaborn's add_legend renders the whole grid
    # twice to measure it (40 % of a 15-panel figure's time)
    g = sns.relplot(data=df, x="step", y="loss", hue="series", hue_order=series, palette=palette, col="run",
                    col_wrap=min(4, runs), kind="line", height=2.2 if runs > 1 else 3.0,
                    aspect=1.3 if runs > 1 else 1.6, facet_kws={"sharey": False, "sharex": False}, marker="o",
                    markersize=4, legend=False)
    from matplotlib.lines import Line2D

    g.figure.legend([Line2D([], [], color=palette[s], marker="o", markersize=4) for s in series], series,
                    title="series", loc="upper left", bbox_to_anchor=(1.0, 0.98), frameon=False, fontsize=7)
    g.set_axis_labels("optimiser step", "loss")
    g.set_titles("{col_name}", size=7)
    chars = max(30, int(g.figure.get_figwidth() * 14))     # about 14 characters an inch at 9 pt
    g.figure.suptitle("\n".join(textwrap.wrap(title, chars)), y=1.01, va="bottom", fontsize=9)
    return g
