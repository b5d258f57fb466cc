"""The two set types of the benchmark, and prbench's own file format for them.

:class:`TrainingSet`: the training tuples of one protocol, or its validation set: submap files,
coordinates, the positives and the negative-radius neighbourhood of every query as CSR arrays;
the negatives are the complement of that neighbourhood, materialised only when asked for.
:class:`EvaluationSet`: per run of a dataset, the database, the queries and the true neighbours
for every ordered pair of runs. Each saves to one NPZ file (no pickle), which :func:`load_prepared`
reads back without unpickling (``tests/test_data_queries.py::test_npz_round_trip_without_pickle``);
:data:`FORMAT_VERSION` keys the prepared files.
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import DataError, PrbenchError
from ..atomic import atomic_save

#: bump when what is computed from the same inputs changes: prepared files are keyed by it
FORMAT_VERSION = 1


class TrainingSet:
    """The training tuples of one protocol (``baseline`` or ``refine``), or its validation set.

    ``files`` are relative to the ``benchmark_datasets`` root in the official form
    (``oxford/<run>/pointcloud_20m_10overlap/<timestamp>.bin``); ``coords`` are ``(n, 2)``
    ``[northing, easting]``. Negatives are never materialised unless asked for: they are the
    complement of :meth:`non_negatives` (the rows within the negative radius, the query included).
    """

    def __init__(self, protocol: str, files: Sequence[str], coords: np.ndarray, pos_ptr, pos_idx,
                 nn_ptr, nn_idx, data_hash: str, *, kind: str = "training", parts=None,
                 radii: Mapping | None = None):
        self.protocol = protocol
        self.kind = kind
        self.files = list(files)
        self.coords = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
        self._pos_ptr = np.asarray(pos_ptr, dtype=np.int64)
        self._pos_idx = np.asarray(pos_idx)
        self._nn_ptr = np.asarray(nn_ptr, dtype=np.int64)
        self._nn_idx = np.asarray(nn_idx)
        self.data_hash = data_hash
        #: [(dataset, run, start, stop)]: which rows come from which run
        self.parts = [tuple(p) for p in (parts or [])]
        self.radii = dict(radii or {})
        n = len(self.files)
        if not (len(self.coords) == n == len(self._pos_ptr) - 1 == len(self._nn_ptr) - 1):
            raise DataError([f"inconsistent training set: {n} files, {len(self.coords)} coordinates, "
                             f"{len(self._pos_ptr) - 1} positive rows, {len(self._nn_ptr) - 1} "
                             f"neighbourhood rows"], what=f"the {kind} set of {protocol}")

    def __len__(self) -> int:
        return len(self.files)

    def __repr__(self) -> str:
        return (f"TrainingSet({self.protocol!r}, kind={self.kind!r}, {len(self)} queries, "
                f"hash {self.data_hash[:12]})")

    def _check(self, i: int) -> int:
        i = int(i)
        if not 0 <= i < len(self):
            raise IndexError(f"query {i} out of range for a {self.kind} set of {len(self)} queries")
        return i

    def positives(self, i: int) -> np.ndarray:
        """Rows within the positive radius of row ``i``, ``i`` excluded, ascending (the order of
        the official ``np.setdiff1d(ind_nn[i], [i])``)."""
        i = self._check(i)
        return self._pos_idx[self._pos_ptr[i]:self._pos_ptr[i + 1]].astype(np.int64)

    def num_positives(self) -> np.ndarray:
        return np.diff(self._pos_ptr)

    def non_negatives(self, i: int) -> np.ndarray:
        """Rows within the negative radius of row ``i`` (``i`` included), ascending."""
        i = self._check(i)
        return self._nn_idx[self._nn_ptr[i]:self._nn_ptr[i + 1]].astype(np.int64)

    def num_negatives(self, i: int | None = None):
        """How many negatives row ``i`` has (all rows when ``i`` is None)."""
        if i is None:
            return len(self) - np.diff(self._nn_ptr)
        i = self._check(i)
        return len(self) - int(self._nn_ptr[i + 1] - self._nn_ptr[i])

    def negatives(self, i: int) -> np.ndarray:
        """Every row outside the negative radius of row ``i``, ascending (materialised on demand)."""
        mask = np.ones(len(self), dtype=bool)
        mask[self.non_negatives(i)] = False
        return np.flatnonzero(mask)

    def is_negative(self, i: int, js) -> np.ndarray:
        """Boolean array: is each row of ``js`` a negative of row ``i``."""
        js = np.asarray(js, dtype=np.int64)
        if js.size and (js.min() < 0 or js.max() >= len(self)):
            raise IndexError(f"rows {js[(js < 0) | (js >= len(self))][:5].tolist()} out of range "
                             f"for a {self.kind} set of {len(self)} queries")
        nn = self.non_negatives(i)
        pos = np.searchsorted(nn, js)
        found = (pos < len(nn)) & (nn[np.minimum(pos, max(len(nn) - 1, 0))] == js) if len(nn) else np.zeros(js.shape, bool)
        return ~found

    def sample_negatives(self, i: int, k: int, rng: np.random.Generator) -> np.ndarray:
        """``k`` distinct negatives of row ``i``, uniformly at random, without building the
        complement: ``k`` distinct ranks among the negatives are mapped to rows through the sorted
        neighbourhood (O(k log m))."""
        excl = self.non_negatives(i)
        avail = len(self) - len(excl)
        k = int(k)
        if k > avail:
            raise PrbenchError(f"query {i} ({self.files[i]}) has only {avail} negatives, {k} requested",
                               hint="the tree is too small for this batch composition: lower the "
                                    "number of negatives or use a larger tree")
        if k <= 0:
            return np.zeros(0, dtype=np.int64)
        r = rng.choice(avail, size=k, replace=False).astype(np.int64)
        adj = excl - np.arange(len(excl), dtype=np.int64)  # negatives before each excluded row
        return r + np.searchsorted(adj, r, side="right")

    def to_official(self, rng: np.random.Generator | None = None) -> dict:
        """The official pickle's dict ``{i: {"query", "positives", "negatives"}}`` (negatives
        shuffled, as the official scripts do). At Oxford scale this is ~470 M Python ints: use
        :func:`~prbench.data.official.write_official_training` to write the file instead."""
        rng = rng if rng is not None else np.random.default_rng()
        return {i: self._official_entry(i, rng) for i in range(len(self))}

    def _official_entry(self, i: int, rng: np.random.Generator) -> dict:
        neg = self.negatives(i)
        rng.shuffle(neg)
        return {"query": self.files[i], "positives": self.positives(i).tolist(), "negatives": neg.tolist()}

    # -- prbench's own format ---------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the set as one NPZ (no pickle), atomically."""
        meta = {"format": FORMAT_VERSION, "kind": self.kind, "protocol": self.protocol,
                "data_hash": self.data_hash, "parts": [list(p) for p in self.parts], "radii": self.radii}
        arrays = dict(meta=np.array(json.dumps(meta)), files=np.array(self.files, dtype=str),
                      coords=self.coords, pos_ptr=self._pos_ptr, pos_idx=self._pos_idx,
                      nn_ptr=self._nn_ptr, nn_idx=self._nn_idx)
        if not self.files:
            arrays["files"] = np.zeros(0, dtype="<U1")
        atomic_save(path, lambda f: np.savez(f, **arrays))
        return Path(path)


