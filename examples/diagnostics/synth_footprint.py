"""Measure what a synthetic tree of each size holds and costs to generate: the entries of
``prbench.data.synthetic.footprint.FOOTPRINTS``, which a dry run on a machine without the tree
reports (its size and time) and plans from (the training queries and evaluation submaps).

    python examples/diagnostics/synth_footprint.py --size smoke --size cpu
    python examples/diagnostics/synth_footprint.py --size full --keep /data/synth-full

Each size is generated (seed 0, default knobs) into a temporary folder, or ``--keep DIR``, with
the default worker processes; the CPU time is the user + system time of this process and its
workers. Prints one Python dict entry per size, to paste into ``FOOTPRINTS``. Measure on a quiet
machine: the CPU time of the workers grows a little when they share cores with other work.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import tempfile
import time
from pathlib import Path


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", action="append", required=True, help="smoke, cpu or full (repeatable)")
    ap.add_argument("--keep", default=None, metavar="DIR", help="generate into DIR/<size> and keep the trees")
    args = ap.parse_args()

    from prbench.data import synthetic
    from prbench.data.synthetic.footprint import measure

    for size in args.size:
        where = Path(args.keep) / size if args.keep else Path(tempfile.mkdtemp(prefix=f"footprint-{size}-"))
        try:
            c0, t0 = _cpu(), time.perf_counter()
            root = synthetic.generate(where, size=size, seed=0, progress=False, overwrite=True)
            cpu, wall = _cpu() - c0, time.perf_counter() - t0
            fp = measure(root, cpu_seconds=cpu, wall_seconds=wall, workers=synthetic.default_workers(10 ** 6))
            print(f"# {size}: generated in {wall:.1f} s wall, {cpu:.1f} s CPU")
            print(f"{json.dumps(size)}: {json.dumps(fp)},")
        finally:
            if not args.keep:
                shutil.rmtree(where, ignore_errors=True)


if __name__ == "__main__":
    main()
