"""Regression check of recall numbers: fixed, seeded cells measured against a stored reference.

A *cell* is a set of numbers that must not drop:

* ``<method>/<dataset>``: every registered method (built-in and plugin) trained at a profile
  (``regress`` for CI) with seed 0 on the synthetic benchmark's baseline protocol, measured by AR@1%
  and AR@1 on one set (``synth-oxford``) and by ``fit_recall_at_1``, AR@1 over the training runs'
  own places (:func:`prbench.data.build.training_places_set`). The fit is what makes the check see
  training: at a CI budget the test-set recall of the batch-normalised backbones (PointOE,
  PointNet++) does not move when their loss is broken, their fit does (tests/test_regress.py).
  Beside them each cell records the untrained network's fit and the *loss ratio*
  (:mod:`prbench.train.objective`: a fixed loss on fixed training tuples after training over
  before), which fails a training that does not train or trains backwards on every numeric
  platform, and its numeric platform (:func:`platform_key`): on the reference's own platform a cell
  must be exact, on another within the tolerances measured across platforms.
  The runs go through the run store, so a second check reuses them;
* ``released/<model>/business``: the evaluator on the descriptors released by the PointNetVLAD,
  PCAN, LPD-Net and MinkLoc3D authors (``tests/data/released-descriptors`` of a checkout), when that folder is
  present; these pin the evaluator to outside numbers.

The reference is a CSV (``results/reference/<profile>.csv``). :func:`compare` classifies each
cell: ``ok``, ``improved`` (reported, not a failure), ``NOT TRAINED`` (the loss ratio above
:data:`MAX_OBJECTIVE_RATIO`), ``MOVED`` (the reference's platform, other numbers), ``REGRESSED``
(another platform, a metric dropped by more than its tolerance), ``MISSING`` (in the reference, not measured, and no reason to skip it), ``new``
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

#: AR points a cell may drop below its reference, per metric, before the check fails, when the
#: reference was made on another numeric platform: 1.5x the largest difference measured between
#: two cells of one method for unchanged code (numerics 2), over four simulated platforms at seed
#: 0 and seeds 1 and 2 on two of them (results/README.md, "Numbers that hold on every machine";
#: results/reference/numeric-spread.csv): 25.75 points of test-set AR@1 (pn_vlad: 58.48 under
#: MKL COMPATIBLE + ATen default, 84.23 native seed 1) and 36.27 of fit (pn_vlad_oe: 39.61 native
#: seed 1, 75.88 portable seed 2). A platform moves a cell as much as another seed does: the
#: few-hundred-step runs on the smoke tree's 17-submap databases are that sensitive to the
#: kernels' last bits, so across platforms these catch a collapse, not a few points; what catches
#: a training that does not train is the loss ratio, on every platform. On the reference's own
#: platform no tolerance applies: unchanged code reproduces every cell to the last digit, and a
#: cell that moves fails (MOVED).
DEFAULT_TOLERANCES = {"recall_at_1pct": 39.0, "recall_at_1": 39.0, "fit_recall_at_1": 55.0}
#: one number for the --tolerance option's help
DEFAULT_TOLERANCE = DEFAULT_TOLERANCES["fit_recall_at_1"]
#: the largest ratio of the fixed tuples' loss after training to before
#: (:mod:`prbench.train.objective`) of a network that trained. A constant loss (weights that never
#: move) gives exactly 1 and a sign-swapped one more than 1 on every platform measured; the 72
#: working trainings measured (numerics 2: nine methods, four platforms, three seeds) were 0.17 to
#: 0.77 (pcan, native seed 2), after pnpp_vlad's regress budget was doubled (at 192 steps its
#: ratio was 0.89-0.97 with the authors' Adam, the bar itself; methods/pnpp_vlad.yaml).
#: Independent of the reference and of the platform: it is measured against the same network
#: untrained, on the same machine.
MAX_OBJECTIVE_RATIO = 0.97
METRICS = ("recall_at_1pct", "recall_at_1", "fit_recall_at_1")
COLUMNS = ["cell", "kind", "method", "dataset", "protocol", "profile", "seed", "source",
           "recall_at_1pct", "recall_at_1", "fit_recall_at_1", "untrained_fit_recall_at_1", "objective_ratio",
           "platform", "run_id", "code_version"]
#: the evaluation set of the method cells (one per method, the baseline protocol's main set)
DATASET = "oxford"
RELEASED_MODELS = ("pointnetvlad", "pcan", "lpd", "minkloc")
#: the CPU threads the method cells run on unless --threads or PRBENCH_THREADS says otherwise:
#: a different intra-op split changes the float reductions and so the training trajectory
#: (measured: pn_vlad at smoke, 36.46 with 2 busy threads, 40.03 with one)
REFERENCE_THREADS = 1


def platform_key(execution: dict | None) -> str:
    """A run's numeric platform in one token (``cpu/1t/torch2.13.0/portable/AVX2/289e59b5d6``): two
    cells of the same key computed their kernels alike (prbench/numerics.py)."""
    if not execution:
        return ""
    parts = [execution.get("device", "?")]
    if "threads" in execution:
        parts.append(f"{execution['threads']}t")
    parts.append(f"torch{execution.get('torch', '?')}")
    if execution.get("gpu"):
        parts.append(str(execution["gpu"]).replace(" ", "_"))
    num = execution.get("numerics") or {}
    if num:
        parts += [str(num.get("mode", "?")).split(" ")[0], str(num.get("aten", "?")), str(num.get("probe", "?"))]
    return "/".join(parts)


def tolerances_of(tolerance: float | Mapping[str, float] | None) -> dict[str, float]:
    """Per-metric tolerances: the defaults, or one number for every metric (``--tolerance``)."""
    if tolerance is None:
        return dict(DEFAULT_TOLERANCES)
    if isinstance(tolerance, Mapping):
        return {m: float(tolerance.get(m, DEFAULT_TOLERANCES[m])) for m in METRICS}
    return {m: float(tolerance) for m in METRICS}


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
    #: the same of the network it started from, with the data's batch-norm statistics
    untrained_fit_recall_at_1: float | None = None
    #: the fixed tuples' loss after training over before (prbench.train.objective)
    objective_ratio: float | None = None
    #: :func:`platform_key` of the run's execution
    platform: str = ""

    def row(self) -> dict:
        d = {c: getattr(self, c) for c in COLUMNS}
        for m in (*METRICS, "untrained_fit_recall_at_1"):
            d[m] = "" if d[m] is None else f"{d[m]:.2f}"
        d["objective_ratio"] = "" if self.objective_ratio is None else f"{self.objective_ratio:.4f}"
        return d


@dataclass
class Outcome:
    cell: str
    status: str                     # ok | improved | REGRESSED | MISSING | new | skipped
    reference: Cell | None
    measured: Cell | None
    reason: str = ""
    diffs: dict = field(default_factory=dict)

    #: "exact" (the reference's platform, every metric to the last digit), "moved" (its platform,
    #: other numbers: the code, card or data changed the trajectory), "other" (another platform)
    platform: str = ""

    @property
    def failed(self) -> bool:
        return self.status in ("REGRESSED", "MISSING", "NOT TRAINED", "MOVED")


def read_reference(path: str | os.PathLike) -> dict[str, Cell]:
    """The cells of a reference CSV; a clear error for a file that is not one."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PrbenchError(f"no regression reference at {path}",
                           hint="pass --reference with the committed one (results/reference/regress.csv of a "
                                "prbench checkout); only for a new reference, prbench regress --update records "
                                "what this code measures now as the expected numbers") from None
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in ("cell", "recall_at_1pct", "recall_at_1") if c not in (reader.fieldnames or [])]
    if missing:
        raise PrbenchError(f"{path} is not a regression reference: no column {', '.join(missing)}",
                           hint="regenerate it with prbench regress --update")
    cells: dict[str, Cell] = {}
    for line, row in enumerate(reader, start=2):
        try:
            values = {m: (float(row[m]) if row.get(m) not in (None, "") else None)
                      for m in (*METRICS, "untrained_fit_recall_at_1", "objective_ratio")}
            seed = int(row.get("seed") or 0)
        except ValueError as e:
            raise PrbenchError(f"{path}, line {line}: {e}", hint="regenerate it with prbench regress --update") from None
        cells[row["cell"]] = Cell(row["cell"], row.get("kind") or "method", row.get("method", ""),
                                  row.get("dataset", ""), row.get("protocol", ""), row.get("profile", ""), seed,
                                  row.get("source") or "built-in", values["recall_at_1pct"], values["recall_at_1"],
                                  row.get("run_id", ""), row.get("code_version", ""), values["fit_recall_at_1"],
                                  values["untrained_fit_recall_at_1"], values["objective_ratio"],
                                  row.get("platform") or "")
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
            tolerance: float | Mapping[str, float] | None = None, *,
            max_objective_ratio: float = MAX_OBJECTIVE_RATIO, exact_on_same_platform: bool = True) -> list[Outcome]:
    """Each cell's outcome; ``skipped`` maps a cell that could not be measured here to why.

    A measured method cell whose training did not lower the fixed tuples' loss enough
    (``objective_ratio`` above ``max_objective_ratio``) is ``NOT TRAINED``, whatever its reference
    says; else, on the reference's own numeric platform (``platform_key`` equal), a cell whose
    numbers are not the reference's to the last digit is ``MOVED`` (``exact_on_same_platform``),
    and on another platform a metric below its reference by more than its tolerance
    (:func:`tolerances_of`) makes it ``REGRESSED``. ``Outcome.platform`` says which case it is."""
    tol = tolerances_of(tolerance)
    out = []
    for name in sorted(set(reference) | set(measured), key=lambda n: (n.startswith("released/"), n)):
        ref, got = reference.get(name), measured.get(name)
        if got is None:
            if name in skipped:
                out.append(Outcome(name, "skipped", ref, None, skipped[name]))
            else:
                out.append(Outcome(name, "MISSING", ref, None, "in the reference but not measured"))
            continue
        untrained = (got.kind == "method" and got.objective_ratio is not None
                     and not got.objective_ratio <= max_objective_ratio)      # NaN included
        untrained_reason = (f"training did not lower the fixed tuples' loss: ratio {got.objective_ratio:.3f} "
                            f"(a network that trains: at most {max_objective_ratio:g}; weights that do not move: "
                            f"1)" if untrained else "")
        if ref is None:
            out.append(Outcome(name, "NOT TRAINED" if untrained else "new", None, got,
                               untrained_reason or "not in the reference (prbench regress --update records it)"))
            continue
        diffs = {m: getattr(got, m) - getattr(ref, m) for m in METRICS
                 if getattr(got, m) is not None and getattr(ref, m) is not None}
        same = bool(ref.platform) and ref.platform == got.platform
        platform = ("exact" if all(abs(d) < 5e-3 for d in diffs.values()) else "moved") if same else "other"
        if got.kind == "released":
            platform = "exact" if all(abs(d) < 5e-3 for d in diffs.values()) else "moved"
        dropped = [m for m, d in diffs.items() if d < -tol[m] - 1e-9]
        if untrained:
            status, reason = "NOT TRAINED", untrained_reason
        elif platform == "moved" and got.kind == "method" and exact_on_same_platform:
            status = "MOVED"
            reason = ("the reference's own numeric platform, other numbers: the code, card or data changed the "
                      "trajectory (" + ", ".join(f"{_label(m)} {d:+.2f}" for m, d in diffs.items() if abs(d) >= 5e-3)
                      + "); prbench regress --update if intended")
        elif dropped:
            status, reason = "REGRESSED", ", ".join(f"{_label(m)} {diffs[m]:+.2f}" for m in dropped)
        elif any(d > tol[m] + 1e-9 for m, d in diffs.items()):
            status, reason = "improved", "above the reference by more than the tolerance"
        else:
            status, reason = "ok", ""
        out.append(Outcome(name, status, ref, got, reason, diffs, platform))
    return out


