"""How hard is a synthetic set? Recall of hand-crafted global descriptors, PointNetVLAD protocol.

Two training-free descriptors of a normalised submap, both computed with numpy:

* ``polar``: a scan-context-like polar occupancy: the highest point per (ring, sector) cell of the
  top view (20 rings x 60 sectors), flattened; submaps share their first frame's heading, so no
  sector shift is searched;
* ``histogram``: a joint histogram of the planar range and the height of the points (16 x 12),
  invariant to the heading.

:func:`handcrafted_recall` evaluates them as the benchmark evaluates a network: per ordered pair of
runs (database m, queries n, m != n), a KD-tree on the database descriptors, a query counts as
found at N when one of its N nearest descriptors is a submap within 25 m; queries without such a
submap are skipped; recall@1 and recall@1% (cut-off ``max(round(len(db) / 100), 1)``) are
macro-averaged over the pairs. It is a yardstick for the difficulty knobs (a trained network must do
better than these and should not saturate), not part of the benchmark.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["polar_descriptor", "histogram_descriptor", "DESCRIPTORS", "handcrafted_recall",
           "recall_over_pairs"]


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


DESCRIPTORS = {"polar": polar_descriptor, "histogram": histogram_descriptor}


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
                       runs: list[str] | None = None, centres=None, half_width: float = 150.0) -> dict:
    """Recall of a hand-crafted descriptor on one set of a benchmark tree (test folders).

    ``runs`` default to the card's test runs present in the tree; queries are the submaps inside
    the boxes ``centres`` (``[[northing, easting], ...]``, default the card's; empty: every
    submap is a query).
    """
    from ...cards import load_card
    from ..layout import card_runs, read_bin, run_folders
    from .sets import SETS

    spec = SETS[dataset]
    base = Path(root) / spec.folder
    card = load_card("datasets", dataset).data
    if runs is None:
        runs, _ = card_runs(card, "test", run_folders(root, card))
    if centres is None:
        centres = card["test_region"]["centres"]
        half_width = float(card["test_region"]["half_width"])
    fn = DESCRIPTORS[descriptor]
    db_desc, db_xy, q_desc, q_xy = [], [], [], []
    for run in runs:
        rows = (base / run / spec.test_csv).read_text().splitlines()[1:]
        stamps = [r.split(",")[0] for r in rows]
        xy = np.array([[float(v) for v in r.split(",")[1:]] for r in rows]).reshape(-1, 2)
        desc = np.array([fn(read_bin(base / run / spec.test_folder / f"{t}.bin")) for t in stamps])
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
    out.update({"dataset": dataset, "descriptor": descriptor, "runs": len(runs),
                "queries": int(sum(len(q) for q in q_desc)),
                "database": int(sum(len(d) for d in db_desc))})
    return out
