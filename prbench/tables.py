"""Table specs -> cells -> runs -> Markdown, CSV and figures.

A table spec (``results/specs/<table>.yaml``, registry ``TABLES``) is data: the protocol, the
datasets, the metrics, the variants (a method card plus ``--set`` overrides, or ``reported_only``),
how they are laid out (``rows``/``columns`` over the axes ``dataset``, ``variant``, ``metric``), and
the paper's reported numbers with their source. A measured cell is never typed by hand: it comes
from a stored run, or the table shows ``–`` with the reason in a footnote.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .errors import CardError

METRIC_LABELS = {"recall_at_1pct": "AR@1%", "recall_at_1": "AR@1"}
AXES = ("dataset", "variant", "metric")
DATASET_LABELS = {"oxford": "Oxford", "university": "U.S.", "residential": "R.A.", "business": "B.D."}


@dataclass(frozen=True)
class Variant:
    label: str
    group: str | None = None
    method: str | None = None
    overrides: tuple[str, ...] = ()
    reported_only: bool = False

    @property
    def key(self) -> str:
        return f"{self.group} {self.label}" if self.group else self.label


@dataclass
class TableSpec:
    name: str
    title: str
    source: str
    protocol: str
    datasets: list[str]
    metrics: list[str]
    rows: list[str]
    columns: list[str]
    variants: list[Variant]
    reported: dict = field(default_factory=dict)
    row_label: str = ""
    #: the pairs of variant keys the table compares (a paired bootstrap each: prbench.comparisons);
    #: empty: each measured variant with the next one of its group
    comparisons: list[tuple[str, str]] = field(default_factory=list)

    def reported_value(self, variant: Variant, metric: str, dataset: str) -> float | None:
        block = self.reported.get(variant.key)
        if block is None:
            return None
        if len(self.metrics) == 1 and metric not in block:
            block = {metric: block}  # single-metric shorthand: {dataset: value}
        v = (block.get(metric) or {}).get(dataset)
        return None if v is None else float(v)

    def measured_variants(self) -> list[Variant]:
        return [v for v in self.variants if not v.reported_only]


def spec_from_card(data: dict) -> TableSpec:
    name = data.get("name", "?")

    def need(key: str) -> Any:
        if key not in data:
            raise CardError(f"table spec {name!r} has no {key!r}")
        return data[key]

    variants = []
    for i, v in enumerate(need("variants")):
        if not isinstance(v, dict) or "label" not in v:
            raise CardError(f"table spec {name!r}: variant {i} needs a label")
        if not v.get("reported_only") and not v.get("method"):
            raise CardError(f"table spec {name!r}: variant {v['label']!r} needs a method or reported_only: true")
        sets = v.get("set") or []
        variants.append(Variant(str(v["label"]), v.get("group"), v.get("method"), tuple(sets),
                                bool(v.get("reported_only", False))))
    rows, cols = list(need("rows")), list(need("columns"))
    for axis in rows + cols:
        if axis not in AXES:
            raise CardError(f"table spec {name!r}: unknown axis {axis!r} (valid: {', '.join(AXES)})")
    keys = {v.key for v in variants if not v.reported_only}
    pairs = []
    for pair in data.get("comparisons") or []:
        if not (isinstance(pair, (list, tuple)) and len(pair) == 2 and all(str(k) in keys for k in pair)):
            raise CardError(f"table spec {name!r}: comparison {pair!r} must be two measured variants "
                            f"(of {', '.join(sorted(keys))})")
        pairs.append((str(pair[0]), str(pair[1])))
    return TableSpec(name, data.get("title", name), data.get("source", ""), need("protocol"),
                     list(need("datasets")), list(need("metrics")), rows, cols, variants,
                     data.get("reported") or {},
                     data.get("row_label") or " / ".join(a.capitalize() for a in rows), pairs)


def load_spec(name: str) -> TableSpec:
    from .catalog import load_card

    return spec_from_card(load_card("tables", name).data)


# -- measured values ------------------------------------------------------------------------------

@dataclass
class Measured:
    """One measured cell: values over seeds, the runs they came from, and each run's per-query
    outcomes (:class:`prbench.outcomes.QueryOutcomes`, None where a run keeps none)."""

    values: list[float]
    run_ids: list[str]
    outcomes: list = field(default_factory=list)
    metric: str = ""

    def interval(self):
        """The 95 % bootstrap interval over the queries (:func:`prbench.intervals.interval`), or
        None where a seed's outcomes are missing."""
        if not self.outcomes or any(o is None for o in self.outcomes):
            return None
        from .intervals import interval

        return interval(self.outcomes, self.metric)

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))

    @property
    def std(self) -> float:
        return float(np.std(self.values, ddof=1)) if len(self.values) > 1 else 0.0


