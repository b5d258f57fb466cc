"""``prbench synth``: write the synthetic benchmark in the exact PointNetVLAD layout."""

from __future__ import annotations

import argparse
import time

HELP = "generate the synthetic benchmark (four procedural sets in the PointNetVLAD tree)"
DESCRIPTION = """Generate the synthetic stand-in for the PointNetVLAD benchmark in DIR/benchmark_datasets/:
synth-oxford (a city-centre route driven many times, push-broom scanner), synth-us (a campus),
synth-ra (residential streets) and synth-bd (towers; test only), with the real folder, CSV and
.bin layout, so that `prbench prepare --synthetic --data-root DIR` and every later command read it.
Same seed, same bytes. The tree is built under a temporary name and renamed when complete.

sizes:
  smoke  a few runs of a few dozen submaps (seconds; tests and CI)
  cpu    10 Oxford-style runs, 4 runs per in-house set (under two minutes on 2 cores; the default)
  full   45 Oxford-style runs of several hundred submaps, 5 runs per in-house set (GPU users)

examples:
  prbench synth --size smoke                   # into the data home, where --synthetic looks
  prbench synth --out data/ --size smoke
  prbench synth --out data/ --preview          # cpu size, and data/synth-preview.png
  prbench synth --out data/ --pose-error 1.5 --dynamic 2 --force
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..data.synthetic.knobs import KNOBS

    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder to write benchmark_datasets/ into (default: the data home's tree for this "
                        "size and seed, the one --synthetic reads)")
    p.add_argument("--size", default="cpu", help="smoke, cpu (default) or full")
    p.add_argument("--seed", type=int, default=0, help="seed of everything along the streets and of the runs (default 0)")
    p.add_argument("--preview", action="store_true",
                   help="also render DIR/synth-preview.png (routes, test boxes, submaps)")
    p.add_argument("--force", action="store_true", help="replace an existing DIR/benchmark_datasets/")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes (default: one per CPU; the output does not depend on it)")
    g = p.add_argument_group("difficulty knobs (default in brackets)")
    for name, (default, text) in KNOBS.items():
        g.add_argument("--" + name.replace("_", "-"), dest=f"knob_{name}", type=float, default=None,
                       metavar="X", help=f"{text} [{default:g}]")


def _same(info: dict | None, size: str, seed: int, knobs: dict) -> bool:
    from ..data.synthetic import GENERATOR_VERSION

    return bool(info) and info.get("generator_version") == GENERATOR_VERSION and \
        info.get("size") == size and info.get("seed") == seed and info.get("knobs") == knobs


def _disk_usage(root) -> int:
    import os

    total = 0
    for dirpath, _dirs, files in os.walk(root):
        for f in files:
            total += os.path.getsize(os.path.join(dirpath, f))
    return total


def summary_rows(root) -> list[list]:
    """Per set: runs, training and test submaps, queries (test submaps in the card's boxes)."""
    import numpy as np

    from ..catalog import load_card
    from ..data.synthetic import SETS
    from ..data.synthetic.preview import read_test_locations

    rows = []
    for name, spec in SETS.items():
        locs = read_test_locations(root, name)
        if not locs:
            continue
        card = load_card("datasets", name).data
        half = float(card["test_region"]["half_width"])
        centres = np.asarray(card["test_region"]["centres"] or [], dtype=float).reshape(-1, 2)
        tests = sum(len(s) for s, _ in locs.values())
        if len(centres):
            queries = sum(int(((np.abs(ne[:, None, 0] - centres[None, :, 0]) < half)
                               & (np.abs(ne[:, None, 1] - centres[None, :, 1]) < half)).any(1).sum())
                          for _, ne in locs.values())
        else:
            queries = tests
        train = 0
        for run in locs:
            csv = root / spec.folder / run / spec.train_csv
            train += max(0, len(csv.read_text().splitlines()) - 1)
        rows.append([name, spec.twin_of, len(locs), train, tests, queries])
    return rows


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tabulate import tabulate

    from ..data import synthetic
    from ..errors import PrbenchError, UnknownNameError

    if args.size not in synthetic.SIZES:
        raise UnknownNameError("synthetic size", args.size, synthetic.SIZES)
    if args.seed < 0:
        raise PrbenchError(f"--seed must be >= 0, got {args.seed}")
    if args.workers is not None and args.workers < 1:
        raise PrbenchError(f"--workers must be >= 1, got {args.workers}")
    given = {k[5:]: v for k, v in vars(args).items() if k.startswith("knob_") and v is not None}
    knobs = synthetic._check_knobs(given)
    default = args.out is None
    out = synthetic.default_tree(args.size, args.seed, **given).parent if default else Path(args.out)
    target = out / "benchmark_datasets"
    t0 = time.perf_counter()
    generated = True
    if target.exists() and not args.force:
        info = synthetic.tree_info(target)
        if not _same(info, args.size, args.seed, knobs):
            made = (f" (made with size {info.get('size')}, seed {info.get('seed')})" if info else
                    " (not a synthetic tree prbench made)")
            raise PrbenchError(f"{target} already exists{made}",
                               hint="pass --force to replace it, or choose another --out")
        print(f"{target} already holds this synthetic benchmark (size {args.size}, seed {args.seed}); "
              "nothing to generate (--force regenerates it)")
        generated = False
    else:
        synthetic.generate(out, args.size, args.seed, progress=not args.quiet, workers=args.workers,
                           overwrite=args.force, **given)
    elapsed = time.perf_counter() - t0
    rows = summary_rows(target)
    print(tabulate(rows, headers=["set", "twin of", "runs", "training submaps", "test submaps",
                                  "queries (in boxes)"]))
    size_mb = _disk_usage(target) / 1e6
    what = f"wrote {target}" if generated else f"{target}"
    took = f", in {elapsed:.1f} s" if generated else ""
    print(f"\n{what} (size {args.size}, seed {args.seed}): {sum(r[3] + r[4] for r in rows)} submaps, "
          f"{size_mb:.0f} MB{took}")
    if args.preview:
        from ..data.synthetic.preview import render_preview

        png = render_preview(target, out / "synth-preview.png")
        print(f"preview: {png}")
    if default:
        print(f"next: prbench prepare --synthetic --size {args.size} --out <DIR>, or prbench run ... --synthetic")
    else:
        print(f"next: prbench prepare --synthetic --data-root {out} --out <DIR>")
    return 0