class EvaluationSet:
    """The evaluation sets of one dataset: per run, the database (every row) and the queries (the
    in-box rows, every row for business), with the true neighbours of every ordered pair."""

    def __init__(self, dataset: str, runs: Sequence[str], database_files: Sequence[Sequence[str]],
                 database_coords: Sequence[np.ndarray], query_rows: Sequence[np.ndarray],
                 true_ptr: np.ndarray, true_idx: np.ndarray, data_hash: str, *, radius: float = 25.0,
                 query_files: Sequence[Sequence[str]] | None = None,
                 query_coords: Sequence[np.ndarray] | None = None):
        self.dataset = dataset
        self.runs = list(runs)
        self.database_files = [list(f) for f in database_files]
        self.database_coords = [np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in database_coords]
        #: row of each query in its own run's database (-1 where an official pickle's query is not
        #: among its run's database rows)
        self.query_rows = [np.asarray(r, dtype=np.int64) for r in query_rows]
        if query_files is None:
            query_files = [[self.database_files[n][r] for r in rows] for n, rows in enumerate(self.query_rows)]
        if query_coords is None:
            query_coords = [self.database_coords[n][rows] for n, rows in enumerate(self.query_rows)]
        self.query_files = [list(f) for f in query_files]
        self.query_coords = [np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in query_coords]
        self._true_ptr = np.asarray(true_ptr, dtype=np.int64)
        self._true_idx = np.asarray(true_idx)
        self.data_hash = data_hash
        self.radius = float(radius)
        R = len(self.runs)
        self._offsets = np.zeros(R + 1, dtype=np.int64)
        np.cumsum([len(q) for q in self.query_files], out=self._offsets[1:])
        if len(self._true_ptr) != self._offsets[-1] * R + 1:
            raise DataError([f"inconsistent evaluation set: {self._offsets[-1]} queries over {R} runs "
                             f"but {len(self._true_ptr) - 1} neighbour slots"], what=f"evaluation set {dataset}")

    def __repr__(self) -> str:
        return (f"EvaluationSet({self.dataset!r}, {len(self.runs)} runs, "
                f"{sum(map(len, self.database_files))} database / {self.num_queries} query submaps)")

    def runs_of(self, descriptors: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The descriptors of the database submaps, in order (``(n, D)``, as a run stores them),
        split per run: the database's, and the queries' (rows of their run's database; a set
        with separate query files has no query rows to take)."""
        if any((rows < 0).any() for rows in self.query_rows):
            raise ValueError(f"{self.dataset}: its queries are separate files, not rows of its database")
        database = _split(descriptors, np.asarray([len(f) for f in self.database_files]))
        return database, [database[n][rows] for n, rows in enumerate(self.query_rows)]

    @property
    def num_queries(self) -> int:
        return int(self._offsets[-1])

    @property
    def num_pairs(self) -> int:
        return len(self.runs) * (len(self.runs) - 1)

    def true_neighbours(self, n: int, i: int, m: int) -> np.ndarray:
        """Rows of database run ``m`` within the radius of query ``i`` of run ``n`` (KD-tree order)."""
        g = int(self._offsets[n]) + int(i)
        s = g * len(self.runs) + int(m)
        return self._true_idx[self._true_ptr[s]:self._true_ptr[s + 1]].astype(np.int64)

    def neighbour_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(query offsets per run, indptr, indices)`` over slots ``g * R + m`` (for the evaluator)."""
        return self._offsets, self._true_ptr, self._true_idx

    @cached_property
    def query_sets(self) -> list[dict]:
        """The official query structure: ``query_sets[n][i]`` = ``{"query", "northing", "easting",
        m: [rows of run m within the radius] for every m != n}``."""
        return self.to_official()[1]

    def to_official(self) -> tuple[list[dict], list[dict]]:
        """``(database, queries)`` exactly as ``<name>_evaluation_{database,query}.pickle`` hold them."""
        R = len(self.runs)
        database = []
        for files, coords in zip(self.database_files, self.database_coords):
            database.append({k: {"query": f, "northing": float(c[0]), "easting": float(c[1])}
                             for k, (f, c) in enumerate(zip(files, coords))})
        ptr, idx = self._true_ptr, self._true_idx
        queries = []
        for n in range(R):
            run = {}
            g0 = int(self._offsets[n])
            for i, (f, c) in enumerate(zip(self.query_files[n], self.query_coords[n])):
                entry = {"query": f, "northing": float(c[0]), "easting": float(c[1])}
                base = (g0 + i) * R
                for m in range(R):
                    if m != n:
                        entry[m] = idx[ptr[base + m]:ptr[base + m + 1]].tolist()
                run[i] = entry
            queries.append(run)
        return database, queries

    def save(self, path: str | os.PathLike) -> Path:
        """Write the set as one NPZ (no pickle), atomically."""
        meta = {"format": FORMAT_VERSION, "kind": "evaluation", "dataset": self.dataset,
                "runs": self.runs, "data_hash": self.data_hash, "radius": self.radius}
        lens = np.array([len(f) for f in self.database_files], dtype=np.int64)
        files = [f for run in self.database_files for f in run]
        qfiles = [f for run in self.query_files for f in run]
        arrays = dict(meta=np.array(json.dumps(meta)),
                      db_files=np.array(files, dtype=str) if files else np.zeros(0, "<U1"),
                      db_lens=lens,
                      db_coords=np.concatenate(self.database_coords) if self.runs else np.zeros((0, 2)),
                      query_lens=np.diff(self._offsets),
                      query_rows=np.concatenate(self.query_rows) if self.runs else np.zeros(0, np.int64),
                      query_files=np.array(qfiles, dtype=str) if qfiles else np.zeros(0, "<U1"),
                      query_coords=np.concatenate(self.query_coords) if self.runs else np.zeros((0, 2)),
                      true_ptr=self._true_ptr, true_idx=self._true_idx)
        atomic_save(path, lambda f: np.savez(f, **arrays))
        return Path(path)


# -- prbench's own format: reading ----------------------------------------------------------------

def _split(a: np.ndarray, lens: np.ndarray) -> list:
    return np.split(a, np.cumsum(lens)[:-1]) if len(lens) else []


def load_prepared(path: str | os.PathLike) -> TrainingSet | EvaluationSet:
    """Read a set written by ``prbench prepare`` (prbench's NPZ format; never unpickles)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT_VERSION:
                raise DataError([f"{path}: prepared with format {meta.get('format')}, this prbench "
                                 f"reads format {FORMAT_VERSION}"], what="a prepared file",
                                hint="run `prbench prepare` again")
            if meta["kind"] == "evaluation":
                db_lens = z["db_lens"]
                q_lens = z["query_lens"]
                return EvaluationSet(
                    meta["dataset"], meta["runs"],
                    [list(map(str, f)) for f in _split(z["db_files"], db_lens)],
                    _split(z["db_coords"], db_lens), _split(z["query_rows"], q_lens),
                    z["true_ptr"], z["true_idx"], meta["data_hash"], radius=meta["radius"],
                    query_files=[list(map(str, f)) for f in _split(z["query_files"], q_lens)],
                    query_coords=_split(z["query_coords"], q_lens))
            return TrainingSet(meta["protocol"], z["files"].tolist(), z["coords"], z["pos_ptr"],
                               z["pos_idx"], z["nn_ptr"], z["nn_idx"], meta["data_hash"],
                               kind=meta["kind"], parts=meta.get("parts"), radii=meta.get("radii"))
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what="a prepared file") from None
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise DataError([f"{path}: not a prbench prepared file ({type(e).__name__}: {e})"],
                        what="a prepared file", hint="run `prbench prepare` again") from None
