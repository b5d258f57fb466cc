"""The measured footprints of the synthetic sizes (what a dry run plans from before a tree
exists) are of the generator and cards as they are: the smoke tree is measured again here; the
cpu and full trees where this machine has them."""

from __future__ import annotations

import pytest

from prbench.data import synthetic
from prbench.data.synthetic.footprint import FOOTPRINTS, footprint, measure


def _same(measured: dict, recorded: dict) -> None:
    assert measured["generator_version"] == recorded["generator_version"] == synthetic.GENERATOR_VERSION
    assert measured["training_queries"] == recorded["training_queries"]
    assert measured["evaluation"] == recorded["evaluation"]
    assert abs(measured["bytes"] - recorded["bytes"]) <= 0.001 * recorded["bytes"]


def test_every_size_has_a_footprint_of_this_generator():
    for size in synthetic.SIZES:
        fp = footprint(size)
        assert fp is not None, f"no footprint of generator {synthetic.GENERATOR_VERSION} for {size}: run " \
                               f"examples/diagnostics/synth_footprint.py --size {size}"
        assert fp["bytes"] > 0 and fp["cpu_seconds"] > 0 and fp["training_queries"] and fp["evaluation"]
    sizes = [FOOTPRINTS[s]["bytes"] for s in synthetic.SIZES]
    assert sizes == sorted(sizes)


def test_the_smoke_footprint_is_what_the_smoke_tree_holds(synthetic_smoke_root):
    _same(measure(synthetic_smoke_root), FOOTPRINTS["smoke"])


@pytest.mark.parametrize("size", ["cpu", "full"])
def test_the_larger_footprints_where_this_machine_has_the_tree(size):
    root = synthetic.current_tree(size)
    if root is None:
        pytest.skip(f"no {size} synthetic tree in the data home (prbench synth --size {size})")
    _same(measure(root), FOOTPRINTS[size])


def test_a_footprint_of_another_generator_is_not_served(monkeypatch):
    monkeypatch.setattr(synthetic, "GENERATOR_VERSION", synthetic.GENERATOR_VERSION + 1)
    assert footprint("smoke") is None