def _label(metric: str) -> str:
    return {"recall_at_1pct": "AR@1%", "recall_at_1": "AR@1", "fit_recall_at_1": "fit AR@1"}[metric]


#: what the report's "platform" column says
PLATFORM_WORDS = {"exact": "same, exact", "moved": "same, moved", "other": "other", "": "–"}


def format_outcomes(outcomes: Sequence[Outcome], tolerance: float | Mapping[str, float] | None = None) -> str:
    from tabulate import tabulate

    tol = tolerances_of(tolerance)

    def v(c: Cell | None, m: str) -> str:
        return "–" if c is None or getattr(c, m) is None else f"{getattr(c, m):.2f}"

    rows = []
    for o in outcomes:
        line = [o.cell]
        for m in METRICS:
            d = o.diffs.get(m)
            line += [v(o.reference, m), v(o.measured, m), "–" if d is None else f"{d:+.2f}"]
        got = o.measured
        line += ["–" if got is None or got.objective_ratio is None else f"{got.objective_ratio:.3f}",
                 PLATFORM_WORDS.get(o.platform, o.platform), o.status, o.reason]
        rows.append(line)
    same = len({tol[m] for m in METRICS}) == 1
    note = (f"tolerance {tol['fit_recall_at_1']:g} points" if same else
            f"tolerance {tol['recall_at_1']:g} points test set, {tol['fit_recall_at_1']:g} fit")
    headers = ["cell", "ref AR@1%", "AR@1%", "Δ", "ref AR@1", "AR@1", "Δ", "ref fit AR@1", "fit AR@1", "Δ",
               "loss ratio", "platform", "status", f"note ({note})"]
    return tabulate(rows, headers=headers, tablefmt="github", disable_numparse=True)


def method_cell(runner, exp, dataset: str) -> Cell:
    """Train (or reuse) ``exp`` and measure its cell on ``dataset``: test-set AR@1% and AR@1, the
    fit and the untrained network's fit, the loss ratio and the run's numeric platform."""
    from .store import code_version

    run, metrics = runner.run(exp, [dataset])
    m = metrics[dataset]
    fit = runner.evaluate_fit(run, exp)
    untrained_fit = runner.evaluate_untrained_fit(run, exp)["data_statistics"]
    objective = runner.evaluate_objective(run, exp)
    name = f"{exp.method}/{dataset}"
    return Cell(name, "method", exp.method, dataset, exp.protocol, exp.profile, exp.seed, method_source(exp.method),
                round(float(m["recall_at_1pct"]), 2), round(float(m["recall_at_1"]), 2), run.run_id, code_version(),
                round(float(fit["recall_at_1"]), 2), round(float(untrained_fit["recall_at_1"]), 2),
                round(float(objective["ratio"]), 4), platform_key((run.manifest.get("identity") or {}).get("execution")))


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
