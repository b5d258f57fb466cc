"""Regression check of recall numbers: fixed, seeded cells measured against a stored reference.

A *cell* is a set of numbers that must not drop:

* ``<method>/<dataset>``: every registered method (built-in and plugin) trained at a profile
  (``regress`` for CI) with seed 0 on the synthetic benchmark's baseline protocol, measured by AR@1%
  and AR@1 on one set (``synth-oxford``) and by ``fit_recall_at_1``, AR@1 over the training runs'
  own places (:func:`prbench.data.build.training_places_set`). The fit is what makes the check see
  training: at a CI budget the test-set recall of the batch-normalised backbones (PointOE,
  PointNet++) does not move when their loss is broken, their fit does (tests/test_regress.py).
  The runs go through the run store, so a second check reuses them;
* ``released/<model>/business``: the evaluator on the descriptors released by the PointNetVLAD,
  PCAN, LPD-Net and MinkLoc3D authors (``tests/data/released-descriptors`` of a checkout), when that folder is
  present; these pin the evaluator to outside numbers.

The reference is a CSV (``results/reference/<profile>.csv``). :func:`compare` classifies each
cell: ``ok``, ``improved`` (reported, not a failure), ``REGRESSED`` (a metric dropped by more than
the tolerance), ``MISSING`` (in the reference, not measured, and no reason to skip it), ``new``
(measured, not in the reference), or ``skipped`` (a plugin method that is not installed, or the
released descriptors that are not on this machine).
"""

from __future__ import annotations

import csv
import io
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from .errors import PrbenchError

log = logging.getLogger("prbench.regress")

#: AR points a cell may drop before the check fails, measured on the 2-core CI-like machine.
#: Repeated one-thread runs are bit-identical. An innocent change of the float summation order
#: (two intra-op threads instead of one) moved the test-set cells by -9.4 to +22.6 points at the
#: old smoke profile (issue 7) and by -11.0 to +19.2 at the regress profile, the fit cells by
#: -6.1 to +7.8 (issue 11, 7 cells); another dropout stream (the RNG draws of a loader) moved
#: PCAN's fit by 10.3 (82.2 against 92.4), the one innocent change measured that reaches the
#: tolerance; a sign-swapped loss drops every built-in method's fit by
#: 26 to 58 points (tests/test_regress.py). The tolerance sits above what float order does to the
#: fit and below what a broken training does; the test-set cells are why the check pins one thread.
DEFAULT_TOLERANCE = 10.0
METRICS = ("recall_at_1pct", "recall_at_1", "fit_recall_at_1")
COLUMNS = ["cell", "kind", "method", "dataset", "protocol", "profile", "seed", "source",
           "recall_at_1pct", "recall_at_1", "fit_recall_at_1", "run_id", "code_version"]
#: the evaluation set of the method cells (one per method, the baseline protocol's main set)
DATASET = "oxford"
RELEASED_MODELS = ("pointnetvlad", "pcan", "lpd", "minkloc")


@dataclass
class Cell:
    cell: str
    kind: str                      # "method" | "released"
    method: str = ""
    dataset: str = ""
    protocol: str = ""
    profile: str = ""
    seed: int = 0
    source: str = "built-in"
    recall_at_1pct: float | None = None
    recall_at_1: float | None = None
    run_id: str = ""
    code_version: str = ""
    #: AR@1 on the places the cell's network was trained on (a method cell; None for released)
    fit_recall_at_1: float | None = None

    def row(self) -> dict:
        d = {c: getattr(self, c) for c in COLUMNS}
        for m in METRICS:
            d[m] = "" if d[m] is None else f"{d[m]:.2f}"
        return d


@dataclass
class Outcome:
    cell: str
    status: str                     # ok | improved | REGRESSED | MISSING | new | skipped
    reference: Cell | None
    measured: Cell | None
    reason: str = ""
    diffs: dict = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        return self.status in ("REGRESSED", "MISSING")


