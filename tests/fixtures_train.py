"""Fixtures for the train tests (see conftest.py): small prepared trees with known geometry, and
helpers the train tests share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prbench.data.files import write_bin


def hand_set(coords, files=None, positive_radius=10.0, negative_radius=50.0, data_hash="hand"):
    """A :class:`prbench.data.sets.TrainingSet` over hand-placed ``[northing, easting]`` rows,
    built by the same code as the protocol's (sklearn KD-tree radii: positives within 10 m,
    negatives beyond 50 m)."""
    from prbench.data.sets import TrainingSet
    from prbench.data.neighbours import training_tuples

    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    if files is None:
        files = [f"hand/run/pointcloud/{k:04d}.bin" for k in range(len(coords))]
    return TrainingSet("hand", files, coords, *training_tuples(coords, positive_radius, negative_radius),
                       data_hash)


def write_place_clouds(root: Path, files, coords, *, seed: int = 0, place_size: float = 20.0,
                       noise: float = 0.02):
    """Write one ``.bin`` per row: a cloud made from a random shape per ``place_size`` cell plus a
    little noise, so that rows of one place look alike and a network can learn places."""
    rng = np.random.default_rng(seed)
    shapes: dict = {}
    for f, (n, e) in zip(files, np.asarray(coords, dtype=np.float64)):
        cell = (int(n // place_size), int(e // place_size))
        if cell not in shapes:
            srng = np.random.default_rng([seed, cell[0] & 0xFFFF, cell[1] & 0xFFFF])
            centres = srng.uniform(-0.8, 0.8, size=(6, 3))
            shapes[cell] = centres
        centres = shapes[cell]
        pts = centres[rng.integers(len(centres), size=4096)] + rng.normal(scale=0.1, size=(4096, 3))
        pts += rng.normal(scale=noise, size=pts.shape)
        write_bin(Path(root) / f, np.clip(pts, -1, 1))


@pytest.fixture(scope="session")
def street_tree(tmp_path_factory):
    """A prepared tree along a straight street: 48 submaps 5 m apart (so each has up to 4
    positives within 10 m), written as .bin files, and its TrainingSet."""
    root = tmp_path_factory.mktemp("street") / "benchmark_datasets"
    coords = np.stack([np.arange(48) * 5.0, np.zeros(48)], axis=1)
    ts = hand_set(coords)
    write_place_clouds(root, ts.files, coords)
    return root, ts


def street_world(root: Path, *, runs: int = 4, length: float = 300.0, spacing: float = 5.0,
                 test_from: float = 220.0, clutter: float = 0.5, seed: int = 0):
    """A street driven ``runs`` times: objects (poles, walls, trees of random size) fixed along
    both sides, each submap the objects within 12 m of its position seen with noise plus ``clutter``
    of its points random (traffic, pedestrians: new at every visit). Rows at x >= ``test_from`` are
    the test region. Returns the TrainingSet of the other rows and the EvaluationSet (database:
    every row of a run; queries: its test-region rows; true neighbours within 25 m), both built by
    prbench.data's own functions."""
    from prbench.data.sets import EvaluationSet
    from prbench.data.neighbours import evaluation_neighbours

    rng = np.random.default_rng(seed)
    n_obj = int(length / 2)
    obj_x = rng.uniform(-15, length + 15, n_obj)
    obj_y = rng.choice([-6.0, 6.0], n_obj) + rng.normal(0, 1, n_obj)
    obj_h, obj_w = rng.uniform(1, 8, n_obj), rng.uniform(0.3, 3, n_obj)
    files, coords, run_of = [], [], []
    n_struct = int(4096 * (1 - clutter))
    for r in range(runs):
        for k, x in enumerate(np.arange(0, length, spacing) + rng.uniform(-1, 1)):
            o = rng.choice(np.flatnonzero(np.abs(obj_x - x) < 12), n_struct)
            pts = np.stack([obj_x[o] - x + rng.normal(0, 1, n_struct) * obj_w[o],
                            obj_y[o] + rng.normal(0, 0.3, n_struct),
                            rng.uniform(0, 1, n_struct) * obj_h[o]], 1)
            m = 4096 - n_struct
            noise = np.stack([rng.uniform(-12, 12, m), rng.uniform(-7, 7, m), rng.uniform(0, 3, m)], 1)
            pts = np.concatenate([pts, noise]) + rng.normal(0, 0.05, (4096, 3))
            pts -= pts.mean(0)
            pts /= 2 * np.linalg.norm(pts, axis=1).mean()  # mean radius 0.5, as the benchmark's
            f = f"street/run{r}/pointcloud/{k:04d}.bin"
            write_bin(Path(root) / f, np.clip(pts, -1, 1))
            files.append(f)
            coords.append((x, 0.0))
            run_of.append(r)
    files, coords, run_of = np.array(files), np.array(coords), np.array(run_of)
    test = coords[:, 0] >= test_from
    ts = hand_set(coords[~test], list(files[~test]), data_hash=f"street-world-{seed}")
    db_files = [list(files[run_of == r]) for r in range(runs)]
    db_coords = [coords[run_of == r] for r in range(runs)]
    query_rows = [np.flatnonzero(c[:, 0] >= test_from) for c in db_coords]
    ptr, idx = evaluation_neighbours(db_coords, query_rows, 25.0)
    es = EvaluationSet("street", [f"run{r}" for r in range(runs)], db_files, db_coords, query_rows,
                       ptr, idx, f"street-world-{seed}")
    return ts, es


@pytest.fixture(scope="session")
def street_world_tree(tmp_path_factory):
    """(root, training set, evaluation set) of :func:`street_world`: 4 runs of 60 submaps."""
    root = tmp_path_factory.mktemp("street-world") / "benchmark_datasets"
    ts, es = street_world(root)
    return root, ts, es
