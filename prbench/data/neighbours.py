"""Which submaps are near which: the neighbour geometry of the benchmark (reference §2), vectorised.

The semantics are those of the official ``generating_queries/`` scripts, to the letter: a row is
in a test region iff for some centre p ``p0-w < northing < p0+w`` and ``p1-w < easting < p1+w``
(strict); radius neighbours come from ``sklearn.neighbors.KDTree.query_radius`` (points at exactly
r included), as CSR arrays, never a dense N x N matrix; positives are the rows within the positive
radius but the query itself (ascending, as ``np.setdiff1d`` returns them), negatives every row not
within the negative radius; the true neighbours of an evaluation query are the rows of another run
within 25 m, in KD-tree order. ``tests/test_data_queries.py`` checks each on hand-placed rows and
``tests/test_prepare_official.py`` against a re-implementation of the official scripts.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

_CHUNK = 4096  # queries per KD-tree call: bounds the peak memory of query_radius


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
