"""The four synthetic dataset cards: the real cards' schema, radii and roles, runs by name for
every size (a prefix of the card's lists, the rule the reader applies), test boxes on the routes."""

import numpy as np
import pytest

from prbench.catalog import load_card
from prbench.data import synthetic
from prbench.data.runs import card_runs
from prbench.data.synthetic.geometry import resample_polyline
from prbench.data.synthetic.sets import SETS, SIZES, evaluation_runs, run_plans

PAIRS = [("synth-oxford", "oxford"), ("synth-us", "university"), ("synth-ra", "residential"),
         ("synth-bd", "business")]


@pytest.mark.parametrize("name,twin", PAIRS)
def test_a_synthetic_card_mirrors_its_real_twin(name, twin):
    card, real = load_card("datasets", name).data, load_card("datasets", twin).data
    assert card["source"] == "synthetic" and real["source"] == "real"
    assert card["twin_of"] == twin and real["twin"] == name
    for key in ("folder", "official_name", "run_pattern", "submaps", "radii", "columns",
                "points_per_submap", "official_run_count"):
        assert card[key] == real[key], key
    assert card["test_region"]["half_width"] == real["test_region"]["half_width"] == 150.0
    assert bool(card["runs"]["train"]) == bool(real["runs"]["train"])          # B.D.: test only
    assert len(card["test_region"]["centres"]) == len(real["test_region"]["centres"])
    spec = SETS[name]
    assert (spec.folder, spec.train_folder, spec.train_csv, spec.test_folder, spec.test_csv) == (
        card["folder"], card["submaps"]["train"]["folder"], card["submaps"]["train"]["csv"],
        card["submaps"]["test"]["folder"], card["submaps"]["test"]["csv"])


@pytest.mark.parametrize("name", [p[0] for p in PAIRS])
@pytest.mark.parametrize("size", SIZES)
def test_every_size_generates_exactly_the_runs_the_card_selects(name, size):
    card, spec = load_card("datasets", name).data, SETS[name]
    present = sorted(p.name for p in run_plans(spec, size))
    test, missing = card_runs(card, "test", present)
    assert missing == [] and test == evaluation_runs(spec, size)
    train, missing = card_runs(card, "train", present)
    assert missing == []
    full = [p.name for p in run_plans(spec, "full")]
    if name == "synth-oxford":
        # every run but the last of the full size, which every size keeps (and tests on)
        assert card["runs"]["train"] == {"all_except": [full[-1]]}
        assert full[-1] in present and train == [r for r in present if r != full[-1]]
    elif name == "synth-bd":
        assert train == []
    else:
        assert train == present
    assert card["runs"]["test"] == evaluation_runs(spec, "full")


def test_oxford_sizes_spread_over_the_seasons():
    spec = SETS["synth-oxford"]
    for size in ("smoke", "cpu"):
        months = {p.start.month for p in run_plans(spec, size) if p.name in evaluation_runs(spec, size)}
        assert {m // 3 % 4 for m in months} == {0, 1, 2, 3}        # winter, spring, summer, autumn
    assert sum(p.partial for p in run_plans(spec, "full")) == 12
    assert not any(p.partial for p in run_plans(spec, "smoke"))


@pytest.mark.parametrize("name,shares", [
    ("synth-oxford", {"smoke": (0.3, 0.5), "cpu": (0.25, 0.45), "full": (0.2, 0.35)}),
    ("synth-us", {"smoke": (0.3, 0.5), "cpu": (0.2, 0.4), "full": (0.2, 0.35)}),
    ("synth-ra", {"smoke": (0.3, 0.5), "cpu": (0.2, 0.4), "full": (0.2, 0.35)}),
])
def test_the_test_boxes_hold_a_share_of_each_sizes_route(name, shares):
    card, spec = load_card("datasets", name).data, SETS[name]
    centres = np.array(card["test_region"]["centres"])
    h = card["test_region"]["half_width"]
    route, at = resample_polyline(synthetic._layout(name).route, 20.0)
    ne = route[:, ::-1] + np.array(spec.origin)                # (northing, easting)
    inside = ((np.abs(ne[:, None, 0] - centres[None, :, 0]) < h)
              & (np.abs(ne[:, None, 1] - centres[None, :, 1]) < h))
    for size, (lo, hi) in shares.items():
        keep = at <= spec.route[size]
        assert lo <= inside[keep].any(1).mean() <= hi, size
        assert inside[keep].any(0).sum() >= (1 if size != "full" else len(centres))
    # the boxes do not overlap, and lie far from the real ones
    real = np.array(load_card("datasets", spec.twin_of).data["test_region"]["centres"])
    assert np.sqrt(((centres[:, None] - real[None]) ** 2).sum(-1)).min() > 5000
    d = np.abs(centres[:, None] - centres[None])
    off = ~np.eye(len(centres), dtype=bool)
    assert ((d[..., 0] >= 2 * h) | (d[..., 1] >= 2 * h))[off].all()


def test_synth_without_out_writes_where_synthetic_reads(synthetic_smoke_root, prbench_home, capsys):
    import shutil

    from prbench.cli import main
    from prbench.data.sources import resolve_source
    from prbench.data.synthetic import default_tree

    target = default_tree("smoke", 0)
    assert target.is_relative_to(prbench_home)
    shutil.copytree(synthetic_smoke_root, target)       # as `prbench synth --size smoke` writes it
    assert main(["synth", "--size", "smoke"]) == 0
    out = capsys.readouterr().out
    assert "already holds this synthetic benchmark" in out and str(target) in out
    assert "prbench prepare --synthetic --size smoke" in out
    assert resolve_source(None, synthetic=True, size="smoke").root == target
