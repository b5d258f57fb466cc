"""The evaluator on hand-built cases (expected values as fractions), against a float64 brute-force
ranking and against the official per-query KD-tree loop."""

from __future__ import annotations

import json
import logging
from fractions import Fraction

import numpy as np
import pytest

from prbench.errors import DataError
from prbench.evaluate import average_recall, one_percent_threshold


def pct(fr) -> float:
    return float(Fraction(fr) * 100)


def line(xs):
    """1-D positions as 2-D descriptors (x, 0)."""
    return np.array([[float(x), 0.0] for x in xs])


def qsets(lists):
    """The official query structure from ``lists[n][i] = {m: [...]}``."""
    return [{i: {"query": f"r{n}/{i}.bin", "northing": 0.0, "easting": 0.0, **entry}
             for i, entry in enumerate(run)} for n, run in enumerate(lists)]


@pytest.mark.parametrize("size,expected", [
    (1, 1), (49, 1), (50, 1),      # round(0.5) = 0 (half to even), then max(., 1)
    (149, 1), (150, 2), (151, 2),
    (250, 2),                      # round(2.5) = 2
    (350, 4),                      # round(3.5) = 4
    (449, 4), (450, 4), (451, 5),  # round(4.5) = 4
    (2600, 26),
])
def test_one_percent_threshold_rounds_half_to_even(size, expected):
    assert one_percent_threshold(size) == expected


def test_two_runs_by_hand():
    db = [line([0, 10, 20]), line([0, 10, 20, 30])]
    queries = [line([1, 19]), line([9, 29, 100])]
    sets = qsets([
        [{1: [1, 2]}, {1: [3]}],                # run 0's queries against database 1
        [{0: [1]}, {0: [0]}, {0: []}],          # run 1's; the last has no true neighbour: skipped
    ])
    r = average_recall(db, queries, sets)
    # pair (db 0, queries 1): ranks of the first true neighbour 0 and 2 -> R@1 1/2, R@3 2/2
    # pair (db 1, queries 0): ranks 1 and 2 -> R@1 0/2, R@2 1/2, R@3 2/2
    p01, p10 = r.pairs
    assert (p01.m, p01.n, p01.num_evaluated, p01.num_queries) == (0, 1, 2, 3)
    assert (p10.m, p10.n, p10.num_evaluated) == (1, 0, 2)
    assert p01.recall_at_n[:3].tolist() == [pct("1/2"), pct("1/2"), pct(1)]
    assert p10.recall_at_n[:3].tolist() == [pct(0), pct("1/2"), pct(1)]
    assert r.recall_at_n.shape == (25,)
    assert r.recall_at_1 == pct("1/4")              # (1/2 + 0) / 2
    assert r.recall_at_n[1] == pct("1/2")
    assert r.recall_at_n[24] == pct(1)
    # 1% cut-off = max(round(3/100), 1) = 1 and max(round(4/100), 1) = 1
    assert (p01.threshold, p10.threshold) == (1, 1)
    assert r.recall_at_1pct == pct("1/4")           # (1/2 + 0/2) / 2
    # top-1 similarity: only q1_0 = (9, 0) is right at rank 0, against (10, 0)
    assert r.average_similarity == 90.0
    assert p01.top1_similarity == 90.0 and p10.top1_similarity is None
    json.dumps(r.to_dict())  # serialisable


def test_ties_go_to_the_lower_database_index():
    db = [line([1, -1, 5]), line([0])]
    queries = [line([0]), line([0])]
    # q at 0: rows 0 and 1 of database 0 are both at distance 1
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [1]}]]))
    (p01, p10) = r.pairs
    assert p01.recall_at_n[0] == pct(0) and p01.recall_at_n[1] == pct(1)  # row 0 comes first
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [0]}]]))
    assert r.pairs[0].recall_at_n[0] == pct(1)
    # two tied true neighbours: rank 0 either way
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [1, 0]}]]))
    assert r.pairs[0].recall_at_n[0] == pct(1)


def test_near_ties_beyond_float32_are_ordered_exactly():
    # keys 1 + 4e-12 and 1 differ far below float32's resolution: the float64 order decides
    db = [np.array([[1.0 + 2e-12, 0.0], [1.0, 0.0], [3.0, 0.0]]), line([0])]
    queries = [line([0]), line([0])]
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [0]}]]))
    assert r.pairs[0].recall_at_n[:2].tolist() == [pct(0), pct(1)]   # row 1 is nearer
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [1]}]]))
    assert r.pairs[0].recall_at_n[0] == pct(1)


