"""Synthetic benchmark, the parts: machine-independent trigonometry, the ray caster on hand-placed
primitives, the generate_submaps.m steps (segmentation, voxel leaf search, grid average,
normalisation, replacement of points outside the cube) on hand-built clouds."""

import math

import numpy as np
import pytest

from prbench.data.synthetic.geometry import hash_uniform, interp, moving_average, sincos, sincosd
from prbench.data.synthetic.sensor import Primitives, _bundle, cast_frames, pushbroom, spinning
from prbench.data.synthetic.submaps import (LEAF_START, LEAF_STEP, build_submap, grid_average,
                                            leaf_size, normalise, segment, voxel_count)


# -- geometry ---------------------------------------------------------------------------------------

def test_sincos_matches_libm_to_the_last_bits():
    x = np.linspace(-700.0, 700.0, 200001)
    s, c = sincos(x)
    assert np.abs(s - np.sin(x)).max() <= 2.3e-16
    assert np.abs(c - np.cos(x)).max() <= 2.3e-16
    s, c = sincosd([0.0, 90.0, 180.0, 270.0, 30.0])
    assert s[0] == 0.0 and c[0] == 1.0
    assert s[1] == 1.0 and abs(c[1]) < 1e-16
    assert s[2] == pytest.approx(0.0, abs=1e-15) and c[2] == -1.0
    assert s[3] == -1.0
    assert s[4] == pytest.approx(0.5, abs=1.2e-16) and c[4] == pytest.approx(math.sqrt(3) / 2, abs=2.3e-16)


def test_interp_and_moving_average_are_plain_arithmetic():
    xp, fp = np.array([0.0, 10.0, 20.0]), np.array([0.0, 5.0, -5.0])
    assert interp([-1.0, 0.0, 2.5, 10.0, 15.0, 25.0], xp, fp).tolist() == [0.0, 0.0, 1.25, 5.0, 0.0, -5.0]
    x = np.array([[0.0], [3.0], [6.0], [9.0]])
    # window 3, edges padded with the end values: (0+0+3)/3, (0+3+6)/3, (3+6+9)/3, (6+9+9)/3
    assert moving_average(x, 3)[:, 0].tolist() == [1.0, 3.0, 6.0, 8.0]


def test_hash_uniform_depends_on_the_pair_only():
    a = hash_uniform(np.arange(1000)[:, None], np.arange(3)[None, :])
    b = hash_uniform(np.arange(999, -1, -1)[:, None], np.arange(3)[None, :])[::-1]
    assert np.array_equal(a, b)
    assert 0.0 <= a.min() and a.max() < 1.0
    assert abs(a.mean() - 0.5) < 0.03


# -- the ray caster on hand-placed primitives ---------------------------------------------------------

def _sensor(dirs, height=1.8, max_range=50.0):
    d = np.asarray(dirs, dtype=float).reshape(-1, 1, 3)       # one ray per bundle
    return _bundle("test", d, 1, height=height, max_range=max_range, spacing=1.0)


def _cast(prims, sensor, x=0.0, y=0.0, heading=(1.0, 0.0)):
    t, d, o = cast_frames(prims, sensor, np.array([x]), np.array([y]), np.array([heading[0]]),
                          np.array([heading[1]]), np.array([0]))
    return t[0]


def test_ray_hits_box_cylinder_ellipsoid_at_their_surfaces():
    prims = Primitives(boxes=[[10.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 5.0]],       # front face x = 9
                       cylinders=[[0.0, 10.0, 0.5, 0.0, 4.0]],                    # surface y = 9.5
                       ellipsoids=[[-10.0, 0.0, 1.8, 2.0, 2.0, 1.0, 0.0]])        # surface x = -8
    t = _cast(prims, _sensor([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]]))
    assert t.tolist() == [9.0, 9.5, 8.0, np.inf]


def test_near_objects_occlude_far_ones_and_the_heading_turns_the_rays():
    prims = Primitives(boxes=[[20.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 15.0],
                              [6.0, 0.0, 1.0, 0.0, 0.5, 3.0, 0.0, 2.5]])          # nearer, lower wall
    sensor = _sensor([[1, 0, 0], [1, 0, 0.5]])
    t = _cast(prims, sensor)
    assert t[0] == pytest.approx(5.5)              # the wall at x = 5.5 hides the box
    assert t[1] == pytest.approx(19.0 * math.sqrt(1.25), rel=1e-6)  # over the 2.5 m wall, the box
    # heading north (cos 0, sin 1): the forward ray now points to +y, where nothing stands
    assert _cast(prims, sensor, heading=(0.0, 1.0))[0] == np.inf


