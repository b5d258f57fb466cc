"""Hard-negative mining (reference §6): the schedule, the hard set from cached descriptors, the
random fill, and that mined negatives are nearer in descriptor space than random ones."""

import numpy as np
import pytest
from fixtures_train import hand_set

from prbench.errors import PrbenchError, UnknownNameError
from prbench.mining import (LatentKNNMiner, RandomNegatives, build_miner, hard_negatives,
                            kdtree_nearest_rows, nearest_rows)
from prbench.catalog import MINERS

# the street of test_tuples: x = 0, 5, 8, 30, 60, 65, 120, 200; negatives of row 0 = {4, 5, 6, 7}
X = [0, 5, 8, 30, 60, 65, 120, 200]


@pytest.fixture()
def street():
    return hand_set(np.stack([X, np.zeros(len(X))], axis=1))


def cache():
    # descriptors: distance to the query's descriptor (0, 0) is |first coordinate| for rows 4..7
    c = np.zeros((8, 2), dtype=np.float32)
    c[4], c[5], c[6], c[7] = (0.9, 0), (0.1, 0), (0.5, 0), (2.0, 0)
    c[:4] = (5, 5)  # not negatives of row 0: must never be picked
    return c


def test_registered_miners():
    assert {"latent_knn", "none"} <= set(MINERS.names())  # plugins may add more
    assert MINERS.get("latent_knn") is LatentKNNMiner and MINERS.get("none") is RandomNegatives
    assert isinstance(build_miner("none"), RandomNegatives)
    assert isinstance(build_miner("official", hard=5, sampled=4000), LatentKNNMiner)
    with pytest.raises(PrbenchError, match="takes no parameter 'k'"):
        build_miner("latent_knn", k=3)
    with pytest.raises(UnknownNameError):
        build_miner("hard")
    with pytest.raises(PrbenchError, match="hard .* must not exceed"):
        build_miner("latent_knn", sampled=4, hard=5)


def test_official_schedule_from_epoch_6_at_iteration_29_mod_700():
    m = LatentKNNMiner()  # PointNetVLAD: epoch > 5 and i % 700 == 29
    assert not m.due(5, 29)
    assert m.due(6, 29) and m.due(6, 729) and m.due(19, 1429)
    assert not m.due(6, 28) and not m.due(6, 30) and not m.due(7, 700)
    soe = LatentKNNMiner(start_epoch=6, refresh_every=10000, refresh_offset=29, sampled=4000, hard=5)
    assert soe.due(6, 29) and soe.due(6, 10029) and not soe.due(6, 729)
    assert not RandomNegatives().due(10, 29)


def test_random_negatives_until_the_cache_exists(street):
    m = LatentKNNMiner(start_epoch=0, refresh_every=1, refresh_offset=0, sampled=4, hard=2)
    assert not m.active
    rng = np.random.default_rng(0)
    draws = {tuple(sorted(m.negatives(street, 0, None, 2, rng))) for _ in range(200)}
    assert len(draws) == 6  # every pair of the 4 negatives: uniform random, no descriptor needed
    m.refresh(cache())
    assert m.active


def test_hard_negatives_are_the_nearest_cached_descriptors(street):
    rng = np.random.default_rng(0)
    q = np.array([0.0, 0.0])
    # sampled >= the 4 negatives: all of them; the 2 nearest are 5 (0.1) then 6 (0.5)
    assert hard_negatives(street, 0, q, cache(), sampled=4000, hard=2, rng=rng).tolist() == [5, 6]
    assert hard_negatives(street, 0, q, cache(), sampled=4000, hard=3, rng=rng).tolist() == [5, 6, 4]
    # sampled = 1: the hard set is one random negative (the KD-tree only sees the sampled ones)
    seen = {int(hard_negatives(street, 0, q, cache(), sampled=1, hard=1, rng=rng)[0]) for _ in range(200)}
    assert seen == {4, 5, 6, 7}


def test_mined_tuple_is_hard_set_then_random_fill(street):
    m = LatentKNNMiner(start_epoch=0, refresh_every=1, refresh_offset=0, sampled=4000, hard=2)
    m.refresh(cache())
    rng = np.random.default_rng(0)
    fills = set()
    for _ in range(100):
        negs = m.negatives(street, 0, np.array([0.0, 0.0]), 3, rng)
        assert negs[:2].tolist() == [5, 6]
        assert negs[2] in (4, 7)  # a random negative not in the hard set
        fills.add(int(negs[2]))
    assert fills == {4, 7}
    # a query with too few negatives for the tuple
    assert m.negatives(street, 0, np.array([0.0, 0.0]), 5, rng) is None