#: lookup(variant, dataset) -> {metric: Measured} or a string saying why there is none
Lookup = Callable[[Variant, str], "dict[str, Measured] | str"]


@dataclass
class Cell:
    variant: Variant
    dataset: str
    metric: str
    measured: Measured | None
    reported: float | None
    missing_reason: str | None = None


def collect(spec: TableSpec, lookup: Lookup) -> list[Cell]:
    cells = []
    for v in spec.variants:
        for d in spec.datasets:
            got: Any = "reported only: not implemented in prbench" if v.reported_only else lookup(v, d)
            for m in spec.metrics:
                rep = spec.reported_value(v, m, d)
                if isinstance(got, dict) and m in got:
                    cells.append(Cell(v, d, m, got[m], rep))
                else:
                    reason = got if isinstance(got, str) else f"metric {m} not stored"
                    cells.append(Cell(v, d, m, None, rep, reason))
    return cells


def _fmt(x: float | None, decimals: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{decimals}f}"


def _axis_value(cell: Cell, axis: str) -> str:
    if axis == "dataset":
        return DATASET_LABELS.get(cell.dataset, cell.dataset)
    if axis == "metric":
        return METRIC_LABELS.get(cell.metric, cell.metric)
    return cell.variant.key


def _order(spec: TableSpec, axis: str) -> list[str]:
    if axis == "dataset":
        return [DATASET_LABELS.get(d, d) for d in spec.datasets]
    if axis == "metric":
        return [METRIC_LABELS.get(m, m) for m in spec.metrics]
    return [v.key for v in spec.variants]


