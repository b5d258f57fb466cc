"""Training tuples and evaluation sets: the official semantics on hand-placed rows, the implicit
negatives, sampling, the NPZ format, and the cache keyed by the inputs."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from fixtures_data import OXFORD_TEST_RUNS, replace_bytes
from prbench.data.sets import EvaluationSet, TrainingSet, load_prepared
from prbench.data.neighbours import evaluation_neighbours, in_test_region, training_tuples
from prbench.data.prepare import evaluation_set, training_set, validation_set
from prbench.data.official import write_official_training
from prbench.errors import PrbenchError

P1 = [5735712.768124, 620084.402381]


def hand(coords, pos=10.0, neg=50.0):
    coords = np.asarray(coords, dtype=np.float64)
    return TrainingSet("hand", [f"hand/r/p/{k}.bin" for k in range(len(coords))], coords,
                       *training_tuples(coords, pos, neg), "h")


def test_test_region_is_strict_on_every_side():
    n0, e0 = P1
    w = 150.0
    rows = [
        [n0, e0],                   # centre: in
        [n0 - w, e0], [n0 + w, e0], [n0, e0 - w], [n0, e0 + w],   # on an edge: out (strict)
        [np.nextafter(n0 - w, np.inf), e0],                        # just inside: in
        [n0 + 149.999, e0 + 149.999],                              # corner, inside: in
        [n0 + 151, e0],                                            # outside: out
    ]
    assert in_test_region(rows, [P1]).tolist() == [True, False, False, False, False, True, True, False]
    # any of several boxes, each with its own half width
    assert in_test_region([[0, 0], [100, 0], [0, 400]], [[0, 0], [0, 390]], [50.0, 20.0]).tolist() == [True, False, True]
    assert in_test_region([[0, 0]], []).tolist() == [False]


def test_training_tuples_by_hand():
    #          0      1          2      3           4      5
    xs = [0.0, 10.0, 10.0 + 1e-9, 35.0, 60.0, 110.0]
    ts = hand([[x, 0.0] for x in xs])
    # positives: within 10 m inclusive (query_radius includes r), self excluded, ascending
    assert ts.positives(0).tolist() == [1]           # 10.0 exactly is in, 10.000000001 is not
    assert ts.positives(1).tolist() == [0, 2]
    assert ts.positives(3).tolist() == []
    assert ts.positives(0).dtype == np.int64
    # negatives: everything not within 50 m; at exactly 50 m a row is neither
    assert ts.non_negatives(0).tolist() == [0, 1, 2, 3]
    assert ts.negatives(0).tolist() == [4, 5]
    assert ts.non_negatives(4).tolist() == [1, 2, 3, 4, 5]   # 10 -> 60 is exactly 50 m; 110 too
    assert ts.negatives(4).tolist() == [0]
    assert ts.num_negatives(4) == 1 and ts.num_negatives().tolist() == [2, 1, 1, 1, 1, 4]
    assert ts.is_negative(0, [5, 4, 3, 0]).tolist() == [True, True, False, False]
    assert ts.num_positives().tolist() == [1, 2, 1, 0, 0, 0]


def test_sample_negatives_is_uniform_distinct_and_never_materialises(monkeypatch):
    rng = np.random.default_rng(0)
    coords = np.c_[np.arange(200) * 7.0, np.zeros(200)]   # row 100's neighbourhood: rows 93..107
    ts = hand(coords)
    excluded = set(ts.non_negatives(100).tolist())
    assert excluded == set(range(93, 108))
    monkeypatch.setattr(TrainingSet, "negatives", lambda self, i: pytest.fail("materialised"))
    counts = np.zeros(200)
    draws = 4000
    for _ in range(draws):
        s = ts.sample_negatives(100, 10, rng)
        assert len(set(s.tolist())) == 10 and not excluded & set(s.tolist())
        counts[s] += 1
    avail = 200 - len(excluded)
    expected = draws * 10 / avail  # every negative equally likely
    neg = [j for j in range(200) if j not in excluded]
    assert counts[list(excluded)].sum() == 0
    assert np.abs(counts[neg] - expected).max() < 5 * np.sqrt(expected)
    assert ts.sample_negatives(100, avail, rng).size == avail  # all of them
    with pytest.raises(PrbenchError, match=f"only {avail} negatives, {avail + 1} requested"):
        ts.sample_negatives(100, avail + 1, rng)


def test_official_dict_layout_and_the_streamed_pickle(tmp_path):
    ts = hand([[x, 0.0] for x in [0, 5, 70, 75, 200]])
    d = ts.to_official(np.random.default_rng(1))
    assert list(d) == [0, 1, 2, 3, 4]
    assert list(d[0]) == ["query", "positives", "negatives"]
    assert d[0]["query"] == "hand/r/p/0.bin" and d[0]["positives"] == [1]
    assert sorted(d[0]["negatives"]) == [2, 3, 4]
    path = write_official_training(ts, tmp_path / "t.pickle", rng=np.random.default_rng(1), progress=False)
    with open(path, "rb") as f:
        loaded = pickle.load(f)
    assert type(loaded) is dict and list(loaded) == list(d)
    for i in d:
        assert loaded[i]["query"] == d[i]["query"] and loaded[i]["positives"] == d[i]["positives"]
        assert sorted(loaded[i]["negatives"]) == sorted(d[i]["negatives"])
        assert all(type(x) is int for x in loaded[i]["negatives"])


def test_streamed_pickle_batches_of_1000(tmp_path):
    ts = hand(np.c_[np.arange(2345) * 3.0, np.zeros(2345)])
    with open(write_official_training(ts, tmp_path / "t.pickle", progress=False), "rb") as f:
        loaded = pickle.load(f)
    assert list(loaded) == list(range(2345))
    assert loaded[2000]["positives"] == [1997, 1998, 1999, 2001, 2002, 2003]
    assert len(loaded[2344]["negatives"]) == 2345 - 17


def test_npz_round_trip_without_pickle(tmp_path):
    ts = hand([[x, 0.0] for x in [0, 5, 70, 75, 200]])
    ts.parts = [("hand", "r", 0, 5)]
    path = ts.save(tmp_path / "t.npz")
    with np.load(path, allow_pickle=False) as z:
        assert "nn_idx" in z.files
    back = load_prepared(path)
    assert back.files == ts.files and back.parts == ts.parts and back.data_hash == "h"
    for i in range(5):
        assert back.positives(i).tolist() == ts.positives(i).tolist()
        assert back.negatives(i).tolist() == ts.negatives(i).tolist()
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(PrbenchError, match="not a prbench prepared file"):
        load_prepared(tmp_path / "junk.npz")


def test_evaluation_neighbours_by_hand():
    db = [np.array([[0.0, 0], [30, 0], [60, 0]]), np.array([[25.0, 0], [55, 0]]), np.array([[100.0, 0]])]
    rows = [np.array([0, 2]), np.array([1]), np.array([], dtype=int)]
    ptr, idx = evaluation_neighbours(db, rows, 25.0)
    es = EvaluationSet("hand", ["a", "b", "c"], [["a0", "a1", "a2"], ["b0", "b1"], ["c0"]], db, rows, ptr, idx, "h")
    assert es.num_queries == 3 and es.num_pairs == 6
    assert es.query_files == [["a0", "a2"], ["b1"], []]
    assert es.true_neighbours(0, 0, 1).tolist() == [0]      # (0,0) -> (25,0) at exactly 25 m: in
    assert es.true_neighbours(0, 1, 1).tolist() == [1]      # (60,0) -> (55,0)
    assert es.true_neighbours(0, 0, 2).tolist() == []
    assert sorted(es.true_neighbours(1, 0, 0).tolist()) == [1, 2]  # (55,0) -> 30 and 60
    assert es.true_neighbours(1, 0, 1).tolist() == []       # own run: empty
    db_o, q_o = es.to_official()
    assert db_o[1] == {0: {"query": "b0", "northing": 25.0, "easting": 0.0},
                       1: {"query": "b1", "northing": 55.0, "easting": 0.0}}
    assert list(q_o[0][1]) == ["query", "northing", "easting", 1, 2]
    assert q_o[2] == {}
    assert type(q_o[0][0]["northing"]) is float and type(q_o[1][0][0][0]) is int


# -- from a tree ----------------------------------------------------------------------------------

def test_baseline_training_and_validation_from_the_tree(benchmark_root, prbench_home):
    ts = training_set(benchmark_root, "baseline", progress=False)
    vs = validation_set(benchmark_root, "baseline", progress=False)
    assert ts.protocol == "baseline" and ts.kind == "training" and vs.kind == "validation"
    assert not any("2015-11-13-10-28-08" in f for f in ts.files + vs.files)  # never trained on
    assert all(f.startswith("oxford/") and "/pointcloud_20m_10overlap/" in f for f in ts.files)
    assert not in_test_region(ts.coords, [P1, [5735611.299219, 620540.270327], [5735237.358209, 620543.094379],
                                          [5734749.303802, 619932.693364]]).any()
    assert in_test_region(vs.coords, [P1]).all() and len(vs) > 0
    assert len(ts) + len(vs) == 44 * 10
    assert [p[1] for p in ts.parts][:2] == ["2014-05-06-12-54-54", "2014-05-14-13-46-12"]
    assert ts.radii == {"positive": 10.0, "negative": 50.0}
    # the refine protocol validates on the same test_queries_baseline, as the official code
    assert validation_set(benchmark_root, "refine", progress=False).files == vs.files


def test_refine_order_and_frames(benchmark_root, prbench_home):
    ts = training_set(benchmark_root, "refine", progress=False)
    datasets = [p[0] for p in ts.parts]
    assert datasets == ["residential"] * 5 + ["university"] * 5 + ["oxford"] * 44
    assert ts.radii["positive"] == 12.5
    first_oxford = next(p[2] for p in ts.parts if p[0] == "oxford")
    for i in (0, first_oxford - 1):  # an in-house row never has an Oxford row in its neighbourhood
        assert (ts.non_negatives(i) < first_oxford).all()
    assert (ts.non_negatives(first_oxford) >= first_oxford).all()


def test_evaluation_sets_from_the_tree(benchmark_root, prbench_home):
    es = evaluation_set(benchmark_root, "oxford", progress=False)
    assert es.runs == OXFORD_TEST_RUNS and es.num_pairs == 506
    assert all(len(f) == 6 for f in es.database_files)            # every row of the run
    assert all(np.all(in_test_region(c, [P1])) for c in es.query_coords)
    bd = evaluation_set(benchmark_root, "bd", progress=False)       # alias; every row a query
    assert bd.dataset == "business" and bd.query_files == bd.database_files
    us = evaluation_set(benchmark_root, "us", progress=False)
    assert 0 < us.num_queries < sum(map(len, us.database_files))
    q = es.query_sets
    assert list(q[0][0])[:3] == ["query", "northing", "easting"] and list(q[0][0])[3:] == list(range(1, 23))


def test_cache_is_keyed_by_the_inputs_and_never_stale(benchmark_copy, prbench_home, tmp_path):
    cache = tmp_path / "cache"
    a = training_set(benchmark_copy, "baseline", cache_dir=cache, progress=False)
    files = sorted(cache.glob("training-baseline-*.npz"))
    assert len(files) == 1
    again = training_set(benchmark_copy, "baseline", cache_dir=cache, progress=False)
    assert again.data_hash == a.data_hash and sorted(cache.glob("training-baseline-*.npz")) == files
    # move one submap of a training run by 1 km: new hash, new file, new tuples
    csv = benchmark_copy / "oxford" / OXFORD_TEST_RUNS[0] / "pointcloud_locations_20m_10overlap.csv"
    lines = csv.read_text().splitlines()
    ts_, n, e = lines[1].split(",")
    lines[1] = f"{ts_},{float(n) - 1000:f},{e}"
    replace_bytes(csv, ("\n".join(lines) + "\n").encode())
    b = training_set(benchmark_copy, "baseline", cache_dir=cache, progress=False)
    assert b.data_hash != a.data_hash and len(list(cache.glob("training-baseline-*.npz"))) == 2
    k = b.files.index(f"oxford/{OXFORD_TEST_RUNS[0]}/pointcloud_20m_10overlap/{ts_}.bin")
    assert b.positives(k).tolist() == [] and a.positives(k).tolist() != []
    # the evaluation sets are unaffected by a training CSV
    e1 = evaluation_set(benchmark_copy, "oxford", cache_dir=cache, progress=False)
    assert e1.data_hash == evaluation_set(benchmark_copy, "oxford", cache_dir=cache, progress=False).data_hash


def test_synthetic_names_need_a_twin(benchmark_root):
    from prbench.data.sources import dataset_names

    assert dataset_names("oxford,us,RA", synthetic=False) == ["oxford", "university", "residential"]
    from prbench.catalog import DATASETS

    if "synth-oxford" not in DATASETS:
        pytest.skip("the synthetic cards (datasets/synth-*.yaml) are not in this checkout yet")
    assert dataset_names(["oxford", "bd"], synthetic=True) == ["synth-oxford", "synth-bd"]
    assert dataset_names(["synth-oxford"], synthetic=True) == ["synth-oxford"]


def test_protocol_typo_gets_a_close_match():
    from prbench.data.sources import protocol

    assert protocol("Baseline")["train"] == ["oxford"]
    assert protocol("refine")["train"] == ["residential", "university", "oxford"]
    with pytest.raises(PrbenchError, match="unknown protocol 'refien'; did you mean 'refine'"):
        protocol("refien")


def test_resolve_source(benchmark_root, monkeypatch):
    import prbench.data.synthetic as synthetic
    from prbench.data.sources import Source, resolve_source

    real = resolve_source(benchmark_root.parent)
    assert real == Source(benchmark_root.resolve(), False) and resolve_source(real) is real
    calls = []
    monkeypatch.setattr(synthetic, "ensure_tree", lambda size="cpu", seed=0: calls.append((size, seed)) or benchmark_root)
    s = resolve_source(synthetic=True, size="smoke", seed=3)
    assert calls == [("smoke", 3)] and s.synthetic and (s.size, s.seed) == ("smoke", 3)
    assert resolve_source(benchmark_root, synthetic=True).synthetic and len(calls) == 1  # a named tree
    with pytest.raises(PrbenchError, match="unknown synthetic size 'huge'"):
        resolve_source(synthetic=True, size="huge")


@pytest.mark.filterwarnings("ignore:prbench.data.queries is deprecated:DeprecationWarning")
def test_the_queries_import_path_re_exports_the_data_modules():
    """The deprecated path still serves every name, for one release (tests/test_registry.py: its warning)."""
    from prbench.data import build, neighbours, official, prepare, queries, sets

    for name in queries.__all__:
        assert any(vars(m).get(name, queries) is getattr(queries, name)
                   for m in (neighbours, sets, official, build, prepare)), name
    assert {"training_set", "validation_set", "evaluation_set", "load_prepared", "load_official_training",
            "build_training_set", "training_places_set", "TrainingSet", "EvaluationSet", "prepare"} <= set(queries.__all__)
