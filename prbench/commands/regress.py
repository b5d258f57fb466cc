"""``prbench regress``: fail when a change lowers recall (CI runs it at the regress profile)."""

from __future__ import annotations

import argparse
import logging
import os
import time
from pathlib import Path

from ._common import (add_data_arguments, add_overrides_argument, add_profile_argument, apply_threads, open_store,
                      resolve_data, resolve_profile)

HELP = "check recall against the stored reference (non-zero exit when a cell drops or goes missing)"
DESCRIPTION = """Run (or reuse) a fixed, seeded set of cells and compare them with the reference CSV:
every registered method (built-in and plugin) trained at the profile (default `regress`: the smoke
tree, 192 training steps, 384 for PN++VLAD) with seed 0 on the synthetic benchmark's baseline protocol, measured by
AR@1% and AR@1 on synth-oxford, by "fit AR@1", the recall of the places it was trained on, and by
the "loss ratio": a fixed loss on fixed training tuples after training over before, which a
training that does not train (a zero or constant loss: 1) or trains backwards (above 1) cannot
pass; plus the evaluator on the descriptors released by the PointNetVLAD, PCAN, LPD-Net and
MinkLoc3D authors (when tests/data/released-descriptors is present).

Exit 1 when a cell's loss ratio is above 0.97 (NOT TRAINED), a metric drops below the reference by
more than its tolerance (REGRESSED) or a reference cell is not measured; a cell that improves is
reported, not failed. The check runs in the portable numeric mode (PRBENCH_NUMERICS=native to use
this machine's kernels): on any x86-64 machine with AVX2 unchanged code then reproduces the
reference to the last digit ("same, exact"); on another numeric platform the cells move within
the tolerances measured across platforms and seeds. --update rewrites the reference and says what
changed.

examples:
  prbench regress                       # regress profile, results/reference/regress.csv
  prbench regress --methods soe,pcan
  prbench regress --update              # after an intended change of the numbers
"""

log = logging.getLogger("prbench.regress")

#: the check runs in the portable numeric mode unless PRBENCH_NUMERICS says otherwise: then every
#: x86-64 machine with AVX2 computes the reference's bits (prbench/numerics.py)
NUMERICS = "portable"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..regress import DEFAULT_TOLERANCES

    add_profile_argument(p, default="regress",
                         help="regress, smoke, cpu or paper (default regress: long enough that training moves every "
                              "method)")
    p.add_argument("--reference", default=None, metavar="CSV",
                   help="the reference (default: <results>/reference/<profile>.csv when the store has one, "
                        "else the checkout's results/reference/<profile>.csv)")
    p.add_argument("--tolerance", type=float, default=None, metavar="POINTS",
                   help=f"AR points any metric of a cell may drop (default {DEFAULT_TOLERANCES['recall_at_1']:g} "
                        f"for the test set, {DEFAULT_TOLERANCES['fit_recall_at_1']:g} for the fit: the spread "
                        f"measured across numeric platforms and seeds)")
    p.add_argument("--update", action="store_true", help="rewrite the reference with what is measured now")
    p.add_argument("--methods", default=None, help="only these methods (default: every registered method)")
    add_overrides_argument(p, "override a card key for every method (e.g. to check that a broken one is caught)")
    p.add_argument("--released", default=None, metavar="DIR",
                   help="released descriptors folder (default: tests/data/released-descriptors of the "
                        "checkout, else $PRBENCH_SHARED/data/released-descriptors)")
    add_data_arguments(p)


def _reference_path(args: argparse.Namespace, store) -> Path:
    """``--reference``, else ``<results>/reference/<profile>.csv`` of the store when it holds one
    (or ``--update`` writes it there), else the committed reference of the default results folder
    (the checkout's ``results/reference/``): ``--results DIR`` alone is a scratch store checked
    against the project's reference."""
    from ..paths import default_results_dir

    if args.reference:
        return Path(args.reference)
    own = store.results_dir / "reference" / f"{args.profile}.csv"
    if own.is_file() or args.update:
        return own
    committed = default_results_dir() / "reference" / f"{args.profile}.csv"
    return committed if committed.is_file() else own


def _prbench_checkout() -> Path | None:
    from ..paths import checkout_root

    return checkout_root()


