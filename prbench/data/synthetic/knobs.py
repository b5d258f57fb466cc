"""Sizes and difficulty knobs of the synthetic benchmark (no heavy imports: ``prbench --help``
lists them)."""

from __future__ import annotations

#: generation sizes, smallest first
SIZES = ("smoke", "cpu", "full")

#: difficulty knobs: name -> (default, help). Defaults are first choices measured with a
#: hand-crafted descriptor (see the README); the calibration against trained networks is to do.
KNOBS: dict[str, tuple[float, str]] = {
    "sensor_noise": (0.03, "std of the range noise of every return, metres (LMS-151 / HDL class)"),
    "dropout": (0.02, "share of returns lost at random"),
    "pose_error": (0.8, "std of the slowly varying error of the estimated position, metres "
                        "(misaligns the scans of a submap and moves its CSV location)"),
    "heading_error": (1.0, "std of the slowly varying error of the estimated heading, degrees"),
    "lateral_offset": (1.0, "std of each run's offset from the lane centre, metres"),
    "heading_offset": (2.5, "std of the vehicle's heading wander about the lane direction, degrees"),
    "dynamic": (1.0, "density of dynamic objects (parked cars, traffic, pedestrians); 0: none"),
    "seasonal": (1.0, "strength of the seasonal change of foliage; 0: none, 1: leafless in winter"),
    "relief": (1.0, "facade relief (cornices, pilasters, balconies: each building's own design), as a "
                    "share of each world's amount (1: 0.85 of Oxford's buildings); 0: plain box facades "
                    "(generator 1's world)"),
    "construction": (0.5, "construction sites per km of route (torn down and rebuilt over the runs)"),
    "partial_runs": (0.25, "share of the Oxford-style runs covering only part of the route "
                           "(not at the smoke size)"),
}
