"""Training tuples and evaluation sets of the PointNetVLAD benchmark (reference §2), vectorised.

The semantics are those of the official ``generating_queries/`` scripts, to the letter:

- test regions: a row is inside iff for some centre p ``p0-150 < northing < p0+150`` and
  ``p1-150 < easting < p1+150`` (strict);
- training tuples: one ``sklearn.neighbors.KDTree`` over the protocol's rows in the protocol's
  order (rows inside ANY box of the protocol's training sets dropped); ``query_radius`` includes
  points at exactly r; positives = rows within the positive radius but the query itself (ascending,
  as ``np.setdiff1d`` returns them), negatives = every row not within the negative radius;
- evaluation: the database of a run is every row of the run, its queries are its in-box rows
  (every row for business), and for each ordered pair (database run m, query run n), m != n, the
  true neighbours of a query are the rows of run m within 25 m, in KD-tree order.

prbench's own format keeps negatives implicit as the complement of the 50 m neighbourhood (CSR
arrays in NPZ files, no pickle); the official pickle layouts are written and read too.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
from functools import cached_property
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..errors import DataError, PrbenchError
from ..io import atomic_open, atomic_save, atomic_write_json
from ..progress import progress_bar

log = logging.getLogger("prbench.data")

#: bump when what is computed from the same inputs changes: prepared files are keyed by it
FORMAT_VERSION = 1
FORMATS = ("prbench", "official")
_CHUNK = 4096  # queries per KD-tree call: bounds the peak memory of query_radius


# -- neighbour computations on coordinates ---------------------------------------------------------

def in_test_region(coords: np.ndarray, centres: Sequence, half_width: float | Sequence[float] = 150.0) -> np.ndarray:
    """Boolean mask of the rows strictly inside any ``2*half_width`` square box around ``centres``.

    ``half_width`` may be one number or one per centre. The arithmetic is the official
    ``check_in_test_set``'s (``p[0]-w < northing < p[0]+w`` in float64), so boundary rows agree.
    """
    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    cs = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    hw = np.broadcast_to(np.asarray(half_width, dtype=np.float64), (len(cs),))
    n, e = coords[:, 0], coords[:, 1]
    mask = np.zeros(len(coords), dtype=bool)
    for (pn, pe), w in zip(cs, hw):
        pn, pe, w = float(pn), float(pe), float(w)
        mask |= (pn - w < n) & (n < pn + w) & (pe - w < e) & (e < pe + w)
    return mask


def _index_dtype(n: int) -> np.dtype:
    return np.dtype(np.uint16) if n <= np.iinfo(np.uint16).max + 1 else np.dtype(np.uint32)


def radius_neighbours(tree_coords: np.ndarray, query_coords: np.ndarray, radius: float, *,
                      tree=None, sort: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """CSR ``(indptr, indices)`` of the rows of ``tree_coords`` within ``radius`` (inclusive) of
    each query row, from ``sklearn.neighbors.KDTree.query_radius``.

    ``sort``: indices ascending within each row; otherwise KD-tree order (what the official
    evaluation pickles hold). Indices use the smallest unsigned dtype that fits.
    """
    from sklearn.neighbors import KDTree

    tree_coords = np.asarray(tree_coords, dtype=np.float64).reshape(-1, 2)
    query_coords = np.asarray(query_coords, dtype=np.float64).reshape(-1, 2)
    dt = _index_dtype(len(tree_coords))
    nq = len(query_coords)
    indptr = np.zeros(nq + 1, dtype=np.int64)
    if nq == 0 or len(tree_coords) == 0:
        return indptr, np.zeros(0, dtype=dt)
    if tree is None:
        tree = KDTree(tree_coords)  # default leaf_size, as the official scripts
    parts = []
    for start in range(0, nq, _CHUNK):
        ind = tree.query_radius(query_coords[start:start + _CHUNK], r=radius)
        if sort:
            for a in ind:
                a.sort()
        lens = np.fromiter((len(a) for a in ind), dtype=np.int64, count=len(ind))
        indptr[start + 1:start + 1 + len(ind)] = lens
        parts.append(np.concatenate(ind).astype(dt, copy=False) if lens.sum() else np.zeros(0, dt))
    np.cumsum(indptr, out=indptr)
    return indptr, np.concatenate(parts)


def _drop_self(indptr: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove entry ``i`` from row ``i`` of a square CSR (``np.setdiff1d(ind_nn[i], [i])``)."""
    n = len(indptr) - 1
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    keep = indices.astype(np.int64) != rows
    counts = np.bincount(rows[keep], minlength=n)
    out_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=out_ptr[1:])
    return out_ptr, indices[keep]


