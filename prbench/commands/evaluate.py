"""``prbench eval``: the PointNetVLAD evaluation protocol on descriptor files from any model."""

from __future__ import annotations

import argparse

HELP = "evaluate descriptors (lists over runs of (n, D) arrays) with the PointNetVLAD protocol"
DESCRIPTION = """Average recall@N and recall@1% of the PointNetVLAD protocol (ordered run pairs m != n,
queries without a true neighbour skipped, macro average over pairs), plus the pooled-over-queries
variant and recall@1% without the 25-neighbour cap, clearly named.

Inputs: --query-sets, an official <name>_evaluation_query.pickle (or prbench prepare's
evaluation_<dataset>.npz); --database-vectors and
--query-vectors, pickles (or .npz with arrays run0, run1, ...) holding a list over runs of
(n, D) descriptor arrays in the order of the query sets.

Security: a pickle can run code when it is loaded. prbench reads these pickles only because you
named them on the command line; only pass files you made or trust.

example:
  prbench eval --query-sets business_evaluation_query.pickle \\
      --database-vectors business_dataset_vectors.pickle \\
      --query-vectors business_query_vectors.pickle --json result.json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--query-sets", required=True, metavar="FILE",
                   help="official <name>_evaluation_query.pickle (read because you name it; a pickle can run "
                        "code), or an evaluation_<dataset>.npz written by prbench prepare")
    p.add_argument("--database-vectors", required=True, metavar="FILE",
                   help="pickle (or .npz) of a list over runs of (n, D) database descriptors")
    p.add_argument("--query-vectors", required=True, metavar="FILE",
                   help="pickle (or .npz) of a list over runs of (n, D) query descriptors")
    p.add_argument("--num-neighbors", type=int, default=25, help="neighbours retrieved (default 25)")
    p.add_argument("--json", default=None, metavar="OUT", help="write the full result (every pair) as JSON")
    p.add_argument("--pairs", action="store_true", help="also print the per-pair table")


def _load_vectors(path: str, what: str):
    from pathlib import Path

    import numpy as np

    from ..errors import DataError

    p = Path(path)
    if p.suffix == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                keys = sorted(z.files, key=lambda k: int(k[3:]) if k.startswith("run") and k[3:].isdigit() else -1)
                if not keys or not all(k.startswith("run") and k[3:].isdigit() for k in keys):
                    raise DataError([f"{p}: expected arrays named run0, run1, ... (got {', '.join(z.files)})"],
                                    what=what)
                return [z[k] for k in keys]
        except FileNotFoundError:
            raise DataError([f"{p}: file not found"], what=what) from None
        except (OSError, ValueError) as e:
            raise DataError([f"{p}: not a readable .npz ({e})"], what=what) from None
    from ..data.official import _unpickle

    obj = _unpickle(p, what)
    if isinstance(obj, dict):  # {run: array}
        obj = [obj[k] for k in sorted(obj)]
    if not isinstance(obj, (list, tuple)):
        raise DataError([f"{p}: expected a list over runs of (n, D) arrays, got {type(obj).__name__}"], what=what)
    return list(obj)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tabulate import tabulate

    from ..data.sets import EvaluationSet
    from ..data.official import _unpickle
    from ..errors import DataError
    from ..evaluate import average_recall
    from ..atomic import atomic_write_json

    if Path(args.query_sets).suffix == ".npz":  # an evaluation set written by prbench prepare
        from ..data.sets import load_prepared

        query_sets = load_prepared(args.query_sets)
        if not isinstance(query_sets, EvaluationSet):
            raise DataError([f"{args.query_sets}: a {query_sets.kind} set, not an evaluation set"],
                            what="the query sets", hint="pass an evaluation_<dataset>.npz of prbench prepare")
    else:
        query_sets = _unpickle(Path(args.query_sets), "the query sets")
    if not isinstance(query_sets, (list, EvaluationSet)):
        raise DataError([f"{args.query_sets}: expected the official query structure (a list over runs of "
                         f"dicts), got {type(query_sets).__name__}"], what="the query sets")
    database = _load_vectors(args.database_vectors, "the database descriptors")
    queries = _load_vectors(args.query_vectors, "the query descriptors")
    result = average_recall(database, queries, query_sets, num_neighbors=args.num_neighbors)
    print(tabulate(result.summary_rows(), headers=["metric", "value"], disable_numparse=True))
    if args.pairs:
        rows = [[p.m, p.n, p.num_evaluated, p.threshold, f"{p.recall_at_n[0]:.2f}", f"{p.recall_at_1pct:.2f}",
                 "-" if p.top1_similarity is None else f"{p.top1_similarity:.4f}"] for p in result.pairs]
        print()
        print(tabulate(rows, headers=["db run", "query run", "evaluated", "1% cut-off", "R@1", "R@1%",
                                      "top-1 similarity"], disable_numparse=True))
    if args.json:
        out = result.to_dict()
        out["inputs"] = {"query_sets": str(args.query_sets), "database_vectors": str(args.database_vectors),
                         "query_vectors": str(args.query_vectors)}
        atomic_write_json(args.json, out)
        print(f"\nwrote {args.json}")
    return 0
