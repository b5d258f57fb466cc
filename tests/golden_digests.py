"""Golden digests of prbench's numbers, the guard of ``prbench.store.NUMERICS_VERSION``.

Every built-in method is trained a few steps at the smoke profile from seed 0 on the synthetic
smoke tree (one thread, the portable numerics, so that any x86-64 machine with AVX2 computes the
same bits), then embeds and evaluates the synth-oxford evaluation set; PointNetVLAD is also
trained with each other built-in loss, and with a schedule of one step an epoch that reaches the
learning-rate decay and the miner's refreshes. A method cell's digest is the SHA-256 of its weights and
running statistics, its descriptors and its recall@N (a loss cell's: of its weights, which is
where a loss acts); the ``data`` digest is of the training and evaluation sets themselves. ``tests/test_golden_digests.py`` compares them with ``tests/golden/digests.json``.

When a change alters a number on purpose, bump ``NUMERICS_VERSION`` and record the new digests::

    PRBENCH_NUMERICS=portable python tests/golden_digests.py --record

(it generates the smoke tree in a temporary folder unless ``--root`` names one).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

#: optimiser steps per cell: enough for the loss, the miner's first refresh and Adam's moments to
#: reach the weights, few enough that the whole check takes seconds
STEPS = 3
GOLDEN = Path(__file__).parent / "golden" / "digests.json"


def _hash_set(h, obj) -> None:
    import numpy as np

    for name, value in sorted(vars(obj).items()):
        if isinstance(value, np.ndarray):
            h.update(f"{name} {value.dtype} {value.shape}".encode())
            h.update(np.ascontiguousarray(value).tobytes())
        elif isinstance(value, (list, tuple)) and value and isinstance(value[0], np.ndarray):
            for i, v in enumerate(value):
                h.update(f"{name}[{i}] {v.dtype} {v.shape}".encode())
                h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(value, (list, tuple, str, int, float, dict)):
            h.update(f"{name} {json.dumps(value, sort_keys=True, default=str)}".encode())


def built_in(kind: str) -> list[str]:
    """prbench's own methods (cards of the checkout's or the wheel's methods/ folder) or losses
    (defined in prbench's modules): not a plugin's, nor a test's."""
    from prbench.catalog import LOSSES, METHODS
    from prbench.paths import PACKAGE_DIR, checkout_root

    if kind == "methods":
        own = {(PACKAGE_DIR / "_cards" / "methods").resolve()}
        if checkout_root() is not None:
            own.add((checkout_root() / "methods").resolve())
        return [n for n in METHODS.names()
                if Path(str(getattr(METHODS.entry(n).obj, "path", ""))).resolve().parent in own]
    return [n for n in LOSSES.names() if str(getattr(LOSSES.entry(n).obj, "__module__", "")).startswith("prbench.")]


def cells() -> list[tuple[str, str, tuple[str, ...]]]:
    """(cell, method, overrides): every built-in method with its card's loss, and PointNetVLAD (the
    cheapest to train) with every other built-in loss."""
    from prbench.catalog import load_card

    methods = built_in("methods")
    out = [(m, m, ()) for m in methods]
    base = "pn_vlad" if "pn_vlad" in methods else methods[0]
    own = load_card("methods", base, profile="smoke").data["loss"]["name"]
    out += [(f"{base}+{loss}", base, (f"loss.name={loss}",)) for loss in built_in("losses") if loss != own]
    # the schedule beyond a run's first steps, which the cells above do not reach: one step an
    # epoch, so the three steps cross two epoch boundaries (the learning-rate decay, every epoch
    # here) and the miner refreshes before each step of epochs 1 and 2 (its hard negatives in the
    # tuples): what prbench regress's longer runs exercise, hashed to the bit in seconds
    out.append((f"{base}+schedule", base, ("train.max_queries_per_epoch=2", "train.lr_decay.every=1",
                                            "train.mining.start_epoch=1", "train.mining.refresh_every=1",
                                            "train.mining.refresh_offset=0")))
    return out


def platform() -> str:
    from prbench.numerics import identity_part

    p = identity_part()
    return f"{p.get('mode')} {p.get('aten')} {p.get('probe')}"


def compute(root: Path) -> dict:
    """The digests of every cell on the smoke tree at ``root`` (its benchmark_datasets folder)."""
    import torch

    from prbench.catalog import load_card
    from prbench.data.prepare import evaluation_set, training_set
    from prbench.data.sources import Source
    from prbench.runner import Runner
    from prbench.train import train

    torch.set_num_threads(1)
    opts = dict(synthetic=True, progress=False, check_points=False, cache_write=False)
    ts = training_set(root, "baseline", **opts)
    es = evaluation_set(root, "synth-oxford", **opts)
    h = hashlib.sha256()
    _hash_set(h, ts)
    _hash_set(h, es)
    out = {"data": h.hexdigest()[:16]}
    runner = Runner(Source(root, True, "smoke", 0), None, device="cpu", progress=False)
    for cell, method, overrides in cells():
        card = load_card("methods", method, profile="smoke", overrides=list(overrides))
        with tempfile.TemporaryDirectory() as d:
            result = train(card, ts, root, d, seed=0, max_steps=STEPS, progress=False, device="cpu")
        h = hashlib.sha256()
        for name, t in sorted(result.model.state_dict().items()):
            h.update(name.encode() + t.detach().cpu().contiguous().numpy().tobytes())
        if not overrides:               # a method cell: its descriptors and recall too
            metrics, desc, _, _ = runner._measure(result.model, card, es)
            h.update(desc.tobytes())
            h.update(json.dumps(metrics["recall_at_n"]).encode())
        out[cell] = h.hexdigest()[:16]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default=None, help="the smoke tree's benchmark_datasets folder (default: generate one)")
    ap.add_argument("--record", action="store_true", help=f"write the digests into {GOLDEN}")
    args = ap.parse_args()
    from prbench.store import NUMERICS_VERSION

    with tempfile.TemporaryDirectory() as tmp:
        if args.root is None:
            from prbench.data import synthetic

            root = synthetic.generate(tmp, size="smoke", seed=0, progress=False)
        else:
            root = Path(args.root)
        result = {"numerics_version": NUMERICS_VERSION, "platform": platform(), "steps": STEPS,
                  "digests": compute(root)}
    if args.record:
        golden = json.loads(GOLDEN.read_text()) if GOLDEN.is_file() else {}
        if golden.get("numerics_version") != NUMERICS_VERSION:
            golden = {"numerics_version": NUMERICS_VERSION, "steps": STEPS, "platforms": {}}
        golden["platforms"][result["platform"]] = result["digests"]
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
        print(f"recorded numerics version {NUMERICS_VERSION} on {result['platform']} in {GOLDEN}", file=sys.stderr)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