def test_empty_true_neighbour_lists_are_skipped_and_empty_pairs_excluded(caplog):
    db = [line([0, 10]), line([0, 10]), line([0, 10])]
    queries = [line([0]), line([0, 10]), line([0])]
    sets = qsets([
        [{1: [0], 2: []}],
        [{0: [1], 2: []}, {0: [], 2: []}],   # run 1's queries have nothing in database 2
        [{0: [0], 1: [0]}],
    ])
    with caplog.at_level(logging.WARNING, logger="prbench.evaluate"):
        r = average_recall(db, queries, sets)
    assert r.excluded_pairs == [(2, 0), (2, 1)]
    assert "2 of 6 run pairs" in caplog.text
    assert [(p.m, p.n) for p in r.pairs] == [(0, 1), (0, 2), (1, 0), (1, 2)]
    # (0,1): the one evaluated query at 0 wants row 1 -> rank 1; (0,2): rank 0; (1,0): rank 0; (1,2): rank 0
    assert r.recall_at_1 == pct(Fraction(0 + 1 + 1 + 1, 4))
    assert r.pairs[0].num_evaluated == 1 and r.pairs[0].num_queries == 2


def test_all_pairs_empty_is_an_error():
    db = [line([0]), line([0])]
    with pytest.raises(DataError, match="nothing to evaluate"):
        average_recall(db, [line([0]), line([0])], qsets([[{1: []}], [{0: []}]]))


def test_macro_average_versus_pooled():
    db = [line([0, 10, 20, 30]), line([0, 10, 20, 30])]
    queries = [line([0]), line([0, 10, 20])]
    sets = qsets([
        [{1: [0]}],                                   # 1 query, right at rank 0
        [{0: [0]}, {0: [3]}, {0: [3]}],               # 3 queries: ranks 0, 3 and 2
    ])
    r = average_recall(db, queries, sets)
    (p01, p10) = r.pairs
    assert p01.recall_at_n[:4] == pytest.approx([pct("1/3"), pct("1/3"), pct("2/3"), pct(1)], abs=1e-12)
    assert p10.recall_at_n[0] == pct(1)
    # macro: the mean of the pairs' recalls; pooled: hits over all evaluated queries
    assert r.recall_at_1 == pytest.approx(pct(Fraction(1, 2) * (Fraction(1, 3) + 1)), abs=1e-12)  # 2/3
    assert r.recall_at_n[2] == pytest.approx(pct(Fraction(1, 2) * (Fraction(2, 3) + 1)), abs=1e-12)  # 5/6
    assert r.pooled_recall_at_n[0] == pct("2/4")
    assert r.pooled_recall_at_n[2] == pct("3/4")
    assert r.recall_at_1pct == pytest.approx(pct("2/3"), abs=1e-12)  # cut-off 1: as R@1
    assert r.pooled_recall_at_1pct == pct("2/4")


@pytest.mark.parametrize("size,rank,hit", [
    (250, 2, False),   # cut-off 2: ranks 0-1
    (350, 2, True),    # cut-off 4: ranks 0-3
    (50, 0, True), (50, 1, False),   # cut-off 1
])
def test_one_percent_cut_off_in_the_protocol(size, rank, hit):
    db = [line(np.arange(size, dtype=float) + 1.0), line([0])]
    queries = [line([0]), line([0])]
    # the query at 0 ranks database row j at position j; its only true neighbour is row `rank`
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [rank]}]]))
    assert r.pairs[0].recall_at_1pct == (pct(1) if hit else pct(0))


def test_the_25_neighbour_cap_versus_uncapped():
    size = 2600  # cut-off 26 > the 25 neighbours retrieved
    db = [line(np.arange(size, dtype=float) + 1.0), line([0])]
    queries = [line([0]), line([0])]
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [25]}]]))
    p = r.pairs[0]
    assert p.threshold == 26
    assert p.recall_at_1pct == pct(0)           # official: rank 25 is not among the 25 retrieved
    assert p.recall_at_1pct_uncapped == pct(1)  # extra: the first 26
    assert p.recall_at_n[-1] == pct(0)
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [24]}]]))
    assert r.pairs[0].recall_at_1pct == pct(1) and r.pairs[0].recall_at_n[-1] == pct(1)
    assert r.pairs[0].recall_at_n[-2] == pct(0)


