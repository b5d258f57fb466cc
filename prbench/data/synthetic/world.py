"""Procedural worlds: one per synthetic set, with the character of its real twin.

A world is a street grid (irregular spacings, jittered intersections, rotated) with one long route
through it, and solid primitives along the streets near the route: buildings of varied footprint
and height (with roof steps, bays, wings, towers, and street faces of their own design: cornices,
pilasters, balconies), walls, fences and hedges, trees (porous crowns
whose foliage follows the seasons), poles, lamps and signs, parking slots, and construction sites
whose state depends on the date. The street grid and the route are fixed per set
(:mod:`prbench.data.synthetic.streets`: they do not depend on the user's seed, so that the dataset
cards can name test boxes on the route); everything placed along the streets depends on the seed.

Per run (:func:`scene_for_run`), the world is seen at the run's date: construction sites in their
state at that date, foliage density and crown size by season, and dynamic objects drawn afresh
(parked cars in some of the slots, moving cars in the other lane, pedestrians on the pavements).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np

from .geometry import DEG, norm2, resample_polyline, sincos
from .sensor import Primitives
from .streets import STYLES, Layout, Style, near_route, build_layout, day_number, leaf_factor

__all__ = ["Style", "STYLES", "Layout", "World", "build_layout", "build_world", "scene_for_run", "leaf_factor",
           "day_number"]


# -- the world ------------------------------------------------------------------------------------

@dataclass
class World:
    """Static primitives with their validity in time, plus what dynamic objects need."""

    layout: Layout
    style: Style
    prims: Primitives
    # validity [from, to) in day numbers per primitive, parallel to prims.boxes/.cylinders/.ellipsoids
    box_days: np.ndarray
    cyl_days: np.ndarray
    ell_days: np.ndarray
    evergreen: np.ndarray          # per ellipsoid: True = no seasonal change
    slots: np.ndarray              # (n, 4) parking slots: x, y, ux, uy
    kerbs: list = field(default_factory=list)   # [(a, b, road_half, sidewalk)] of route streets
    footprints: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))  # for previews
    sites: int = 0                 # construction sites


class _Builder:
    """Accumulates primitives with validity intervals."""

    ALWAYS = (-1e9, 1e9)

    def __init__(self):
        self.boxes, self.box_days = [], []
        self.cyls, self.cyl_days = [], []
        self.ells, self.ell_days, self.ever = [], [], []
        self.prints = []

    def box(self, cx, cy, ux, uy, hx, hy, z0, z1, days=ALWAYS, footprint=False):
        self.boxes.append((cx, cy, ux, uy, hx, hy, z0, z1))
        self.box_days.append(days)
        if footprint:
            self.prints.append((cx, cy, ux, uy, hx, hy))

    def cyl(self, cx, cy, r, z0, z1, days=ALWAYS):
        self.cyls.append((cx, cy, r, z0, z1))
        self.cyl_days.append(days)

    def ell(self, cx, cy, cz, rxy, rz, density, evergreen, days=ALWAYS):
        self.ells.append((cx, cy, cz, rxy, rz, density, float(len(self.ells))))
        self.ell_days.append(days)
        self.ever.append(evergreen)

    def tree(self, rng, x, y, evergreen_share, scale=1.0):
        ever = bool(rng.random() < evergreen_share)
        trunk_h = rng.uniform(1.8, 3.5) * scale
        self.cyl(x, y, rng.uniform(0.12, 0.3) * scale, 0.0, trunk_h + 1.0)
        if ever:  # a conifer: narrow and tall, dense all year
            rxy, rz = rng.uniform(1.2, 2.2) * scale, rng.uniform(3.0, 5.5) * scale
            self.ell(x, y, trunk_h + rz * 0.9, rxy, rz, rng.uniform(0.6, 0.8), True)
        else:
            rxy, rz = rng.uniform(2.0, 4.2) * scale, rng.uniform(1.8, 3.5) * scale
            self.ell(x, y, trunk_h + rz * 0.8, rxy, rz, rng.uniform(0.5, 0.75), False)
            if rng.random() < 0.5:  # a second clump breaks the symmetry of the crown
                ox, oy = rng.uniform(-1, 1, 2) * rxy * 0.6
                self.ell(x + ox, y + oy, trunk_h + rz * 1.3, rxy * 0.65, rz * 0.7,
                         rng.uniform(0.5, 0.75), False)


def _frame(a: np.ndarray, b: np.ndarray):
    d = b - a
    length = float(norm2(d))
    u = d / length
    return u, np.array([-u[1], u[0]]), length


def _building(B: _Builder, rng, style: Style, p0, u, nrm, side, w, dep, setback, offset, days, *,
              relief: float, height=None):
    """One building whose street face is ``offset + setback`` from the street's centre line."""
    ux, uy = float(u[0]), float(u[1])
    h = height if height is not None else _skewed(rng, style.height)
    front = offset + setback
    c = p0 + u * (w / 2) + nrm * side * (front + dep / 2)
    if style.house:
        wall = h * rng.uniform(0.55, 0.7)
        B.box(c[0], c[1], ux, uy, w / 2, dep / 2, 0.0, wall, days, footprint=True)
        # a stepped roof: two ever narrower slabs along the ridge
        B.box(c[0], c[1], ux, uy, w / 2 - 0.3, dep * 0.32, wall, wall + (h - wall) * 0.6, days)
        B.box(c[0], c[1], ux, uy, w / 2 - 0.6, dep * 0.12, wall + (h - wall) * 0.6, h, days)
        if rng.random() < 0.4:  # a garage beside the house
            g = p0 + u * (w + 2.0) + nrm * side * (front + 3.0)
            B.box(g[0], g[1], ux, uy, 1.6, 3.0, 0.0, 2.8, days, footprint=True)
        return
    B.box(c[0], c[1], ux, uy, w / 2, dep / 2, 0.0, h, days, footprint=True)
    if style.tower and rng.random() < style.tower:
        tw, td = w * rng.uniform(0.5, 0.85), dep * rng.uniform(0.5, 0.85)
        th = _skewed(rng, style.tower_height)
        tc = c + u * rng.uniform(-1, 1) * (w - tw) / 2 + nrm * side * rng.uniform(0, 1) * (dep - td) / 2
        B.box(tc[0], tc[1], ux, uy, tw / 2, td / 2, h, h + th, days)
    elif rng.random() < 0.35:  # a roof storey set back from the facade
        inset = rng.uniform(1.0, 2.5)
        if w > 2 * inset + 2 and dep > 2 * inset + 2:
            B.box(c[0], c[1], ux, uy, w / 2 - inset, dep / 2 - inset, h, h + rng.uniform(2.5, 4.5), days)
    if w > 30 and rng.random() < 0.5:  # a wing behind (campus)
        ww = w * rng.uniform(0.3, 0.5)
        wc = p0 + u * rng.uniform(ww / 2, w - ww / 2) + nrm * side * (front + dep + 8)
        B.box(wc[0], wc[1], ux, uy, ww / 2, 8.0, 0.0, h * rng.uniform(0.6, 1.0), days)
    _facade(B, rng, style.relief * relief, p0, u, nrm, side, w, h, front, days)
    if rng.random() < 0.3 and w > 6:  # a bay window or a porch on the street face
        bw = rng.uniform(2.0, 4.0)
        bc = p0 + u * rng.uniform(bw / 2, w - bw / 2) + nrm * side * (front - 0.4)
        B.box(bc[0], bc[1], ux, uy, bw / 2, 0.4, rng.uniform(0.5, 3.0), rng.uniform(4.0, min(h, 9.0)), days)
    if rng.random() < 0.25 and setback < 1.0:  # a shop awning over the pavement
        aw = rng.uniform(3.0, min(w, 10.0))
        ac = p0 + u * rng.uniform(aw / 2, w - aw / 2 + 1e-9) + nrm * side * (front - 0.8)
        B.box(ac[0], ac[1], ux, uy, aw / 2, 0.8, 2.6, 3.0, days)