def _refuse_foreign_cells_in_prbenchs_reference(exps, ref_path: Path) -> None:
    """``--update`` without ``--reference`` writes into the prbench checkout's reference: a plugin
    method whose code lives outside that checkout (a plugin author's own repository) is refused
    there, with the flag that writes its cell where its code is. prbench's own example plugin
    (``examples/plugin``, inside the checkout) records into the checkout as the built-ins do."""
    from ..errors import PrbenchError
    from ..provenance import _packages_of, _sources

    root = _prbench_checkout()
    if root is None:
        return
    root = Path(root).resolve()
    if root not in Path(ref_path).resolve().parents:
        return
    foreign = {}
    for e in exps:
        card = e.card()
        if root not in Path(card.path).resolve().parents:
            foreign.setdefault(e.method, f"card {card.path}")
        for top in _packages_of(card, e.loss, e.miner):
            files = [f for _, f in _sources(top)]
            if files and not all(root in Path(f).resolve().parents for f in files):
                foreign.setdefault(e.method, f"package {top}")
    if foreign:
        listed = ", ".join(f"{m} ({t})" for m, t in sorted(foreign.items()))
        raise PrbenchError(f"--update would record {listed} into prbench's own reference {ref_path}, "
                           f"though its code is not part of prbench",
                           hint="pass --reference PATH in your plugin's repository (e.g. --reference "
                                "tests/regress.csv), and the same --reference when you check it")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..catalog import METHODS
    from ..data.sources import dataset_names
    from ..errors import PrbenchError
    from ..numerics import describe, fingerprint
    from ..regress import (DATASET, REFERENCE_THREADS, Cell, compare, format_outcomes, method_cell, read_reference,
                           released_cells, released_dir, write_reference)
    from ..runner import Runner
    from ..experiment import experiment

    prof = resolve_profile(args.profile, args.device)
    if args.tolerance is not None and args.tolerance < 0:
        raise PrbenchError(f"--tolerance must be at least 0, got {args.tolerance}")
    if args.update and args.overrides:
        raise PrbenchError("--update with --set would record a modified method as the reference",
                           hint="drop --set, or pass --reference to write somewhere else")
    methods = METHODS.resolve_list(args.methods) if args.methods else METHODS.names()
    exps = [experiment(m, "baseline", args.profile, args.overrides, seed=0) for m in methods]
    store = open_store(args)
    ref_path = _reference_path(args, store)
    if args.update and not args.reference:
        _refuse_foreign_cells_in_prbenchs_reference(exps, ref_path)
    reference = read_reference(ref_path) if (ref_path.is_file() or not args.update) else {}
    released = released_dir(args.released)
    # REFERENCE_THREADS unless told, whatever the profile: the reference was made on it
    threads = apply_threads(args.threads if args.threads is not None or os.environ.get("PRBENCH_THREADS")
                            else REFERENCE_THREADS)
    if not args.synthetic and args.data_root is None:
        args.synthetic = True          # the method cells run on the synthetic stand-in unless told
    source = resolve_data(args, prof)
    (dataset,) = dataset_names([DATASET], synthetic=source.synthetic)
    runner = Runner(source, store, device=args.device, progress=not args.quiet, threads=threads)

    t0 = time.perf_counter()
    measured: dict[str, Cell] = {}
    bar = tqdm(exps, desc="regress", unit="cell", disable=args.quiet)
    for e in bar:
        bar.set_postfix_str(e.method)
        cell = method_cell(runner, e, dataset)
        measured[cell.cell] = cell
    skipped: dict[str, str] = {}
    if released is not None:
        measured.update(released_cells(released))
    for name, ref in reference.items():
        if name in measured:
            continue
        if ref.kind == "released" and released is None:
            skipped[name] = "released descriptors not on this machine (--released DIR)"
        elif ref.kind == "method" and ref.method not in METHODS and ref.source != "built-in":
            skipped[name] = f"plugin method not installed ({ref.source})"
        elif ref.kind == "method" and args.methods and ref.method not in methods:
            skipped[name] = "not selected (--methods)"

    outcomes = compare(reference, measured, skipped, args.tolerance)
    label = "" if not args.overrides else f", --set {' '.join(args.overrides)}"
    print(f"\nregression check: profile {args.profile}, {source.describe()}, reference {ref_path}{label}")
    print(f"numerics: {describe(fingerprint())} (platform column: same as the reference's, or other)")
    print(format_outcomes(outcomes, args.tolerance))
    print(f"{time.perf_counter() - t0:.1f} s")

    if args.update:
        kept = {n: reference[n] for n in skipped if n in reference}     # cells that cannot be measured here
        write_reference(ref_path, {**kept, **measured}.values())
        changed = [o for o in outcomes if o.status not in ("ok", "skipped") or any(abs(d) > 0 for d in o.diffs.values())]
        for o in changed:
            print(f"  {o.cell}: {o.status}" + (f" ({', '.join(f'{k} {v:+.2f}' for k, v in o.diffs.items())})"
                                                 if o.diffs else ""))
        print(f"wrote {ref_path} ({len(kept) + len(measured)} cells, {len(changed)} changed)")
        return 0
    failed = [o for o in outcomes if o.failed]
    if failed:
        print(f"\nFAILED: {len(failed)} cell{'s' if len(failed) != 1 else ''} dropped, did not train or went missing: "
              + ", ".join(o.cell for o in failed))
        return 1
    print("\nno regression")
    return 0