def test_the_ground_and_the_range_stop_rays_and_porous_crowns_let_some_through():
    box = Primitives(boxes=[[40.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 5.0]])
    # 45 degrees down from 1.8 m: meets the ground at 1.8 * sqrt(2) before the box; a range of 30 m
    assert _cast(box, _sensor([[1, 0, -1], [1, 0, 0]], max_range=30.0)).tolist() == [np.inf, np.inf]
    assert _cast(box, _sensor([[1, 0, 0]], max_range=60.0)).tolist() == [39.0]
    # a crown of density d stops a share d of the rays through it
    dirs = np.stack([np.ones(2000), np.linspace(-0.05, 0.05, 2000), np.zeros(2000)], axis=1)
    for density in (0.0, 0.3, 1.0):
        crown = Primitives(ellipsoids=[[10.0, 0.0, 1.8, 3.0, 3.0, density, 5.0]])
        hit = np.isfinite(_cast(crown, _sensor(dirs))).mean()
        assert hit == pytest.approx(density, abs=0.04)


@pytest.mark.parametrize("make", [pushbroom, spinning])
def test_culling_gives_exactly_what_every_ray_against_every_primitive_gives(make):
    rng = np.random.default_rng(3)
    n = 300
    yaw = rng.uniform(0, 2 * np.pi, n)
    prims = Primitives(
        boxes=np.stack([rng.uniform(-60, 60, n), rng.uniform(-60, 60, n), np.cos(yaw), np.sin(yaw),
                        rng.uniform(0.5, 6, n), rng.uniform(0.5, 6, n), np.zeros(n), rng.uniform(1, 25, n)], 1),
        cylinders=np.stack([rng.uniform(-60, 60, 50), rng.uniform(-60, 60, 50), rng.uniform(0.1, 0.4, 50),
                            np.zeros(50), rng.uniform(2, 8, 50)], 1),
        ellipsoids=np.stack([rng.uniform(-60, 60, 50), rng.uniform(-60, 60, 50), rng.uniform(3, 6, 50),
                             rng.uniform(1, 4, 50), rng.uniform(1, 3, 50), rng.uniform(0.3, 0.9, 50),
                             np.arange(50.0)], 1))
    sensor = make()
    k = 6
    x, y = np.linspace(-3, 3, k), np.linspace(-1, 1, k)
    c, s = sincos(np.linspace(0.1, 0.5, k))[::-1]
    a = cast_frames(prims, sensor, x, y, c, s, np.arange(k))[0]
    b = cast_frames(prims, sensor, x, y, c, s, np.arange(k), cull=False)[0]
    assert np.isfinite(a).mean() > 0.2
    assert np.array_equal(a, b)


# -- generate_submaps.m, step by step -------------------------------------------------------------------

def test_segment_covers_20_m_and_starts_the_next_beyond_the_step():
    pos = np.stack([np.arange(60.0), np.zeros(60)], axis=1)     # a frame every metre
    # until the first frame >= 20 m away (excluded); next start: first frame > 10 m away
    assert segment(pos, 20.0, 10.0) == [(0, 20), (11, 31), (22, 42), (33, 53)]
    assert segment(pos, 20.0, 20.0) == [(0, 20), (21, 41)]
    assert segment(pos[:15], 20.0, 10.0) == []


def test_normalise_centres_scales_to_mean_radius_half_and_negates():
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 3.0, 0], [0, -3.0, 0]]) + [5.0, 6.0, 7.0]
    out, centroid, scale = normalise(pts)
    assert centroid.tolist() == [5.0, 6.0, 7.0]
    assert scale == 0.25                                       # mean distance 2 -> 0.5 / 2
    assert out.tolist() == [[-0.25, 0, 0], [0.25, 0, 0], [0, -0.75, 0], [0, 0.75, 0]]


def test_grid_average_means_each_occupied_voxel():
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.5, 0.7], [1.5, 0.2, 0.2], [1.7, 0.4, 0.2]])
    # grid anchored at the minimum corner (0.1, 0.1, 0.1), leaf 1: voxels {0, 1} in x
    np.testing.assert_allclose(grid_average(pts, 1.0), [[0.2, 0.3, 0.4], [1.6, 0.3, 0.2]], rtol=1e-15)
    assert voxel_count(pts, 1.0) == 2 and voxel_count(pts, 0.1) == 4


def test_leaf_search_lands_just_at_4096_from_any_start():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 1, (30000, 3)) * [60.0, 40.0, 12.0]
    leaf = leaf_size(cloud)
    k = round((leaf - LEAF_START) / LEAF_STEP)
    assert leaf == pytest.approx(LEAF_START + LEAF_STEP * k)
    assert voxel_count(cloud, leaf) <= 4096 < voxel_count(cloud, leaf - LEAF_STEP)
    for start in (0.2, 1.001, 2.5):
        assert leaf_size(cloud, start=start) == leaf


