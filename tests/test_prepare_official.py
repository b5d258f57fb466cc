"""``prepare --format official`` against a straightforward re-implementation of the official
``generating_queries/`` scripts (row loops, positional run selection, one KD-tree query per key;
lists instead of the ``DataFrame.append`` that pandas 2 removed), and prbench's own format holding
the same neighbour sets. The test boxes are written here from reference §2.1, independently of
the dataset cards."""

from __future__ import annotations

import os
import pickle
import random
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from sklearn.neighbors import KDTree

from prbench.data.official import load_official_evaluation, load_official_training
from prbench.data.sets import load_prepared
from prbench.data.prepare import prepare

P = {
    1: [5735712.768124, 620084.402381], 2: [5735611.299219, 620540.270327],
    3: [5735237.358209, 620543.094379], 4: [5734749.303802, 619932.693364],
    5: [363621.292362, 142864.19756], 6: [364788.795462, 143125.746609], 7: [363597.507711, 144011.414174],
    8: [360895.486453, 144999.915143], 9: [362357.024536, 144894.825301], 10: [361368.907155, 145209.663042],
}
P_DICT = {"oxford": [P[k] for k in (1, 2, 3, 4)], "university": [P[k] for k in (5, 6, 7)],
          "residential": [P[k] for k in (8, 9, 10)], "business": []}
X_WIDTH = Y_WIDTH = 150


def check_in_test_set(northing, easting, points):
    for point in points:
        if point[0] - X_WIDTH < northing and northing < point[0] + X_WIDTH and \
                point[1] - Y_WIDTH < easting and easting < point[1] + Y_WIDTH:
            return True
    return False


def read_run(base, runs_folder, folder, filename, pointcloud_fols):
    df = pd.read_csv(os.path.join(base, runs_folder, folder, filename), sep=",")
    df["timestamp"] = runs_folder + folder + pointcloud_fols + df["timestamp"].astype(str) + ".bin"
    return df.rename(columns={"timestamp": "file"})


def frame(rows):
    return pd.DataFrame(rows, columns=["file", "northing", "easting"]).reset_index(drop=True)


def construct_query_dict(df, r_pos):
    tree = KDTree(df[["northing", "easting"]])
    ind_nn = tree.query_radius(df[["northing", "easting"]], r=r_pos)
    ind_r = tree.query_radius(df[["northing", "easting"]], r=50)
    queries = {}
    for i in range(len(ind_nn)):
        query = df.iloc[i]["file"]
        positives = np.setdiff1d(ind_nn[i], [i]).tolist()
        negatives = np.setdiff1d(df.index.values.tolist(), ind_r[i]).tolist()
        random.shuffle(negatives)
        queries[i] = {"query": query, "positives": positives, "negatives": negatives}
    return queries


def official_baseline(base):
    """generate_training_tuples_baseline.py -> (training, test) query dicts."""
    all_folders = sorted(os.listdir(os.path.join(base, "oxford")))
    folders = [all_folders[i] for i in range(len(all_folders) - 1)]
    train, test = [], []
    for folder in folders:
        df = read_run(base, "oxford/", folder, "pointcloud_locations_20m_10overlap.csv", "/pointcloud_20m_10overlap/")
        for _, row in df.iterrows():
            (test if check_in_test_set(row["northing"], row["easting"], P_DICT["oxford"]) else train).append(row)
    return construct_query_dict(frame(train), 10), construct_query_dict(frame(test), 10)


def official_refine(base):
    """generate_training_tuples_refine.py -> training query dict."""
    p = [P[k] for k in range(1, 11)]
    rows = []
    all_folders = sorted(os.listdir(os.path.join(base, "inhouse_datasets")))
    for index in range(5, 15):
        df = read_run(base, "inhouse_datasets/", all_folders[index], "pointcloud_centroids_10.csv", "/pointcloud_25m_10/")
        rows += [row for _, row in df.iterrows() if not check_in_test_set(row["northing"], row["easting"], p)]
    all_folders = sorted(os.listdir(os.path.join(base, "oxford")))
    for index in range(len(all_folders) - 1):
        df = read_run(base, "oxford/", all_folders[index], "pointcloud_locations_20m_10overlap.csv",
                      "/pointcloud_20m_10overlap/")
        rows += [row for _, row in df.iterrows() if not check_in_test_set(row["northing"], row["easting"], p)]
    return construct_query_dict(frame(rows), 12.5)


