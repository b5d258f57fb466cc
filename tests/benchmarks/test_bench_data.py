"""``prepare`` at the real benchmark's scale (skipped by default; ``pytest tests/benchmarks/test_bench_data.py
--benchmark-only -s``).

The real tree is not available here, so the benchmark generates coordinates at its scale: 45
Oxford-like runs along one ~8 km loop through the four official test boxes (training submaps 10 m
apart, runs covering 75-100 % of the loop; test submaps 20 m apart, 23 full runs), and 3 x 5
in-house runs through their own boxes (10 m / 25 m). That is about 25,000 training and 12,000
evaluation submaps. The neighbour computations need only the coordinates, so

* ``test_bench_prepare_sets`` times exactly what ``prepare`` computes after validation (every
  training, validation and evaluation set, ``prbench.data.build.build_sets``) on in-memory
  coordinates;
* ``test_bench_official_approach`` times the official scripts' approach on the same coordinates
  (row loops with lists instead of the removed ``DataFrame.append``, the KD-tree radii, then one
  ``setdiff1d`` + ``shuffle`` per query, and one ``query_radius`` per evaluation key). Holding every
  official negative list needs ~17 GB, so its per-query training loop runs on the first 1,000
  queries of each set and is extrapolated linearly (said in the output);
* ``test_bench_prepare_end_to_end`` runs the real ``prepare`` (CSV reading, validation of every
  file's size, the sets, the NPZ files) on a tree of real-scale CSVs whose ``.bin`` files
  (about 48,000) are sparse (right size, no data: the point check is off), and measures its peak memory in a
  fresh process (``ru_maxrss``).
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fixtures_data import OXFORD_RUNS, OXFORD_TEST_RUNS
from prbench.data.files import BIN_BYTES
from prbench.data.validate import RunTable, TreeReport
from prbench.data.runs import card_runs, dataset_card

P = {
    "oxford": [[5735712.768124, 620084.402381], [5735611.299219, 620540.270327],
               [5735237.358209, 620543.094379], [5734749.303802, 619932.693364]],
    "university": [[363621.292362, 142864.19756], [364788.795462, 143125.746609], [363597.507711, 144011.414174]],
    "residential": [[360895.486453, 144999.915143], [362357.024536, 144894.825301], [361368.907155, 145209.663042]],
}
BUSINESS_CENTRE = [365420.77334, 143965.126316]


def _loop(centres, outside):
    """A closed route zig-zagging through each box (so about a third of it lies in boxes) and
    through ``outside`` points between them."""
    pts = []
    for k, c in enumerate(centres):
        c = np.asarray(c)
        pts += [c + [-80, -100], c + [80, 0], c + [-80, 100]]
        pts.append(np.asarray(outside[k % len(outside)]))
    pts.append(pts[0])
    return np.asarray(pts, dtype=np.float64)


def _sample(loop, spacing, start, length, lateral, rng):
    seg = np.diff(loop, axis=0)
    seglen = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate(([0.0], np.cumsum(seglen)))
    total = cum[-1]
    s = (start + np.arange(0.0, length, spacing) + rng.normal(0, 0.5, int(np.ceil(length / spacing)))) % total
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[k]) / seglen[k]
    xy = loop[k] + seg[k] * t[:, None]
    normal = np.c_[-seg[k, 1], seg[k, 0]] / seglen[k, None]
    return xy + normal * lateral + rng.normal(0, 1.0, xy.shape)


def real_scale(seed: int = 0) -> dict:
    """{(dataset, split): [(run, coords)]} at the real benchmark's scale."""
    rng = np.random.default_rng(seed)
    out: dict = {}
    outside = np.array([[5736500, 620200], [5735800, 621400], [5734500, 621000], [5733900, 619100]], float)
    centre = np.mean(P["oxford"], axis=0)
    lo, hi = 0.0, 1.0
    for _ in range(40):  # pull the outside points in until the loop is ~8.26 km (413 test submaps)
        lam = (lo + hi) / 2
        ox = _loop(P["oxford"], centre + lam * (outside - centre))
        lo, hi = (lam, hi) if np.hypot(*np.diff(ox, axis=0).T).sum() < 8280.0 else (lo, lam)
    total = float(np.hypot(*np.diff(ox, axis=0).T).sum())
    for r, run in enumerate(OXFORD_RUNS):
        cover = rng.uniform(0.8, 1.0) * total
        out.setdefault(("oxford", "train"), []).append(
            (run, _sample(ox, 10.0, rng.uniform(0, total), cover, rng.normal(0, 2), rng)))
        if run in OXFORD_TEST_RUNS:
            out.setdefault(("oxford", "test"), []).append(
                (run, _sample(ox, 20.0, rng.uniform(0, 20), total - 20.0, rng.normal(0, 2), rng)))
    for name, length in (("university", 2500.0), ("residential", 2500.0), ("business", 5000.0)):
        if name == "business":
            c = np.asarray(BUSINESS_CENTRE)
            loop = np.array([c, c + [1250, 0], c + [1250, 1250], c + [0, 1250], c])
        else:
            loop = _loop(P[name], [np.asarray(P[name][0]) + [400, -300], np.asarray(P[name][1]) + [300, 400]])
        total = float(np.hypot(*np.diff(loop, axis=0).T).sum())
        for k in range(1, 6):
            run = f"{name}_run{k}"
            lateral = rng.normal(0, 2)
            if name != "business":
                out.setdefault((name, "train"), []).append(
                    (run, _sample(loop, 10.0, rng.uniform(0, total), min(length, total), lateral, rng)))
            out.setdefault((name, "test"), []).append(
                (run, _sample(loop, 25.0, rng.uniform(0, 25), min(length, total) - 25.0, lateral, rng)))
    return out


