"""The comparisons a table makes, each a paired bootstrap on the same queries: is a difference
(a method against another, S or OE on and off, one loss against the other, a margin or dimension
against the next) outside the noise of the evaluation?

Which pairs: the spec's ``comparisons:`` (pairs of variant keys, the first minus the second), else
each measured variant against the next one of its group, in the table's order (neighbouring
margins and dimensions, the two losses). Per pair, dataset and metric: the difference of the
measured values, its 95 % paired interval and p-value (:func:`prbench.intervals.difference`), in
``<table>.comparisons.csv`` and in a list under the Markdown table.
"""

from __future__ import annotations

from typing import Sequence

from .tables import METRIC_LABELS, DATASET_LABELS, Cell, TableSpec

__all__ = ["pairs_of", "compare", "comparisons_markdown", "COLUMNS"]

COLUMNS = ["table", "dataset", "metric", "a", "b", "a_value", "b_value", "difference", "low", "high", "p",
           "outside_noise", "seeds", "missing"]


def pairs_of(spec: TableSpec) -> list[tuple[str, str]]:
    """The variant pairs ``spec`` compares (see the module docstring)."""
    if spec.comparisons:
        return list(spec.comparisons)
    measured = spec.measured_variants()
    return [(a.key, b.key) for a, b in zip(measured, measured[1:]) if a.group == b.group]


def compare(spec: TableSpec, cells: Sequence[Cell]) -> list[dict]:
    """One row per compared pair, dataset and metric (COLUMNS); a pair whose cells lack per-query
    outcomes says why in ``missing``."""
    from .intervals import difference

    by = {(c.variant.key, c.dataset, c.metric): c for c in cells}
    rows = []
    for a, b in pairs_of(spec):
        for d in spec.datasets:
            for m in spec.metrics:
                ca, cb = by.get((a, d, m)), by.get((b, d, m))
                row = {"table": spec.name, "dataset": d, "metric": m, "a": a, "b": b}
                if ca is None or cb is None or ca.measured is None or cb.measured is None:
                    rows.append({**row, "missing": "a cell has no stored run"})
                    continue
                row.update(a_value=round(ca.measured.mean, 4), b_value=round(cb.measured.mean, 4),
                           seeds=min(len(ca.measured.values), len(cb.measured.values)))
                oa, ob = ca.measured.outcomes, cb.measured.outcomes
                if not oa or not ob or any(o is None for o in [*oa, *ob]):
                    rows.append({**row, "missing": "a run keeps no per-query outcomes"})
                    continue
                if not oa[0].same_queries(ob[0]):
                    rows.append({**row, "missing": "the two cells were evaluated on different queries"})
                    continue
                diff = difference(oa, ob, m)
                rows.append({**row, "difference": round(ca.measured.mean - cb.measured.mean, 4),
                             "low": round(diff.low, 4), "high": round(diff.high, 4), "p": round(diff.p, 4),
                             "outside_noise": diff.outside_noise, "missing": ""})
    return [{k: r.get(k) for k in COLUMNS} for r in rows]


def comparisons_markdown(rows: Sequence[dict], decimals: int = 2) -> str:
    """The comparisons as a Markdown list, one line per pair, dataset and metric."""
    out = ["Paired comparisons (bootstrap over the same queries, 95 %; `outside the noise` where "
           "the interval of the difference excludes 0):", ""]
    for r in rows:
        what = f"{r['a']} − {r['b']}, {DATASET_LABELS.get(r['dataset'], r['dataset'])} " \
               f"{METRIC_LABELS.get(r['metric'], r['metric'])}"
        if r.get("difference") is None:
            out.append(f"- {what}: – ({r.get('missing') or 'not measured'})")
            continue
        verdict = "**outside the noise**" if r["outside_noise"] else "within the noise"
        out.append(f"- {what}: {r['difference']:+.{decimals}f} [{r['low']:+.{decimals - 1}f}, "
                   f"{r['high']:+.{decimals - 1}f}], p = {r['p']:.3f}, {verdict}")
    return "\n".join(out) + "\n"
