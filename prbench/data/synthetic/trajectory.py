"""Trajectories: how one run drives the route, and where its pose estimate thinks it was.

The vehicle keeps to the left lane (both the UK and Singapore drive on the left) with a per-run
lateral offset and a slow wander, its heading wanders around the lane direction, and its speed
varies. The *estimated* pose (INS/GPS) differs from the true one by a slowly varying position and
heading error: submaps are assembled and located with the estimate, as the real ones were, so the
error both misaligns the scans within a submap and moves its ground-truth location.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import interp, moving_average, norm2, resample_polyline, sincosd, unit_tangents

__all__ = ["Trajectory", "drive"]


@dataclass
class Trajectory:
    """Frames of one run: true poses (for the sensor), estimated poses (for the submaps), times."""

    x: np.ndarray
    y: np.ndarray
    c: np.ndarray      # cos / sin of the true heading (x east, y north, counter-clockwise)
    s: np.ndarray
    ex: np.ndarray     # estimated position and heading
    ey: np.ndarray
    ec: np.ndarray
    es: np.ndarray
    t: np.ndarray      # seconds since the run started

    def __len__(self) -> int:
        return len(self.x)


def _knots(rng: np.random.Generator, at: np.ndarray, every: float, std: float) -> np.ndarray:
    """A slowly varying random signal: independent N(0, std) values every ``every`` metres,
    linearly interpolated at the arc lengths ``at``."""
    n = int(np.ceil((at[-1] - at[0]) / every)) + 2
    xs = at[0] + every * np.arange(n)
    return interp(at, xs, rng.normal(0.0, 1.0, n) * std)


def drive(route: np.ndarray, span: tuple[float, float], spacing: float, lane: float,
          rng: np.random.Generator, *, lateral_offset: float, heading_offset: float,
          pose_error: float, heading_error: float, speed: tuple[float, float]) -> Trajectory:
    """Frames every ``spacing`` metres along ``route`` (a polyline) between arc lengths ``span``.

    ``lane`` is the lane centre's distance left of the street's centre line.
    """
    centre, s = resample_polyline(route, 1.0)
    centre = moving_average(centre, 15)          # rounds the corners (radius ~ 7 m)
    keep = (s >= span[0]) & (s <= span[1])
    centre, s = centre[keep], s[keep]
    tangent = unit_tangents(centre)
    left = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    offset = lane + rng.normal(0.0, lateral_offset) + _knots(rng, s, 40.0, 0.3 * lateral_offset)
    path = centre + left * offset[:, None]
    frames, _ = resample_polyline(path, spacing)
    heading = unit_tangents(frames)
    along = spacing * np.arange(len(frames))
    ws, wc = sincosd(_knots(rng, along, 25.0, heading_offset))
    c = heading[:, 0] * wc - heading[:, 1] * ws
    sn = heading[:, 0] * ws + heading[:, 1] * wc
    # estimated poses: slowly varying errors in position and heading
    es_, ec_ = sincosd(_knots(rng, along, 60.0, heading_error))
    ex = frames[:, 0] + _knots(rng, along, 60.0, pose_error)
    ey = frames[:, 1] + _knots(rng, along, 60.0, pose_error)
    ec = c * ec_ - sn * es_
    es = c * es_ + sn * ec_
    v = rng.uniform(*speed) * (1.0 + _knots(rng, along, 150.0, 0.2))
    v = np.maximum(v, 1.5)
    t = np.concatenate([[0.0], np.cumsum(spacing / v[1:])])
    return Trajectory(frames[:, 0], frames[:, 1], c, sn, ex, ey, ec, es, t)


def path_length(x: np.ndarray, y: np.ndarray) -> float:
    return float(norm2(np.stack([np.diff(x), np.diff(y)], axis=1)).sum())
