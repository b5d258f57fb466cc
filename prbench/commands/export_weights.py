"""``prbench export``: a trained run's network as a prbench weights file, to hand to someone else."""

from __future__ import annotations

import argparse

HELP = "write a trained run's weights as a prbench weights file (safetensors, with provenance)"
DESCRIPTION = """Write the network of a finished run (the id prbench runs lists) as a prbench weights
file: the state dict, the widths its shapes fix, the method, the run's profile, card and identity.
Anyone can then evaluate it with prbench run --weights METHOD=FILE, or load it with
prbench.build_model(weights=FILE).

example:
  prbench export 3f2a9c1d0b4e --out soe-cpu.safetensors
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_id", metavar="RUN", help="a run id (prbench runs lists them) or a run folder")
    p.add_argument("--out", required=True, metavar="FILE", help="the weights file to write (.safetensors)")
    p.add_argument("--results", default=None, metavar="DIR", help="results folder (default: results/)")
    p.add_argument("--force", action="store_true", help="overwrite FILE if it exists")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..errors import UnknownNameError
    from ..paths import default_results_dir
    from ..store import RunStore
    from ..store import export_run
    from ..weights import check_output

    out = check_output(args.out, args.force)
    store = RunStore(args.results or default_results_dir())
    p = Path(args.run_id)
    if p.is_dir() and (p / "run.json").is_file():
        run_ = store.load(p)
    else:
        run_ = store.find(args.run_id)
        if run_ is None:
            raise UnknownNameError("run id", args.run_id, [r.run_id for r in store.runs()],
                                   where=f"in {store.root}", hint="prbench runs lists the stored runs")
    w = export_run(run_, out)
    print(f"wrote {out} ({w.method}, {w.describe_source()}, sha256 {w.sha256[:16]})")
    print("widths: " + ", ".join(f"{k} {v}" for k, v in w.widths.items()))
    return 0