def _facade(B: _Builder, rng, share: float, p0, u, nrm, side, w, h, front, days):
    """The relief of a street face, a design of its own per building: string courses or cornices
    at its storey lines, pilasters at its bay rhythm, balconies in some of its bays. Real facades
    differ building by building in exactly these (storey height, bay width, what projects and by
    how much); a plain box would make every facade the same plane. ``share``: the probability that
    this face has relief at all (0: no draw at all, so the world is the one without relief)."""
    if share <= 0.0 or rng.random() >= share:
        return
    ux, uy = float(u[0]), float(u[1])
    storey = rng.uniform(2.9, 4.2)
    bay = rng.uniform(2.4, 5.5)
    bays = max(1, int(w / bay))
    bay = w / bays
    def proud(s0, s1, d, z0, z1):    # a block standing d proud of the face, from s0 to s1 along it
        c = p0 + u * (0.5 * (s0 + s1)) + nrm * side * (front - 0.5 * d)
        B.box(c[0], c[1], ux, uy, 0.5 * (s1 - s0), 0.5 * d, z0, z1, days)
    if rng.random() < 0.6:           # string courses / a cornice at every storey line
        d, t = rng.uniform(0.15, 0.5), rng.uniform(0.2, 0.5)
        z = storey
        while z < h - 0.5:
            proud(0.0, w, d, z - t, z)
            z += storey
        proud(0.0, w, d * rng.uniform(1.2, 2.0), h - t, h)
    if rng.random() < 0.4:           # pilasters between the bays
        d, pw = rng.uniform(0.15, 0.45), rng.uniform(0.35, 0.8)
        z0 = 0.0 if rng.random() < 0.5 else storey
        for k in range(bays + 1):
            s0 = min(max(k * bay - pw / 2, 0.0), w - pw)
            proud(s0, s0 + pw, d, z0, h)
    if rng.random() < 0.3 and h > 2 * storey:    # balconies in some bays of the upper storeys
        d, every = rng.uniform(0.7, 1.4), rng.uniform(0.3, 1.0)
        z = storey
        while z < h - storey:
            for k in range(bays):
                if rng.random() < every:
                    proud(k * bay + 0.3, (k + 1) * bay - 0.3, d, z, z + 1.0)
            z += storey


