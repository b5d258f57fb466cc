"""``prbench gpu-check``: the GPU path's costs and its agreement with the CPU, as a Markdown report."""

from __future__ import annotations

import argparse
import sys

HELP = "measure the GPU path (step time, memory, CPU agreement, determinism, SDPA, DDP) into a report"
DESCRIPTION = """Run the GPU check (prbench/gpucheck.py) and write its Markdown report: per method the
paper-profile training step (median time, peak memory) and the embedding rate; 20 float64 steps on
the CPU and on the GPU from the same weights (they must agree to about 1e-9); the same 20 steps twice
in the deterministic CUDA mode (bit-identical weights); torch's SDPA against the chunked attention;
DDP through torchrun with one rank (NCCL) and two ranks sharing the GPU (gloo).

From a checkout, with nothing installed:  PYTHONPATH=. python -m prbench.cli gpu-check

Without CUDA (or with --dry) every section runs on the CPU at the smoke profile: the check's code
paths, not GPU figures. Exit 0 when every check passes, 1 when one fails (the report names it).

examples:
  prbench gpu-check --out results/gpu-check.md
  prbench gpu-check --dry --sections machine,attention
  PRBENCH_CUDA_DETERMINISTIC=0 prbench gpu-check --sections repeat     # CUDA's fastest kernels
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="gpu-check.md", help="the report (default gpu-check.md)")
    p.add_argument("--device", default="auto", help="the GPU (default: cuda when present)")
    p.add_argument("--dry", action="store_true", help="on the CPU at the smoke profile, whatever is present")
    p.add_argument("--methods", help="comma-separated methods (default: the seven built-in ones)")
    p.add_argument("--sections", help="comma-separated sections (default: all): machine, steps, cpu-vs-device, "
                                      "repeat, attention, ddp")
    p.add_argument("--steps", type=int, default=5, help="timed training steps per method (default 5)")
    p.add_argument("--data-root", help="the synthetic smoke tree's folder for the DDP runs (default: generated "
                                       "where prbench keeps its data)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..atomic import atomic_write_text
    from ..catalog import METHODS
    from ..errors import PrbenchError
    from ..gpucheck import SECTIONS, ok, report, run_check

    sections = [s.strip() for s in args.sections.split(",")] if args.sections else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise PrbenchError(f"--sections: no section {', '.join(map(repr, unknown))}", hint=f"choose from {', '.join(SECTIONS)}")
    methods = [METHODS.canonical(m.strip()) for m in args.methods.split(",")] if args.methods else None
    if args.steps < 1:
        raise PrbenchError(f"--steps must be at least 1, got {args.steps}")
    import torch

    dry = args.dry or not torch.cuda.is_available()
    if dry and not args.dry:
        print("no CUDA device: the dry mode (the CPU at the smoke profile; no GPU figures)", file=sys.stderr)
    done = run_check(device=args.device, dry=dry, methods=methods, sections=sections,
                     data_root=Path(args.data_root) if args.data_root else None, steps=args.steps,
                     progress=lambda name: print(f"gpu-check: {name} ...", file=sys.stderr, flush=True))
    text = report(done, dry=dry, command="prbench " + " ".join(sys.argv[1:]) if sys.argv[1:] else "prbench gpu-check")
    out = Path(args.out)
    atomic_write_text(out, text + "\n")
    print(f"wrote {out}")
    failed = [f for s in done for f in s.failed]
    for f in failed:
        print(f"FAILED: {f}", file=sys.stderr)
    return 0 if ok(done) else 1