def construct_query_and_database_sets(base, runs_folder, folders, pointcloud_fols, filename, p, output_name):
    database_trees = []
    for folder in folders:
        df_locations = pd.read_csv(os.path.join(base, runs_folder, folder, filename), sep=",")
        db_rows, test_rows = [], []
        for _, row in df_locations.iterrows():
            if output_name == "business" or check_in_test_set(row["northing"], row["easting"], p):
                test_rows.append(row)
            db_rows.append(row)
        database_trees.append(KDTree(pd.DataFrame(db_rows)[["northing", "easting"]]))
        KDTree(pd.DataFrame(test_rows)[["northing", "easting"]])  # the unused test tree
    test_sets, database_sets = [], []
    for folder in folders:
        database, test = {}, {}
        df = read_run(base, runs_folder, folder, filename, pointcloud_fols)
        for _, row in df.iterrows():
            entry = {"query": row["file"], "northing": row["northing"], "easting": row["easting"]}
            if output_name == "business" or check_in_test_set(row["northing"], row["easting"], p):
                test[len(test.keys())] = dict(entry)
            database[len(database.keys())] = dict(entry)
        database_sets.append(database)
        test_sets.append(test)
    for i in range(len(database_sets)):
        tree = database_trees[i]
        for j in range(len(test_sets)):
            if i == j:
                continue
            for key in range(len(test_sets[j].keys())):
                coor = np.array([[test_sets[j][key]["northing"], test_sets[j][key]["easting"]]])
                index = tree.query_radius(coor, r=25)
                test_sets[j][key][i] = index[0].tolist()
    return database_sets, test_sets


def official_test_sets(base):
    """generate_test_sets.py -> {name: (database, queries)}."""
    out = {}
    all_folders = sorted(os.listdir(os.path.join(base, "oxford")))
    index_list = [5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 22, 24, 31, 32, 33, 38, 39, 43, 44]
    out["oxford"] = construct_query_and_database_sets(base, "oxford/", [all_folders[i] for i in index_list],
                                                      "/pointcloud_20m/", "pointcloud_locations_20m.csv",
                                                      P_DICT["oxford"], "oxford")
    all_folders = sorted(os.listdir(os.path.join(base, "inhouse_datasets")))
    for name, idx in (("university", range(10, 15)), ("residential", range(5, 10)), ("business", range(5))):
        out[name] = construct_query_and_database_sets(base, "inhouse_datasets/", [all_folders[i] for i in idx],
                                                      "/pointcloud_25m_25/", "pointcloud_centroids_25.csv",
                                                      P_DICT[name], name)
    return out


@pytest.fixture(scope="module")
def official(benchmark_root):
    base = str(benchmark_root) + "/"
    train, test = official_baseline(base)
    return {"training_queries_baseline.pickle": train, "test_queries_baseline.pickle": test,
            "training_queries_refine.pickle": official_refine(base), "eval": official_test_sets(base)}


@pytest.fixture(scope="module")
def prepared(benchmark_root, tmp_path_factory):
    home = tmp_path_factory.mktemp("home")
    old = os.environ.get("PRBENCH_HOME")
    os.environ["PRBENCH_HOME"] = str(home)
    try:
        off = prepare(benchmark_root, tmp_path_factory.mktemp("official"), fmt="official", progress=False)
        own = prepare(benchmark_root, tmp_path_factory.mktemp("prbench"), progress=False)
    finally:
        if old is None:
            os.environ.pop("PRBENCH_HOME", None)
        else:
            os.environ["PRBENCH_HOME"] = old
    return off, own


def load(path):
    with open(path, "rb") as f:
        return pickle.load(f)


@pytest.mark.parametrize("name", ["training_queries_baseline.pickle", "test_queries_baseline.pickle",
                                  "training_queries_refine.pickle"])
def test_training_pickles_match_the_official_scripts(official, prepared, name):
    ref = official[name]
    got = load(prepared[0] / name)
    assert type(got) is dict and list(got) == list(ref) and len(got) > 0
    for i in ref:
        assert list(got[i]) == ["query", "positives", "negatives"]
        assert got[i]["query"] == ref[i]["query"]
        assert got[i]["positives"] == ref[i]["positives"]           # setdiff1d order: ascending
        assert sorted(got[i]["negatives"]) == sorted(ref[i]["negatives"])  # both shuffled
    assert any(ref[i]["positives"] for i in ref) and any(ref[i]["negatives"] for i in ref)


@pytest.mark.parametrize("name", ["oxford", "university", "residential", "business"])
def test_evaluation_pickles_match_the_official_scripts(official, prepared, name):
    ref_db, ref_q = official["eval"][name]
    got_db = load(prepared[0] / f"{name}_evaluation_database.pickle")
    got_q = load(prepared[0] / f"{name}_evaluation_query.pickle")
    assert got_db == ref_db
    assert [list(r) for r in got_db] == [list(r) for r in ref_db]
    assert len(got_q) == len(ref_q)
    for g, r in zip(got_q, ref_q):
        assert list(g) == list(r)
        for k in r:
            assert list(g[k]) == list(r[k])    # same keys in the same order
            assert g[k] == r[k]                # same files, coordinates and lists (KD-tree order)
    assert sum(len(r) for r in ref_q) > 0


