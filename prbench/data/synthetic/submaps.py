"""Submaps as ``generate_submaps.m`` builds them (reference §1.3), step by step.

1. scans are put in the coordinates of the submap's first frame (x forward, y right, z down, the
   INS convention of RobotCar), with the *estimated* poses (pose error misaligns them);
2. frames are accumulated until the vehicle is ``cover`` metres (20 m Oxford, 25 m in-house) from
   the first frame; the next submap starts at the first frame more than ``step`` metres away
   (10 m / 12.5 m: the overlapping training folders; 20 m / 25 m: the disjoint test folders);
5. the ground is removed: every point within 0.5 m of the ground plane (``pcfitplane(.., 0.5)``);
   a submap with fewer than 4096 points left is skipped;
6. voxel-grid averaging with the leaf stepped by 0.025 from 1.001 until the count is just <= 4096,
   the shortfall filled with randomly chosen raw points (duplicates possible);
7. centred at the centroid, scaled so that the mean distance to it is 0.5, negated;
8. points outside [-1, 1]^3 are replaced by random raw points that land inside after the same
   transform.

The location written to the CSV is the centroid of step 7 in the metric frame (the first frame's
estimated pose applied to it), as ``generate_submaps.m`` defines it.
"""

from __future__ import annotations

import numpy as np

from ..files import POINTS_PER_SUBMAP

__all__ = ["GROUND_THRESHOLD", "LEAF_START", "LEAF_STEP", "segment", "voxel_count", "leaf_size",
           "grid_average", "normalise", "build_submap"]

GROUND_THRESHOLD = 0.5   # pcfitplane max distance (m)
LEAF_START = 1.001       # pcdownsample gridAverage leaf search
LEAF_STEP = 0.025
_K_MIN = -40             # smallest leaf tried: 1.001 - 40 * 0.025 = 0.001 m


def segment(pos: np.ndarray, cover: float, step: float) -> list[tuple[int, int]]:
    """``(first, end)`` frame ranges of the submaps of a run with frame positions ``pos`` (n, 2).

    A submap takes frames from ``first`` until the first frame at least ``cover`` metres from it
    (excluded); the next one starts at the first frame more than ``step`` metres from ``first``.
    A stretch at the end shorter than ``cover`` makes no submap.
    """
    out, s, n = [], 0, len(pos)
    while s < n:
        d = np.sqrt(((pos[s:] - pos[s]) ** 2).sum(axis=1))
        far = np.nonzero(d >= cover)[0]
        if not len(far):
            break
        out.append((s, s + int(far[0])))
        nxt = np.nonzero(d > step)[0]
        s += int(nxt[0])
    return out


def _voxel_keys(points: np.ndarray, leaf: float) -> np.ndarray:
    """One int64 per point naming its voxel of edge ``leaf`` (grid anchored at the minimum corner)."""
    cols = [points[:, i] for i in range(3)]
    k = [np.floor((c - c.min()) / leaf).astype(np.int64) for c in cols]
    ny, nz = int(k[1].max()) + 1, int(k[2].max()) + 1
    return (k[0] * ny + k[1]) * nz + k[2]


def voxel_count(points: np.ndarray, leaf: float) -> int:
    """Number of occupied voxels of edge ``leaf`` (grid anchored at the points' minimum corner)."""
    key = _voxel_keys(points, leaf)
    key.sort()
    return 1 + int(np.count_nonzero(key[1:] != key[:-1]))


def _leaf(k: int) -> float:
    return LEAF_START + LEAF_STEP * k