def test_mined_negatives_are_nearer_in_descriptor_space_than_random_ones():
    rng = np.random.default_rng(3)
    coords = rng.uniform(0, 400, size=(300, 2))
    ts = hand_set(coords)
    desc = rng.normal(size=(300, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    m = LatentKNNMiner(start_epoch=0, refresh_every=1, refresh_offset=0, sampled=100, hard=5)
    m.refresh(desc)
    mined, rand = [], []
    for i in range(0, 300, 3):
        negs = m.negatives(ts, i, desc[i], 8, rng)
        dist = np.linalg.norm(desc[negs] - desc[i], axis=1)
        mined.append(dist[:5].mean())
        rand.append(dist[5:].mean())
        assert ts.is_negative(i, negs).all() and len(set(negs.tolist())) == 8
    assert np.mean(mined) < np.mean(rand) - 0.2


def test_cache_survives_a_state_dict_round_trip():
    m = LatentKNNMiner(sampled=4, hard=2)
    m.refresh(cache())
    n = LatentKNNMiner(sampled=4, hard=2)
    n.load_state_dict(m.state_dict())
    assert n.active and np.array_equal(n.cache, cache())
    assert not LatentKNNMiner().active


@pytest.mark.parametrize("n, dim, sampled, k", [(500, 256, 400, 10), (2000, 256, 2000, 10), (300, 16, 50, 2),
                                                 (60, 8, 60, 60)])
def test_the_nearest_rows_are_the_kdtrees_on_random_caches(n, dim, sampled, k):
    """The distance pass and sort pick the KD-tree's neighbours, in its order, on random caches of
    L2-normalised float32 descriptors (what the networks give), sampled as mining samples them."""
    rng = np.random.default_rng(n + dim)
    c = rng.standard_normal((n, dim)).astype(np.float32)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    for _ in range(20):
        rows = rng.choice(n, size=sampled, replace=False)
        q = c[rng.integers(n)] + 0.05 * rng.standard_normal(dim).astype(np.float32)
        assert nearest_rows(c, rows, q, k).tolist() == kdtree_nearest_rows(c, rows, q, k).tolist()


def test_near_neighbours_keep_the_kdtrees_order_where_a_float32_expansion_would_not():
    """Candidates 1e-4 to 4e-3 from the query (unit descriptors): |a|² + |b|² − 2a·b in float32
    reorders them (cancellation); the float64 differences keep the KD-tree's order."""
    rng = np.random.default_rng(0)
    q = rng.standard_normal(256).astype(np.float32)
    q /= np.linalg.norm(q)
    dirs = rng.standard_normal((40, 256))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    c = (q[None] + (np.arange(40, 0, -1) * 1e-4)[:, None] * dirs).astype(np.float32)
    rows = rng.permutation(40)
    x = c[rows]
    expansion = np.argsort((x * x).sum(1) + q @ q - 2 * x @ q, kind="stable")[:10]
    want = kdtree_nearest_rows(c, rows, q, 10).tolist()
    assert expansion.tolist() != want                  # the case has teeth
    assert nearest_rows(c, rows, q, 10).tolist() == want


def test_the_nearest_rows_break_ties_by_candidate_order_and_read_a_tensor_cache():
    import torch

    c = np.array([[1, 0], [0, 1], [1, 0], [-1, 0], [0, 1]], dtype=np.float32)
    q = np.array([1, 0], dtype=np.float32)
    assert nearest_rows(c, np.array([4, 2, 0, 1]), q, 3).tolist() == [1, 2, 0]      # rows 2, 0, then 4
    assert nearest_rows(torch.from_numpy(c), np.array([0, 2, 3]), torch.from_numpy(q), 2).tolist() == [0, 1]


def test_the_miner_mines_the_same_off_the_cpu_cache(street):
    """A miner moved to a device keeps the cache as NumPy (checkpoints) and its copy there; on the
    CPU it makes none; both pick the same negatives from the same draws."""
    a, b = LatentKNNMiner(sampled=4, hard=2), LatentKNNMiner(sampled=4, hard=2).to("cpu")
    a.refresh(cache())
    b.refresh(cache())
    assert b._device_cache is None and np.array_equal(a.cache, b.cache)
    q = np.zeros(2, dtype=np.float32)
    ra, rb = np.random.default_rng(3), np.random.default_rng(3)
    assert a.negatives(street, 0, q, 3, ra).tolist() == b.negatives(street, 0, q, 3, rb).tolist()
    import torch
    b.device = torch.device("meta")       # a device other than the CPU: the copy is made there
    b._place()
    assert b._device_cache is not None and b._device_cache.device.type == "meta"
