"""One run, end to end: scene at the run's date, trajectory, sensor sweep, submaps, files."""

from __future__ import annotations

import datetime as _dt
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import write_bin, write_locations
from .sensor import Primitives, cast_frames, pushbroom, spinning
from .sets import SETS, RunPlan, SetSpec
from .submaps import GROUND_THRESHOLD, LEAF_START, build_submap, segment
from .trajectory import Trajectory, drive
from .world import STYLES, World, scene_for_run

__all__ = ["RunJob", "run_job", "sweep", "SENSORS"]

SENSORS = {"pushbroom": pushbroom, "spinning": spinning}
_EPOCH = _dt.datetime(1970, 1, 1)
#: metres of trajectory cast at once (bounds the memory of the ray caster)
_CHUNK_METRES = 25.0


@dataclass
class RunJob:
    set_name: str
    size: str
    seed: int
    plan: RunPlan
    world: World
    knobs: dict
    out_root: str          # the benchmark_datasets folder being built


def sweep(scene: Primitives, sensor, traj: Trajectory, rng: np.random.Generator, *,
          sensor_noise: float, dropout: float) -> tuple[np.ndarray, np.ndarray]:
    """Cast every frame of a trajectory; returns the ground-removed points in the *estimated*
    world frame ``(n, 3)`` and the frame offsets ``(frames + 1,)`` into them."""
    per = max(1, int(round(_CHUNK_METRES / sensor.spacing)))
    pts, counts = [], np.zeros(len(traj), dtype=np.int64)
    for a in range(0, len(traj), per):
        b = min(len(traj), a + per)
        ids = np.arange(a, b)
        t, d, o = cast_frames(scene, sensor, traj.x[a:b], traj.y[a:b], traj.c[a:b], traj.s[a:b], ids)
        f, r = np.nonzero(np.isfinite(t))
        rng_ = t[f, r] + rng.normal(0.0, 1.0, len(f)) * sensor_noise
        kept = rng.random(len(f)) >= dropout
        f, r, rng_ = f[kept], r[kept], rng_[kept]
        p = o[f] + d[f, r] * rng_[:, None]
        above = p[:, 2] >= GROUND_THRESHOLD
        f, p = f[above], p[above]
        # true world -> vehicle frame (true pose) -> estimated world frame (estimated pose)
        g = f + a
        qx = p[:, 0] - traj.x[g]
        qy = p[:, 1] - traj.y[g]
        fwd = qx * traj.c[g] + qy * traj.s[g]
        lft = qy * traj.c[g] - qx * traj.s[g]
        ex = traj.ex[g] + fwd * traj.ec[g] - lft * traj.es[g]
        ey = traj.ey[g] + fwd * traj.es[g] + lft * traj.ec[g]
        pts.append(np.stack([ex, ey, p[:, 2]], axis=1))
        counts[a:b] = np.bincount(f, minlength=b - a)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    return (np.concatenate(pts) if pts else np.zeros((0, 3))), offsets


def _ticks(start: _dt.datetime, seconds: float, per_second: int) -> int:
    whole = int((start - _EPOCH).total_seconds())
    return whole * per_second + int(round(float(seconds) * per_second))


def run_job(job: RunJob) -> dict:
    """Generate one run's two folders and two CSVs under ``job.out_root``; returns its counts."""
    t0 = time.perf_counter()
    spec: SetSpec = SETS[job.set_name]
    style = STYLES[spec.style]
    k = job.knobs
    plan = job.plan
    ss = np.random.SeedSequence([job.seed, spec.set_id, 3, plan.index])
    r_scene, r_traj, r_sensor, r_sub = (np.random.default_rng(s) for s in ss.spawn(4))
    scene = scene_for_run(job.world, plan.start, r_scene, seasonal=k["seasonal"], dynamic=k["dynamic"])
    sensor = SENSORS[spec.sensor]()
    # the lane: the kerb-side one, or with two lanes per direction either of them
    if style.lanes > 1:
        lane = 0.25 * style.road_half[0] + 3.0 * int(r_traj.integers(style.lanes))
    else:
        lane = 0.4 * style.road_half[0]
    traj = drive(job.world.layout.route, plan.span, sensor.spacing, lane, r_traj,
                 lateral_offset=k["lateral_offset"], heading_offset=k["heading_offset"],
                 pose_error=k["pose_error"], heading_error=k["heading_error"], speed=spec.speed)
    points, offsets = sweep(scene, sensor, traj, r_sensor, sensor_noise=k["sensor_noise"],
                            dropout=k["dropout"])
    run_dir = Path(job.out_root) / spec.folder / plan.name
    stats = {"run": plan.name, "partial": plan.partial, "frames": len(traj),
             "points": int(len(points)), "scene": len(scene)}
    for role, folder, csv, step in (("train", spec.train_folder, spec.train_csv, spec.train_step),
                                    ("test", spec.test_folder, spec.test_csv, spec.test_step)):
        (run_dir / folder).mkdir(parents=True, exist_ok=True)
        stamps, north, east, leaves, skipped = [], [], [], [], 0
        leaf = LEAF_START
        for a, b in segment(np.stack([traj.ex, traj.ey], axis=1), spec.cover, step):
            p = points[offsets[a]:offsets[b]]
            dx, dy = p[:, 0] - traj.ex[a], p[:, 1] - traj.ey[a]
            c, s = traj.ec[a], traj.es[a]
            # the first frame's coordinates: x forward, y right, z down (RobotCar's INS frame)
            raw = np.stack([dx * c + dy * s, dx * s - dy * c, -p[:, 2]], axis=1)
            built = build_submap(raw, r_sub, leaf_start=leaf)
            if built is None:
                skipped += 1
                continue
            pts, cen, info = built
            leaf = info["leaf"]  # neighbours need about the same leaf: start the search there
            ts = _ticks(plan.start, traj.t[a], spec.ticks_per_second)
            write_bin(run_dir / folder / f"{ts}.bin", pts)
            stamps.append(ts)
            north.append(spec.origin[0] + traj.ey[a] + cen[0] * s - cen[1] * c)
            east.append(spec.origin[1] + traj.ex[a] + cen[0] * c + cen[1] * s)
            leaves.append(info["leaf"])
        write_locations(run_dir / csv, stamps, north, east)
        stats[role] = len(stamps)
        stats[f"{role}_skipped"] = skipped
        stats[f"{role}_leaf"] = float(np.mean(leaves)) if leaves else None
    stats["seconds"] = time.perf_counter() - t0
    return stats
