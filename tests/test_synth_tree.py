"""The synthetic smoke tree: exactly the real layout, valid, normalised, located, recognisable."""

import os
import re

import numpy as np
import pytest

from prbench.catalog import load_card
from prbench.data import synthetic
from prbench.data.files import BIN_BYTES, read_bin, read_locations
from prbench.data.validate import validate_tree
from prbench.data.synthetic.difficulty import histogram_descriptor
from prbench.data.synthetic.sets import SETS, run_plans, evaluation_runs

SYNTH = ["synth-oxford", "synth-us", "synth-ra", "synth-bd"]
OXFORD_FILES = {"pointcloud_20m_10overlap", "pointcloud_locations_20m_10overlap.csv",
                "pointcloud_20m", "pointcloud_locations_20m.csv"}
INHOUSE_FILES = {"pointcloud_25m_10", "pointcloud_centroids_10.csv",
                 "pointcloud_25m_25", "pointcloud_centroids_25.csv"}


def _runs(root, name):
    spec = SETS[name]
    return sorted(r for r in os.listdir(root / spec.folder)
                  if (spec.run_prefix is None) == (not r.endswith(tuple(f"_run{i}" for i in range(1, 10))))
                  and (spec.run_prefix is None or r.startswith(spec.run_prefix)))


def test_the_tree_has_exactly_the_real_folders_and_names(synthetic_smoke_root):
    root = synthetic_smoke_root
    assert root.name == "benchmark_datasets"
    assert sorted(os.listdir(root)) == [synthetic.MANIFEST, "inhouse_datasets", "oxford"]
    oxford = sorted(os.listdir(root / "oxford"))
    assert oxford == sorted(p.name for p in run_plans(SETS["synth-oxford"], "smoke"))
    assert all(re.fullmatch(r"20[89]\d-\d\d-\d\d-\d\d-\d\d-\d\d", r) for r in oxford)  # fictional years
    assert sorted(os.listdir(root / "inhouse_datasets")) == sorted(
        f"{s}_run{i}" for s in ("business", "residential", "university") for i in (1, 2, 3))
    for run in oxford:
        assert set(os.listdir(root / "oxford" / run)) == OXFORD_FILES
    for run in os.listdir(root / "inhouse_datasets"):
        assert set(os.listdir(root / "inhouse_datasets" / run)) == INHOUSE_FILES


def test_the_validator_accepts_the_tree_and_selects_the_cards_runs(synthetic_smoke_root):
    report = validate_tree(synthetic_smoke_root, SYNTH, check_points=True, progress=False)
    assert report.warnings == []
    assert report.runs[("synth-oxford", "test")] == evaluation_runs(SETS["synth-oxford"], "smoke")
    assert report.runs[("synth-oxford", "train")] == sorted(evaluation_runs(SETS["synth-oxford"], "smoke"))[:-1]
    assert report.runs[("synth-us", "train")] == ["university_run1", "university_run2", "university_run3"]
    assert ("synth-bd", "train") not in report.runs          # test only
    assert report.runs[("synth-bd", "test")] == ["business_run1", "business_run2", "business_run3"]


@pytest.mark.parametrize("name", SYNTH)
def test_csvs_and_bins(synthetic_smoke_root, name):
    spec = SETS[name]
    digits = 16 if spec.folder == "oxford" else 17        # microseconds / the in-house 0.1 us stems
    radii = []
    for run in _runs(synthetic_smoke_root, name):
        for folder, csv in ((spec.train_folder, spec.train_csv), (spec.test_folder, spec.test_csv)):
            path = synthetic_smoke_root / spec.folder / run / csv
            assert path.read_text().splitlines()[0] == "timestamp,northing,easting"
            df = read_locations(path)
            stems = df["timestamp"].tolist()
            assert len(stems) >= 8
            assert all(len(t) == digits and t.isdigit() for t in stems)
            assert [int(t) for t in stems] == sorted(int(t) for t in stems)          # one per frame start
            files = sorted(os.listdir(path.parent / folder))
            assert files == sorted(f"{t}.bin" for t in stems)
            for t in stems:
                f = path.parent / folder / f"{t}.bin"
                assert f.stat().st_size == BIN_BYTES
                pts = read_bin(f)
                assert np.abs(pts).max() <= 1.0
                radii.append(np.sqrt((pts ** 2).sum(1)).mean())
    # exactly 0.5 before the points outside [-1, 1]^3 are swapped for raw points inside (nearer)
    radii = np.array(radii)
    assert 0.3 < radii.min() and radii.max() <= 0.51
    assert 0.45 <= np.median(radii) <= 0.5


