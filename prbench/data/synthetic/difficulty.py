"""How hard is a synthetic set? Recall of hand-crafted descriptors, PointNetVLAD protocol.

Three training-free descriptors of a normalised submap, computed with numpy and scikit-learn:

* ``polar``: a scan-context-like polar occupancy: the highest point per (ring, sector) cell of the
  top view (20 rings x 60 sectors), flattened; submaps share their first frame's heading, so no
  sector shift is searched;
* ``histogram``: a joint histogram of the planar range and the height of the points (16 x 12),
  invariant to the heading;
* ``local_shape``: a bag of local shapes, the information a network built on local neighbourhoods
  (PointNet++, PointOE) can find: per point, the eigenvalues λ1 ≥ λ2 ≥ λ3 of the covariance of
  its neighbours within radius 0.1 (itself included, at least 3 points) give linearity
  (λ1 − λ2)/λ1, planarity (λ2 − λ3)/λ1 and scattering λ3/λ1, and the normal (the eigenvector of
  λ3) its verticality 1 − |n_z|; the joint histogram of the four (4 bins each) over the submap's
  points, square-rooted and L2-normalised. Invariant to translation and to the heading, like the
  relative coordinates those networks group.

:func:`handcrafted_recall` evaluates them as the benchmark evaluates a network: per ordered pair of
runs (database m, queries n, m != n), a KD-tree on the database descriptors, a query counts as
found at N when one of its N nearest descriptors is a submap within 25 m; queries without such a
submap are skipped; recall@1 and recall@1% (cut-off ``max(round(len(db) / 100), 1)``) are
macro-averaged over the pairs. It is a yardstick for the difficulty knobs (a trained network must do
better than these and should not saturate), not part of the benchmark.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

__all__ = ["polar_descriptor", "histogram_descriptor", "local_shape_features", "local_shape_descriptor",
           "DESCRIPTORS", "handcrafted_recall", "recall_over_pairs"]


def polar_descriptor(points: np.ndarray, rings: int = 20, sectors: int = 60) -> np.ndarray:
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    r = np.sqrt(x * x + y * y)
    ring = np.minimum((r / 1.0 * rings).astype(int), rings - 1)
    sector = ((np.arctan2(y, x) + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    cell = ring * sectors + sector
    out = np.full(rings * sectors, -1.0)
    np.maximum.at(out, cell, z)
    occupied = out > -1.0
    out = np.where(occupied, out + 1.0, 0.0)       # heights in [0, 2], 0 = empty
    n = np.sqrt((out * out).sum())
    return out / n if n > 0 else out


def histogram_descriptor(points: np.ndarray, r_bins: int = 16, z_bins: int = 12) -> np.ndarray:
    r = np.sqrt(points[:, 0] ** 2 + points[:, 1] ** 2)
    h, _, _ = np.histogram2d(r, points[:, 2], bins=(r_bins, z_bins), range=((0, 1.42), (-1, 1)))
    h = np.sqrt(h.reshape(-1))                      # Hellinger-style damping of dense cells
    return h / np.sqrt((h * h).sum())


def local_shape_features(points: np.ndarray, radius: float = 0.1) -> np.ndarray:
    """``(N, 3)`` -> ``(M, 4)`` linearity, planarity, scattering, verticality of the M points with
    at least 3 points (themselves included) within ``radius`` (see the module docstring)."""
    from sklearn.neighbors import radius_neighbors_graph

    p = np.asarray(points, dtype=np.float64)
    graph = radius_neighbors_graph(p, radius, mode="connectivity", include_self=True)
    count = np.asarray(graph.sum(axis=1)).ravel()
    keep = count >= 3
    if not keep.any():
        return np.zeros((0, 4))
    graph, count = graph[keep], count[keep]
    mean = (graph @ p) / count[:, None]
    second = (graph @ (p[:, :, None] * p[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3) / count[:, None, None]
    cov = second - mean[:, :, None] * mean[:, None, :]
    w, v = np.linalg.eigh(cov)                        # ascending eigenvalues
    w = np.maximum(w, 0.0)
    l3, l2, l1 = w[:, 0], w[:, 1], np.maximum(w[:, 2], 1e-30)
    return np.stack([(l1 - l2) / l1, (l2 - l3) / l1, l3 / l1, 1.0 - np.abs(v[:, 2, 0])], axis=1)


def local_shape_descriptor(points: np.ndarray, radius: float = 0.1, bins: int = 4) -> np.ndarray:
    h, _ = np.histogramdd(np.clip(local_shape_features(points, radius), 0.0, 1.0), bins=bins,
                          range=[(0.0, 1.0)] * 4)
    h = np.sqrt(h.reshape(-1))
    n = np.sqrt((h * h).sum())
    return h / n if n > 0 else h


DESCRIPTORS = {"polar": polar_descriptor, "histogram": histogram_descriptor,
               "local_shape": local_shape_descriptor}


def recall_over_pairs(db_desc, db_xy, q_desc, q_xy, radius: float = 25.0) -> dict:
    """Recall@1 and @1% (percent) macro-averaged over ordered run pairs, the benchmark's rules.

    ``db_desc[m]``/``db_xy[m]``: descriptors and (northing, easting) of database run m; ``q_*``
    the same for the query submaps of each run.
    """
    from sklearn.neighbors import KDTree

    r1, r1p, c1, c1p, pairs = [], [], [], [], 0
    for m in range(len(db_desc)):
        if not len(db_desc[m]):
            continue
        tree = KDTree(db_desc[m])
        geo = KDTree(db_xy[m])
        cut = max(int(round(len(db_desc[m]) / 100.0)), 1)
        k = min(max(cut, 1), len(db_desc[m]))
        for n in range(len(q_desc)):
            if n == m or not len(q_desc[n]):
                continue
            truth = geo.query_radius(q_xy[n], r=radius)
            has = np.array([len(t) > 0 for t in truth])
            if not has.any():
                continue
            _, idx = tree.query(q_desc[n][has], k=k)
            truth = [set(t.tolist()) for t, h in zip(truth, has) if h]
            hit1 = [idx[i, 0] in truth[i] for i in range(len(truth))]
            hitp = [bool(truth[i].intersection(idx[i, :cut].tolist())) for i in range(len(truth))]
            r1.append(100.0 * np.mean(hit1))
            r1p.append(100.0 * np.mean(hitp))
            # chance: a random ranking finds one of t true submaps among N in the top k with
            # probability 1 - C(N - t, k) / C(N, k)
            N = len(db_desc[m])
            t = np.array([len(s) for s in truth], dtype=float)
            c1.append(100.0 * np.mean(t / N))
            miss = np.ones_like(t)
            for j in range(cut):
                miss *= np.clip((N - t - j) / (N - j), 0.0, 1.0)
            c1p.append(100.0 * np.mean(1.0 - miss))
            pairs += 1
    nan = float("nan")
    return {"recall@1": float(np.mean(r1)) if r1 else nan,
            "recall@1%": float(np.mean(r1p)) if r1p else nan,
            "chance@1": float(np.mean(c1)) if c1 else nan,
            "chance@1%": float(np.mean(c1p)) if c1p else nan, "pairs": pairs}


def handcrafted_recall(root: str | Path, dataset: str, descriptor: str = "polar",
                       runs: list[str] | None = None, centres=None, half_width: float = 150.0,
                       num_points: int = 4096, **params) -> dict:
    """Recall of a hand-crafted descriptor on one set of a benchmark tree (test folders).

    ``num_points``: the points per submap the descriptor sees, reduced as a profile with that
    many points reduces them (:mod:`prbench.data.subsample`). ``params`` go to the descriptor
    (``radius=0.07`` for ``local_shape``: the scale of the shapes it bags).

    ``runs`` default to the card's test runs present in the tree; queries are the submaps inside
    the boxes ``centres`` (``[[northing, easting], ...]``, default the card's; empty: every
    submap is a query).
    """
    from ...catalog import load_card
    from ..files import POINTS_PER_SUBMAP, read_bin
    from ..runs import card_runs, run_folders
    from ..subsample import subset_indices
    from .sets import SETS

    def clouds(paths: list[Path]) -> list[np.ndarray]:
        """The points a profile with ``num_points`` feeds (the kept indices looked up once per run)."""
        if num_points >= POINTS_PER_SUBMAP:
            return [read_bin(p) for p in paths]
        keeps = subset_indices(paths, num_points, progress=False)
        return [read_bin(p)[k] for p, k in zip(paths, keeps)]

    spec = SETS[dataset]
    base = Path(root) / spec.folder
    card = load_card("datasets", dataset).data
    if runs is None:
        runs, _ = card_runs(card, "test", run_folders(root, card))
    if centres is None:
        centres = card["test_region"]["centres"]
        half_width = float(card["test_region"]["half_width"])
    fn = DESCRIPTORS[descriptor]
    if params:
        fn = functools.partial(fn, **params)
    db_desc, db_xy, q_desc, q_xy = [], [], [], []
    for run in runs:
        rows = (base / run / spec.test_csv).read_text().splitlines()[1:]
        stamps = [r.split(",")[0] for r in rows]
        xy = np.array([[float(v) for v in r.split(",")[1:]] for r in rows]).reshape(-1, 2)
        desc = np.array([fn(pts) for pts in clouds([base / run / spec.test_folder / f"{t}.bin" for t in stamps])])
        if centres:
            c = np.asarray(centres, dtype=float)
            inside = ((np.abs(xy[:, None, 0] - c[None, :, 0]) < half_width)
                      & (np.abs(xy[:, None, 1] - c[None, :, 1]) < half_width)).any(axis=1)
        else:
            inside = np.ones(len(xy), dtype=bool)
        db_desc.append(desc)
        db_xy.append(xy)
        q_desc.append(desc[inside])
        q_xy.append(xy[inside])
    out = recall_over_pairs(db_desc, db_xy, q_desc, q_xy)
    out.update({"dataset": dataset, "descriptor": descriptor, "num_points": int(num_points), **params,
                "runs": len(runs),
                "queries": int(sum(len(q) for q in q_desc)),
                "database": int(sum(len(d) for d in db_desc))})
    return out
