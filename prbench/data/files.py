"""The file contract of the PointNetVLAD benchmark (reference §1): ``.bin`` submaps and location CSVs.

A ``.bin`` is 4096 x 3 little-endian float64, 98,304 bytes, no header, one point a row; a file of
any other size, or with NaN or infinite points, is an error that names the file (never a silent
drop, which would misalign indices). A location CSV has the header ``timestamp,northing,easting``,
``timestamp`` being the file stem; it is parsed with pandas' defaults, as the official scripts parse
it, so the coordinates are theirs to the bit (the official pickles hold them:
``tests/test_prepare_official.py::test_evaluation_pickles_match_the_official_scripts``). Every
problem names the file and the CSV lines. This module does not import torch.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import DataError
from ..atomic import atomic_open

POINTS_PER_SUBMAP = 4096
BIN_DTYPE = np.dtype("<f8")
BIN_BYTES = POINTS_PER_SUBMAP * 3 * BIN_DTYPE.itemsize  # 98,304
CSV_COLUMNS = ("timestamp", "northing", "easting")

_MAX_NAMED = 10  # files named per problem before "... and N more"


# -- .bin and .csv I/O -----------------------------------------------------------------------------

def read_bin(path: str | os.PathLike, num_points: int = POINTS_PER_SUBMAP) -> np.ndarray:
    """Read one submap as a ``(num_points, 3)`` float64 array; any other size is an error.

    The official loader returns an empty array for a wrong-sized file and its batch loader then
    drops it silently, misaligning indices; prbench refuses it, naming the file. NaN or infinite
    coordinates are refused too.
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
    if pts.size != num_points * 3:  # the file changed under us
        raise DataError([f"{path}: read {pts.size} values, expected {num_points * 3}"], what="a submap")
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts.reshape(num_points, 3))).any(axis=1).sum())
        raise DataError([f"{path}: {bad} point(s) with NaN or infinite coordinates"], what="a submap")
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


def _rows(lines: Iterable[int]) -> str:
    """'line 3, 7, 9 and 4 more' for CSV line numbers."""
    lines = list(lines)
    shown = ", ".join(str(x) for x in lines[:_MAX_NAMED])
    more = f" and {len(lines) - _MAX_NAMED} more" if len(lines) > _MAX_NAMED else ""
    return f"line{'s' if len(lines) > 1 else ''} {shown}{more}"


def _names(names: Iterable[str]) -> str:
    names = list(names)
    shown = ", ".join(names[:_MAX_NAMED])
    more = f" ... and {len(names) - _MAX_NAMED} more" if len(names) > _MAX_NAMED else ""
    return shown + more


def parse_locations(data: bytes, where: str):
    """Parse the bytes of a location CSV; returns ``(DataFrame or None, problems)``.

    Numbers are parsed by pandas' ``read_csv`` defaults, as the official scripts parse them, so the
    coordinates are bit-identical to theirs. ``timestamp`` is kept as text (the file stem).
    """
    import pandas as pd

    problems: list[str] = []
    if not data.strip():
        return None, [f"{where}: empty file (expected the header {','.join(CSV_COLUMNS)})"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            df = pd.read_csv(io.BytesIO(data), dtype={"timestamp": str}, index_col=False,
                             keep_default_na=False, na_values=["", "nan", "NaN", "NAN", "-nan"])
        except Exception as e:  # pandas' ParserError / UnicodeDecodeError / ...
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            return None, [f"{where}: not a readable CSV ({msg})"]
    for w in caught:
        if issubclass(w.category, pd.errors.ParserWarning):
            problems.append(f"{where}: malformed CSV: {w.message} (each line must be timestamp,northing,easting)")
    cols = [str(c).strip() for c in df.columns]
    missing = [c for c in CSV_COLUMNS if c not in df.columns]
    if missing:
        return None, [f"{where}: header is {','.join(cols)!r}, expected {','.join(CSV_COLUMNS)!r} "
                      f"(missing {', '.join(missing)})"]
    if problems:
        return None, problems
    df = df[list(CSV_COLUMNS)]
    if len(df) == 0:
        return None, [f"{where}: no rows (an empty run: every run needs at least one submap)"]
    ts = df["timestamp"]
    empty = ts.isna().to_numpy() | (ts.fillna("").astype(str).str.strip() == "").to_numpy()
    if empty.any():
        problems.append(f"{where}: empty timestamp on {_rows(np.flatnonzero(empty) + 2)}")
    for col in ("northing", "easting"):
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
        if df[col].dtype != np.float64 and df[col].dtype != np.int64:
            bad_text = pd.to_numeric(df[col], errors="coerce").isna().to_numpy() & df[col].notna().to_numpy()
            if bad_text.any():
                problems.append(f"{where}: {col} is not a number on {_rows(np.flatnonzero(bad_text) + 2)}")
        else:
            bad_text = np.zeros(len(df), bool)
        nonfinite = ~np.isfinite(values) & ~bad_text
        if nonfinite.any():
            problems.append(f"{where}: {col} is NaN, infinite or missing on {_rows(np.flatnonzero(nonfinite) + 2)}")
        df[col] = values
    stems = df["timestamp"].astype(str).str.strip()
    dup = stems.duplicated(keep=False).to_numpy() & ~empty
    if dup.any():
        names = sorted(set(stems[dup]))
        problems.append(f"{where}: duplicate timestamps {_names(names)} on {_rows(np.flatnonzero(dup) + 2)}")
    slash = stems.str.contains(r"[/\\]", regex=True).to_numpy()
    if slash.any():
        problems.append(f"{where}: timestamp is not a file stem (contains a path separator) on "
                        f"{_rows(np.flatnonzero(slash) + 2)}")
    if problems:
        return None, problems
    out = pd.DataFrame({"timestamp": stems.to_numpy(dtype=object),
                        "northing": df["northing"].to_numpy(np.float64),
                        "easting": df["easting"].to_numpy(np.float64)})
    return out, []


def read_locations(csv_path: str | os.PathLike):
    """Read one location CSV as a DataFrame: ``timestamp`` (str), ``northing``, ``easting`` (float64).

    Raises :class:`DataError` naming the file (and the lines) for a missing file, a wrong header,
    non-numeric, NaN or infinite coordinates, duplicate timestamps or no rows.
    """
    path = Path(csv_path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what="a location CSV") from None
    except OSError as e:
        raise DataError([f"{path}: cannot read: {e.strerror or e}"], what="a location CSV") from None
    df, problems = parse_locations(data, str(path))
    if problems:
        raise DataError(problems, what="a location CSV")
    return df
