"""The perturbations of prbench.data.perturb on hand-computed cases, and their seeding."""

from __future__ import annotations

import numpy as np
import pytest

from prbench.catalog import PERTURBATIONS
from prbench.data.perturb import cloud_rng, perturb_clouds, perturbation


def _cloud(n=4096, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)


def test_a_90_degree_yaw_maps_x_to_y():
    pts = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, -0.2]], np.float32)
    out = perturbation("yaw", 90)(pts, np.random.default_rng(0))
    np.testing.assert_allclose(out, [[0.0, 1.0, 0.3], [-1.0, 0.0, -0.2]], atol=1e-7)


def test_a_sector_removes_the_points_of_its_azimuth_range_and_no_others():
    pts = _cloud()
    rng = np.random.default_rng(5)
    start = np.random.default_rng(5).uniform(0.0, 360.0)      # the draw the perturbation makes first
    out = perturbation("sector", 60)(pts, rng)
    az = np.degrees(np.arctan2(out[:, 1], out[:, 0])) % 360.0
    assert not (((az - start) % 360.0) < 60).any()               # nothing left inside the sector
    before = np.degrees(np.arctan2(pts[:, 1], pts[:, 0])) % 360.0
    outside = pts[((before - start) % 360.0) >= 60]
    assert {tuple(p) for p in outside} == {tuple(p) for p in out}   # every point outside kept, no other
    assert len(out) == len(pts)


def test_dropout_keeps_the_expected_share_and_the_count():
    pts = _cloud()
    out = perturbation("dropout", 0.25)(pts, np.random.default_rng(1))
    assert out.shape == pts.shape
    assert len({tuple(p) for p in out}) == round(0.75 * len(pts))    # the distinct points kept
    assert {tuple(p) for p in out} <= {tuple(p) for p in pts}


def test_density_outliers_and_jitter():
    pts = _cloud()
    out = perturbation("density", 512)(pts, np.random.default_rng(2))
    assert out.shape == pts.shape and len({tuple(p) for p in out}) == 512
    out = perturbation("outliers", 100)(pts, np.random.default_rng(3))
    assert (out != pts).any(axis=1).sum() == 100 and np.abs(out).max() <= 1
    out = perturbation("jitter", 0.01)(pts, np.random.default_rng(4))
    assert 0.008 < float((out - pts).std()) < 0.012 and np.abs(out).max() <= 1


@pytest.mark.parametrize("name", sorted(PERTURBATIONS.names()))
def test_size_zero_is_the_identity(name):
    pts = _cloud()
    np.testing.assert_array_equal(perturbation(name, 0)(pts, np.random.default_rng(0)), pts)


def test_the_same_seed_gives_the_same_clouds_whatever_the_batch():
    clouds = np.stack([_cloud(256, s) for s in range(4)])
    all_four = perturb_clouds(clouds, "dropout", 0.5, seed=7)
    two = perturb_clouds(clouds[2:], "dropout", 0.5, seed=7, indices=[2, 3])
    np.testing.assert_array_equal(all_four[2:], two)
    assert not np.array_equal(perturb_clouds(clouds, "dropout", 0.5, seed=8), all_four)
    assert cloud_rng(0, "yaw", 1.0, 3).uniform() == cloud_rng(0, "yaw", 1.0, 3).uniform()