def read_reference(path: str | os.PathLike) -> dict[str, Cell]:
    """The cells of a reference CSV; a clear error for a file that is not one."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PrbenchError(f"no regression reference at {path}",
                           hint="record one with prbench regress --update (it measures every cell)") from None
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in ("cell", "recall_at_1pct", "recall_at_1") if c not in (reader.fieldnames or [])]
    if missing:
        raise PrbenchError(f"{path} is not a regression reference: no column {', '.join(missing)}",
                           hint="regenerate it with prbench regress --update")
    cells: dict[str, Cell] = {}
    for line, row in enumerate(reader, start=2):
        try:
            values = {m: (float(row[m]) if row.get(m) not in (None, "") else None) for m in METRICS}
            seed = int(row.get("seed") or 0)
        except ValueError as e:
            raise PrbenchError(f"{path}, line {line}: {e}", hint="regenerate it with prbench regress --update") from None
        cells[row["cell"]] = Cell(row["cell"], row.get("kind") or "method", row.get("method", ""),
                                  row.get("dataset", ""), row.get("protocol", ""), row.get("profile", ""), seed,
                                  row.get("source") or "built-in", values["recall_at_1pct"], values["recall_at_1"],
                                  row.get("run_id", ""), row.get("code_version", ""), values["fit_recall_at_1"])
    return cells


def write_reference(path: str | os.PathLike, cells: Iterable[Cell]) -> None:
    from .atomic import atomic_write_text

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for c in sorted(cells, key=lambda c: (c.kind != "method", c.cell)):
        w.writerow(c.row())
    atomic_write_text(Path(path), buf.getvalue())


def compare(reference: Mapping[str, Cell], measured: Mapping[str, Cell], skipped: Mapping[str, str],
            tolerance: float) -> list[Outcome]:
    """Each cell's outcome; ``skipped`` maps a cell that could not be measured here to why."""
    out = []
    for name in sorted(set(reference) | set(measured), key=lambda n: (n.startswith("released/"), n)):
        ref, got = reference.get(name), measured.get(name)
        if got is None:
            if name in skipped:
                out.append(Outcome(name, "skipped", ref, None, skipped[name]))
            else:
                out.append(Outcome(name, "MISSING", ref, None, "in the reference but not measured"))
            continue
        if ref is None:
            out.append(Outcome(name, "new", None, got, "not in the reference (prbench regress --update records it)"))
            continue
        diffs = {m: getattr(got, m) - getattr(ref, m) for m in METRICS
                 if getattr(got, m) is not None and getattr(ref, m) is not None}
        dropped = [m for m, d in diffs.items() if d < -tolerance - 1e-9]
        if dropped:
            status, reason = "REGRESSED", ", ".join(f"{_label(m)} {diffs[m]:+.2f}" for m in dropped)
        elif any(d > tolerance + 1e-9 for d in diffs.values()):
            status, reason = "improved", "above the reference by more than the tolerance"
        else:
            status, reason = "ok", ""
        out.append(Outcome(name, status, ref, got, reason, diffs))
    return out


def _label(metric: str) -> str:
    return {"recall_at_1pct": "AR@1%", "recall_at_1": "AR@1", "fit_recall_at_1": "fit AR@1"}[metric]


def format_outcomes(outcomes: Sequence[Outcome], tolerance: float) -> str:
    from tabulate import tabulate

    def v(c: Cell | None, m: str) -> str:
        return "–" if c is None or getattr(c, m) is None else f"{getattr(c, m):.2f}"

    rows = []
    for o in outcomes:
        line = [o.cell]
        for m in METRICS:
            d = o.diffs.get(m)
            line += [v(o.reference, m), v(o.measured, m), "–" if d is None else f"{d:+.2f}"]
        line += [o.status, o.reason]
        rows.append(line)
    headers = ["cell", "ref AR@1%", "AR@1%", "Δ", "ref AR@1", "AR@1", "Δ", "ref fit AR@1", "fit AR@1", "Δ",
               "status", f"note (tolerance {tolerance:g} points)"]
    return tabulate(rows, headers=headers, tablefmt="github", disable_numparse=True)


def released_dir(explicit: str | os.PathLike | None = None) -> Path | None:
    """The folder of released descriptors: ``explicit``, the checkout's own copy
    (``tests/data/released-descriptors``), ``$PRBENCH_SHARED/data/released-descriptors`` or
    ``<checkout>/../shared/data/released-descriptors``; None when none holds them (an installed
    wheel carries no test data)."""
    from .paths import checkout_root

    if explicit is not None:
        p = Path(explicit)
        if not (p / "business_evaluation_query.pickle").is_file():
            raise PrbenchError(f"{p} holds no business_evaluation_query.pickle",
                               hint="point --released at tests/data/released-descriptors of a prbench checkout")
        return p
    candidates = []
    root = checkout_root()
    if root is not None:
        candidates.append(root / "tests" / "data" / "released-descriptors")
    if os.environ.get("PRBENCH_SHARED"):
        candidates.append(Path(os.environ["PRBENCH_SHARED"]) / "data" / "released-descriptors")
    if root is not None:
        candidates.append(root.parent / "shared" / "data" / "released-descriptors")
    return next((c for c in candidates if (c / "business_evaluation_query.pickle").is_file()), None)


def released_cells(folder: Path) -> dict[str, Cell]:
    """The evaluator on each released model's Business District descriptors.

    These are the authors' Python pickles: read only from the folder named (or the project's own
    shared data folder), never from a path found elsewhere."""
    import pickle

    from .evaluate import average_recall
    from .store import code_version

    def load(p: Path):
        with open(p, "rb") as f:
            return pickle.load(f)

    query_sets = load(folder / "business_evaluation_query.pickle")
    cells = {}
    for model in RELEASED_MODELS:
        d = folder / model
        if not (d / "business_dataset_vectors.pickle").is_file():
            continue
        r = average_recall(load(d / "business_dataset_vectors.pickle"), load(d / "business_query_vectors.pickle"),
                           query_sets)
        name = f"released/{model}/business"
        cells[name] = Cell(name, "released", model, "business", "released descriptors", "", 0, "released",
                           round(float(r.recall_at_1pct), 2), round(float(r.recall_at_1), 2), "", code_version())
    return cells


def method_source(method: str) -> str:
    """``built-in`` for a card of prbench's own folders, else where the plugin registered it."""
    from .catalog import METHODS
    from .paths import card_dirs

    src = METHODS.entry(method).source
    own = {str(p) for p in card_dirs("methods")}
    return "built-in" if src in own or src == "built-in" else src