def test_locations_are_in_each_worlds_frame_and_the_worlds_far_apart(synthetic_smoke_root):
    xy = {}
    for name in SYNTH:
        spec = SETS[name]
        xy[name] = np.concatenate([read_locations(synthetic_smoke_root / spec.folder / r / spec.test_csv)
                                   [["northing", "easting"]].to_numpy() for r in _runs(synthetic_smoke_root, name)])
    n, e = xy["synth-oxford"][:, 0], xy["synth-oxford"][:, 1]
    assert (5.70e6 < n).all() and (n < 5.75e6).all() and (6.0e5 < e).all() and (e < 6.3e5).all()
    real_oxford = np.array(load_card("datasets", "oxford").data["test_region"]["centres"])
    assert np.sqrt(((xy["synth-oxford"][:, None] - real_oxford[None]) ** 2).sum(-1)).min() > 5000
    for name in ("synth-us", "synth-ra", "synth-bd"):
        assert (3.4e5 < xy[name][:, 0]).all() and (xy[name][:, 0] < 3.9e5).all()
        assert (1.2e5 < xy[name][:, 1]).all() and (xy[name][:, 1] < 1.6e5).all()
    names = ["synth-us", "synth-ra", "synth-bd"]
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = np.sqrt(((xy[a][:, None] - xy[b][None]) ** 2).sum(-1)).min()
            assert d > 5000, (a, b, d)


@pytest.mark.parametrize("name,step", [("synth-oxford", (10.0, 20.0)), ("synth-us", (12.5, 25.0))])
def test_training_submaps_overlap_and_test_submaps_are_disjoint(synthetic_smoke_root, name, step):
    spec = SETS[name]
    run = _runs(synthetic_smoke_root, name)[0]
    for csv, expected in ((spec.train_csv, step[0]), (spec.test_csv, step[1])):
        ne = read_locations(synthetic_smoke_root / spec.folder / run / csv)[["northing", "easting"]].to_numpy()
        gaps = np.sqrt((np.diff(ne, axis=0) ** 2).sum(1))
        # centroids, not vehicle positions: spacing about the start-to-start step
        assert expected * 0.75 < np.median(gaps) < expected * 1.35


@pytest.mark.parametrize("name", ["synth-oxford", "synth-us", "synth-ra"])
def test_each_test_box_set_holds_a_share_of_the_test_submaps(synthetic_smoke_root, name):
    card = load_card("datasets", name).data
    c = np.array(card["test_region"]["centres"])
    h = card["test_region"]["half_width"]
    spec = SETS[name]
    for run in _runs(synthetic_smoke_root, name):
        ne = read_locations(synthetic_smoke_root / spec.folder / run / spec.test_csv)[["northing", "easting"]].to_numpy()
        inside = ((np.abs(ne[:, None, 0] - c[None, :, 0]) < h) & (np.abs(ne[:, None, 1] - c[None, :, 1]) < h)).any(1)
        assert 0.2 <= inside.mean() <= 0.65, (run, inside.mean())