def test_a_database_smaller_than_25_retrieves_all_of_it():
    db = [line([0, 1, 2]), line([5])]
    queries = [line([0]), line([2.2])]
    r = average_recall(db, queries, qsets([[{1: [0]}], [{0: [0]}]]))
    p = r.pairs[0]  # ranks: 2, 1, 0 -> the true row 0 is third
    assert p.recall_at_n[:3].tolist() == [pct(0), pct(0), pct(1)] and p.recall_at_n[-1] == pct(1)


@pytest.mark.parametrize("bad,match", [
    (lambda db, q, s: (db[:1], q[:1], s[:1]), "at least 2 runs"),
    (lambda db, q, s: (db, q[:1], s), "2 database runs but 1 query runs"),
    (lambda db, q, s: (db, [q[0], np.full((1, 2), np.nan)], s), "NaN or infinite"),
    (lambda db, q, s: ([db[0], np.zeros((2, 3))], q, s), "different dimensions"),
    (lambda db, q, s: (db, [q[0], line([0, 1])], s), "2 query descriptors but 1 queries"),
    (lambda db, q, s: (db, q, qsets([[{1: [7]}], [{0: [0]}]])), "row 7 of database run 1"),
    (lambda db, q, s: (db, q, [s[0], {0: {"query": "x"}}]), "no true-neighbour list for database run 0"),
    (lambda db, q, s: (np.zeros((2, 2, 2)), q, s), "list over runs"),
])
def test_bad_inputs_are_named(bad, match):
    db = [line([0, 1]), line([0, 1])]
    q = [line([0]), line([0])]
    s = qsets([[{1: [0]}], [{0: [0]}]])
    with pytest.raises(DataError, match=match):
        average_recall(*bad(db, q, s))


# -- against references --------------------------------------------------------------------------

def brute_force(db, queries, sets, K=25):
    """Exact float64 distances, sorted with ties to the lower index; the official aggregation."""
    R = len(db)
    total, ones, sims = np.zeros(K), [], []
    for m in range(R):
        for n in range(R):
            if m == n:
                continue
            thr = max(int(round(len(db[m]) / 100.0)), 1)
            hits, one, ev = [0] * K, 0, 0
            for i, q in enumerate(queries[n]):
                true = sets[n][i][m]
                if not true:
                    continue
                ev += 1
                d = ((db[m].astype(np.float64) - q.astype(np.float64)) ** 2).sum(axis=1)
                order = np.lexsort((np.arange(len(d)), d))[:K]
                for j, k in enumerate(order):
                    if k in true:
                        hits[j] += 1
                        if j == 0:
                            sims.append(float(np.dot(q.astype(np.float64), db[m][k].astype(np.float64))))
                        break
                if set(order[:thr].tolist()) & set(true):
                    one += 1
            if ev:
                total += np.cumsum(hits) / float(ev) * 100
                ones.append(one / float(ev) * 100)
    n_pairs = len(ones)
    return total / n_pairs, float(np.mean(ones)), float(np.mean(sims))


