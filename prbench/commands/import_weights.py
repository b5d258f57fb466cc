"""``prbench import``: the authors' TensorFlow checkpoint as a prbench weights file."""

from __future__ import annotations

import argparse

HELP = "import a released TensorFlow checkpoint (PointNetVLAD, PCAN, SOE-Net) as a prbench weights file"
DESCRIPTION = """Read a TensorFlow V2 checkpoint as the authors release it (no TensorFlow needed), map
every variable onto the method's network, and write a prbench weights file (safetensors) that
records the widths the tensor shapes show and where the weights came from (file names, SHA-256,
variables mapped and ignored). Optimiser state (Adam slots, beta powers) and the step counter are
ignored by rule and listed; any other variable without a place in the network, a parameter
without a variable or a shape that does not fit is an error, and nothing is written.

CHECKPOINT is a prefix (.../model.ckpt), one of its files (.index, .data-*, .meta), or a folder
holding a `checkpoint` file (an absolute path of the authors' machine in it falls back to the same
file name beside it).

examples:
  prbench import pointnetvlad/log/baseline/model.ckpt --method pn_vlad --out weights/pn_vlad.safetensors
  prbench import SOE-Net/log/ --method soe --out weights/soe.safetensors
  prbench run --methods soe --weights soe=weights/soe.safetensors --datasets oxford --data-root ROOT
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="checkpoint prefix, one of its files, or its folder")
    p.add_argument("--method", required=True, help="the method the checkpoint is of: pn_vlad, pcan or soe "
                                                    "(or another method of the same network)")
    p.add_argument("--out", required=True, metavar="FILE", help="the weights file to write (.safetensors)")
    p.add_argument("--force", action="store_true", help="overwrite FILE if it exists")


def run(args: argparse.Namespace) -> int:
    from ..catalog import METHODS
    from ..tfimport import import_checkpoint
    from ..weights import check_output

    method = METHODS.canonical(args.method)
    out = check_output(args.out, args.force)
    report = import_checkpoint(args.checkpoint, method, out)
    print("\n".join(report.lines()))
    return 0