SUB = {"oxford": {"train": ("pointcloud_20m_10overlap", "pointcloud_locations_20m_10overlap.csv"),
                  "test": ("pointcloud_20m", "pointcloud_locations_20m.csv")},
       "inhouse": {"train": ("pointcloud_25m_10", "pointcloud_centroids_10.csv"),
                   "test": ("pointcloud_25m_25", "pointcloud_centroids_25.csv")}}


def _where(dataset, run, split):
    top = "oxford" if dataset == "oxford" else "inhouse_datasets"
    sub, csv = SUB["oxford" if dataset == "oxford" else "inhouse"][split]
    return f"{top}/{run}", sub, csv


def _stamps(r: int, n: int) -> list[str]:
    return [str(1400000000000000 + r * 10**11 + 10**6 * k) for k in range(n)]


def fake_report(runs: dict) -> TreeReport:
    """A validated-tree report holding coordinates only (what build_sets consumes)."""
    rep = TreeReport(root=Path("/nonexistent"))
    for d in ("oxford", "university", "residential", "business"):
        rep.cards[d] = dataset_card(d)
    for r, ((d, split), items) in enumerate(sorted(runs.items())):
        selected = card_runs(rep.cards[d], split, sorted(run for run, _ in items))[0]
        for k, (run, xy) in enumerate(items):
            if run not in selected:  # Oxford training: every run but 2015-11-13-10-28-08
                continue
            base, sub, csv = _where(d, run, split)
            rep.runs.setdefault((d, split), []).append(run)
            rep.tables.setdefault((d, split), []).append(RunTable(
                d, split, run, f"{base}/{sub}", f"{base}/{csv}", _stamps(r * 100 + k, len(xy)), xy,
                hashlib.sha256(xy.tobytes()).hexdigest()))
    return rep


@pytest.fixture(scope="module")
def scale():
    runs = real_scale()
    rep = fake_report(runs)
    from prbench.data.sources import protocol

    protos = [protocol("baseline"), protocol("refine")]
    train_of = {p["name"]: list(p["train"]) for p in protos}
    evals = ["oxford", "university", "residential", "business"]
    return rep, protos, train_of, evals


def build_all(rep, protos, train_of, evals):
    from prbench.data.build import build_sets

    return {(kind, name): obj for kind, name, obj, _ in build_sets(rep, protos, train_of, evals)}