def render(spec: TableSpec, cells: list[Cell], caption: str, decimals: int = 2,
           show_reported: bool = True, after: str = "") -> tuple[str, list[dict]]:
    """Markdown (measured and paper side by side, best per comparison in bold; each measured value
    with its 95 % bootstrap interval over the queries in brackets; ``after``, e.g. the paired
    comparisons of :mod:`prbench.comparisons`, below the table) and CSV rows."""
    import itertools

    from tabulate import tabulate

    index = {(tuple(_axis_value(c, a) for a in spec.rows), tuple(_axis_value(c, a) for a in spec.columns)): c
             for c in cells}
    row_keys = list(itertools.product(*[_order(spec, a) for a in spec.rows]))
    col_keys = list(itertools.product(*[_order(spec, a) for a in spec.columns]))

    # bold: best along the variant axis within each (dataset, metric, group), measured and paper apart
    best: dict[tuple, dict[str, float]] = {}
    for c in cells:
        k = (c.dataset, c.metric, c.variant.group)
        for kind, val in (("measured", c.measured.mean if c.measured else None), ("paper", c.reported)):
            if val is not None:
                best.setdefault(k, {})
                best[k][kind] = max(best[k].get(kind, -math.inf), val)

    footnotes: dict[str, int] = {}

    def note(reason: str) -> str:
        if reason not in footnotes:
            footnotes[reason] = len(footnotes) + 1
        return f"–[{footnotes[reason]}]"

    headers = [spec.row_label]
    for ck in col_keys:
        label = " ".join(ck)
        headers.append(f"{label} measured")
        if show_reported:
            headers.append(f"{label} paper")
    body = []
    csv_rows = []
    for rk in row_keys:
        line = [" ".join(rk)]
        for ck in col_keys:
            c = index.get((rk, ck))
            if c is None:
                line += ["", ""] if show_reported else [""]
                continue
            k = (c.dataset, c.metric, c.variant.group)
            iv = c.measured.interval() if c.measured is not None else None
            if c.measured is not None:
                txt = _fmt(c.measured.mean, decimals)
                if len(c.measured.values) > 1:
                    txt += f" ± {_fmt(c.measured.std, decimals)}"
                if math.isclose(c.measured.mean, best[k].get("measured", math.nan)):
                    txt = f"**{txt}**"
                if iv is not None:   # the ends as the CSV has them (rounded to 4 places), then shown
                    txt += f" [{_fmt(round(iv.low, 4), decimals - 1)}, {_fmt(round(iv.high, 4), decimals - 1)}]"
            else:
                txt = note(c.missing_reason or "no stored run")
            line.append(txt)
            if show_reported:
                rep = _fmt(c.reported, decimals)
                if c.reported is not None and math.isclose(c.reported, best[k].get("paper", math.nan)):
                    rep = f"**{rep}**"
                line.append(rep)
            csv_rows.append({
                "table": spec.name, "protocol": spec.protocol, "variant": c.variant.key,
                "method": c.variant.method or "", "overrides": ";".join(c.variant.overrides),
                "dataset": c.dataset, "metric": c.metric,
                "measured": None if c.measured is None else round(c.measured.mean, 4),
                "measured_std": None if c.measured is None else round(c.measured.std, 4),
                "low": None if iv is None else round(iv.low, 4),
                "high": None if iv is None else round(iv.high, 4),
                "seeds": 0 if c.measured is None else len(c.measured.values),
                "reported": c.reported,
                "run_ids": "" if c.measured is None else ";".join(c.measured.run_ids),
                "missing": c.missing_reason or "",
            })
        body.append(line)
    md = [f"### {spec.title}", "", caption, "",
          tabulate(body, headers=headers, tablefmt="github", disable_numparse=True), ""]
    if footnotes:
        md += [f"[{i}] {reason}" for reason, i in footnotes.items()] + [""]
    md.append(f"Paper values: {spec.source}. **Bold**: the best measured and the best paper value "
              f"of each comparison. [low, high]: the 95 % bootstrap interval of the measured value over "
              f"the evaluation's queries (prbench/intervals.py); ± the spread of the seeds.")
    if after:
        md += ["", after]
    return "\n".join(md) + "\n", csv_rows


def caption_for(spec: TableSpec, *, profile: str, data: str, seeds: Iterable[int], code: str,
                made_on: str | None = None) -> str:
    """``made_on``: :func:`made_on` of the table's runs (the numeric platform of its numbers)."""
    seeds = list(seeds)
    return (f"*Measured: protocol `{spec.protocol}`, profile `{profile}`, data: {data}, "
            f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''} ({', '.join(map(str, seeds))}), "
            f"code {code}{f', made on {made_on}' if made_on else ''}. "
            f"Paper: the published numbers (real data, paper setting).*")


def made_on(store, runs: Iterable[tuple[str, str]]) -> str:
    """How the stored runs ``(run id, protocol)`` computed, in words (each distinct execution of
    their identities with its count): the numeric platform a table's numbers were made on."""
    from collections import Counter

    from .provenance import describe_run_execution

    seen: Counter = Counter()
    for rid, protocol in runs:
        run = store.find(rid, protocol)
        if run is not None:
            seen[describe_run_execution(run)] += 1
    if not seen:
        return ""
    if len(seen) == 1:
        return next(iter(seen))
    return "; ".join(f"{d} ({n} run{'s' if n != 1 else ''})" for d, n in seen.most_common())


# -- from specs to runs ---------------------------------------------------------------------------

