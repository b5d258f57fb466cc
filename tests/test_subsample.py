"""Farthest point sampling of reduced profiles: the kernel's rule on hand-built clouds, the same
indices as a straightforward implementation, and the cache (hit, stale file, corrupt file)."""

import os

import numpy as np
import pytest

from prbench.data import subsample
from prbench.data.files import write_bin
from prbench.data.subsample import farthest_point_indices, subset_indices
from prbench.data.tuples import CloudStore, load_cloud
from prbench.errors import PrbenchError


def reference_fps(points: np.ndarray, count: int) -> list[int]:
    """FPS written the obvious way: the full distance matrix, a Python loop."""
    d = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    chosen = [0]
    for _ in range(count - 1):
        nearest = d[:, chosen].min(axis=1)
        chosen.append(int(np.argmax(nearest)))
    return sorted(chosen)


def test_fps_on_a_line_takes_the_ends_then_halves():
    # points at 0, 1, ..., 8 on x: from 0 the farthest is 8, then 4 (4 from both), then 2 (ties
    # 2 and 6 at distance 2: the lowest index), then 6
    line = np.stack([np.arange(9.0), np.zeros(9), np.zeros(9)], axis=1)
    assert farthest_point_indices(line, 2).tolist() == [0, 8]
    assert farthest_point_indices(line, 3).tolist() == [0, 4, 8]
    assert farthest_point_indices(line, 4).tolist() == [0, 2, 4, 8]
    assert farthest_point_indices(line, 5).tolist() == [0, 2, 4, 6, 8]
    assert farthest_point_indices(line, 9).tolist() == list(range(9))
    with pytest.raises(PrbenchError, match="cannot keep 10 of 9"):
        farthest_point_indices(line, 10)


def test_fps_matches_the_straightforward_version_with_ties():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(6.0), np.arange(3.0)), -1).reshape(-1, 3)
    for pts in (rng.normal(size=(300, 3)), grid, np.round(rng.normal(size=(200, 3)), 1)):
        for k in (1, 7, 50, len(pts) // 2):
            assert farthest_point_indices(pts, k).tolist() == reference_fps(pts, k)


def test_indices_are_cached_per_folder_and_recomputed_for_a_changed_file(tmp_path, prbench_home, monkeypatch):
    rng = np.random.default_rng(0)
    paths = []
    for k in range(4):
        write_bin(tmp_path / f"{k}.bin", rng.normal(size=(4096, 3)))
        paths.append(tmp_path / f"{k}.bin")
    first = subset_indices(paths, 128, workers=0, progress=False)
    assert subset_indices(paths, 4096) is None
    files = list(subsample.cache_dir().glob("*-128-*.npz"))
    assert len(files) == 1
    calls = []
    real = subsample._compute
    monkeypatch.setattr(subsample, "_compute", lambda p, *a: calls.append(len(p)) or real(p, *a))
    again = subset_indices(paths, 128, workers=0, progress=False)
    assert calls == [] and all(np.array_equal(a, b) for a, b in zip(first, again))
    # a rewritten file (new points, new time) is reduced again, the others come from the cache
    write_bin(paths[2], rng.normal(size=(4096, 3)) * 5)
    st = os.stat(paths[2])
    os.utime(paths[2], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    third = subset_indices(paths, 128, workers=0, progress=False)
    assert calls == [1] and not np.array_equal(third[2], first[2])
    assert np.array_equal(third[2], farthest_point_indices(np.fromfile(paths[2], "<f8").reshape(-1, 3), 128))
    # a corrupt cache file is ignored (and rewritten), never an error
    files[0].write_bytes(b"not an npz")
    fourth = subset_indices(paths, 128, workers=0, progress=False)
    assert calls == [1, 4] and all(np.array_equal(a, b) for a, b in zip(third, fourth))


def test_every_loader_keeps_the_same_points(tmp_path, prbench_home):
    rng = np.random.default_rng(1)
    files = []
    for k in range(3):
        write_bin(tmp_path / f"{k}.bin", rng.normal(size=(4096, 3)))
        files.append(f"{k}.bin")
    mem = CloudStore(tmp_path, files, 256, preload=True, workers=0, progress=False).get([0, 1, 2])
    disk = CloudStore(tmp_path, files, 256, preload=False, workers=0).get([0, 1, 2])
    single = np.stack([load_cloud(tmp_path / f, 256) for f in files])
    assert np.array_equal(mem.numpy(), single) and np.array_equal(disk.numpy(), single)


def test_a_cache_miss_leaves_the_global_random_state_alone(tmp_path, prbench_home):
    """The reduction runs only on a cache miss; drawing from the global torch RNG there (a
    DataLoader's base seed) shifted a run's dropout stream by whether the cache was warm: PCAN at
    the regress profile trained to 61.2 or 43.2 AR@1 under one run id (issue 11)."""
    import torch

    rng = np.random.default_rng(2)
    paths = []
    for k in range(70):                       # >= 64: the worker-process path
        write_bin(tmp_path / f"{k}.bin", rng.normal(size=(4096, 3)))
        paths.append(tmp_path / f"{k}.bin")
    torch.manual_seed(5)
    before = torch.random.get_rng_state()
    subset_indices(paths, 64, workers=1, progress=False)                # a miss: computed
    subset_indices(paths[:3], 32, workers=0, progress=False)            # a miss, in process
    CloudStore(tmp_path, [p.name for p in paths[:40]], 64, preload=True, workers=0, progress=False)
    assert torch.equal(torch.random.get_rng_state(), before)
