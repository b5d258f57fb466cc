"""Pictures of a synthetic tree: each set's world from above, its runs, test boxes and submaps."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["render_preview", "read_test_locations"]


def read_test_locations(root: Path, name: str) -> dict[str, tuple[list[str], np.ndarray]]:
    """Per run of a set: the test-folder stems and their (northing, easting)."""
    from ..files import read_locations
    from .sets import SETS

    spec = SETS[name]
    base = Path(root) / spec.folder
    out = {}
    if not base.is_dir():
        return out
    for run in sorted(os.listdir(base)):
        if spec.run_prefix is not None and not run.startswith(spec.run_prefix + "_"):
            continue
        if spec.run_prefix is None and "_run" in run:
            continue
        csv = base / run / spec.test_csv
        if csv.is_file():
            df = read_locations(csv)
            out[run] = (df["timestamp"].tolist(), df[["northing", "easting"]].to_numpy(np.float64))
    return out


def _footprint_polygons(prints: np.ndarray, origin_xy: np.ndarray) -> np.ndarray:
    cx, cy, ux, uy, hx, hy = (prints[:, i] for i in range(6))
    corners = []
    for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        x = cx + sx * hx * ux - sy * hy * uy
        y = cy + sx * hx * uy + sy * hy * ux
        corners.append(np.stack([x, y], axis=1))
    return np.stack(corners, axis=1) - origin_xy


def render_preview(root: str | os.PathLike, out_png: str | os.PathLike, *, submaps: int = 3,
                   dpi: int = 90) -> Path:
    """Render a PNG: per set, a top view (buildings, every run's test-submap locations, the
    test boxes of its card) and ``submaps`` submaps of one run (top view, coloured by height)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from matplotlib.patches import Rectangle

    from ...catalog import load_card
    from ...atomic import atomic_save
    from ..files import read_bin
    from . import SETS, _world, knob_defaults, tree_info

    root = Path(root)
    info = tree_info(root) or {}
    size, seed = info.get("size", "cpu"), int(info.get("seed", 0))
    knobs = {**knob_defaults(), **info.get("knobs", {})}
    names = [n for n in SETS if (info.get("sets") is None or n in info["sets"])]
    fig = plt.figure(figsize=(4.6 * len(names), 8.0))
    grid = fig.add_gridspec(2, submaps * len(names), height_ratios=[3.0, 1.4], hspace=0.22, wspace=0.25)
    cmap = plt.get_cmap("tab10")
    for col, name in enumerate(names):
        spec = SETS[name]
        card = load_card("datasets", name).data
        half = float(card["test_region"]["half_width"])
        centres = np.asarray(card["test_region"]["centres"] or [], dtype=float).reshape(-1, 2)
        locs = read_test_locations(root, name)
        ax = fig.add_subplot(grid[0, col * submaps:(col + 1) * submaps])
        origin = np.array([spec.origin[1], spec.origin[0]])   # (easting, northing)
        allxy = np.concatenate([v[1][:, ::-1] for v in locs.values()]) - origin if locs else np.zeros((1, 2))
        lo, hi = allxy.min(axis=0) - 90, allxy.max(axis=0) + 90
        world = _world(name, size, seed, knobs)
        polys = _footprint_polygons(world.footprints, np.zeros(2))
        keep = ((polys[:, :, 0].max(1) > lo[0]) & (polys[:, :, 0].min(1) < hi[0])
                & (polys[:, :, 1].max(1) > lo[1]) & (polys[:, :, 1].min(1) < hi[1]))
        ax.add_collection(PolyCollection(polys[keep], facecolors="0.82", edgecolors="0.6", linewidths=0.3))
        trees = world.prims.ellipsoids
        ax.scatter(trees[:, 0], trees[:, 1], s=2, c="#6a9f58", linewidths=0, alpha=0.6)
        for i, (run, (stems, ne)) in enumerate(locs.items()):
            xy = ne[:, ::-1] - origin
            ax.plot(xy[:, 0], xy[:, 1], ".-", ms=2.5, lw=0.6, color=cmap(i % 10),
                    label=run if len(locs) <= 6 else None)
        for c in centres:
            e, n = c[1] - origin[0], c[0] - origin[1]
            ax.add_patch(Rectangle((e - half, n - half), 2 * half, 2 * half, fill=False, ls="--",
                                   lw=1.2, ec="#c0392b"))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_title(f"{name} ({spec.twin_of} stand-in): {len(locs)} runs", fontsize=10)
        ax.set_xlabel(f"easting - {spec.origin[1]:.0f} (m)", fontsize=8)
        ax.set_ylabel(f"northing - {spec.origin[0]:.0f} (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        if locs and len(locs) <= 6:
            ax.legend(fontsize=6, loc="lower right", framealpha=0.8)
        # a few submaps of the first run: spread along it
        if not locs:
            continue
        run, (stems, ne) = next(iter(locs.items()))
        picks = np.linspace(0, len(stems) - 1, submaps + 2)[1:-1].round().astype(int)
        for j, k in enumerate(picks):
            pts = read_bin(root / spec.folder / run / spec.test_folder / f"{stems[k]}.bin")
            sub = fig.add_subplot(grid[1, col * submaps + j])
            sub.scatter(pts[:, 1], pts[:, 0], c=pts[:, 2], s=0.4, cmap="viridis", linewidths=0)
            sub.set_xlim(1, -1)
            sub.set_ylim(-1, 1)
            sub.set_aspect("equal")
            sub.set_xticks([])
            sub.set_yticks([])
            sub.set_title(f"{j + 1}: {stems[k][-8:]}", fontsize=7)
            e, n = ne[k, 1] - origin[0], ne[k, 0] - origin[1]
            ax.annotate(str(j + 1), (e, n), fontsize=8, weight="bold", ha="center", va="center",
                        bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec="black", lw=0.6))
    fig.suptitle(f"prbench synthetic benchmark (size {size}, seed {seed}): routes, test boxes (dashed) "
                 f"and submaps of the first run (normalised, top view, colour = height)", fontsize=11)
    out = Path(out_png)
    atomic_save(out, lambda f: fig.savefig(f, format="png", dpi=dpi, bbox_inches="tight"))
    plt.close(fig)
    return out
