"""The street grid and the route of a synthetic set (:func:`build_layout`, fixed per set: they do
not depend on the user's seed, so that the dataset cards can name test boxes on the route), the
character of each set's real twin (:class:`Style`, :data:`STYLES`), and the calendar the worlds
are seen at (:func:`day_number`, :func:`leaf_factor`)."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from .geometry import DEG, norm2, resample_polyline, sincos

__all__ = ["Style", "STYLES", "Layout", "build_layout", "leaf_factor", "day_number"]


@dataclass(frozen=True)
class Style:
    """What the streets of one world look like (all lengths in metres)."""

    block: tuple[float, float]          # spacing of the street grid
    jitter: float                       # displacement of intersections
    road_half: tuple[float, float]      # half width of the carriageway
    sidewalk: float
    lot_weights: dict                   # relative frequency of lot kinds along a street side
    width: tuple[float, float]          # building frontage
    depth: tuple[float, float]
    height: tuple[float, float]         # building height (skewed towards the low end)
    setback: tuple[float, float]
    spacing: tuple[float, float]        # gap between neighbouring buildings
    tree_every: float                   # mean distance between street trees (0: none)
    pole_every: float                   # mean distance between lamp posts
    park_occupancy: float               # share of parking slots holding a car in a run
    parking: bool = True                # kerb-side parking along the streets
    tower: float = 0.0                  # probability that a building carries a tower (business)
    tower_height: tuple[float, float] = (40.0, 120.0)
    house: bool = False                 # residential houses with stepped roofs, garages, fences
    evergreen: float = 0.25             # share of evergreen trees (no seasonal change)
    pedestrians_per_km: float = 20.0
    traffic_per_km: float = 6.0
    repeat: float = 0.2                 # share of buildings copied from a street side's templates
    tree_jitter: float = 0.5            # street trees every tree_every * (1 +- tree_jitter)
    lanes: int = 1                      # lanes per direction (a run keeps to one of them)
    relief: float = 0.0                 # share of buildings whose street face has relief (_facade)


STYLES = {
    # a historical city centre: continuous facades of 3-6 storeys close to the pavement, narrow
    # gaps, shop awnings and bays, few trees, lamp posts and signs, cars parked along the kerbs
    "oxford": Style(block=(60, 130), jitter=8, road_half=(4.5, 6.5), sidewalk=2.5,
                    lot_weights={"building": 0.82, "gap": 0.07, "park": 0.05, "wall": 0.06},
                    width=(6, 22), depth=(10, 20), height=(7, 22), setback=(0.0, 1.5),
                    spacing=(0.0, 1.5), tree_every=45, pole_every=28, park_occupancy=0.5,
                    pedestrians_per_km=40, traffic_per_km=8, repeat=0.2, relief=0.85),
    # a campus: large faculty buildings set back behind lawns, groups of trees, parking lots
    "university": Style(block=(120, 220), jitter=15, road_half=(5.0, 7.0), sidewalk=3.0,
                        lot_weights={"building": 0.45, "gap": 0.15, "park": 0.28, "parking": 0.12},
                        width=(25, 70), depth=(15, 35), height=(8, 26), setback=(8, 22),
                        spacing=(4, 20), tree_every=18, pole_every=32, park_occupancy=0.55,
                        parking=False, pedestrians_per_km=30, traffic_per_km=4, repeat=0.4,
                        lanes=2, relief=0.5),
    # residential streets: detached houses behind front gardens, hedges, fences and walls, many
    # trees and bushes, cars on driveways and along the kerb
    "residential": Style(block=(70, 120), jitter=10, road_half=(3.5, 5.5), sidewalk=2.0,
                         lot_weights={"building": 0.86, "park": 0.08, "gap": 0.06},
                         width=(8, 14), depth=(8, 12), height=(5.0, 8.5), setback=(4, 9),
                         spacing=(2, 6), tree_every=14, pole_every=35, park_occupancy=0.4,
                         house=True, evergreen=0.3, pedestrians_per_km=10, traffic_per_km=3,
                         repeat=0.8, tree_jitter=0.1),
    # a business district: podiums with tall towers, wide avenues, plazas, poles, few trees
    "business": Style(block=(80, 150), jitter=4, road_half=(6.0, 9.0), sidewalk=4.0,
                      lot_weights={"building": 0.78, "plaza": 0.12, "gap": 0.05, "parking": 0.05},
                      width=(20, 50), depth=(18, 32), height=(8, 20), setback=(1, 6),
                      spacing=(0, 8), tree_every=40, pole_every=22, park_occupancy=0.3,
                      tower=0.7, tower_height=(40, 150), pedestrians_per_km=50, traffic_per_km=12,
                      parking=False, repeat=0.4, lanes=2, relief=0.6),
}


def day_number(when: _dt.datetime) -> float:
    """Days since 2000-01-01 (float), the time axis of construction sites."""
    delta = when - _dt.datetime(2000, 1, 1)
    return delta.days + delta.seconds / 86400.0


def leaf_factor(when: _dt.datetime) -> float:
    """Foliage in [0, 1]: 1 at the height of summer (mid July), 0 in mid January."""
    doy = when.timetuple().tm_yday
    _, c = sincos(2.0 * np.pi * (doy - 196) / 365.25)
    return float(0.5 + 0.5 * c)


# -- the street grid and the route (fixed per set) ------------------------------------------------

@dataclass
class Layout:
    """Street grid and route of a world, in the world's metric frame (x east, y north, metres)."""

    nodes: np.ndarray        # (nx, ny, 2) intersection positions
    edges: list              # [(i, j, i2, j2, road_half)] streets near the route
    route_nodes: list        # [(i, j)] the route, intersection by intersection
    route: np.ndarray        # (m, 2) the route's centre line as a polyline
    route_edges: set         # frozensets {(i, j), (i2, j2)} of the route's streets

    @property
    def route_length(self) -> float:
        return float(norm2(self.route[1:] - self.route[:-1]).sum())