def leaf_size(points: np.ndarray, target: int = POINTS_PER_SUBMAP, start: float = LEAF_START) -> float:
    """The leaf of ``1.001 + 0.025 k`` whose voxel count is just <= ``target``: the smallest such
    leaf of a bracketing search (the count at the next smaller step is above ``target``).

    The official script walks the steps one by one from 1.001; a bracketing search from
    ``start`` (a step of the same grid, e.g. the previous submap's leaf) reaches the same step
    wherever the count is monotone, which it is in practice, in a handful of counts.
    """
    counts: dict[int, int] = {}

    def count(k: int) -> int:
        if k not in counts:
            counts[k] = voxel_count(points, _leaf(k))
        return counts[k]

    # bracket: k_bad (count > target) < k_ok (count <= target); a first guess from count ~ leaf^-2
    k0 = int(np.rint((start - LEAF_START) / LEAF_STEP))
    c0 = count(k0)
    guess = _leaf(k0) * float(np.sqrt(c0 / target))
    kg = int(np.floor((guess - LEAF_START) / LEAF_STEP))
    kg = max(_K_MIN, min(kg, 4000))
    k_ok = k_bad = None
    for k in sorted({k0, kg, kg + 1}):
        if count(k) <= target:
            k_ok = k if k_ok is None else min(k_ok, k)
        else:
            k_bad = k if k_bad is None else max(k_bad, k)
    if k_ok is not None and k_bad is not None and k_bad > k_ok:
        k_bad = None  # non-monotone near the guess: re-bracket below k_ok
    width = 1
    while k_ok is None:  # grow the leaf until the count fits
        k = k_bad + width
        width *= 2
        if count(k) <= target:
            k_ok = k
        else:
            k_bad = k
    width = 1
    while k_bad is None:  # shrink until it does not
        k = k_ok - width
        width *= 2
        if k <= _K_MIN:
            k = _K_MIN
            if count(k) <= target:
                return _leaf(k)
            k_bad = k
        elif count(k) > target:
            k_bad = k
        else:
            k_ok = k
    while k_ok - k_bad > 1:
        mid = (k_ok + k_bad) // 2
        if count(mid) <= target:
            k_ok = mid
        else:
            k_bad = mid
    return _leaf(k_ok)


def grid_average(points: np.ndarray, leaf: float) -> np.ndarray:
    """Mean of the points in each occupied voxel (MATLAB ``pcdownsample(.., 'gridAverage', leaf)``)."""
    _, inv = np.unique(_voxel_keys(points, leaf), return_inverse=True)
    inv = inv.reshape(-1)
    n = np.bincount(inv).astype(np.float64)
    return np.stack([np.bincount(inv, weights=points[:, d]) / n for d in range(3)], axis=1)


def normalise(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Step 7: centre at the centroid, scale to mean radius 0.5, negate.
    Returns ``(normalised, centroid, scale)``."""
    centroid = points.mean(axis=0)
    rel = points - centroid
    d = np.sqrt((rel * rel).sum(axis=1)).mean()
    scale = 0.5 / d
    return -(rel * scale), centroid, scale


def build_submap(raw: np.ndarray, rng: np.random.Generator, num_points: int = POINTS_PER_SUBMAP,
                 leaf_start: float = LEAF_START) -> tuple[np.ndarray, np.ndarray, dict] | None:
    """Steps 6-8 on the ground-removed points of one submap (metric, submap frame).

    Returns ``(points (num_points, 3) in [-1, 1], centroid (3,), info)`` or None when fewer than
    ``num_points`` raw points remain (the official script skips such a submap).
    """
    if len(raw) < num_points:
        return None
    leaf = leaf_size(raw, num_points, leaf_start)
    down = grid_average(raw, leaf)
    if len(down) > num_points:  # only when even the smallest leaf step cannot reach the target
        down = down[np.sort(rng.choice(len(down), num_points, replace=False))]
    fill = num_points - len(down)
    if fill:
        down = np.concatenate([down, raw[rng.integers(0, len(raw), fill)]])
    pts, centroid, scale = normalise(down)
    info = {"leaf": leaf, "voxels": num_points - fill, "mean_radius": 0.5}
    outside = np.nonzero((np.abs(pts) > 1.0).any(axis=1))[0]
    if len(outside):
        cand = -(raw - centroid) * scale
        ok = np.nonzero((np.abs(cand) <= 1.0).all(axis=1))[0]
        pts[outside] = cand[ok[rng.integers(0, len(ok), len(outside))]]
    info["replaced"] = int(len(outside))
    return pts, centroid, info