def test_files_and_folders_get_ordinary_permissions(synthetic_smoke_root):
    import stat

    mask = os.umask(0)
    os.umask(mask)
    some_bin = next((synthetic_smoke_root / "oxford").rglob("*.bin"))
    assert stat.S_IMODE(some_bin.stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE(synthetic_smoke_root.stat().st_mode) == 0o777 & ~mask


def test_the_manifest_records_how_the_tree_was_made(synthetic_smoke_root):
    info = synthetic.tree_info(synthetic_smoke_root)
    assert info["size"] == "smoke" and info["seed"] == 0 and info["knobs"] == synthetic.knob_defaults()
    assert info["generator_version"] == synthetic.GENERATOR_VERSION
    assert set(info["sets"]) == set(SYNTH)
    assert synthetic.tree_size(synthetic_smoke_root) == "smoke"


@pytest.mark.parametrize("name", SYNTH)
def test_the_same_place_in_another_run_is_closer_in_a_simple_descriptor(synthetic_smoke_root, name):
    spec = SETS[name]

    def load(run):
        df = read_locations(synthetic_smoke_root / spec.folder / run / spec.test_csv)
        d = np.array([histogram_descriptor(read_bin(synthetic_smoke_root / spec.folder / run / spec.test_folder
                                                    / f"{t}.bin")) for t in df["timestamp"]])
        return d, df[["northing", "easting"]].to_numpy()

    runs = [load(r) for r in _runs(synthetic_smoke_root, name)]
    ratios, wins = [], []
    for a, (da, xa) in enumerate(runs):
        for b, (db, xb) in enumerate(runs):
            if a == b:
                continue
            geo = np.sqrt(((xa[:, None] - xb[None]) ** 2).sum(-1))
            desc = np.sqrt(((da[:, None] - db[None]) ** 2).sum(-1))
            near, far = geo < 10.0, geo > 100.0
            assert near.sum() >= 5 and far.sum() >= 20
            ratios.append(desc[near].mean() / desc[far].mean())
            # per query: its same-place submap beats the typical far one
            wins += [desc[i][near[i]].min() < np.median(desc[i][far[i]])
                     for i in np.nonzero(near.any(1) & far.any(1))[0]]
    assert np.mean(ratios) < 0.8
    assert np.mean(wins) >= 0.75


def test_local_shape_features_name_lines_planes_and_scatter():
    from prbench.data.synthetic.difficulty import local_shape_descriptor, local_shape_features

    rng = np.random.default_rng(0)
    line = np.c_[np.linspace(-0.5, 0.5, 400), np.zeros(400), np.zeros(400)] + rng.normal(0, 1e-4, (400, 3))
    wall = np.c_[rng.uniform(-0.5, 0.5, 2000), np.zeros(2000), rng.uniform(-0.5, 0.5, 2000)]   # a vertical plane
    ground = wall[:, [0, 2, 1]]                                                            # a horizontal plane
    blob = rng.normal(0, 0.02, (2000, 3))
    lin, pla, sca, ver = local_shape_features(line, 0.1).mean(0)
    assert lin > 0.95 and sca < 0.01
    lin, pla, sca, ver = local_shape_features(wall, 0.1).mean(0)
    assert pla > 0.5 and pla > lin and sca < 0.01 and ver > 0.99   # normal horizontal: a vertical surface
    assert local_shape_features(ground, 0.1)[:, 3].mean() < 0.01
    assert local_shape_features(blob, 0.1)[:, 2].mean() > 0.3
    assert local_shape_features(np.array([[0.0, 0, 0], [1.0, 1, 1]]), 0.1).shape == (0, 4)  # < 3 neighbours
    d = local_shape_descriptor(wall)
    assert d.shape == (256,) and np.isclose(np.linalg.norm(d), 1.0)
    # translation-invariant, as the relative coordinates PointNet++ and PointOE group
    np.testing.assert_allclose(local_shape_descriptor(wall + 0.3), d, atol=1e-12)


def test_handcrafted_recall_sees_the_points_a_profile_keeps(synthetic_smoke_root):
    from prbench.data.synthetic.difficulty import handcrafted_recall, recall_over_pairs
    from prbench.data.tuples import load_cloud

    spec = SETS["synth-oxford"]
    runs = _runs(synthetic_smoke_root, "synth-oxford")[:2]
    got = handcrafted_recall(synthetic_smoke_root, "synth-oxford", "histogram", runs=runs, centres=[],
                             num_points=256)
    desc, xy = [], []
    for run in runs:                          # the same, one cloud at a time through the loader
        df = read_locations(synthetic_smoke_root / spec.folder / run / spec.test_csv)
        desc.append(np.array([histogram_descriptor(load_cloud(synthetic_smoke_root / spec.folder / run
                                                              / spec.test_folder / f"{t}.bin", 256))
                              for t in df["timestamp"]]))
        xy.append(df[["northing", "easting"]].to_numpy())
    want = recall_over_pairs(desc, xy, desc, xy)
    assert got["num_points"] == 256 and got["recall@1"] == pytest.approx(want["recall@1"])
    full = handcrafted_recall(synthetic_smoke_root, "synth-oxford", "histogram", runs=runs, centres=[])
    assert full["num_points"] == 4096
    # the points kept change what a descriptor sees: the bag of local shapes, the one that depends
    # on the point spacing, falls from 70.6 to 38.2 at 256 points here (the histogram of these two
    # runs happens to score 91.2 at both)
    few, many = (handcrafted_recall(synthetic_smoke_root, "synth-oxford", "local_shape", runs=runs, centres=[],
                                    num_points=n)["recall@1"] for n in (256, 4096))
    assert few < many - 10, (few, many)
    # descriptor parameters: the local-shape bag at another radius
    from prbench.data.synthetic.difficulty import local_shape_descriptor
    wide = handcrafted_recall(synthetic_smoke_root, "synth-oxford", "local_shape", runs=runs, centres=[],
                              num_points=256, radius=0.3)
    desc = [np.array([local_shape_descriptor(load_cloud(synthetic_smoke_root / spec.folder / run / spec.test_folder
                                                        / f"{t}.bin", 256), radius=0.3)
                      for t in read_locations(synthetic_smoke_root / spec.folder / run / spec.test_csv)["timestamp"]])
            for run in runs]
    assert wide["radius"] == 0.3 and wide["recall@1"] == pytest.approx(recall_over_pairs(desc, xy, desc, xy)["recall@1"])