def test_bench_prepare_sets(benchmark, scale):
    sets = benchmark.pedantic(build_all, args=scale, rounds=3, iterations=1)
    counts = {f"{k}/{n}": (len(s) if hasattr(s, "positives") else [sum(map(len, s.database_files)), s.num_queries])
              for (k, n), s in sets.items()}
    training = len(sets[("training", "refine")])
    evaluation = sum(sum(map(len, s.database_files)) for (k, _), s in sets.items() if k == "evaluation")
    benchmark.extra_info.update(counts=counts, training_submaps=training, evaluation_submaps=evaluation)
    print(f"\nreal-scale sets: {json.dumps(counts)}; refine training {training}, evaluation database {evaluation}")
    assert 20000 < len(sets[("training", "baseline")]) < 26000 and evaluation > 11000
    assert sets[("evaluation", "oxford")].num_pairs == 506


# -- the official scripts' approach, on the same coordinates -----------------------------------------

def check_in_test_set(northing, easting, points, x_width=150, y_width=150):
    for point in points:
        if point[0] - x_width < northing and northing < point[0] + x_width and \
                point[1] - y_width < easting and easting < point[1] + y_width:
            return True
    return False


SUBSET = 1000


def official_training(rows, points, r_pos, subset=SUBSET):
    """Row loop + KD-tree radii + the per-query loop on the first ``subset`` queries."""
    from sklearn.neighbors import KDTree

    t0 = time.perf_counter()
    kept = [(f, n, e) for f, n, e in rows if not check_in_test_set(n, e, points)]
    xy = np.array([[n, e] for _, n, e in kept])
    tree = KDTree(xy)
    ind_nn = tree.query_radius(xy, r=r_pos)
    ind_r = tree.query_radius(xy, r=50)
    t1 = time.perf_counter()
    index = list(range(len(kept)))
    queries = {}
    for i in range(min(subset, len(kept))):
        positives = np.setdiff1d(ind_nn[i], [i]).tolist()
        negatives = np.setdiff1d(index, ind_r[i]).tolist()
        random.shuffle(negatives)
        queries[i] = {"query": kept[i][0], "positives": positives, "negatives": negatives}
    t2 = time.perf_counter()
    estimate = (t1 - t0) + (t2 - t1) * len(kept) / max(min(subset, len(kept)), 1)
    return queries, estimate


def official_evaluation(runs, points, business=False):
    from sklearn.neighbors import KDTree

    trees, tests = [], []
    for run, xy in runs:
        trees.append(KDTree(xy))
        tests.append([(n, e) for n, e in xy if business or check_in_test_set(n, e, points)])
    sets = [dict() for _ in runs]
    for i, tree in enumerate(trees):
        for j in range(len(tests)):
            if i == j:
                continue
            for key, (n, e) in enumerate(tests[j]):
                sets[j].setdefault(key, {})[i] = tree.query_radius(np.array([[n, e]]), r=25)[0].tolist()
    return sets


def official_all(runs):
    ox_rows = [(f"{_where('oxford', run, 'train')[0]}/{k}", n, e) for run, xy in runs[("oxford", "train")]
               if run != "2015-11-13-10-28-08" for k, (n, e) in enumerate(xy)]
    inhouse_rows = [(f"{run}/{k}", n, e) for d in ("residential", "university") for run, xy in runs[(d, "train")]
                    for k, (n, e) in enumerate(xy)]
    all_p = P["oxford"] + P["university"] + P["residential"]
    base, est_base = official_training(ox_rows, P["oxford"], 10)
    refine, est_refine = official_training(inhouse_rows + ox_rows, all_p, 12.5)
    t = time.perf_counter()
    ev = {d: official_evaluation(runs[(d, "test")], P.get(d, []), business=d == "business")
          for d in ("oxford", "university", "residential", "business")}
    t_eval = time.perf_counter() - t
    return base, refine, ev, est_base + est_refine + t_eval


