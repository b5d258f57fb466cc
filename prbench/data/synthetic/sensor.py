"""A simulated range sensor: analytic ray casting against solid primitives, with occlusion.

The scene is a set of solid primitives (yaw-rotated boxes, vertical cylinders, porous ellipsoids)
above a flat ground at z = 0. Every ray returns its nearest surface (so near objects occlude far
ones), or nothing when it leaves the sensor's range or meets the ground first (ground returns are
dropped here: the submap pipeline removes them anyway, with everything else within 0.5 m of the
ground plane, as ``pcfitplane(..., 0.5)`` does).

Two sensors mirror the two halves of the benchmark:

* :func:`pushbroom` - a 2D scanner in a vertical plane across the direction of travel, 270 degree
  field of view, 1 degree steps, swept by the vehicle's motion: Oxford RobotCar's SICK LMS-151
  ``lms_front`` that the PointNetVLAD submaps were built from;
* :func:`spinning` - a 16-beam 360 degree scanner on the roof (the in-house sets' 3D LiDAR).

Cost control: rays are grouped in bundles (a few neighbouring rays of one frame); each bundle is
bounded by a cone, and only primitives whose bounding sphere meets the cone are intersected with
its rays. The test is conservative (spheres inflated), so the result is the same as intersecting
every ray with every primitive, only much faster (see ``tests/benchmarks/test_bench_synth.py``).
Everything is elementwise IEEE arithmetic (see :mod:`.geometry`), so the bytes do not depend on
the CPU.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import hash_uniform, sincosd

__all__ = ["Primitives", "Sensor", "pushbroom", "spinning", "cast_frames"]

#: rays start counting as hits this far from the sensor (avoids self-hits at t = 0)
_T_EPS = 1e-3
#: bounding spheres are inflated so that rounding can never cull a primitive a ray touches
_INFLATE_REL, _INFLATE_ABS = 1.01, 0.05
#: elements of the (bundles, rays, candidates) work arrays processed at once (memory bound)
_BATCH_ELEMENTS = 1 << 20


@dataclass
class Primitives:
    """Solid primitives of a scene, one row each (world metres, z up, ground at z = 0).

    * ``boxes`` ``(n, 8)``: ``cx, cy, ux, uy, hx, hy, z0, z1``: centre, the unit direction of the
      box's own x axis (its yaw, as a cosine and a sine), half sizes, vertical extent;
    * ``cylinders`` ``(n, 5)``: ``cx, cy, r, z0, z1`` (vertical axis);
    * ``ellipsoids`` ``(n, 7)``: ``cx, cy, cz, rxy, rz, density, uid``: a round-in-plan ellipsoid
      that stops a ray with probability ``density`` (vegetation), ``uid`` a stable integer id
      that seeds that per-ray draw.
    """

    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 8)))
    cylinders: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    ellipsoids: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))

    def __post_init__(self):
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 8)
        self.cylinders = np.asarray(self.cylinders, dtype=np.float64).reshape(-1, 5)
        self.ellipsoids = np.asarray(self.ellipsoids, dtype=np.float64).reshape(-1, 7)

    def __len__(self) -> int:
        return len(self.boxes) + len(self.cylinders) + len(self.ellipsoids)

    def spheres(self, kind: str) -> np.ndarray:
        """Inflated bounding spheres ``(n, 4)``: ``x, y, z, radius`` of one kind of primitive."""
        if kind == "boxes":
            b = self.boxes
            hz = 0.5 * (b[:, 7] - b[:, 6])
            r = np.sqrt(b[:, 4] * b[:, 4] + b[:, 5] * b[:, 5] + hz * hz)
            c = np.stack([b[:, 0], b[:, 1], b[:, 6] + hz], axis=1)
        elif kind == "cylinders":
            cy = self.cylinders
            hz = 0.5 * (cy[:, 4] - cy[:, 3])
            r = np.sqrt(cy[:, 2] * cy[:, 2] + hz * hz)
            c = np.stack([cy[:, 0], cy[:, 1], cy[:, 3] + hz], axis=1)
        else:
            e = self.ellipsoids
            r = np.maximum(e[:, 3], e[:, 4])
            c = e[:, :3]
        return np.concatenate([c, (r * _INFLATE_REL + _INFLATE_ABS)[:, None]], axis=1)

    @staticmethod
    def concat(parts: list["Primitives"]) -> "Primitives":
        return Primitives(np.concatenate([p.boxes for p in parts]),
                          np.concatenate([p.cylinders for p in parts]),
                          np.concatenate([p.ellipsoids for p in parts]))


@dataclass(frozen=True)
class Sensor:
    """Ray pattern of one frame, grouped in bundles, in the vehicle frame (x forward, y left, z up)."""

    name: str
    directions: np.ndarray   # (bundles, rays per bundle, 3) unit vectors
    axes: np.ndarray         # (bundles, 3) unit axis of each bundle's bounding cone
    cos_half: np.ndarray     # (bundles,) cosine of the cone half-angle
    height: float            # mount height above the ground (m)
    max_range: float         # metres
    spacing: float           # metres driven between two frames
    groups: np.ndarray       # (groups, bundles per group) bundle indices: the coarse culling level
    group_axes: np.ndarray   # (groups, 3)
    group_cos: np.ndarray    # (groups,)
    plane_normal: np.ndarray | None = None   # all rays in one plane: the coarse level tests it

    @property
    def rays_per_frame(self) -> int:
        return self.directions.shape[0] * self.directions.shape[1]

    @property
    def sin_half(self) -> np.ndarray:
        return np.sqrt(np.maximum(0.0, 1.0 - self.cos_half * self.cos_half))


def _cone(dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis and cosine of the half-angle of a cone around unit vectors ``(..., n, 3)``."""
    axes = dirs.sum(axis=-2)
    axes = axes / np.sqrt((axes * axes).sum(-1))[..., None]
    return axes, (dirs * axes[..., None, :]).sum(-1).min(axis=-1)


