"""Machine-independent numerics for the synthetic benchmark.

"Same seed, same bytes on any machine" rules out every numpy routine whose result depends on the
CPU: BLAS (``@``, ``dot``, ``einsum``, ``linalg.norm``, ``convolve``), the SIMD-dispatched
transcendental ufuncs (``exp``, ``log1p``, ... differ between AVX2 and AVX-512 builds; try
``NPY_DISABLE_CPU_FEATURES``) and unstable sorts with ties. The generator only uses IEEE-exact
elementwise arithmetic (+, -, *, /, sqrt, rint, floor), sequential or pairwise reductions, stable
sorts, and the trigonometry below, written with those operations alone.
"""

from __future__ import annotations

import math

import numpy as np

# Cody-Waite split of pi/2: the high part has trailing zero bits, so k * _PIO2_HI is exact for the
# |k| < 2**20 we meet (angles below ~1.6e6 rad).
_PIO2_HI = 1.57079632673412561417e00
_PIO2_LO = 6.07710050650619224932e-11
_TWO_OVER_PI = 2.0 / math.pi
# Taylor coefficients; on |r| <= pi/4 the truncation error of these orders is below 1e-18.
_SIN = [(-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 10)]
_COS = [(-1.0) ** k / math.factorial(2 * k) for k in range(1, 10)]
DEG = math.pi / 180.0


def sincos(theta) -> tuple[np.ndarray, np.ndarray]:
    """``(sin(theta), cos(theta))`` from arithmetic only (identical bits on every CPU)."""
    x = np.asarray(theta, dtype=np.float64)
    k = np.rint(x * _TWO_OVER_PI)
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    r2 = r * r
    ps = np.full_like(r2, _SIN[-1])
    for c in reversed(_SIN[:-1]):
        ps = ps * r2 + c
    s = r + r * r2 * ps
    pc = np.full_like(r2, _COS[-1])
    for c in reversed(_COS[:-1]):
        pc = pc * r2 + c
    co = 1.0 + r2 * pc
    q = (k.astype(np.int64) % 4)
    sin = np.select([q == 0, q == 1, q == 2], [s, co, -s], -co)
    cos = np.select([q == 0, q == 1, q == 2], [co, -s, -co], s)
    return sin, cos


def sincosd(degrees) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sincos` of an angle in degrees."""
    return sincos(np.asarray(degrees, dtype=np.float64) * DEG)


def norm2(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (no BLAS)."""
    return np.sqrt((x * x).sum(axis=-1))


def rotate2(x, y, c, s):
    """Rotate 2D vectors by the angle whose cosine and sine are ``c`` and ``s``."""
    return x * c - y * s, x * s + y * c


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0 with edge padding (cumulative sums, no convolve/BLAS)."""
    if window <= 1:
        return x.copy()
    half = window // 2
    pad = np.concatenate([np.repeat(x[:1], half, axis=0), x, np.repeat(x[-1:], half, axis=0)])
    cs = np.concatenate([np.zeros_like(pad[:1]), np.cumsum(pad, axis=0)])
    w = 2 * half + 1
    return (cs[w:] - cs[:-w]) / w


def interp(x, xp, fp) -> np.ndarray:
    """``np.interp`` (clamped at the ends) from separate elementwise operations: no fused
    multiply-add can change the last bit on any platform."""
    x = np.asarray(x, dtype=np.float64)
    xp = np.asarray(xp, dtype=np.float64)
    fp = np.asarray(fp, dtype=np.float64)
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    x0, x1 = xp[i], xp[i + 1]
    w = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    return fp[i] + (fp[i + 1] - fp[i]) * w


def resample_polyline(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` metres of arc length along a 2D polyline, and their arc lengths."""
    seg = points[1:] - points[:-1]
    seglen = norm2(seg)
    s = np.concatenate([[0.0], np.cumsum(seglen)])
    n = int(np.floor(s[-1] / step)) + 1
    t = np.arange(n) * step
    x = interp(t, s, points[:, 0])
    y = interp(t, s, points[:, 1])
    return np.stack([x, y], axis=1), t


def unit_tangents(path: np.ndarray) -> np.ndarray:
    """Unit tangents of a sampled 2D path (central differences, one-sided at the ends)."""
    d = np.empty_like(path)
    d[1:-1] = path[2:] - path[:-2]
    d[0] = path[1] - path[0]
    d[-1] = path[-1] - path[-2]
    return d / norm2(d)[:, None]


def splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser on uint64 (wrapping integer arithmetic: identical everywhere)."""
    x = x.astype(np.uint64, copy=True)
    x ^= x >> np.uint64(30)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(27)
    x *= np.uint64(0x94D049BB133111EB)
    x ^= x >> np.uint64(31)
    return x


def hash_uniform(a: np.ndarray, b: np.ndarray, salt: int = 0) -> np.ndarray:
    """A uniform number in [0, 1) per pair of integers, independent of array shapes and order."""
    a = np.asarray(a).astype(np.uint64)
    b = np.asarray(b).astype(np.uint64)
    h = splitmix64(a * np.uint64(0x9E3779B97F4A7C15) + np.uint64((salt & 0xFFFFFFFF) ^ 0x632BE59BD9B4E019))
    h = splitmix64(h ^ (b * np.uint64(0xC2B2AE3D27D4EB4F)))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