def test_bench_official_approach(benchmark, scale):
    runs = real_scale()
    base, refine, ev, estimate = benchmark.pedantic(official_all, args=(runs,), rounds=1, iterations=1)
    measured = benchmark.stats.stats.min
    sets = build_all(*scale)
    ts = sets[("training", "baseline")]
    for i in range(SUBSET):  # the same neighbour sets
        assert ts.positives(i).tolist() == base[i]["positives"]
        assert ts.negatives(i).tolist() == sorted(base[i]["negatives"])
    tr = sets[("training", "refine")]
    for i in range(0, SUBSET, 10):
        assert tr.positives(i).tolist() == refine[i]["positives"]
        assert tr.num_negatives(i) == len(refine[i]["negatives"])
    es = sets[("evaluation", "oxford")]
    q = es.query_sets
    for n in range(0, 23, 5):
        for i in range(0, len(q[n]), 7):
            for m in range(23):
                if m != n:
                    assert q[n][i][m] == ev["oxford"][n][i][m]
    t = time.perf_counter()
    build_all(*scale)
    ours = time.perf_counter() - t
    benchmark.extra_info.update(official_estimate_s=estimate, measured_s=measured, prbench_s=ours,
                                ratio=estimate / ours)
    print(f"\nofficial approach: {measured:.1f} s measured with the per-query training loop on {SUBSET} "
          f"queries per set, {estimate:.1f} s extrapolated to every query (and ~17 GB to hold the "
          f"negatives); prbench {ours:.2f} s: {estimate / ours:.0f}x")


# -- end to end, on disk ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def disk_tree(tmp_path_factory):
    """The real-scale CSVs, and sparse .bin files of the right size (no data written)."""
    from prbench.data.files import write_locations

    root = tmp_path_factory.mktemp("realscale") / "benchmark_datasets"
    runs = real_scale()
    n_files = 0
    for r, ((d, split), items) in enumerate(sorted(runs.items())):
        for k, (run, xy) in enumerate(items):
            base, sub, csv = _where(d, run, split)
            stamps = _stamps(r * 100 + k, len(xy))
            write_locations(root / base / csv, stamps, xy[:, 0], xy[:, 1])
            folder = root / base / sub
            folder.mkdir(parents=True, exist_ok=True)
            for s in stamps:
                with open(folder / f"{s}.bin", "wb") as f:
                    f.truncate(BIN_BYTES)
            n_files += len(stamps)
    return root, n_files


PEAK_SCRIPT = r"""
import json, os, resource, sys, time


def peak_mib():
    # VmHWM is this process's own high-water mark; ru_maxrss of a child on Linux starts from the
    # parent's RSS at fork (a pytest process holding GBs would be counted)
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


from prbench.data.prepare import prepare
import sklearn.neighbors, pandas  # imported before the baseline is read
base = peak_mib()
t = time.perf_counter()
prepare(sys.argv[1], sys.argv[2], progress=False, check_points=False)
print(json.dumps({"seconds": time.perf_counter() - t, "peak_rss_mib": peak_mib(), "rss_after_imports_mib": base}))
"""


def test_bench_prepare_end_to_end(benchmark, disk_tree, tmp_path):
    from prbench.data.prepare import prepare

    root, n_files = disk_tree
    os.environ.setdefault("PRBENCH_HOME", str(tmp_path / "home"))
    out = benchmark.pedantic(prepare, args=(root, tmp_path / "out"),
                             kwargs=dict(progress=False, check_points=False), rounds=2, iterations=1)
    size = sum(f.stat().st_size for f in Path(out).iterdir())
    env = {**os.environ, "PRBENCH_NO_PROGRESS": "1"}
    res = subprocess.run([sys.executable, "-c", PEAK_SCRIPT, str(root), str(tmp_path / "out2")],
                         capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr
    peak = json.loads(res.stdout.strip().splitlines()[-1])
    benchmark.extra_info.update(files=n_files, output_mib=size / 2**20, **peak)
    print(f"\nprepare end to end: {n_files} .bin files validated, {size / 2**20:.0f} MiB written; fresh process: "
          f"{peak['seconds']:.2f} s, peak RSS {peak['peak_rss_mib']:.0f} MiB "
          f"({peak['rss_after_imports_mib']:.0f} MiB after imports)")
    assert peak["peak_rss_mib"] < 2048