def build_world(style: Style, layout: Layout, seed: int, set_id: int, days: tuple[float, float],
                construction_per_km: float, route_length: float | None = None, relief: float = 1.0) -> World:
    """Fill the streets of ``layout`` with objects (depends on ``seed``).

    ``relief`` scales the style's share of buildings whose street face has relief (:func:`_facade`;
    1, the knob's default since generator 2; 0 is generator 1's world of plain box facades).
    Only streets within sensor reach of the first ``route_length`` metres of the route are
    filled. Each street draws from its own seed, so a shorter route sees exactly the same world
    as a longer one where they overlap.
    """
    B = _Builder()
    if route_length is not None:
        dense, t = resample_polyline(layout.route, 20.0)
        dense = dense[t <= route_length + 60.0]
        nodes = layout.nodes
        keep = near_route([(nodes[e[0], e[1]], nodes[e[2], e[3]]) for e in layout.edges], dense, 140.0)
        edges = [e for e, k in zip(layout.edges, keep) if k]
    else:
        edges = layout.edges
    # construction: each building lot on the route becomes a site with this probability
    lots_per_km = 2.0 * 1000.0 / (0.5 * (style.width[0] + style.width[1] + style.spacing[0] + style.spacing[1]))
    p_site = min(1.0, construction_per_km / (lots_per_km * style.lot_weights.get("building", 1.0)))
    sites = []
    slots, kerbs = [], []
    kinds = list(style.lot_weights)
    weights = np.array([style.lot_weights[k] for k in kinds], dtype=np.float64)
    weights /= weights.sum()
    clear_end = style.road_half[1] + style.sidewalk + 1.0
    nodes = layout.nodes
    for (i, j, i2, j2, road_half) in edges:
        rng = np.random.default_rng([seed, set_id, 2, i, j, i2, j2])
        a, b = nodes[i, j], nodes[i2, j2]
        u, nrm, length = _frame(a, b)
        on_route = frozenset(((i, j), (i2, j2))) in layout.route_edges
        if on_route:
            kerbs.append((a, b, road_half, style.sidewalk))
        # the most a lot may reach back from the street: half the block
        reach = 0.5 * style.block[0] - road_half - style.sidewalk - 1.0
        offset = road_half + style.sidewalk
        for side in (1.0, -1.0):
            s = clear_end
            # repeated designs (terraces, estates, office modules) make places look alike
            templates = []
            for _ in range(2):
                setback = rng.uniform(*style.setback)
                templates.append((rng.uniform(*style.width), setback,
                                  min(rng.uniform(*style.depth), max(4.0, reach - setback)),
                                  _skewed(rng, style.height), int(rng.integers(0, 2**62))))
            while s < length - clear_end - 2.0:
                kind = kinds[int(rng.choice(len(kinds), p=weights))]
                room = length - clear_end - s
                p0 = a + u * s
                if kind == "building":
                    if rng.random() < style.repeat:  # a copy of one of this side's designs
                        w, setback, dep, h, sub = templates[int(rng.integers(len(templates)))]
                        if w > room:
                            break
                        b_rng = np.random.default_rng(sub)
                    else:
                        w = min(rng.uniform(*style.width), room)
                        setback = rng.uniform(*style.setback)
                        dep = min(rng.uniform(*style.depth), max(4.0, reach - setback))
                        h, b_rng = _skewed(rng, style.height), rng
                    if w < max(4.0, style.width[0] * 0.5):
                        break
                    b0 = len(B.boxes)
                    _building(B, b_rng, style, p0, u, nrm, side, w, dep, setback, offset, B.ALWAYS, height=h,
                              relief=relief)
                    if on_route and rng.random() < p_site:
                        sites.append((p0.copy(), u, nrm, side, w, dep, setback, offset, b0, len(B.boxes),
                                      rng.random(), rng.random(), int(rng.integers(0, 2**62))))
                    if style.house:  # a copied design comes with the same garden
                        slots.append(_garden(B, b_rng, style, p0, u, nrm, side, w, setback, offset))
                    s += w + rng.uniform(*style.spacing)
                elif kind in ("park", "plaza"):
                    w = min(rng.uniform(15, 40), room)
                    n_trees = int(w / (6 if kind == "park" else 12)) + 1
                    for _ in range(n_trees):
                        q = p0 + u * rng.uniform(0, w) + nrm * side * (offset + rng.uniform(2, min(18, reach)))
                        B.tree(rng, q[0], q[1], style.evergreen, scale=1.0 if kind == "park" else 0.7)
                    if kind == "plaza":  # planters and benches
                        for _ in range(int(w / 6)):
                            q = p0 + u * rng.uniform(0, w) + nrm * side * (offset + rng.uniform(1, 10))
                            B.box(q[0], q[1], float(u[0]), float(u[1]), rng.uniform(0.6, 2.0), 0.6, 0.0,
                                  rng.uniform(0.8, 1.2))
                    s += w
                elif kind == "wall":
                    w = min(rng.uniform(6, 20), room)
                    c = p0 + u * (w / 2) + nrm * side * (offset + 0.3)
                    B.box(c[0], c[1], float(u[0]), float(u[1]), w / 2, 0.25, 0.0, rng.uniform(1.8, 3.5))
                    s += w
                elif kind == "parking":
                    w = min(rng.uniform(25, 50), room)
                    depth0 = offset + rng.uniform(3, 6)
                    for row in range(2):
                        for k in range(int(w / 2.7)):
                            q = p0 + u * (1.35 + 2.7 * k) + nrm * side * (depth0 + 2.5 + row * 6.0)
                            slots.append((q[0], q[1], float(nrm[0]), float(nrm[1])))
                    s += w
                else:  # an empty gap: a lawn, a yard, an alley
                    s += min(rng.uniform(3, 15), room)
            # street furniture along the kerb and the pavement
            t = rng.uniform(0, style.pole_every)
            while t < length:
                q = a + u * t + nrm * side * (road_half + 0.4)
                hgt = rng.uniform(6.0, 9.0)
                B.cyl(q[0], q[1], 0.1, 0.0, hgt)
                head = q - nrm * side * 0.9
                B.box(head[0], head[1], float(nrm[0]), float(nrm[1]), 0.9, 0.15, hgt - 0.25, hgt)
                if rng.random() < 0.3:  # a traffic sign on its own post
                    r = q + u * rng.uniform(2, 5)
                    B.cyl(r[0], r[1], 0.05, 0.0, 2.6)
                    B.box(r[0], r[1], float(nrm[0]), float(nrm[1]), 0.05, 0.35, 2.0, 2.7)
                t += style.pole_every * rng.uniform(0.7, 1.3)
            if style.tree_every > 0:
                t = rng.uniform(0, style.tree_every)
                while t < length:
                    q = a + u * t + nrm * side * (road_half + style.sidewalk * 0.55)
                    B.tree(rng, q[0], q[1], style.evergreen, scale=0.8)
                    t += style.tree_every * rng.uniform(1.0 - style.tree_jitter, 1.0 + style.tree_jitter)
            if style.parking and road_half >= 5.0:
                t = clear_end + rng.uniform(0, 3)
                while t < length - clear_end:
                    q = a + u * t + nrm * side * (road_half - 1.0)
                    slots.append((q[0], q[1], float(u[0]), float(u[1])))
                    t += rng.uniform(5.8, 6.8)

    # construction sites: a building on the route is torn down and replaced during the runs
    span = days[1] - days[0]
    torn_down = []
    for p0, u, nrm, side, w, dep, setback, offset, b0, b1, r0, r1, sub in sites:
        rng = np.random.default_rng([seed, set_id, 4, sub])
        d0 = days[0] + (-0.2 + 0.9 * r0) * span
        d1 = d0 + (0.2 + 0.25 * r1) * span
        torn_down.append((b0, b1, d0))
        ux, uy = float(u[0]), float(u[1])
        # fences, site containers and a crane while it is built
        fc = p0 + u * (w / 2) + nrm * side * (offset + 0.3)
        B.box(fc[0], fc[1], ux, uy, w / 2, 0.1, 0.0, 2.0, (d0, d1))
        for _ in range(int(rng.integers(1, 4))):
            q = p0 + u * rng.uniform(2, max(2.5, w - 2)) + nrm * side * (offset + setback + rng.uniform(2, dep))
            B.box(q[0], q[1], ux, uy, 3.0, 1.2, 0.0, 2.6, (d0, d1))
        crane = p0 + u * (w / 2) + nrm * side * (offset + setback + dep / 2)
        B.box(crane[0], crane[1], ux, uy, 0.8, 0.8, 0.0, rng.uniform(25, 45), (d0, d1))
        # and a new building afterwards, of another height
        _building(B, rng, style, p0, u, nrm, side, w, dep, setback * 0.5, offset, (d1, 1e9),
                  height=_skewed(rng, style.height), relief=relief)

    prims = Primitives(np.array(B.boxes), np.array(B.cyls), np.array(B.ells))
    box_days = np.array(B.box_days, dtype=np.float64).reshape(-1, 2)
    for b0, b1, d0 in torn_down:  # the old building stands until its site opens
        box_days[b0:b1, 1] = d0
    return World(layout, style, prims, box_days,
                 np.array(B.cyl_days, dtype=np.float64).reshape(-1, 2),
                 np.array(B.ell_days, dtype=np.float64).reshape(-1, 2),
                 np.array(B.ever, dtype=bool), np.array(slots, dtype=np.float64).reshape(-1, 4),
                 kerbs, np.array(B.prints, dtype=np.float64).reshape(-1, 6), len(torn_down))


