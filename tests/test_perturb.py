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


class _Draws:
    """A generator whose ``uniform`` gives chosen values (the perturbation's first draw), the rest
    from a real one."""

    def __init__(self, *uniform):
        self._u, self._rng = list(uniform), np.random.default_rng(0)

    def uniform(self, *a, **k):
        return self._u.pop(0)

    def __getattr__(self, name):
        return getattr(self._rng, name)


def test_a_block_removes_the_points_of_its_square_at_every_height_and_no_others():
    g = np.linspace(-0.95, 0.95, 20)
    pts = np.array([(x, y, z) for x in g for y in g for z in (-0.3, 0.4)], np.float32)   # a lattice
    rng = np.random.default_rng(9)
    centre = pts[np.random.default_rng(9).integers(len(pts)), :2]      # the draw it makes first
    out = perturbation("block", 0.41)(pts, rng)
    gone = (np.abs(pts[:, :2] - centre) <= 0.205).all(axis=1)
    assert 2 <= gone.sum() <= 50 and (pts[gone, 2] == -0.3).any() and (pts[gone, 2] == 0.4).any()
    assert {tuple(p) for p in out} == {tuple(p) for p in pts[~gone]} and len(out) == len(pts)
    with pytest.raises(ValueError, match="block takes a side >= 0"):
        perturbation("block", -1)


def test_a_moved_window_keeps_what_it_still_covers_then_normalises_again():
    """Moved by 0.5 along +x (the direction drawn: 0 rad), a window over x in [-1, 1] keeps the
    points with x >= -0.5 and nothing else; the cloud is then centred and scaled to mean radius
    0.5 again, so its points are those points moved and scaled alike."""
    pts = _cloud(2000, 3)
    pts[:2, :2] = [[-1, -1], [1, 1]]                                   # the window: [-1, 1]^2
    out = perturbation("window", 0.5)(pts, _Draws(0.0))
    kept = pts[pts[:, 0] >= -0.5]
    assert len({tuple(p) for p in out}) == len(kept) and len(out) == len(pts)
    np.testing.assert_allclose(out.mean(axis=0), 0, atol=1e-6)
    assert abs(np.sqrt((out.astype(np.float64) ** 2).sum(axis=1)).mean() - 0.5) < 1e-6
    # an affine image of the kept points: one positive scale on every axis, then a shift
    k = np.unique(kept, axis=0).astype(np.float64)
    o = np.unique(out, axis=0).astype(np.float64)
    scale = np.ptp(o[:, 0]) / np.ptp(k[:, 0])
    back = (o - o.mean(axis=0)) / scale + k.mean(axis=0)
    np.testing.assert_allclose(back, k, atol=1e-5)
    # moved the other way (pi rad: x by -0.5, y by sin(pi) * 0.5 = 6e-17), it keeps x <= 0.5
    out = perturbation("window", 0.5)(pts, _Draws(np.pi))
    assert len({tuple(p) for p in out}) == int(((pts[:, 0] <= 0.5) & (pts[:, 1] > -1)).sum())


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