def test_build_submap_gives_4096_points_in_the_cube_with_mean_radius_half():
    rng = np.random.default_rng(1)
    raw = np.concatenate([rng.normal(0, 8.0, (20000, 3)), [[400.0, 0, 0], [0, -500.0, 0]]])
    pts, centroid, info = build_submap(raw, np.random.default_rng(2))
    assert pts.shape == (4096, 3) and np.abs(pts).max() <= 1.0
    # steps 6-8 by hand, with the same random draws: grid average, fill with raw points,
    # normalise (mean radius exactly 0.5), then swap the points outside the cube for raw points
    # that land inside under the same transform
    draws = np.random.default_rng(2)
    down = grid_average(raw, info["leaf"])
    assert info["voxels"] == len(down) <= 4096
    filled = np.concatenate([down, raw[draws.integers(0, len(raw), 4096 - len(down))]])
    expected, c, scale = normalise(filled)
    assert np.sqrt((expected ** 2).sum(1)).mean() == pytest.approx(0.5, abs=1e-12)
    assert centroid.tolist() == c.tolist()
    outside = np.nonzero((np.abs(expected) > 1).any(1))[0]
    assert len(outside) == info["replaced"] >= 1
    inside_raw = -(raw - c) * scale
    ok = np.nonzero((np.abs(inside_raw) <= 1).all(1))[0]
    expected[outside] = inside_raw[ok[draws.integers(0, len(ok), len(outside))]]
    assert np.array_equal(pts, expected)
    assert build_submap(raw[:4095], np.random.default_rng(2)) is None


def test_build_submap_fills_a_short_voxel_count_with_raw_points():
    # 5000 points on 100 distinct positions: at most 100 voxels, the rest repeated raw points
    rng = np.random.default_rng(4)
    base = rng.uniform(-10, 10, (100, 3))
    raw = base[rng.integers(0, 100, 5000)]
    pts, centroid, info = build_submap(raw, np.random.default_rng(5))
    assert pts.shape == (4096, 3)
    assert info["voxels"] <= 100
    # the centroid is that of the downsampled-and-filled cloud, in metres
    assert np.abs(centroid).max() < 10.0


# -- the world: facade relief ---------------------------------------------------------------------

def test_facade_relief_stands_on_the_street_face_of_its_own_building():
    from prbench.data.synthetic.world import _Builder, _facade

    u, nrm = np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    p0, w, h, front = np.array([10.0, -5.0]), 18.0, 16.0, 7.5
    kinds, n_designs = set(), 0
    for k in range(60):
        for side in (1.0, -1.0):
            B = _Builder()
            _facade(B, np.random.default_rng(k), 1.0, p0, u, nrm, side, w, h, front, B.ALWAYS)
            boxes = np.array(B.boxes).reshape(-1, 8)
            n_designs += len(boxes) > 0
            for cx, cy, ux, uy, hx, hy, z0, z1 in boxes:
                rel = np.array([cx, cy]) - p0
                along, out = rel @ u, rel @ nrm * side
                assert (ux, uy) == (u[0], u[1])
                assert out + hy == pytest.approx(front)            # its back on the face
                assert 0.1 <= 2 * hy <= 2 * 0.5 * 2.0 + 1e-9          # at most 2 m proud (a cornice)
                assert -1e-9 <= along - hx and along + hx <= w + 1e-9  # within the frontage
                assert 0.0 <= z0 < z1 <= h
                kinds.add("pilaster" if z1 - z0 > 3 else "course" if 2 * hx > w - 1e-9 else "balcony")
    assert kinds == {"pilaster", "course", "balcony"}
    assert n_designs > 60                          # most faces get something when the share is 1
    B = _Builder()
    for k in range(20):
        _facade(B, np.random.default_rng(k), 0.0, p0, u, nrm, 1.0, w, h, front, B.ALWAYS)
    assert B.boxes == []                            # share 0: plain box facades


def test_the_relief_knob_reaches_the_world_and_zero_is_the_world_without_it():
    from prbench.data import synthetic

    def boxes(relief):
        knobs = {**synthetic.knob_defaults(), "relief": relief}
        return synthetic._world("synth-oxford", "smoke", 0, knobs).prims.boxes

    plain, relief = boxes(0.0), boxes(1.0)
    assert len(relief) > 1.5 * len(plain)          # most of Oxford's street faces get relief
    # the knob is what build_world is given: its default (1, since generator 2) and 0, generator
    # 1's world, for which no draw is made (the smoke tree at relief 0 was checked byte for byte
    # against generator 1's)
    from prbench.data.synthetic.sets import SETS, run_plans
    from prbench.data.synthetic.world import STYLES, build_world, day_number
    spec = SETS["synth-oxford"]
    plans = run_plans(spec, "full", synthetic.knob_defaults()["partial_runs"])
    days = (day_number(plans[0].start), day_number(plans[-1].start))

    def world(**kw):
        return build_world(STYLES[spec.style], synthetic._layout("synth-oxford"), 0, spec.set_id, days,
                           synthetic.knob_defaults()["construction"], route_length=spec.route["smoke"], **kw)

    np.testing.assert_array_equal(world().prims.boxes, relief)
    np.testing.assert_array_equal(world(relief=0.0).prims.boxes, plain)
    assert synthetic.knob_defaults()["relief"] == 1.0