def random_case(seed, duplicates=False, dim=16):
    rng = np.random.default_rng(seed)
    R = 4
    db = [rng.normal(size=(int(rng.integers(30, 60)), dim)).astype(np.float32) for _ in range(R)]
    if duplicates:
        for m in range(R):  # exact and near duplicates of other rows, and of the queries' neighbours
            k = len(db[m])
            db[m][k // 2:k // 2 + 5] = db[m][:5]
            near = db[m][5:10].astype(np.float64) + 1e-7 * rng.normal(size=(5, dim))
            db[m][10:15] = near.astype(np.float32)
    queries = [db[n][rng.choice(len(db[n]), 12, replace=False)] + 0.3 * rng.normal(size=(12, dim)).astype(np.float32)
               for n in range(R)]
    if duplicates:
        for n in range(R):
            queries[n][:3] = db[(n + 1) % R][:3]  # queries exactly on database rows
    lists = []
    for n in range(R):
        run = []
        for i in range(12):
            run.append({m: sorted(rng.choice(len(db[m]), int(rng.integers(0, 4)), replace=False).tolist())
                        for m in range(R) if m != n})
        lists.append(run)
    return db, queries, qsets(lists)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("duplicates", [False, True])
def test_matches_a_float64_brute_force_ranking(seed, duplicates):
    db, queries, sets = random_case(seed, duplicates)
    r = average_recall(db, queries, sets)
    ar, one, sim = brute_force(db, queries, sets)
    np.testing.assert_array_equal(r.recall_at_n, ar)
    assert r.recall_at_1pct == one
    assert r.average_similarity == pytest.approx(sim, rel=1e-12)


def official_loop(db, queries, sets):
    """The official get_recall / evaluate_model loop (KD-tree per database run, one query at a time)."""
    from sklearn.neighbors import KDTree

    recall, count, similarity, one_percent = np.zeros(25), 0, [], []
    for m in range(len(sets)):
        for n in range(len(sets)):
            if m == n:
                continue
            tree = KDTree(db[m])
            rec, top1, retrieved, evaluated = [0] * 25, [], 0, 0
            threshold = max(int(round(len(db[m]) / 100.0)), 1)
            for i in range(len(queries[n])):
                true = sets[n][i][m]
                if len(true) == 0:
                    continue
                evaluated += 1
                _, idx = tree.query(np.array([queries[n][i]]), k=25)
                for j in range(len(idx[0])):
                    if idx[0][j] in true:
                        if j == 0:
                            top1.append(np.dot(queries[n][i], db[m][idx[0][j]]))
                        rec[j] += 1
                        break
                if len(set(idx[0][0:threshold]).intersection(set(true))) > 0:
                    retrieved += 1
            one_percent.append(retrieved / float(evaluated) * 100)
            recall += np.array(np.cumsum(rec) / float(evaluated) * 100)
            count += 1
            similarity.extend(top1)
    return recall / count, float(np.mean(one_percent)), float(np.mean(similarity))


@pytest.mark.parametrize("seed", range(3))
def test_matches_the_official_loop_to_the_last_digit(seed):
    db, queries, sets = random_case(100 + seed)
    for n in range(len(sets)):  # the official loop divides by zero on an empty pair
        for i in range(len(sets[n])):
            for m in sets[n][i]:
                if isinstance(m, int) and not sets[n][i][m]:
                    sets[n][i][m] = [0]
    r = average_recall(db, queries, sets)
    ar, one, sim = official_loop(db, queries, sets)
    np.testing.assert_array_equal(r.recall_at_n, ar)
    assert r.recall_at_1pct == one
    assert r.average_similarity == pytest.approx(sim, rel=1e-6)  # official sums float32 products


def test_an_evaluation_set_is_accepted_in_place_of_the_official_structure():
    from prbench.data.sets import EvaluationSet
    from prbench.data.neighbours import evaluation_neighbours

    rng = np.random.default_rng(3)
    coords = [np.c_[np.linspace(0, 300, 40) + rng.normal(0, 2, 40), rng.normal(0, 2, 40)] for _ in range(3)]
    rows = [np.flatnonzero(c[:, 0] > 150) for c in coords]
    ptr, idx = evaluation_neighbours(coords, rows, 25.0)
    es = EvaluationSet("hand", ["a", "b", "c"], [[f"{k}/{i}.bin" for i in range(40)] for k in "abc"],
                       coords, rows, ptr, idx, "h")
    db = [np.c_[c / 100.0, rng.normal(0, 0.05, (40, 6))] for c in coords]
    queries = [db[n][rows[n]] for n in range(3)]
    a = average_recall(db, queries, es)
    b = average_recall(db, queries, es.query_sets)
    np.testing.assert_array_equal(a.recall_at_n, b.recall_at_n)
    assert a.recall_at_1pct == b.recall_at_1pct and a.runs == ["a", "b", "c"]


def test_an_evaluation_set_must_match_the_descriptors_run_by_run():
    from prbench.data.sets import EvaluationSet
    from prbench.data.neighbours import evaluation_neighbours

    coords = [np.array([[0.0, 0], [10, 0], [20, 0]]), np.array([[0.0, 0], [10, 0]])]
    rows = [np.array([0, 1, 2]), np.array([0, 1])]
    es = EvaluationSet("hand", ["a", "b"], [["a0", "a1", "a2"], ["b0", "b1"]], coords, rows,
                       *evaluation_neighbours(coords, rows, 25.0), "h")
    db = [np.zeros((3, 2)), np.zeros((2, 2))]
    with pytest.raises(DataError, match=r"2 runs of \[3, 2\] queries\) do not match the query descriptors \(2 runs of \[2, 3\]\)"):
        average_recall(db, [np.zeros((2, 2)), np.zeros((3, 2))], es)
