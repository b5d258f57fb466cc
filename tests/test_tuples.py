"""Tuple sampling as the official ``get_query_tuple``: positives within the radius, negatives
beyond it, the other-negative rule, faulty tuples; rotation about z; the point cloud store."""

import math

import numpy as np
import pytest
import torch
from fixtures_train import hand_set

from prbench.data.files import read_bin, write_bin
from prbench.data.tuples import (CloudStore, choose_other_negative, epoch_batches, epoch_order,
                                 load_cloud, random_angles, rotate_z, rotation_matrices, sample_tuple)
from prbench.data.subsample import farthest_point_indices

# rows on a street (northing in metres, easting 0):
#  row:      0    1    2    3     4     5     6      7
#  x:        0    5    8   30    60    65   120    200
# positives (<= 10 m): 0:{1,2} 1:{0,2} 2:{0,1} 3:{} 4:{5} 5:{4} 6:{} 7:{}
# negatives (> 50 m) of row 0: {4, 5, 6, 7}; of row 3: {6, 7} (|30-60| = 30, |30-65| = 35 <= 50)
# of row 4: {0, 1, 2, 6, 7}
X = [0, 5, 8, 30, 60, 65, 120, 200]


@pytest.fixture()
def street():
    return hand_set(np.stack([X, np.zeros(len(X))], axis=1))


def test_positives_and_negatives_of_the_hand_street(street):
    assert street.positives(0).tolist() == [1, 2]
    assert street.positives(4).tolist() == [5]
    assert street.positives(3).tolist() == []
    assert street.negatives(0).tolist() == [4, 5, 6, 7]
    assert street.negatives(3).tolist() == [6, 7]


def test_sampled_tuples_have_positives_within_and_negatives_beyond_the_radius():
    rng = np.random.default_rng(1)
    coords = rng.uniform(0, 150, size=(200, 2))
    ts = hand_set(coords)
    d = np.linalg.norm(coords[:, None] - coords[None], axis=-1)
    sampled = 0
    for i in range(len(ts)):
        t = sample_tuple(ts, i, 2, 6, rng)
        if isinstance(t, str):
            assert t == "few_positives" and len(ts.positives(i)) < 2
            continue
        sampled += 1
        assert len(set(t.positives)) == 2 and len(set(t.negatives)) == 6
        assert i not in t.positives
        assert (d[i, t.positives] <= 10).all()
        assert (d[i, t.negatives] > 50).all()
        assert t.indices().tolist() == [i, *t.positives, *t.negatives, t.other_negative]
    assert sampled > 10


def test_positives_are_drawn_at_random_among_the_querys_positives(street):
    rng = np.random.default_rng(0)
    seen = {tuple(sorted(sample_tuple(street, 0, 1, 2, rng).positives)) for _ in range(50)}
    assert seen == {(1,), (2,)}


def test_other_negative_rule(street):
    # query 0, chosen negative 4: excluded are the positives of 0 ({1, 2}) and of 4 ({5}). The
    # query itself and the negative itself are NOT excluded (the official code does not check
    # them), so n* is drawn from {0, 3, 4, 6, 7}.
    rng = np.random.default_rng(0)
    draws = {choose_other_negative(street, 0, np.array([4]), rng) for _ in range(300)}
    assert draws == {0, 3, 4, 6, 7}
    # with negatives 4 and 6: 6 has no positives, so the same set remains
    draws = {choose_other_negative(street, 0, np.array([4, 6]), rng) for _ in range(300)}
    assert draws == {0, 3, 4, 6, 7}


def test_no_possible_other_negative_is_a_faulty_tuple():
    # n* always exists for a consistent set (the query itself qualifies); a positive list that
    # covers every row (as a hand-edited official pickle could hold) leaves none
    class Covering:
        def __len__(self):
            return 3

        def positives(self, i):
            return np.arange(3)

        def num_negatives(self, i):
            return 2

        def sample_negatives(self, i, k, rng):
            return np.array([j for j in range(3) if j != i][:k])

    assert sample_tuple(Covering(), 0, 1, 2, np.random.default_rng(0)) == "no_other_negative"


