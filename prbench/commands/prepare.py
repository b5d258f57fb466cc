"""``prbench prepare``: training tuples and evaluation sets, in prbench's format or the official one."""

from __future__ import annotations

import argparse
import time

HELP = "write the training tuples and evaluation sets of a benchmark tree (prbench NPZ or official pickles)"
DESCRIPTION = """Write the training tuples (baseline, refine), the validation tuples and the evaluation
sets of a PointNetVLAD benchmark tree, exactly as the official generating_queries/ scripts
define them, after validating the whole tree (every problem is reported at once).

  --format prbench   (default) compact NPZ files, no pickle; negatives implicit as the
                     complement of the 50 m neighbourhood; prbench.data.sets.load_prepared
  --format official  training_queries_baseline.pickle, test_queries_baseline.pickle,
                     training_queries_refine.pickle and
                     {oxford,university,residential,business}_evaluation_{database,query}.pickle
                     with the official dict layouts (negatives shuffled with --shuffle-seed)

examples:
  prbench prepare --data-root ~/data/benchmark_datasets --out prepared/
  prbench prepare --data-root ~/data --out pickles/ --format official
  prbench prepare --synthetic --size smoke --out prepared-smoke/ --protocol baseline --datasets oxford
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-root", default=None, metavar="ROOT",
                   help="the benchmark_datasets folder (or a folder holding it); default "
                        "$PRBENCH_DATA_ROOT, else the data home")
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write into")
    p.add_argument("--format", dest="fmt", default="prbench", metavar="FORMAT",
                   help="prbench (NPZ, default) or official (pickles)")
    p.add_argument("--protocol", default="baseline,refine", metavar="NAMES",
                   help="comma-separated protocols (default baseline,refine)")
    p.add_argument("--datasets", default=None, metavar="NAMES",
                   help="comma-separated evaluation datasets (default: those the protocols evaluate on; "
                        "aliases us, ra, bd)")
    p.add_argument("--synthetic", action="store_true",
                   help="use the synthetic stand-in (--data-root then names a tree written by prbench synth)")
    p.add_argument("--size", default="cpu", help="synthetic size: smoke, cpu or full (default cpu)")
    p.add_argument("--seed", type=int, default=0, help="synthetic seed (default 0)")
    p.add_argument("--shuffle-seed", type=int, default=0, help="seed of the official negatives' shuffle")
    p.add_argument("--no-check-points", dest="check_points", action="store_false",
                   help="do not read every .bin for NaN/inf points (sizes are always checked)")


def run(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    from ..data.prepare import FORMATS, prepare
    from ..data.sources import SIZES, dataset_names, protocol_names
    from ..errors import UnknownNameError
    from ..progress import progress_enabled

    # every name first, before any work
    if args.fmt not in FORMATS:
        raise UnknownNameError("format", args.fmt, FORMATS)
    if args.synthetic and args.size not in SIZES:
        raise UnknownNameError("synthetic size", args.size, SIZES)
    protocols = protocol_names(args.protocol)
    if args.datasets is not None:
        dataset_names(args.datasets, synthetic=False)
    t0 = time.perf_counter()
    out = prepare(args.data_root, args.out, protocols=protocols, datasets=args.datasets, fmt=args.fmt,
                  synthetic=args.synthetic, size=args.size, seed=args.seed,
                  progress=progress_enabled(), check_points=args.check_points,
                  shuffle_seed=args.shuffle_seed)
    import json

    manifest = json.loads((out / "manifest.json").read_text())
    rows = []
    for name, e in manifest["files"].items():
        if "runs" in e:
            what = f"{len(e['runs'])} runs, {e['database']} database / {e['queries']} queries, {e['pairs']} pairs"
        else:
            what = f"{e['queries']} queries"
        rows.append([name, e["kind"], e["name"], what])
    print(tabulate(rows, headers=["file", "kind", "of", "contents"]))
    print(f"\nwrote {len(rows)} files and manifest.json to {out} in {time.perf_counter() - t0:.1f} s")
    if manifest["warnings"]:
        print(f"{len(manifest['warnings'])} warning(s): see manifest.json")
    return 0
