"""Fixtures for the train tests (see conftest.py): small prepared trees with known geometry, and
helpers the train tests share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prbench.data.layout import write_bin


def hand_set(coords, files=None, positive_radius=10.0, negative_radius=50.0, data_hash="hand"):
    """A :class:`prbench.data.queries.TrainingSet` over hand-placed ``[northing, easting]`` rows,
    built by the same code as the protocol's (sklearn KD-tree radii: positives within 10 m,
    negatives beyond 50 m)."""
    from prbench.data.queries import TrainingSet, training_tuples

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