def _skewed(rng, lo_hi) -> float:
    """A value in [lo, hi], low values more frequent (u**2; no transcendental functions)."""
    u = rng.random()
    return float(lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u * u)


def _garden(B: _Builder, rng, style: Style, p0, u, nrm, side, w, setback, offset):
    """Front garden of a house: a hedge, fence or wall along the pavement, trees and bushes;
    returns the driveway's parking slot ``(x, y, ux, uy)``."""
    ux, uy = float(u[0]), float(u[1])
    kind = rng.choice(["hedge", "fence", "wall", "none"], p=[0.4, 0.25, 0.15, 0.2])
    gate = rng.uniform(2.5, 3.5)
    if kind != "none":
        fw = max(0.5, w - gate)
        c = p0 + u * (gate + fw / 2) + nrm * side * (offset + 0.2)
        hgt = {"hedge": rng.uniform(1.0, 1.8), "fence": rng.uniform(0.9, 1.3), "wall": rng.uniform(0.8, 1.5)}[kind]
        B.box(c[0], c[1], ux, uy, fw / 2, 0.35 if kind == "hedge" else 0.1, 0.0, hgt)
    if rng.random() < 0.6:
        q = p0 + u * rng.uniform(1, w) + nrm * side * (offset + setback * rng.uniform(0.3, 0.8))
        B.tree(rng, q[0], q[1], style.evergreen, scale=rng.uniform(0.6, 1.0))
    for _ in range(int(rng.integers(0, 3))):
        q = p0 + u * rng.uniform(gate, w) + nrm * side * (offset + rng.uniform(0.8, max(1.0, setback - 0.5)))
        r = rng.uniform(0.5, 1.1)
        B.ell(q[0], q[1], r * 0.8, r, r * 0.8, rng.uniform(0.6, 0.85), bool(rng.random() < 0.5))
    # the driveway behind the gate: a parking slot across the pavement line, facing the street
    q = p0 + u * (gate / 2) + nrm * side * (offset + min(3.0, max(2.4, setback - 0.5)))
    return (float(q[0]), float(q[1]), float(nrm[0]), float(nrm[1]))


