"""Seeded perturbations of benchmark submaps, for robustness curves (``prbench robust``).

Each is registered in :data:`prbench.catalog.PERTURBATIONS` (a plugin can add one) as a factory
of one size parameter (its first) and optional others, returning ``perturb(points, rng) ->
points``: a ``(N, 3)`` float32 submap as the benchmark stores it (centred, scaled to a mean radius
of 0.5, within [-1, 1]^3) to another of the same N, drawing only from ``rng``. Size 0 is the
identity for every built-in (``identity(size)`` says so), so a zero-size point of a curve is the
clean evaluation itself.

Where points are taken away (dropout, density, an azimuth sector, a block, what a moved crop window
leaves out), the cloud is filled back to N with duplicates of randomly chosen remaining points, as the benchmark's preparation fills a
submap short of 4,096 points with duplicates of its raw points. Sizes are in the stored clouds'
normalised units (about 10 m a unit for Oxford's 20 m submaps, 12.5 m for the in-house 25 m ones:
a jitter σ of 0.005 is about 5 cm).
"""

from __future__ import annotations

import zlib

import numpy as np

from ..catalog import PERTURBATIONS

__all__ = ["perturbation", "perturb_clouds", "cloud_rng", "refill", "renormalise"]


def cloud_rng(seed: int, name: str, size: float, index: int) -> np.random.Generator:
    """The generator of one cloud's perturbation: the same clouds on every machine (numpy's PCG64
    is platform-independent), independent of which other clouds a call perturbs."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode()), int(round(float(size) * 1e6)), int(index)])


def refill(points: np.ndarray, keep: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``points[keep]`` filled back to ``len(points)`` with duplicates of random kept points (an
    empty ``keep``, e.g. a 360° sector, keeps one point)."""
    kept = points[keep] if keep.any() else points[:1]
    extra = rng.integers(0, len(kept), size=len(points) - len(kept))
    return np.concatenate([kept, kept[extra]]).astype(np.float32)