def training_tuples(coords: np.ndarray, positive_radius: float, negative_radius: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(pos_ptr, pos_idx, nn_ptr, nn_idx)``: CSR positives (self excluded) and the negative
    radius neighbourhood (self included; its complement are the negatives), ascending in rows."""
    from sklearn.neighbors import KDTree

    coords = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    if len(coords) == 0:
        z = np.zeros(1, np.int64)
        return z, np.zeros(0, np.uint16), z.copy(), np.zeros(0, np.uint16)
    tree = KDTree(coords)
    pos_ptr, pos_idx = _drop_self(*radius_neighbours(coords, coords, positive_radius, tree=tree))
    nn_ptr, nn_idx = radius_neighbours(coords, coords, negative_radius, tree=tree)
    return pos_ptr, pos_idx, nn_ptr, nn_idx


def evaluation_neighbours(database_coords: Sequence[np.ndarray], query_rows: Sequence[np.ndarray],
                          radius: float) -> tuple[np.ndarray, np.ndarray]:
    """CSR of true neighbours over (global query g, database run m) slots, ``g * R + m``.

    Query g is row ``query_rows[n][i]`` of run n (runs in order); slot (g, n) of its own run is
    empty. Entries are in KD-tree order, as ``tree.query_radius(coor, r=25)[0].tolist()`` gives.
    """
    from sklearn.neighbors import KDTree

    R = len(database_coords)
    qcoords = [np.asarray(database_coords[n], np.float64)[np.asarray(query_rows[n], np.int64)]
               for n in range(R)]
    owner = np.concatenate([np.full(len(q), n, np.int64) for n, q in enumerate(qcoords)]) if R else np.zeros(0, np.int64)
    allq = np.concatenate(qcoords) if R else np.zeros((0, 2))
    G = len(allq)
    lists = np.empty((G, R), dtype=object)
    empty = np.zeros(0, dtype=np.int64)
    for m in range(R):
        db = np.asarray(database_coords[m], np.float64)
        res = KDTree(db).query_radius(allq, r=radius) if G and len(db) else [empty] * G
        for g in range(G):
            lists[g, m] = empty if owner[g] == m else res[g]
    flat = lists.reshape(-1)
    lens = np.fromiter((len(a) for a in flat), dtype=np.int64, count=len(flat))
    ptr = np.zeros(len(flat) + 1, dtype=np.int64)
    np.cumsum(lens, out=ptr[1:])
    dt = _index_dtype(max((len(d) for d in database_coords), default=1))
    idx = np.concatenate(list(flat)).astype(dt) if lens.sum() else np.zeros(0, dt)
    return ptr, idx


# -- the two set types -----------------------------------------------------------------------------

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
        :func:`write_official_training` to write the file instead."""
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


# -- official pickles ------------------------------------------------------------------------------

def _pickle_body(obj) -> bytes:
    """``obj`` pickled with protocol 2, without the PROTO header and the STOP opcode."""
    return pickle.dumps(obj, protocol=2)[2:-1]


def write_official_training(ts: TrainingSet, path: str | os.PathLike, *, rng: np.random.Generator | None = None,
                            progress: bool = True) -> Path:
    """Write ``training_queries_*.pickle`` / ``test_queries_baseline.pickle`` (the official dict
    layout, negatives shuffled) as a stream, one query at a time, so memory stays at one query's
    lists instead of the ~17 GB the official script holds at Oxford scale. ``pickle.load`` reads
    it back as the plain dict."""
    rng = rng if rng is not None else np.random.default_rng(0)
    with atomic_open(path, "wb") as f:
        f.write(b"\x80\x02}")  # PROTO 2, EMPTY_DICT
        it = progress_bar(range(len(ts)), len(ts), f"writing {Path(path).name}", progress)
        batch = []
        for i in it:
            batch.append(_pickle_body(i) + _pickle_body(ts._official_entry(i, rng)))
            if len(batch) == 1000:  # MARK ... SETITEMS, as pickle batches dict items
                f.write(b"(" + b"".join(batch) + b"u")
                batch = []
        if batch:
            f.write(b"(" + b"".join(batch) + b"u")
        f.write(b".")
    return Path(path)


def write_official_evaluation(es: EvaluationSet, database_path: str | os.PathLike,
                              query_path: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``<name>_evaluation_database.pickle`` and ``<name>_evaluation_query.pickle``."""
    database, queries = es.to_official()
    for obj, p in ((database, database_path), (queries, query_path)):
        with atomic_open(p, "wb") as f:
            pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
    return Path(database_path), Path(query_path)


def _unpickle(path: Path, what: str):
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what=what) from None
    except Exception as e:  # a truncated or foreign file
        raise DataError([f"{path}: not a readable pickle ({type(e).__name__}: {e})"], what=what) from None


def load_official_training(path: str | os.PathLike, *, protocol: str | None = None) -> TrainingSet:
    """Read an official training pickle (``{i: {"query", "positives", "negatives"}}``).

    Security: a pickle can run arbitrary code when loaded. prbench only unpickles a file from a
    path the user names; never call this on a file you did not make or do not trust. The official
    files carry no coordinates: ``coords`` is NaN.
    """
    path = Path(path)
    what = "an official training pickle"
    obj = _unpickle(path, what)
    if not isinstance(obj, dict) or (obj and not isinstance(next(iter(obj.values())), dict)):
        raise DataError([f"{path}: expected a dict {{i: {{'query', 'positives', 'negatives'}}}}, "
                         f"got {type(obj).__name__}"], what=what)
    n = len(obj)
    if sorted(obj) != list(range(n)):
        raise DataError([f"{path}: keys are not 0..{n - 1}"], what=what)
    files, pos_lists, nn_lists = [], [], []
    for i in range(n):
        e = obj[i]
        try:
            files.append(str(e["query"]))
            pos = np.asarray(e["positives"], dtype=np.int64)
            neg = np.asarray(e["negatives"], dtype=np.int64)
        except (KeyError, TypeError, ValueError) as err:
            raise DataError([f"{path}: entry {i} is malformed ({err})"], what=what) from None
        mask = np.ones(n, dtype=bool)
        mask[neg] = False
        pos_lists.append(pos)
        nn_lists.append(np.flatnonzero(mask))
    dt = _index_dtype(n)
    def csr(lists):
        ptr = np.zeros(n + 1, np.int64)
        np.cumsum([len(x) for x in lists], out=ptr[1:])
        return ptr, (np.concatenate(lists).astype(dt) if n else np.zeros(0, dt))
    pos_ptr, pos_idx = csr(pos_lists)
    nn_ptr, nn_idx = csr(nn_lists)
    from ..io import sha256_file

    name = protocol or path.stem.replace("training_queries_", "").replace("_queries_baseline", "")
    return TrainingSet(name, files, np.full((n, 2), np.nan), pos_ptr, pos_idx, nn_ptr, nn_idx,
                       sha256_file(path), kind="official")


def load_official_evaluation(database_path: str | os.PathLike, query_path: str | os.PathLike,
                             *, dataset: str | None = None) -> EvaluationSet:
    """Read ``<name>_evaluation_database.pickle`` and ``<name>_evaluation_query.pickle``.

    Security: a pickle can run arbitrary code when loaded. prbench only unpickles files from paths
    the user names; never call this on a file you did not make or do not trust.
    """
    dbp, qp = Path(database_path), Path(query_path)
    database = _unpickle(dbp, "an official evaluation database pickle")
    queries = _unpickle(qp, "an official evaluation query pickle")
    problems = []
    if not isinstance(database, list) or not isinstance(queries, list):
        raise DataError([f"{dbp} and {qp} must each hold a list over runs of dicts"],
                        what="official evaluation pickles")
    if len(database) != len(queries):
        raise DataError([f"{dbp} has {len(database)} runs but {qp} has {len(queries)}"],
                        what="official evaluation pickles")
    R = len(database)
    db_files, db_coords, q_files, q_coords, q_rows, runs = [], [], [], [], [], []
    for n in range(R):
        d = database[n]
        files = [str(d[k]["query"]) for k in range(len(d))]
        db_files.append(files)
        db_coords.append(np.array([[d[k]["northing"], d[k]["easting"]] for k in range(len(d))],
                                  dtype=np.float64).reshape(-1, 2))
        q = queries[n]
        qf = [str(q[k]["query"]) for k in range(len(q))]
        q_files.append(qf)
        q_coords.append(np.array([[q[k]["northing"], q[k]["easting"]] for k in range(len(q))],
                                 dtype=np.float64).reshape(-1, 2))
        where = {f: k for k, f in enumerate(files)}
        q_rows.append(np.array([where.get(f, -1) for f in qf], dtype=np.int64))
        first = files[0] if files else (qf[0] if qf else f"run{n}")
        parts = first.split("/")
        runs.append(parts[1] if len(parts) > 2 else f"run{n}")
    lists = []
    for n in range(R):
        for i in range(len(queries[n])):
            e = queries[n][i]
            for m in range(R):
                if m == n:
                    lists.append(np.zeros(0, np.int64))
                    continue
                try:
                    lists.append(np.asarray(e[m], dtype=np.int64))
                except KeyError:
                    problems.append(f"{qp}: query {i} of run {n} has no true-neighbour list for run {m}")
                    lists.append(np.zeros(0, np.int64))
    if problems:
        raise DataError(problems, what="an official evaluation query pickle")
    ptr = np.zeros(len(lists) + 1, np.int64)
    np.cumsum([len(x) for x in lists], out=ptr[1:])
    dt = _index_dtype(max((len(f) for f in db_files), default=1))
    idx = np.concatenate(lists).astype(dt) if lists and ptr[-1] else np.zeros(0, dt)
    if dataset is None:
        stem = dbp.name
        dataset = stem[: -len("_evaluation_database.pickle")] if stem.endswith("_evaluation_database.pickle") else stem
    from ..io import sha256_file

    h = hashlib.sha256((sha256_file(dbp) + sha256_file(qp)).encode()).hexdigest()
    return EvaluationSet(dataset, runs, db_files, db_coords, q_rows, ptr, idx, h,
                         query_files=q_files, query_coords=q_coords)


# -- building from a tree ---------------------------------------------------------------------------

def _centres(cards: Iterable[Mapping]) -> tuple[list, list]:
    cs, ws = [], []
    for c in cards:
        region = c.get("test_region") or {}
        for p in region.get("centres") or []:
            cs.append([float(p[0]), float(p[1])])
            ws.append(float(region.get("half_width", 150.0)))
    return cs, ws


def _radius(cards: Sequence[Mapping], key: str, what: str) -> float:
    values = {}
    for c in cards:
        try:
            values[c["name"]] = float(c["radii"][key])
        except (KeyError, TypeError):
            raise PrbenchError(f"datasets/{c['name']}.yaml has no radii.{key} (needed for the {what})") from None
    if len(set(values.values())) > 1:
        raise PrbenchError(f"the datasets of one protocol disagree on radii.{key}: {values}")
    return next(iter(values.values()))


def _hash(obj) -> str:
    from .. import __version__

    blob = json.dumps({"prbench": __version__, "format": FORMAT_VERSION, **obj}, sort_keys=True,
                      default=str, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _protocol_datasets(proto: Mapping, synthetic: bool) -> list[str]:
    from .sources import dataset_names

    return dataset_names(proto["train"], synthetic=synthetic)


def build_training_set(report, proto: Mapping, train_datasets: Sequence[str], kind: str = "training") -> TrainingSet:
    """The training (rows outside every box) or validation (rows inside, ``kind="validation"``)
    set of a protocol, from a validated tree (:func:`prbench.data.validate.validate_tree`)."""
    cards = [report.cards[d] for d in train_datasets]
    centres, widths = _centres(cards)
    pos_r = _radius(cards, proto["positive_radius"], f"{proto['name']} positives")
    neg_r = _radius(cards, proto["negative_radius"], f"{proto['name']} negatives")
    files: list[str] = []
    coords: list[np.ndarray] = []
    parts = []
    for d in train_datasets:
        for table in report.tables.get((d, "train"), []):
            inside = in_test_region(table.coords, centres, widths) if centres else np.zeros(len(table), bool)
            keep = inside if kind == "validation" else ~inside
            rows = np.flatnonzero(keep)
            start = len(files)
            tf = table.files
            files.extend(tf[r] for r in rows)
            coords.append(table.coords[rows])
            parts.append((d, table.run, start, len(files)))
    xy = np.concatenate(coords) if coords else np.zeros((0, 2))
    data_hash = input_hash(report, proto, train_datasets, kind)
    log.info("%s %s: %d submaps (positives within %g m, negatives beyond %g m)",
             proto["name"], kind, len(files), pos_r, neg_r)
    pos_ptr, pos_idx, nn_ptr, nn_idx = training_tuples(xy, pos_r, neg_r)
    return TrainingSet(proto["name"], files, xy, pos_ptr, pos_idx, nn_ptr, nn_idx, data_hash, kind=kind,
                       parts=parts, radii={"positive": pos_r, "negative": neg_r})


def _queries_rule(card: Mapping) -> str:
    rule = card.get("queries")
    if rule is None:
        return "all" if not (card.get("test_region") or {}).get("centres") else "in_test_region"
    if rule not in ("all", "in_test_region"):
        raise PrbenchError(f"datasets/{card['name']}.yaml: queries: {rule!r} must be all or in_test_region")
    return rule


def training_places_set(ts: "TrainingSet", dataset: str | None = None, radius: float = 25.0) -> EvaluationSet:
    """The evaluation protocol applied to the places a training set holds (``prbench regress``'s
    *fit* metric): one "run" per run of the training set (of ``dataset``, default its first),
    every training submap of it both database and query, true neighbours the submaps of another
    run within ``radius`` (25 m, the evaluation radius). What it measures is how well a network
    retrieves the places it was trained on, which a broken training loop or loss ruins even at a
    budget too small to change the recall of unseen places."""
    parts = [p for p in ts.parts if dataset is None or p[0] == dataset]
    if dataset is None and parts:
        parts = [p for p in parts if p[0] == parts[0][0]]
    if len(parts) < 2:
        raise PrbenchError(f"the {ts.protocol} {ts.kind} set has {len(parts)} run(s) of "
                           f"{dataset or 'its first dataset'}: the training-places recall needs two")
    name = parts[0][0]
    db_files = [ts.files[s:e] for _, _, s, e in parts]
    db_coords = [ts.coords[s:e] for _, _, s, e in parts]
    q_rows = [np.arange(e - s) for _, _, s, e in parts]
    ptr, idx = evaluation_neighbours(db_coords, q_rows, radius)
    data_hash = _hash({"training_places": ts.data_hash, "dataset": name, "radius": float(radius)})
    return EvaluationSet(f"{name}-training-places", [run for _, run, _, _ in parts], db_files, db_coords,
                         q_rows, ptr, idx, data_hash, radius=radius)


def build_evaluation_set(report, dataset: str) -> EvaluationSet:
    """The evaluation set of one dataset from a validated tree."""
    card = report.cards[dataset]
    tables = report.tables.get((dataset, "test"), [])
    rule = _queries_rule(card)
    centres, widths = _centres([card])
    radius = float(card["radii"]["evaluation"])
    db_files, db_coords, q_rows = [], [], []
    for t in tables:
        db_files.append(t.files)
        db_coords.append(t.coords)
        mask = np.ones(len(t), bool) if rule == "all" else in_test_region(t.coords, centres, widths)
        q_rows.append(np.flatnonzero(mask))
    ptr, idx = evaluation_neighbours(db_coords, q_rows, radius)
    data_hash = input_hash(report, None, [dataset], "evaluation")
    es = EvaluationSet(dataset, [t.run for t in tables], db_files, db_coords, q_rows, ptr, idx, data_hash,
                       radius=radius)
    log.info("%s evaluation: %d runs, %d database and %d query submaps, %d pairs",
             dataset, len(es.runs), sum(map(len, db_files)), es.num_queries, es.num_pairs)
    for run, rows in zip(es.runs, q_rows):
        if len(rows) == 0:
            log.warning("warning: %s run %s has no query inside the test region (the official "
                        "script fails here with 'X is an empty array')", dataset, run)
    return es


# -- entry points -----------------------------------------------------------------------------------

def _default_cache() -> Path:
    from ..paths import data_home

    return data_home() / "prepared"


def _validated(source, needs: Mapping[str, Iterable[str]], cache_dir: Path, progress: bool, check_points: bool):
    from .validate import validate_tree

    return validate_tree(source.root, needs, check_points=check_points, stamp_dir=cache_dir / "verified",
                         progress=progress)


def _cached(path: Path, build):
    """Load ``path`` if present, else build, save atomically and return it."""
    if path.is_file():
        try:
            out = load_prepared(path)
            log.debug("using %s", path)
            return out
        except DataError as e:  # a file from another version: rebuild it
            log.info("rebuilding %s (%s)", path, e.problems[0])
    obj = build()
    obj.save(path)
    return obj


def training_set(data_root=None, protocol: str = "baseline", *, synthetic: bool = False, size: str = "cpu",
                 seed: int = 0, cache_dir: str | os.PathLike | None = None, progress: bool = True,
                 check_points: bool = True) -> TrainingSet:
    """The training tuples of ``protocol`` on a tree (the real one or, with ``synthetic``, the
    synthetic stand-in; see :func:`prbench.data.sources.resolve_source`).

    The tree is validated every time (cheap: sizes and CSVs; the points of each unchanged tree are
    read once). The tuples are cached under ``cache_dir`` (default ``data_home()/"prepared"``) in a
    file keyed by a hash of every input (the CSV bytes, the resolved cards, the protocol and the
    code version), so a changed tree is never served stale tuples.
    """
    from .sources import protocol as get_protocol, resolve_source

    proto = get_protocol(protocol)
    source = resolve_source(data_root, synthetic=synthetic, size=size, seed=seed)
    cache = Path(cache_dir) if cache_dir is not None else _default_cache()
    train = _protocol_datasets(proto, source.synthetic)
    report = _validated(source, {d: ("train",) for d in train}, cache, progress, check_points)
    probe = input_hash(report, proto, train, "training")
    return _cached(cache / f"training-{proto['name']}-{probe[:16]}.npz",
                   lambda: build_training_set(report, proto, train, "training"))


def validation_set(data_root=None, protocol: str = "baseline", *, synthetic: bool = False, size: str = "cpu",
                   seed: int = 0, cache_dir: str | os.PathLike | None = None, progress: bool = True,
                   check_points: bool = True) -> TrainingSet:
    """The validation tuples of ``protocol`` (``test_queries_baseline``: the in-region rows of the
    baseline training folders; the refine protocol uses the same, as the official code does)."""
    from .sources import protocol as get_protocol, resolve_source

    proto = get_protocol(get_protocol(protocol).get("validation") or "baseline")
    source = resolve_source(data_root, synthetic=synthetic, size=size, seed=seed)
    cache = Path(cache_dir) if cache_dir is not None else _default_cache()
    train = _protocol_datasets(proto, source.synthetic)
    report = _validated(source, {d: ("train",) for d in train}, cache, progress, check_points)
    probe = input_hash(report, proto, train, "validation")
    return _cached(cache / f"validation-{proto['name']}-{probe[:16]}.npz",
                   lambda: build_training_set(report, proto, train, "validation"))


def evaluation_set(data_root=None, dataset: str = "oxford", *, synthetic: bool = False, size: str = "cpu",
                   seed: int = 0, cache_dir: str | os.PathLike | None = None, progress: bool = True,
                   check_points: bool = True) -> EvaluationSet:
    """The evaluation sets of one dataset (with ``synthetic``, a real name maps to its twin)."""
    from .sources import dataset_names, resolve_source

    source = resolve_source(data_root, synthetic=synthetic, size=size, seed=seed)
    (name,) = dataset_names([dataset], synthetic=source.synthetic)
    cache = Path(cache_dir) if cache_dir is not None else _default_cache()
    report = _validated(source, {name: ("test",)}, cache, progress, check_points)
    probe = input_hash(report, None, [name], "evaluation")
    return _cached(cache / f"evaluation-{name}-{probe[:16]}.npz", lambda: build_evaluation_set(report, name))


def input_hash(report, proto: Mapping | None, datasets: Sequence[str], kind: str) -> str:
    """The input hash of a set, computed before building it (the cache key)."""
    if kind == "evaluation":
        (d,) = datasets
        card = report.cards[d]
        return _hash({"kind": "evaluation", "card": card,
                      "runs": [[t.run, t.csv, t.csv_sha256] for t in report.tables.get((d, "test"), [])]})
    return _hash({"kind": kind, "protocol": dict(proto), "cards": {d: report.cards[d] for d in datasets},
                  "runs": [[d, t.run, t.csv, t.csv_sha256] for d in datasets
                           for t in report.tables.get((d, "train"), [])]})


def _manifest_entry(obj, kind: str, name: str) -> dict:
    entry = {"kind": kind, "name": name, "data_hash": obj.data_hash}
    if isinstance(obj, TrainingSet):
        entry.update(queries=len(obj), positives=int(obj._pos_idx.size))
    else:
        entry.update(runs=obj.runs, database=sum(map(len, obj.database_files)), queries=obj.num_queries,
                     pairs=obj.num_pairs)
    return entry


def build_sets(report, protos: Sequence[Mapping], train_of: Mapping[str, Sequence[str]], eval_names: Sequence[str]):
    """Yield ``(kind, name, set, official file names)`` for every set ``prepare`` writes, from a
    validated tree: each protocol's training set (and its own validation set), then each dataset's
    evaluation set. Everything ``prepare`` computes, without the file I/O."""
    for p in protos:
        official = p.get("official_files") or {}
        yield ("training", p["name"], build_training_set(report, p, train_of[p["name"]], "training"),
               (official.get("train") or f"training_queries_{p['name']}.pickle",))
        if (p.get("validation") or p["name"]) == p["name"]:
            yield ("validation", p["name"], build_training_set(report, p, train_of[p["name"]], "validation"),
                   (official.get("validation") or f"test_queries_{p['name']}.pickle",))
    for d in eval_names:
        oname = report.cards[d].get("official_name") or d
        yield ("evaluation", d, build_evaluation_set(report, d),
               (f"{oname}_evaluation_database.pickle", f"{oname}_evaluation_query.pickle"))


def prepare(data_root, out_dir, *, protocols: Sequence[str] | str = ("baseline", "refine"),
            datasets: Sequence[str] | str | None = None, fmt: str = "prbench", synthetic: bool = False,
            size: str = "cpu", seed: int = 0, progress: bool = True, check_points: bool = True,
            shuffle_seed: int = 0) -> Path:
    """Write the training tuples of ``protocols`` (and the validation set) and the evaluation sets
    of ``datasets`` (default: every dataset the protocols evaluate on) into ``out_dir``.

    ``fmt="prbench"``: NPZ files (no pickle), negatives implicit, plus ``manifest.json``.
    ``fmt="official"``: the official pickles (``training_queries_baseline.pickle``,
    ``test_queries_baseline.pickle``, ``training_queries_refine.pickle``,
    ``{oxford,university,residential,business}_evaluation_{database,query}.pickle``); negatives are
    shuffled with ``shuffle_seed``. Every name is resolved and the whole tree validated before
    anything is written; every file is written atomically. Returns ``out_dir``.
    """
    import time

    from .sources import dataset_names, protocol as get_protocol, protocol_names, resolve_source

    if fmt not in FORMATS:
        from ..errors import UnknownNameError

        raise UnknownNameError("format", fmt, FORMATS)
    t0 = time.perf_counter()
    protos = [get_protocol(p) for p in protocol_names(protocols)]
    source = resolve_source(data_root, synthetic=synthetic, size=size, seed=seed)
    syn = source.synthetic
    if datasets is None:
        wanted: list[str] = []
        for p in protos:
            wanted += [d for d in p["evaluate"] if d not in wanted]
        datasets = wanted
    eval_names = dataset_names(datasets, synthetic=syn)
    train_of = {p["name"]: _protocol_datasets(p, syn) for p in protos}
    needs: dict[str, list[str]] = {}
    for names in train_of.values():
        for d in names:
            needs.setdefault(d, [])
            if "train" not in needs[d]:
                needs[d].append("train")
    for d in eval_names:
        needs.setdefault(d, [])
        if "test" not in needs[d]:
            needs[d].append("test")
    out = Path(out_dir)
    from .validate import validate_tree

    report = validate_tree(source.root, needs, check_points=check_points,
                           stamp_dir=_default_cache() / "verified", progress=progress)
    rng = np.random.default_rng(shuffle_seed)
    written: dict[str, dict] = {}
    for kind, name, obj, official_names in build_sets(report, protos, train_of, eval_names):
        if isinstance(obj, TrainingSet):
            if fmt == "official":
                path = write_official_training(obj, out / official_names[0], rng=rng, progress=progress)
            else:
                path = obj.save(out / f"{kind}_{name}.npz")
            written[path.name] = _manifest_entry(obj, kind, name)
        elif fmt == "official":
            dbp, qp = write_official_evaluation(obj, out / official_names[0], out / official_names[1])
            written[dbp.name] = _manifest_entry(obj, "evaluation_database", name)
            written[qp.name] = _manifest_entry(obj, "evaluation_query", name)
        else:
            path = obj.save(out / f"evaluation_{name}.npz")
            written[path.name] = _manifest_entry(obj, "evaluation", name)
    from .. import __version__

    manifest = {"prbench": __version__, "format": fmt, "format_version": FORMAT_VERSION,
                "data_root": str(source.root), "synthetic": syn, "size": source.size, "seed": source.seed,
                "protocols": [p["name"] for p in protos], "datasets": eval_names,
                "ignored": report.ignored, "warnings": report.warnings, "files": written,
                "seconds": round(time.perf_counter() - t0, 3)}
    atomic_write_json(out / "manifest.json", manifest)
    log.info("prepared %d files in %s (%.1f s)", len(written), out, time.perf_counter() - t0)
    return out