def build_layout(style: Style, length: float, layout_seed: int, rotation_deg: float) -> Layout:
    """A street grid and a self-avoiding route of at least ``length`` metres through it."""
    rng = np.random.default_rng([layout_seed, 1])
    mean_block = 0.5 * (style.block[0] + style.block[1])
    n = int(np.ceil(np.sqrt(length / mean_block) * 2.2)) + 4
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*style.block, n - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*style.block, n - 1))])
    xs -= xs[n // 2]
    ys -= ys[n // 2]
    nodes = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    nodes = nodes + rng.uniform(-style.jitter, style.jitter, nodes.shape)
    s, c = sincos(rotation_deg * DEG)
    nodes = np.stack([nodes[..., 0] * c - nodes[..., 1] * s, nodes[..., 0] * s + nodes[..., 1] * c], -1)

    # a self-avoiding walk (depth-first with backtracking) that prefers going straight on
    start = (2, 2)
    path, visited = [start], {start}
    tried: dict = {start: set()}
    total = 0.0
    while total < length:
        i, j = path[-1]
        prev = path[-2] if len(path) > 1 else (i - 1, j)
        options = []
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nb = (i + di, j + dj)
            if not (0 <= nb[0] < n and 0 <= nb[1] < n) or nb in visited or nb in tried[path[-1]]:
                continue
            straight = (i - prev[0], j - prev[1]) == (di, dj)
            options.append((nb, 2.0 if straight else 1.0))
        if not options:  # dead end: step back
            visited.discard(path[-1])
            gone = path.pop()
            if not path:
                raise RuntimeError("route generation failed: grid too small")
            total -= float(norm2(nodes[gone] - nodes[path[-1]]))
            tried[path[-1]].add(gone)
            continue
        w = np.array([o[1] for o in options])
        k = int(rng.choice(len(options), p=w / w.sum()))
        nb = options[k][0]
        tried[path[-1]].add(nb)
        tried.setdefault(nb, set())
        total += float(norm2(nodes[nb] - nodes[path[-1]]))
        path.append(nb)
        visited.add(nb)
    route = np.array([nodes[p] for p in path])
    route_edges = {frozenset((a, b)) for a, b in zip(path[:-1], path[1:])}

    # every street within reach of the sensor from the route (each with its own width)
    dense, _ = resample_polyline(route, 20.0)
    cand = [(i, j, i + di, j + dj) for i in range(n) for j in range(n)
            for di, dj in ((1, 0), (0, 1)) if i + di < n and j + dj < n]
    widths = rng.uniform(*style.road_half, len(cand))
    near = near_route([(nodes[i, j], nodes[i2, j2]) for i, j, i2, j2 in cand], dense, 140.0)
    edges = [(*e, float(w)) for e, w, k in zip(cand, widths, near) if k]
    return Layout(nodes, edges, path, route, route_edges)


def near_route(segments, dense: np.ndarray, radius: float) -> np.ndarray:
    """Which segments ``[(a, b)]`` come within ``radius`` of the sampled route ``dense``."""
    ab = np.array([(a, b) for a, b in segments])                       # (n, 2, 2)
    t = np.linspace(0.0, 1.0, 5)[None, :, None]
    pts = ab[:, None, 0] + (ab[:, None, 1] - ab[:, None, 0]) * t     # (n, 5, 2)
    best = np.full(len(segments), np.inf)
    for k in range(0, len(dense), 256):
        d = dense[k:k + 256]
        d2 = ((pts[:, :, None, :] - d[None, None, :, :]) ** 2).sum(-1)
        best = np.minimum(best, d2.min(axis=(1, 2)))
    return best <= radius * radius
