"""Synthetic benchmark generation, timed against straightforward implementations (skipped by
default; ``pytest tests/benchmarks/test_bench_synth.py --benchmark-only``).

* ray casting one 25 m stretch of a run (the cpu-size worlds): bundle culling (``cull=True``,
  what the generator does) against intersecting every ray with every primitive in range
  (``cull=False``); the ranges are asserted identical;
* the voxel leaf search of one submap: a bracketing search started from the previous submap's
  leaf against the official walk in 0.025 steps from 1.001; the leaves are asserted identical;
* the smoke size end to end (every run, the files, the manifest).
"""

from __future__ import annotations

import numpy as np
import pytest

from prbench.data import synthetic
from prbench.data.synthetic.pipeline import SENSORS, sweep
from prbench.data.synthetic.sensor import cast_frames
from prbench.data.synthetic.sets import SETS, run_plans
from prbench.data.synthetic.submaps import LEAF_START, LEAF_STEP, leaf_size, segment, voxel_count
from prbench.data.synthetic.trajectory import drive
from prbench.data.synthetic.world import STYLES, scene_for_run


def _stretch(name: str, metres: float = 25.0):
    spec = SETS[name]
    knobs = synthetic.knob_defaults()
    world = synthetic._world(name, "cpu", 0, knobs)
    plan = run_plans(spec, "cpu")[0]
    rng = np.random.default_rng(0)
    scene = scene_for_run(world, plan.start, rng, seasonal=1.0, dynamic=1.0)
    sensor = SENSORS[spec.sensor]()
    traj = drive(world.layout.route, (600.0, 600.0 + metres + 5.0), sensor.spacing,
                 0.4 * STYLES[spec.style].road_half[0], rng, lateral_offset=1.0, heading_offset=2.5,
                 pose_error=0.8, heading_error=1.0, speed=spec.speed)
    n = min(len(traj), int(round(metres / sensor.spacing)))
    return scene, sensor, traj, n


@pytest.mark.parametrize("name", ["synth-oxford", "synth-us"])
@pytest.mark.parametrize("cull", [True, False], ids=["culled", "every-primitive"])
def test_bench_cast_stretch(benchmark, name, cull):
    scene, sensor, traj, n = _stretch(name)
    args = (scene, sensor, traj.x[:n], traj.y[:n], traj.c[:n], traj.s[:n], np.arange(n))
    t = benchmark.pedantic(lambda: cast_frames(*args, cull=cull)[0], rounds=3, iterations=1)
    reference = cast_frames(*args, cull=not cull)[0]
    assert np.array_equal(t, reference)
    benchmark.extra_info.update(rays=int(t.size), primitives=len(scene))


def _raw_submap():
    scene, sensor, traj, _ = _stretch("synth-oxford", 40.0)
    points, offsets = sweep(scene, sensor, traj, np.random.default_rng(1), sensor_noise=0.03, dropout=0.02)
    a, b = segment(np.stack([traj.ex, traj.ey], 1), 20.0, 10.0)[0]
    return points[offsets[a]:offsets[b]]


def _official_leaf(points, target=4096):
    """The official walk: from 1.001 in 0.025 steps until the count is just <= target."""
    leaf = LEAF_START
    if voxel_count(points, leaf) > target:
        while voxel_count(points, leaf) > target:
            leaf += LEAF_STEP
    else:
        while leaf - LEAF_STEP > 0 and voxel_count(points, leaf - LEAF_STEP) <= target:
            leaf -= LEAF_STEP
    return leaf


@pytest.mark.parametrize("method", ["bracketing-from-previous", "official-steps"])
def test_bench_leaf_search(benchmark, method):
    raw = _raw_submap()
    expected = _official_leaf(raw)
    previous = expected + 3 * LEAF_STEP         # the previous submap's leaf: a few steps off
    fn = (lambda: leaf_size(raw, start=previous)) if method.startswith("bracketing") else (lambda: _official_leaf(raw))
    leaf = benchmark.pedantic(fn, rounds=5, iterations=1)
    assert leaf == pytest.approx(expected, abs=1e-9)
    benchmark.extra_info.update(points=len(raw), leaf=leaf)


def test_bench_generate_smoke(benchmark, tmp_path):
    out = iter(range(100))
    benchmark.pedantic(lambda: synthetic.generate(tmp_path / str(next(out)), "smoke", 0, progress=False),
                       rounds=1, iterations=1)