def _rotate(points: np.ndarray, degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    x, y = points[:, 0].astype(np.float64), points[:, 1].astype(np.float64)
    out = points.astype(np.float64)
    out[:, 0], out[:, 1] = c * x - s * y, s * x + c * y      # counter-clockwise about z
    return out.astype(np.float32)


@PERTURBATIONS.register("yaw")
def yaw(degrees: float):
    """Every cloud rotated about z by ``degrees`` (counter-clockwise)."""
    return lambda points, rng: points.copy() if degrees == 0 else _rotate(points, degrees)


@PERTURBATIONS.register("yaw_uniform")
def yaw_uniform(degrees: float):
    """Each cloud rotated about z by an angle drawn from U(-``degrees``, +``degrees``)."""
    return lambda points, rng: points.copy() if degrees == 0 else _rotate(points, rng.uniform(-degrees, degrees))


@PERTURBATIONS.register("jitter")
def jitter(sigma: float, clip: float | None = None):
    """Gaussian noise of standard deviation ``sigma`` on every coordinate (clipped to ±``clip``
    where given), then clipped to the stored clouds' [-1, 1]^3."""

    def perturb(points, rng):
        if sigma == 0:
            return points.copy()
        noise = rng.normal(0.0, sigma, size=points.shape)
        if clip is not None:
            noise = np.clip(noise, -clip, clip)
        return np.clip(points + noise, -1.0, 1.0).astype(np.float32)

    return perturb


@PERTURBATIONS.register("dropout")
def dropout(fraction: float):
    """A random ``fraction`` of the points taken away, the cloud filled back with duplicates."""
    if not 0 <= fraction <= 1:
        raise ValueError(f"dropout takes a fraction in [0, 1], got {fraction}")

    def perturb(points, rng):
        if fraction == 0:
            return points.copy()
        keep = np.zeros(len(points), bool)
        keep[rng.permutation(len(points))[:max(1, int(round(len(points) * (1 - fraction))))]] = True
        return refill(points, keep, rng)

    return perturb


@PERTURBATIONS.register("density")
def density(points_kept: int):
    """Down to ``points_kept`` random points, then back to the model's count with duplicates, as
    the benchmark's preparation fills a sparse submap (0: the clean cloud)."""

    def perturb(points, rng):
        n = int(points_kept)
        if n <= 0 or n >= len(points):
            return points.copy()
        keep = np.zeros(len(points), bool)
        keep[rng.permutation(len(points))[:n]] = True
        return refill(points, keep, rng)

    return perturb


@PERTURBATIONS.register("sector")
def sector(degrees: float):
    """The points of one azimuth sector of width ``degrees`` (about the cloud's centre, at a random
    start) taken away, as a car or a wall occluding the sensor's view; filled back with duplicates."""

    def perturb(points, rng):
        if degrees == 0:
            return points.copy()
        start = rng.uniform(0.0, 360.0)
        azimuth = np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0
        inside = ((azimuth - start) % 360.0) < degrees
        return refill(points, ~inside, rng)

    return perturb


@PERTURBATIONS.register("block")
def block(side: float):
    """The points of one vertical square prism of side ``side`` (all heights; its centre a random
    point of the cloud, so it always hides something) taken away, as a parked vehicle or a
    hedge hiding a patch of the scene; filled back with duplicates."""
    if side < 0:
        raise ValueError(f"block takes a side >= 0, got {side}")

    def perturb(points, rng):
        if side == 0:
            return points.copy()
        centre = points[rng.integers(len(points)), :2].astype(np.float64)
        inside = (np.abs(points[:, :2] - centre) <= side / 2).all(axis=1)
        return refill(points, ~inside, rng)

    return perturb


def renormalise(points: np.ndarray) -> np.ndarray:
    """The benchmark's last preparation step again (centred at the centroid, scaled to a mean
    radius of 0.5); a point that falls outside [-1, 1]^3 replaced by a random one inside, as the
    preparation replaces its outliers with raw points that fit."""
    p = points.astype(np.float64)
    rel = p - p.mean(axis=0)
    rel *= 0.5 / max(float(np.sqrt((rel * rel).sum(axis=1)).mean()), 1e-12)
    inside = (np.abs(rel) <= 1.0).all(axis=1)
    if not inside.all() and inside.any():
        rel[~inside] = rel[inside][np.linspace(0, inside.sum() - 1, (~inside).sum()).astype(int)]
    return rel.astype(np.float32)


@PERTURBATIONS.register("window")
def window(shift: float):
    """The submap's crop window moved by ``shift`` (stored units) in a random horizontal direction,
    before the benchmark's centring and scaling (a plain translation is undone by them): what the
    moved window no longer covers is taken away, the cloud filled back with duplicates and
    normalised again. The stored cloud holds nothing outside its window, so nothing enters from the
    far side: the overlap falls as it would, the new ground is missing (a lower bound on the
    change; the window's half-width is the cloud's own horizontal extent, about 10 m for
    Oxford's 20 m submaps)."""
    if shift < 0:
        raise ValueError(f"window takes a shift >= 0, got {shift}")

    def perturb(points, rng):
        if shift == 0:
            return points.copy()
        a = rng.uniform(0.0, 2.0 * np.pi)
        xy = points[:, :2].astype(np.float64)
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        offset = shift * np.array([np.cos(a), np.sin(a)])
        inside = ((xy >= lo + offset) & (xy <= hi + offset)).all(axis=1)
        return renormalise(refill(points, inside, rng))

    return perturb


@PERTURBATIONS.register("outliers")
def outliers(count: int):
    """``count`` random points replaced by points uniform in [-1, 1]^3 (spurious returns)."""

    def perturb(points, rng):
        k = min(int(count), len(points))
        if k == 0:
            return points.copy()
        out = points.copy()
        out[rng.choice(len(points), size=k, replace=False)] = rng.uniform(-1.0, 1.0, size=(k, 3))
        return out.astype(np.float32)

    return perturb


def perturbation(name: str, size: float, **params):
    """The registered perturbation ``name`` at ``size`` (its first parameter), built."""
    factory = PERTURBATIONS.get(name)
    return factory(size, **params)


def perturb_clouds(clouds: np.ndarray, name: str, size: float, *, seed: int = 0, indices=None,
                   **params) -> np.ndarray:
    """``(n, N, 3)`` clouds perturbed, cloud ``i`` with the :func:`cloud_rng` of ``indices[i]``
    (its place in a set, default ``i``): a cloud is perturbed alike whichever others are with it."""
    fn = perturbation(name, size, **params)
    keys = range(len(clouds)) if indices is None else [int(k) for k in indices]
    return np.stack([fn(c, cloud_rng(seed, name, size, k)) for c, k in zip(clouds, keys)]) \
        if len(clouds) else clouds.copy()