def scene_for_run(world: World, when: _dt.datetime, rng: np.random.Generator, *, seasonal: float,
                  dynamic: float) -> Primitives:
    """The primitives one run sees: the world at ``when`` plus this run's dynamic objects."""
    day = day_number(when)
    P = world.prims
    keep_b = (world.box_days[:, 0] <= day) & (day < world.box_days[:, 1])
    keep_c = (world.cyl_days[:, 0] <= day) & (day < world.cyl_days[:, 1])
    keep_e = (world.ell_days[:, 0] <= day) & (day < world.ell_days[:, 1])
    ells = P.ellipsoids[keep_e].copy()
    # foliage: leafless deciduous crowns are sparser and a little smaller
    bare = seasonal * (1.0 - leaf_factor(when))
    deciduous = ~world.evergreen[keep_e]
    ells[deciduous, 5] *= 1.0 - 0.75 * bare
    ells[deciduous, 3] *= 1.0 - 0.2 * bare
    ells[deciduous, 4] *= 1.0 - 0.2 * bare

    boxes = [P.boxes[keep_b]]
    cyls = [P.cylinders[keep_c]]
    # parked cars: each slot holds a car with some probability, never quite where it was
    slots = world.slots
    occ = rng.random(len(slots)) < min(0.95, world.style.park_occupancy * dynamic)
    cars = [slots[occ]]
    # traffic in the other lane and pedestrians on the pavement, along the route's streets
    for a, b, road_half, sidewalk in world.kerbs:
        length = float(norm2(b - a))
        u = (b - a) / length
        nrm = np.array([-u[1], u[0]])
        n = int(rng.poisson(world.style.traffic_per_km * dynamic * length / 1000.0))
        q = a + u * rng.uniform(0, length, n)[:, None] - nrm * road_half * 0.45
        cars.append(np.concatenate([q, np.broadcast_to(u, (n, 2))], axis=1))
        n = int(rng.poisson(world.style.pedestrians_per_km * dynamic * length / 1000.0))
        side = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
        q = a + u * rng.uniform(0, length, n)[:, None] + nrm * side * (road_half + rng.uniform(0.3, sidewalk, n)[:, None])
        cyls.append(np.stack([q[:, 0], q[:, 1], rng.uniform(0.2, 0.3, n), np.zeros(n),
                              rng.uniform(1.55, 1.95, n)], axis=1))
    boxes.append(_cars(rng, np.concatenate(cars)))
    return Primitives(np.concatenate(boxes), np.concatenate(cyls), ells)


