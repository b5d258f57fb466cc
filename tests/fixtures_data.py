"""Fixtures for the data tests (see conftest.py): a small benchmark tree in the exact real layout.

``build_tree(path)`` writes ``path/benchmark_datasets`` with 45 Oxford runs (the 23 official test
runs by their real names, 22 more with real-looking names placed so that the official scripts'
positional selection picks the same runs) and 5 runs of each in-house set, using
``prbench.data.files.write_bin`` / ``write_locations``. Coordinates are real-looking (UTM for
Oxford, the in-house local frame) along short routes that cross the official test boxes, so every
set has training rows, validation rows, database rows and queries. Run 0 of Oxford lies on whole
metres, 10.0 m apart: positives at exactly the radius.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from prbench.data.files import write_bin, write_locations

CHECKOUT = Path(__file__).resolve().parents[1]
_OXFORD_CARD = yaml.safe_load((CHECKOUT / "datasets" / "oxford.yaml").read_text())
OXFORD_TEST_RUNS = list(_OXFORD_CARD["runs"]["test"])
# fillers for the 22 non-test positions of the sorted listing: 0-4, 8, 20-21, 23, 25-30, 34-37, 40-42
OXFORD_OTHER_RUNS = [
    "2014-05-06-12-54-54", "2014-05-14-13-46-12", "2014-05-19-13-20-57", "2014-06-24-14-47-45",
    "2014-07-14-14-49-50", "2014-12-05-11-09-10", "2015-03-24-13-47-33", "2015-04-24-08-15-07",
    "2015-05-22-11-14-30", "2015-06-12-08-52-55", "2015-06-26-08-09-43", "2015-07-03-15-23-28",
    "2015-07-08-13-37-17", "2015-07-10-10-01-59", "2015-08-04-09-12-27", "2015-08-17-10-26-38",
    "2015-08-17-13-30-19", "2015-08-21-10-40-24", "2015-08-25-14-07-53", "2015-11-03-11-08-26",
    "2015-11-06-11-21-12", "2015-11-10-10-32-52",
]
OXFORD_RUNS = sorted(OXFORD_TEST_RUNS + OXFORD_OTHER_RUNS)
INHOUSE = {
    # set: (a point on the route [northing, easting], route heading in degrees); the route crosses
    # the first test box's southern edge (business has no boxes)
    "university": ([363621.292362 - 150.0, 142864.19756], 90.0),
    "residential": ([360895.486453 - 150.0, 144999.915143], 90.0),
    "business": ([365420.77334, 143965.126316], 60.0),
}
OXFORD_ROUTE = [5735712.768124 - 150.0, 620084.402381]  # p1's southern edge, heading north

TRAIN_ROWS = 10   # Oxford training submaps per run (10 m apart), in-house 8 (12.5 m apart)
TEST_ROWS = 6     # test submaps per run (20 m / 25 m apart)


def _cloud(rng) -> np.ndarray:
    pts = rng.uniform(-1.0, 1.0, size=(4096, 3))
    return pts


def _timestamps(base: int, n: int, step: int) -> list[str]:
    return [str(base + k * step) for k in range(n)]


def _route(start, heading_deg, along: np.ndarray, lateral: float) -> tuple[np.ndarray, np.ndarray]:
    h = np.deg2rad(heading_deg)
    n = start[0] + along * np.cos(h) - lateral * np.sin(h)
    e = start[1] + along * np.sin(h) + lateral * np.cos(h)
    return n, e


def _write_run(folder: Path, sub: str, csv: str, ts: list[str], n, e, clouds, bins: bool) -> None:
    write_locations(folder / csv, ts, n, e)
    for k, t in enumerate(ts):
        if bins:
            write_bin(folder / sub / f"{t}.bin", clouds[k % len(clouds)])
        else:
            (folder / sub).mkdir(parents=True, exist_ok=True)


def build_tree(path: str | os.PathLike, *, oxford: bool = True,
               inhouse: tuple[str, ...] = ("business", "residential", "university"),
               oxford_runs: list[str] | None = None, seed: int = 0, bins: bool = True) -> Path:
    """Write a small benchmark tree under ``path/benchmark_datasets`` and return that folder."""
    rng = np.random.default_rng(seed)
    clouds = [_cloud(rng) for _ in range(3)]
    root = Path(path) / "benchmark_datasets"
    if oxford:
        for r, run in enumerate(oxford_runs if oxford_runs is not None else OXFORD_RUNS):
            base = root / "oxford" / run
            # every third run is a partial run further north, mostly inside the box
            shift = 0.0 if r == 0 else float(np.round(rng.uniform(0, 5), 6)) + (60.0 if r % 3 == 1 else 0.0)
            lateral = 0.0 if r == 0 else float(np.round(rng.normal(0, 2.0), 6))
            t0 = 1400000000000000 + r * 10_000_000_000
            # training: 10 m apart from 80 m south of p1's box edge to 10 m inside it
            along = -90.0 + shift + 10.0 * np.arange(TRAIN_ROWS)
            n, e = _route(OXFORD_ROUTE, 0.0, along, lateral)
            _write_run(base, "pointcloud_20m_10overlap", "pointcloud_locations_20m_10overlap.csv",
                       _timestamps(t0, TRAIN_ROWS, 1_000_000), n, e, clouds, bins)
            if run in OXFORD_TEST_RUNS:
                along = -60.0 + shift + 20.0 * np.arange(TEST_ROWS)
                n, e = _route(OXFORD_ROUTE, 0.0, along, lateral)
                _write_run(base, "pointcloud_20m", "pointcloud_locations_20m.csv",
                           _timestamps(t0 + 500_000_000, TEST_ROWS, 2_000_000), n, e, clouds, bins)
    for s in inhouse:
        start, heading = INHOUSE[s]
        for k in range(1, 6):
            base = root / "inhouse_datasets" / f"{s}_run{k}"
            shift = float(np.round(rng.uniform(0, 6), 6))
            lateral = float(np.round(rng.normal(0, 2.0), 6))
            t0 = 15085020000000000 + k * 100_000_000_000 + {"business": 0, "residential": 1, "university": 2}[s] * 10**15
            along = -75.0 + shift + 12.5 * np.arange(8)
            n, e = _route(start, heading if s == "business" else 0.0, along, lateral)
            _write_run(base, "pointcloud_25m_10", "pointcloud_centroids_10.csv",
                       _timestamps(t0, 8, 1_000_000), n, e, clouds, bins)
            along = -50.0 + shift + 25.0 * np.arange(TEST_ROWS - 1)
            n, e = _route(start, heading if s == "business" else 0.0, along, lateral)
            _write_run(base, "pointcloud_25m_25", "pointcloud_centroids_25.csv",
                       _timestamps(t0 + 500_000_000, TEST_ROWS - 1, 2_000_000), n, e, clouds, bins)
    return root


def clone_tree(src: Path, dst: Path) -> Path:
    """A copy of a tree made of hard links (instant). Replace a file (unlink, then write) before
    changing it, never write into it: the original shares its bytes."""
    def link(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)
    shutil.copytree(src, dst, copy_function=link)
    return dst


def replace_bytes(path: Path, data: bytes) -> None:
    """Replace a (possibly hard-linked) file with new bytes."""
    path = Path(path)
    if path.exists():
        path.unlink()
    path.write_bytes(data)


@pytest.fixture(scope="session")
def benchmark_root(tmp_path_factory) -> Path:
    """A small benchmark tree in the exact real layout (read-only: clone it to change it)."""
    return build_tree(tmp_path_factory.mktemp("bench"))


@pytest.fixture
def benchmark_copy(benchmark_root, tmp_path) -> Path:
    """A private, hard-linked copy of ``benchmark_root`` that a test may change."""
    return clone_tree(benchmark_root, tmp_path / "benchmark_datasets")


@pytest.fixture
def prbench_home(tmp_path, monkeypatch) -> Path:
    """An empty PRBENCH_HOME, so caches and stamps of one test never serve another."""
    home = tmp_path / "prbench-home"
    monkeypatch.setenv("PRBENCH_HOME", str(home))
    return home