def experiments(spec: TableSpec, profile: str, seeds: Sequence[int],
                overrides: Sequence[str] = (), weights: dict | None = None) -> dict[Variant, list]:
    """The experiments (one per seed) behind each measured variant of a table; ``overrides``
    (``--set``) apply to every cell after the variant's own. ``weights``: {(method, protocol or
    None): weights file}: a variant that is the method as published (no overrides of its own) is
    then evaluated with those weights instead of trained (one experiment, no seeds)."""
    from .catalog import METHODS
    from .experiment import experiment

    out: dict[Variant, list] = {}
    for v in spec.measured_variants():
        given = weights_for(weights, METHODS.canonical(v.method), spec.protocol) if not v.overrides else None
        if given is not None:
            out[v] = [experiment(v.method, spec.protocol, profile, list(overrides), weights=given)]
        else:
            out[v] = [experiment(v.method, spec.protocol, profile, [*v.overrides, *overrides], seed=s)
                      for s in seeds]
    return out


def weights_for(weights: dict | None, method: str, protocol: str) -> str | None:
    """The weights file ``--weights`` gives ``method`` under ``protocol`` (``METHOD@PROTOCOL`` over
    ``METHOD``), or None."""
    if not weights:
        return None
    return weights.get((method, protocol), weights.get((method, None)))


def weights_notes(variant_experiments: dict[Variant, list]) -> list[str]:
    """One line per cell row that given weights fill: variant, file, where the weights came from."""
    return [f"{v.key}: given weights {Path(e.weights).name} ({e.weights_source}, sha256 "
            f"{e.weights_sha256[:12]}), evaluated, not trained"
            for v, exps in variant_experiments.items() for e in exps if e.weights]


def measured_lookup(variant_experiments: dict[Variant, list], metrics: dict, dataset_map: dict[str, str]) -> Lookup:
    """``metrics[(experiment, dataset)]`` is a stored metrics dict, or a string saying why not."""

    def lookup(variant: Variant, dataset: str):
        stored = dataset_map.get(dataset, dataset)
        values: dict[str, Measured] = {}
        for exp in variant_experiments.get(variant, []):
            got = metrics.get((exp, stored))
            if got is None or isinstance(got, str):
                return got or f"no stored run for {exp.describe()}"
            for m in ("recall_at_1pct", "recall_at_1"):
                values.setdefault(m, Measured([], [], metric=m))
                values[m].values.append(float(got[m]))
                values[m].run_ids.append(got.get("run_id", ""))
                values[m].outcomes.append(got.get("outcomes"))
        return values or "no stored run"

    return lookup


# -- what training adds ---------------------------------------------------------------------------

LEARNING_COLUMNS = ["method", "variant", "overrides", "protocol", "dataset", "profile", "seed",
                    "chance_recall_at_1", "untrained_recall_at_1", "untrained_bn_recall_at_1",
                    "trained_recall_at_1", "gain_recall_at_1", "gain_low", "gain_high", "gain_outside_noise",
                    "untrained_recall_at_1pct", "trained_recall_at_1pct", "steps", "run_id"]


def learning_row(label: str, exp, dataset: str, trained: dict, untrained: dict, run_id: str,
                 steps: int | None, gain=None) -> dict:
    """One row of the learning table: a run's trained metrics beside its untrained network's;
    ``gain``: trained minus untrained AR@1 as a paired bootstrap on the same queries
    (:class:`prbench.intervals.Difference`), where both networks' per-query outcomes are stored."""
    t1, u1 = float(trained["recall_at_1"]), float(untrained["recall_at_1"])
    bn = (untrained.get("data_statistics") or {}).get("recall_at_1")
    return {
        "method": exp.method, "variant": label, "overrides": ";".join(exp.overrides),
        "protocol": exp.protocol, "dataset": dataset, "profile": exp.profile, "seed": exp.seed,
        "chance_recall_at_1": round(float(trained.get("chance_recall_at_1", float("nan"))), 2),
        "untrained_recall_at_1": round(u1, 2),
        "untrained_bn_recall_at_1": None if bn is None else round(float(bn), 2),
        "trained_recall_at_1": round(t1, 2),
        "gain_recall_at_1": round(t1 - u1, 2),
        "gain_low": None if gain is None else round(gain.low, 2),
        "gain_high": None if gain is None else round(gain.high, 2),
        "gain_outside_noise": None if gain is None else gain.outside_noise,
        "untrained_recall_at_1pct": round(float(untrained["recall_at_1pct"]), 2),
        "trained_recall_at_1pct": round(float(trained["recall_at_1pct"]), 2),
        "steps": steps, "run_id": run_id,
    }