def _bundle(name: str, dirs: np.ndarray, group: int, plane_normal=None, **kw) -> Sensor:
    """A sensor from ray directions ``(bundles, rays, 3)``; ``group`` consecutive bundles share a
    coarse cone."""
    dirs = dirs / np.sqrt((dirs * dirs).sum(-1))[..., None]
    axes, cos_half = _cone(dirs)
    nb = len(dirs)
    groups = np.arange((nb // group) * group).reshape(-1, group)
    if nb % group:
        groups = np.concatenate([groups, np.arange(nb - group, nb)[None]])
    g_axes, g_cos = _cone(dirs[groups].reshape(len(groups), -1, 3))
    return Sensor(name, dirs, axes, cos_half, groups=groups, group_axes=g_axes, group_cos=g_cos,
                  plane_normal=plane_normal, **kw)


def pushbroom(step_deg: float = 0.5, tilt_deg: float = 10.0, spacing: float = 0.25,
              height: float = 1.0, max_range: float = 50.0, rays_per_bundle: int = 18) -> Sensor:
    """A 2D push-broom scanner (SICK LMS-151 class: 270 degrees in 0.5 degree steps) in a plane
    across the direction of travel (angle phi from straight up, -135..+135 degrees), its top
    leaning ``tilt_deg`` forward, one scan every ``spacing`` metres."""
    phi = -135.0 + step_deg * np.arange(int(round(270.0 / step_deg)))
    sp, cp = sincosd(phi)
    st, ct = sincosd(tilt_deg)
    d = np.stack([cp * st, sp, cp * ct], axis=1)
    n = (len(d) // rays_per_bundle) * rays_per_bundle
    # every ray lies in the plane with normal (cos tilt, 0, -sin tilt)
    return _bundle("pushbroom", d[:n].reshape(-1, rays_per_bundle, 3), 5,
                   plane_normal=np.array([float(ct), 0.0, -float(st)]), height=height,
                   max_range=max_range, spacing=spacing)


def spinning(beams: int = 16, fov_deg: tuple[float, float] = (-15.0, 15.0), az_step_deg: float = 1.5,
             spacing: float = 2.0, height: float = 1.8, max_range: float = 60.0,
             az_per_bundle: int = 5, beams_per_bundle: int = 4) -> Sensor:
    """A spinning multi-beam scanner (16 beams over ``fov_deg`` elevation, 360 degrees in
    ``az_step_deg`` steps), one full sweep every ``spacing`` metres."""
    el = np.linspace(fov_deg[0], fov_deg[1], beams)
    az = az_step_deg * np.arange(int(round(360.0 / az_step_deg)))
    se, ce = sincosd(el)
    sa, ca = sincosd(az)
    # (az, el) grid -> bundles of az_per_bundle x beams_per_bundle neighbouring rays
    d = np.stack([ca[:, None] * ce[None, :], sa[:, None] * ce[None, :],
                  np.broadcast_to(se[None, :], (len(az), len(el)))], axis=-1)
    na, ne = len(az) // az_per_bundle, len(el) // beams_per_bundle
    d = d[: na * az_per_bundle, : ne * beams_per_bundle]
    d = d.reshape(na, az_per_bundle, ne, beams_per_bundle, 3).transpose(0, 2, 1, 3, 4)
    # coarse cones: 36-degree sectors of azimuth, all elevations
    return _bundle("spinning", d.reshape(na * ne, az_per_bundle * beams_per_bundle, 3),
                   ne * max(1, int(round(36.0 / (az_step_deg * az_per_bundle)))),
                   height=height, max_range=max_range, spacing=spacing)


# -- intersection kernels on (bundles, candidates, rays): rays last, so that the minimum over the
#    candidates is an elementwise minimum of contiguous rows. float32 on coordinates relative to
#    the ray origin, which keeps micrometre precision within the sensor range. ``o`` = origin minus
#    the primitive's centre in plan, (b, K, 1) each; ``d`` = ray components, (b, 1, R) each;
#    ``p`` = the candidates' rows, (b, K, columns); ``valid`` (b, K, 1). ---------------------------

def _col(p: np.ndarray, i: int) -> np.ndarray:
    return p[:, :, i, None]


def _t_boxes(ox, oy, oz, dx, dy, dz, p, valid):
    """Entry distance of every ray into every candidate box (inf: no hit), slab method."""
    ux, uy, hx, hy, z0, z1 = (_col(p, i) for i in range(2, 8))
    lx = ox * ux + oy * uy
    ly = oy * ux - ox * uy
    # a direction parallel to a slab gives +-inf (or nan on its boundary plane: no hit)
    ix = 1.0 / (dx * ux + dy * uy)
    iy = 1.0 / (dy * ux - dx * uy)
    iz = 1.0 / dz
    a, b = (-hx - lx) * ix, (hx - lx) * ix
    tn, tf = np.minimum(a, b), np.maximum(a, b)
    a, b = (-hy - ly) * iy, (hy - ly) * iy
    tn, tf = np.maximum(tn, np.minimum(a, b)), np.minimum(tf, np.maximum(a, b))
    a, b = (z0 - oz) * iz, (z1 - oz) * iz
    tn, tf = np.maximum(tn, np.minimum(a, b)), np.minimum(tf, np.maximum(a, b))
    hit = (tn <= tf) & (tn > _T_EPS) & valid
    return np.where(hit, tn, np.inf).min(axis=1)


def _t_cylinders(ox, oy, oz, dx, dy, dz, p, valid):
    r, z0, z1 = (_col(p, i) for i in range(2, 5))
    a = np.maximum(dx * dx + dy * dy, 1e-12)
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    z = oz + t * dz
    hit = (disc >= 0) & (t > _T_EPS) & (z >= z0) & (z <= z1) & valid
    return np.where(hit, t, np.inf).min(axis=1)


def _t_ellipsoids(ox, oy, oz, dx, dy, dz, p, valid, ray_ids, uid):
    cz, rxy, rz, density = (_col(p, i) for i in range(2, 6))
    k = rxy / rz
    oz = (oz - cz) * k
    dz = dz * k
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - rxy * rxy
    disc = b * b - a * c
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    # vegetation is porous: a ray is stopped by a crown with probability `density`, drawn from
    # a hash of (ray, crown) so that it does not depend on how the work was batched
    u = hash_uniform(ray_ids[:, None, :], uid[:, :, None], salt=7)
    hit = (disc >= 0) & (t > _T_EPS) & (u < density) & valid
    return np.where(hit, t, np.inf).min(axis=1)


_KERNELS = {"boxes": _t_boxes, "cylinders": _t_cylinders, "ellipsoids": _t_ellipsoids}


def _cone_meets(sph: np.ndarray, ox, oy, oz, ax, ay, az, cos_a, sin_a, max_range: float) -> np.ndarray:
    """Whether each sphere ``(.., 4)`` meets the cone (origin o, unit axis a, half-angle with cosine
    ``cos_a``) within ``max_range``; all arguments broadcast."""
    vx, vy, vz = sph[..., 0] - ox, sph[..., 1] - oy, sph[..., 2] - oz
    r = sph[..., 3]
    dist = np.sqrt(vx * vx + vy * vy + vz * vz)
    inside = dist <= r
    safe = np.where(inside, 1.0, dist)
    cos_v = (vx * ax + vy * ay + vz * az) / safe
    sin_b = np.minimum(r / safe, 1.0)
    cos_b = np.sqrt(1.0 - sin_b * sin_b)
    # angle(v, axis) <= half-angle + angular radius of the sphere  <=>  cos_v >= cos(a + b)
    return inside | ((dist - r <= max_range) & (cos_v >= cos_a * cos_b - sin_a * sin_b))


def _csr(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row starts, row counts and column indices of the True entries of a 2D mask."""
    rows, cols = np.nonzero(mask)
    counts = np.bincount(rows, minlength=mask.shape[0])
    return np.concatenate([[0], np.cumsum(counts)]), counts, cols


def _gather(starts, counts, cols, rows) -> tuple[np.ndarray, np.ndarray]:
    """Padded ``(len(rows), K)`` column lists of some CSR rows, and their validity mask."""
    k = max(1, int(counts[rows].max())) if len(rows) else 1
    pos = starts[rows][:, None] + np.arange(k)[None, :]
    valid = np.arange(k)[None, :] < counts[rows][:, None]
    return cols[np.minimum(pos, max(len(cols) - 1, 0))] if len(cols) else np.zeros(pos.shape, np.int64), valid


def _candidates(sph: np.ndarray, sensor: "Sensor", origins: np.ndarray, g_axes: np.ndarray,
                b_axes: np.ndarray, normals: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR lists of the spheres (rows of ``sph``) that meet each bundle's cone, per (frame,
    bundle) in row-major order. Two levels: a coarse test against every sphere (the frame's scan
    plane for a planar sensor, else the cones of groups of bundles), then each bundle's own cone
    against the survivors."""
    nf = len(origins)
    nb = sensor.directions.shape[0]
    R = sensor.max_range
    if normals is not None:  # planar: the sphere must cut the scan plane within range
        v = sph[None, :, :3] - origins[:, None, :]
        across = v[..., 0] * normals[:, None, 0] + v[..., 1] * normals[:, None, 1] + v[..., 2] * normals[:, None, 2]
        dist = np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])
        m1 = (np.abs(across) <= sph[None, :, 3]) & (dist - sph[None, :, 3] <= R)
        ng = 1
        group_of = np.zeros(nb, dtype=np.int64)
    else:
        ng = len(sensor.groups)
        cg, sg = sensor.group_cos, np.sqrt(np.maximum(0.0, 1.0 - sensor.group_cos ** 2))
        o = origins[:, None, None, :]
        ga = g_axes[:, :, None, :]                                     # (nf, ng, 1, 3)
        m1 = _cone_meets(sph[None, None], o[..., 0], o[..., 1], o[..., 2], ga[..., 0], ga[..., 1],
                         ga[..., 2], cg[None, :, None], sg[None, :, None], R)
        # each bundle inherits its group's list (the last group may overlap another: the first)
        group_of = np.full(nb, -1)
        for g in range(ng - 1, -1, -1):
            group_of[sensor.groups[g]] = g
    st1, n1, col1 = _csr(m1.reshape(nf * ng, -1))
    rows1 = (np.arange(nf)[:, None] * ng + group_of[None, :]).reshape(-1)    # (nf * nb,)
    cand, valid = _gather(st1, n1, col1, rows1)                    # (nf*nb, K1)
    s2 = sph[cand]                                                 # (nf*nb, K1, 4)
    ob = np.repeat(origins, nb, axis=0)[:, None, :]
    ba = b_axes.reshape(nf * nb, 3)[:, None, :]
    cb = np.tile(sensor.cos_half, nf)[:, None]
    sb = np.tile(sensor.sin_half, nf)[:, None]
    m2 = valid & _cone_meets(s2, ob[..., 0], ob[..., 1], ob[..., 2], ba[..., 0], ba[..., 1], ba[..., 2],
                             cb, sb, R)
    st2, n2, pos2 = _csr(m2)
    rows2 = np.repeat(np.arange(len(m2)), n2)
    return st2, n2, cand[rows2, pos2]


def cast_frames(prims: Primitives, sensor: Sensor, x: np.ndarray, y: np.ndarray, c: np.ndarray,
                s: np.ndarray, frame_ids: np.ndarray, *, cull: bool = True
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cast every ray of a few frames (poses on the ground: position ``x, y``, heading cosine
    ``c`` and sine ``s``; ``frame_ids`` name them for the porosity draws).

    Returns ``(t, dirs, origins)``: the range of the first surface each ray meets ``(frames,
    rays)`` (inf: the ground first, or nothing within ``sensor.max_range``), the world ray
    directions ``(frames, rays, 3)`` and the sensor positions ``(frames, 3)``. ``cull=False``
    intersects every ray with every primitive in range (the straightforward reference; same
    result).
    """
    nf, (nb, rb, _) = len(x), sensor.directions.shape
    # world ray directions and cone axes, per (frame, bundle)
    D = sensor.directions
    dx = D[None, :, :, 0] * c[:, None, None] - D[None, :, :, 1] * s[:, None, None]
    dy = D[None, :, :, 0] * s[:, None, None] + D[None, :, :, 1] * c[:, None, None]
    dz = np.broadcast_to(D[None, :, :, 2], dx.shape)
    dirs = np.stack([dx, dy, dz], axis=-1).reshape(nf * nb, rb, 3)
    dcomp = [np.ascontiguousarray(dirs[..., i]).astype(np.float32) for i in range(3)]

    def rot(v):  # vehicle-frame vectors (..., 3) -> world, per frame
        shape = (nf,) + (1,) * (v.ndim - 1)
        cc, ss = c.reshape(shape), s.reshape(shape)
        return np.stack([v[None, ..., 0] * cc - v[None, ..., 1] * ss,
                         v[None, ..., 0] * ss + v[None, ..., 1] * cc,
                         np.broadcast_to(v[None, ..., 2], (nf,) + v.shape[:-1])], axis=-1)

    axes = rot(sensor.axes)                                            # (nf, nb, 3)
    g_axes = rot(sensor.group_axes)                                    # (nf, ng, 3)
    normals = None if sensor.plane_normal is None else rot(sensor.plane_normal)   # (nf, 3)
    origins = np.stack([x, y, np.full(nf, sensor.height)], axis=1)
    bundle_origin = np.repeat(origins, nb, axis=0)
    ray_ids = (frame_ids.astype(np.int64)[:, None] * sensor.rays_per_frame
               + np.arange(sensor.rays_per_frame, dtype=np.int64)[None, :]).reshape(nf * nb, rb)

    # the ground (z = 0) stops every downward ray
    with np.errstate(divide="ignore"):
        t_ground = np.where(dirs[..., 2] < 0, -sensor.height / np.minimum(dirs[..., 2], -1e-12), np.inf)
    t_best = np.minimum(t_ground, sensor.max_range)
    t_obj = np.full((nf * nb, rb), np.inf)

    centre = origins[:, :2].mean(axis=0)
    spread = np.sqrt(((origins[:, :2] - centre) ** 2).sum(-1)).max()
    for kind in ("boxes", "cylinders", "ellipsoids"):
        rows = getattr(prims, kind)
        if not len(rows):
            continue
        sph = prims.spheres(kind)
        dc = np.sqrt(((sph[:, :2] - centre) ** 2).sum(-1))
        pool = np.nonzero(dc <= sensor.max_range + spread + sph[:, 3])[0]
        if not len(pool):
            continue
        if cull:
            starts, counts, cols = _candidates(sph[pool], sensor, origins, g_axes, axes, normals)
        else:
            counts = np.full(nf * nb, len(pool))
            starts = np.concatenate([[0], np.cumsum(counts)])
            cols = np.tile(np.arange(len(pool)), nf * nb)
        order = np.argsort(counts, kind="stable")
        order = order[counts[order] > 0]
        sorted_counts = counts[order]
        i = 0
        while i < len(order):
            # a batch of bundles with similar candidate counts (padded to the largest), within
            # the memory budget
            k0 = int(sorted_counts[i])
            limit = max(int(k0 * 1.25), k0 + 2)
            j = int(np.searchsorted(sorted_counts, limit, side="right"))
            j = max(i + 1, min(j, i + _BATCH_ELEMENTS // (rb * limit)))
            sel = order[i:j]
            k = int(counts[sel].max())
            pos = starts[sel][:, None] + np.arange(k)[None, :]
            valid = (np.arange(k)[None, :] < counts[sel][:, None])[:, :, None]
            cand = pool[cols[np.minimum(pos, len(cols) - 1)]]
            p = rows[cand]                                           # (b, K, columns)
            f32 = np.float32
            ox = (bundle_origin[sel, 0][:, None] - p[..., 0]).astype(f32)[:, :, None]
            oy = (bundle_origin[sel, 1][:, None] - p[..., 1]).astype(f32)[:, :, None]
            oz = f32(sensor.height)
            d3 = [dcomp[i][sel][:, None, :] for i in range(3)]
            args = (ox, oy, oz, *d3, p.astype(f32), valid)
            with np.errstate(divide="ignore", invalid="ignore"):
                if kind == "ellipsoids":
                    t = _t_ellipsoids(*args, ray_ids[sel], p[..., 6].astype(np.int64))
                else:
                    t = _KERNELS[kind](*args)
            t_obj[sel] = np.minimum(t_obj[sel], t)
            i = j
    t = np.where(t_obj < t_best, t_obj, np.inf)
    return t.reshape(nf, nb * rb), dirs.reshape(nf, nb * rb, 3), origins