def test_prbench_format_holds_the_same_neighbour_sets(official, prepared):
    own = prepared[1]
    for npz, name in (("training_baseline.npz", "training_queries_baseline.pickle"),
                      ("validation_baseline.npz", "test_queries_baseline.pickle"),
                      ("training_refine.npz", "training_queries_refine.pickle")):
        ts = load_prepared(own / npz)
        ref = official[name]
        assert len(ts) == len(ref)
        for i in ref:
            assert ts.files[i] == ref[i]["query"]
            assert ts.positives(i).tolist() == ref[i]["positives"]
            assert ts.negatives(i).tolist() == sorted(ref[i]["negatives"])
            assert ts.num_negatives(i) == len(ref[i]["negatives"])
    for name in ("oxford", "university", "residential", "business"):
        es = load_prepared(own / f"evaluation_{name}.npz")
        ref_db, ref_q = official["eval"][name]
        assert es.to_official() == (ref_db, ref_q)


def test_official_pickles_are_read_back(official, prepared):
    ts = load_official_training(prepared[0] / "training_queries_refine.pickle")
    own = load_prepared(prepared[1] / "training_refine.npz")
    assert ts.files == own.files and np.isnan(ts.coords).all()
    for i in range(0, len(ts), 7):
        assert ts.positives(i).tolist() == own.positives(i).tolist()
        assert ts.non_negatives(i).tolist() == own.non_negatives(i).tolist()
    es = load_official_evaluation(prepared[0] / "oxford_evaluation_database.pickle",
                                  prepared[0] / "oxford_evaluation_query.pickle")
    own_es = load_prepared(prepared[1] / "evaluation_oxford.npz")
    assert es.dataset == "oxford" and es.runs == own_es.runs
    assert [r.tolist() for r in es.query_rows] == [r.tolist() for r in own_es.query_rows]
    assert es.to_official() == own_es.to_official()


def test_manifest_records_the_inputs(prepared):
    import json

    m = json.loads((prepared[1] / "manifest.json").read_text())
    assert m["format"] == "prbench" and m["protocols"] == ["baseline", "refine"]
    assert m["datasets"] == ["oxford", "university", "residential", "business"]
    assert set(m["files"]) == {"training_baseline.npz", "validation_baseline.npz", "training_refine.npz",
                               "evaluation_oxford.npz", "evaluation_university.npz",
                               "evaluation_residential.npz", "evaluation_business.npz"}
    assert m["warnings"] == [] and len(m["files"]["training_baseline.npz"]["data_hash"]) == 64


def test_the_cli_writes_both_formats(benchmark_root, tmp_path):
    env = {**os.environ, "PRBENCH_HOME": str(tmp_path / "home"), "PRBENCH_NO_PROGRESS": "1"}
    res = subprocess.run([sys.executable, "-m", "prbench.cli", "prepare", "--data-root", str(benchmark_root.parent),
                          "--out", str(tmp_path / "o"), "--format", "official", "--protocol", "baseline",
                          "--datasets", "bd,us"], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    assert sorted(os.listdir(tmp_path / "o")) == [
        "business_evaluation_database.pickle", "business_evaluation_query.pickle", "manifest.json",
        "test_queries_baseline.pickle", "training_queries_baseline.pickle",
        "university_evaluation_database.pickle", "university_evaluation_query.pickle"]
    assert "training_queries_baseline.pickle" in res.stdout and "wrote 6 files" in res.stdout


def test_prepare_on_the_synthetic_smoke_tree(request, tmp_path, monkeypatch):
    """The same code on the synthetic stand-in: names map to the twins, every set is non-empty."""
    import pytest

    try:
        root = request.getfixturevalue("synthetic_smoke_root")
    except pytest.FixtureLookupError:
        pytest.skip("the synthetic_smoke_root fixture (tests/fixtures_synth.py) is not in this checkout yet")
    monkeypatch.setenv("PRBENCH_HOME", str(tmp_path / "home"))
    out = prepare(root, tmp_path / "o", synthetic=True, fmt="official", progress=False)
    import json

    m = json.loads((out / "manifest.json").read_text())
    assert m["synthetic"] and m["datasets"] == ["synth-oxford", "synth-us", "synth-ra", "synth-bd"]
    for name in ("training_queries_baseline.pickle", "test_queries_baseline.pickle", "training_queries_refine.pickle",
                 "oxford_evaluation_query.pickle", "business_evaluation_query.pickle"):
        assert len(load(out / name)) > 0
    assert all(e["queries"] > 0 for e in m["files"].values())