def test_faulty_tuples(street):
    rng = np.random.default_rng(0)
    assert sample_tuple(street, 3, 1, 1, rng) == "few_positives"     # row 3 has no positive
    assert sample_tuple(street, 0, 3, 1, rng) == "few_positives"     # 2 positives < 3
    # row 4 (x = 60): negatives 0, 1, 2 (60, 55, 52 m), 6, 7 (60, 140 m); not 3 (30 m) nor 5
    assert sample_tuple(street, 4, 1, 6, rng) == "few_negatives"
    t = sample_tuple(street, 4, 1, 5, rng)
    assert sorted(t.negatives.tolist()) == [0, 1, 2, 6, 7]
    assert sample_tuple(street, 0, 2, 2, rng, chosen_negatives=np.array([4])) == "few_negatives"


def test_rotation_about_z_is_pc_times_r():
    # R(90°) = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]; (1, 0, 0) @ R = (0, -1, 0); (0, 1, 0) @ R = (1, 0, 0)
    r = rotation_matrices([math.pi / 2])[0]
    assert torch.allclose(r, torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), atol=1e-7)
    pc = torch.tensor([[[1.0, 0, 0], [0, 1, 0], [0.5, 0.5, 2]]])
    out = rotate_z(pc, [math.pi / 2])
    assert torch.allclose(out, torch.tensor([[[0.0, -1, 0], [1, 0, 0], [0.5, -0.5, 2]]]), atol=1e-6)
    # angle 30°: (2, 0, 1) @ R = (2 cos, -2 sin, 1) = (sqrt 3, -1, 1)
    out = rotate_z(torch.tensor([[[2.0, 0, 1]]]), [math.pi / 6])
    assert torch.allclose(out, torch.tensor([[[math.sqrt(3), -1.0, 1.0]]]), atol=1e-6)
    # the loader's numpy path gives the same
    arr = rotate_z(pc.numpy(), [math.pi / 2])
    assert arr.dtype == np.float32 and np.allclose(arr, [[[0, -1, 0], [1, 0, 0], [0.5, -0.5, 2]]], atol=1e-6)


def test_rotation_angles_are_uniform_in_plus_minus_90_degrees():
    a = random_angles(np.random.default_rng(0), 20000)
    assert a.min() >= -math.pi / 2 and a.max() <= math.pi / 2
    assert abs(a.mean()) < 0.03 and a.min() < -1.5 and a.max() > 1.5
    # each cloud its own angle
    assert len(np.unique(a[:12])) == 12


def test_epoch_order_is_a_seeded_permutation_and_batches_drop_the_remainder():
    o = epoch_order(10, seed=3, epoch=2)
    assert sorted(o.tolist()) == list(range(10))
    assert o.tolist() == epoch_order(10, seed=3, epoch=2).tolist()
    assert o.tolist() != epoch_order(10, seed=3, epoch=3).tolist()
    assert epoch_order(10, 3, 2, limit=4).tolist() == o[:4].tolist()
    b = epoch_batches(o, 3)
    assert [x.tolist() for x in b] == [o[0:3].tolist(), o[3:6].tolist(), o[6:9].tolist()]


def test_clouds_are_float32_and_reduced_profiles_keep_the_farthest_points(tmp_path, prbench_home):
    pts = np.random.default_rng(0).normal(size=(4096, 3))
    write_bin(tmp_path / "a.bin", pts)
    full = load_cloud(tmp_path / "a.bin")
    assert full.dtype == np.float32 and np.array_equal(full, read_bin(tmp_path / "a.bin").astype(np.float32))
    keep = farthest_point_indices(read_bin(tmp_path / "a.bin"), 1024)
    assert len(keep) == 1024 and np.all(np.diff(keep) > 0)
    assert np.array_equal(load_cloud(tmp_path / "a.bin", 1024), full[keep])


def test_cloud_store_in_memory_and_on_demand_agree(tmp_path, prbench_home):
    files = []
    for k in range(5):
        write_bin(tmp_path / f"{k}.bin", np.full((4096, 3), k, dtype=np.float64))
        files.append(f"{k}.bin")
    mem = CloudStore(tmp_path, files, 256, preload=True, workers=0, progress=False)
    disk = CloudStore(tmp_path, files, 256, preload=False)
    assert mem.clouds is not None and disk.clouds is None
    got = mem.get([4, 0, 4])
    assert got.shape == (3, 256, 3) and got.dtype == torch.float32
    assert torch.equal(got, disk.get([4, 0, 4]))
    assert got[:, 0, 0].tolist() == [4.0, 0.0, 4.0]