def render_learning(rows: Sequence[dict], caption: str) -> str:
    """Markdown of the learning table (one line per run and evaluation set)."""
    from tabulate import tabulate

    body = []
    for r in rows:
        chance = r["chance_recall_at_1"]
        times = r["trained_recall_at_1"] / chance if chance and chance > 0 else math.nan
        body.append([r["variant"], r["protocol"], DATASET_LABELS.get(r["dataset"], r["dataset"]),
                     _fmt(chance), _fmt(r["untrained_recall_at_1"]), _fmt(r["untrained_bn_recall_at_1"]),
                     _fmt(r["trained_recall_at_1"]),
                     f"{r['gain_recall_at_1']:+.2f}" + ("" if r.get("gain_low") is None else
                                                        f" [{r['gain_low']:+.1f}, {r['gain_high']:+.1f}]"),
                     _fmt(times, 1) + "x", str(r["steps"] or "–"),
                     f"`{r['run_id']}`"])
    headers = ["Run", "Protocol", "Dataset", "chance AR@1", "untrained AR@1",
               "untrained, data BN AR@1", "trained AR@1", "gain", "trained / chance", "steps", "run"]
    return "\n".join([
        "### What training adds: each run's network before and after training", "", caption, "",
        tabulate(body, headers=headers, tablefmt="github", disable_numparse=True), "",
        "*Untrained*: the network the run starts from (the same seed, weights and batch-norm running "
        "statistics, no step taken), evaluated as the trained one is; its running statistics are the "
        "initial 0 and 1, so every batch norm is an identity. *Untrained, data BN*: the same weights "
        "with the batch norms' statistics averaged over 20 training batches, the network the first "
        "training step sees (batch statistics). *Gain*: trained minus untrained. *Chance*: the expected AR@1 of "
        "descriptors that carry no information (a random ranking of each database run, the same "
        "skipped queries). [low, high] after the gain: its 95 % paired bootstrap interval over the "
        "queries (prbench/intervals.py). The training curve of every run: `figures/training_curves.png`.", ""])


# -- the summary that prbench run prints ---------------------------------------------------------

@dataclass
class Row:
    """One method (over seeds) in the printed summary."""

    label: str
    per_dataset: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # (AR@1%, AR@1)


def summary_table(rows: Sequence[Row], datasets: Sequence[str]) -> str:
    """AR@1% and AR@1 per dataset and their mean; mean ± std over seeds where there are several."""
    from tabulate import tabulate

    def fmt(vals: list[float]) -> str:
        if not vals:
            return "–"
        if len(vals) == 1:
            return f"{vals[0]:.2f}"
        return f"{np.mean(vals):.2f} ± {np.std(vals, ddof=1):.2f}"

    headers = ["method"]
    for d in datasets:
        headers += [f"{d} AR@1%", f"{d} AR@1"]
    headers += ["mean AR@1%", "mean AR@1"]
    body = []
    for r in rows:
        line = [r.label]
        seeds = max((len(v) for v in r.per_dataset.values()), default=0)
        for d in datasets:
            vals = r.per_dataset.get(d, [])
            line += [fmt([a for a, _ in vals]), fmt([b for _, b in vals])]
        # the mean over datasets, per seed, then over seeds
        means1p, means1 = [], []
        for s in range(seeds):
            got = [r.per_dataset[d][s] for d in datasets if len(r.per_dataset.get(d, [])) > s]
            if len(got) == len(datasets):
                means1p.append(float(np.mean([a for a, _ in got])))
                means1.append(float(np.mean([b for _, b in got])))
        line += [fmt(means1p), fmt(means1)]
        body.append(line)
    return tabulate(body, headers=headers, tablefmt="github", disable_numparse=True)
