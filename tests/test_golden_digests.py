"""prbench's numbers are what its numerics version says (prbench.store.NUMERICS_VERSION): every
built-in method and loss, trained a few steps from a fixed seed, hashes to the digests recorded for
that version (tests/golden_digests.py). A change that moves a number fails here until the version
is bumped (re-keying every stored run) and the digests recorded; a refactor passes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))

import golden_digests  # noqa: E402


def _measure(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MKL_", "ATEN_", "ONEDNN_"))}
    env.update(PRBENCH_NUMERICS="portable", PYTHONHASHSEED="0")
    out = subprocess.run([sys.executable, str(HERE / "golden_digests.py"), "--root", str(root)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_numbers_are_those_of_the_numerics_version(synthetic_smoke_root):
    from prbench.store import NUMERICS_VERSION

    golden = json.loads(golden_digests.GOLDEN.read_text())
    record = "PRBENCH_NUMERICS=portable python tests/golden_digests.py --record"
    assert golden["numerics_version"] == NUMERICS_VERSION, (
        f"tests/golden/digests.json holds the digests of numerics version {golden['numerics_version']}, "
        f"prbench.store.NUMERICS_VERSION is {NUMERICS_VERSION}: record them with {record}")
    measured = _measure(synthetic_smoke_root)
    expected = golden["platforms"].get(measured["platform"])
    if expected is None:
        pytest.skip(f"no golden digests for the numeric platform {measured['platform']} (recorded: "
                    f"{', '.join(golden['platforms'])}); record them on this machine with {record}")
    changed = {c: (expected.get(c), d) for c, d in measured["digests"].items() if expected.get(c) != d}
    assert not changed, (
        f"the numbers of {', '.join(sorted(changed))} changed ({changed}). If the change means to move "
        f"them, bump prbench.store.NUMERICS_VERSION (every stored run is re-keyed) and record the "
        f"digests with {record}; if not, it altered a number it should not have")


def test_every_built_in_method_and_loss_has_a_cell():
    methods, losses = golden_digests.built_in("methods"), golden_digests.built_in("losses")
    assert len(methods) >= 7 and {"soe", "pcan", "pn_vlad", "pnpp_vlad"} <= set(methods)
    assert "pn_gem" not in methods and "batch_hard_triplet" not in losses   # a plugin's are not prbench's
    assert {"triplet", "quadruplet", "lazy_triplet", "lazy_quadruplet", "hphn_quadruplet"} <= set(losses)
    cells = golden_digests.cells()
    assert {c for c, _, _ in cells} >= set(methods)
    own = {"lazy_quadruplet"}        # PointNetVLAD's card's loss: its method cell
    assert {o[0].split("=")[1] for _, _, o in cells if o} | own >= set(losses)