def _cars(rng, where: np.ndarray) -> np.ndarray:
    """Cars (a body and a cabin) and vans (one box) at ``where`` rows ``x, y, ux, uy`` (the
    direction they face), each turned by a few degrees and moved a little along it."""
    n = len(where)
    s, c = sincos(rng.uniform(-4, 4, n) * DEG)
    ux = where[:, 2] * c - where[:, 3] * s
    uy = where[:, 2] * s + where[:, 3] * c
    shift = rng.uniform(-0.6, 0.6, n)
    x, y = where[:, 0] + ux * shift, where[:, 1] + uy * shift
    van = rng.random(n) < 0.15
    L = np.where(van, rng.uniform(4.8, 6.0, n), rng.uniform(3.8, 5.0, n))
    W = np.where(van, rng.uniform(1.9, 2.1, n), rng.uniform(1.7, 1.9, n))
    H = np.where(van, rng.uniform(2.1, 2.6, n), rng.uniform(1.4, 1.6, n))
    body = np.stack([x, y, ux, uy, L / 2, W / 2, np.where(van, 0.3, 0.25), np.where(van, H, 0.95)], axis=1)
    cab = np.stack([x - ux * 0.2, y - uy * 0.2, ux, uy, L * 0.3, W / 2 - 0.08, np.full(n, 0.95), H], axis=1)
    return np.concatenate([body, cab[~van]])
