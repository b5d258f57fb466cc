"""The PointNetVLAD benchmark tree: ``.bin`` submaps and location CSVs.

Contract (reference §1): ``.bin`` = 4096 x 3 little-endian float64, 98,304 bytes, no header, row =
point; CSVs have the header ``timestamp,northing,easting`` where ``timestamp`` is the file stem.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import atomic_open

POINTS_PER_SUBMAP = 4096
BIN_DTYPE = np.dtype("<f8")
BIN_BYTES = POINTS_PER_SUBMAP * 3 * BIN_DTYPE.itemsize  # 98,304
CSV_COLUMNS = ("timestamp", "northing", "easting")


def read_bin(path: str | os.PathLike, num_points: int = POINTS_PER_SUBMAP) -> np.ndarray:
    """Read one submap as a ``(num_points, 3)`` float64 array; any other size is an error.

    The official loader returns an empty array for a wrong-sized file and its batch loader then
    drops it silently, misaligning indices; prbench refuses it, naming the file.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what="a submap") from None
    expected = num_points * 3 * BIN_DTYPE.itemsize
    if size != expected:
        raise DataError([f"{path}: {size} bytes, expected {expected} ({num_points} x 3 float64)"],
                        what="a submap")
    try:
        pts = np.fromfile(path, dtype=BIN_DTYPE)
    except OSError as e:
        raise DataError([f"{path}: cannot read: {e.strerror or e}"], what="a submap") from None
    return pts.reshape(num_points, 3)


def write_bin(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write a ``(4096, 3)`` submap as little-endian float64, atomically."""
    pts = np.ascontiguousarray(points, dtype=BIN_DTYPE)
    if pts.shape != (POINTS_PER_SUBMAP, 3):
        raise ValueError(f"a submap must be ({POINTS_PER_SUBMAP}, 3), got {pts.shape}")
    with atomic_open(path, "wb") as f:
        f.write(pts.tobytes())


def write_locations(path: str | os.PathLike, timestamps, northing, easting) -> None:
    """Write a location CSV exactly as the MATLAB generator does (``%s,%f,%f``), atomically."""
    ts = [str(t) for t in timestamps]
    n = np.asarray(northing, dtype=np.float64)
    e = np.asarray(easting, dtype=np.float64)
    if not (len(ts) == len(n) == len(e)):
        raise ValueError("timestamps, northing and easting must have the same length")
    lines = [",".join(CSV_COLUMNS)]
    lines += [f"{t},{a:f},{b:f}" for t, a, b in zip(ts, n, e)]
    with atomic_open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
