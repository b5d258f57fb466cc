"""The four synthetic sets, their sizes and their runs (names, dates, which are partial).

Everything here is fixed: it does not depend on the user's seed, because the dataset cards name
the runs and place the test boxes on the routes. ``tests/test_synth_cards.py`` checks that the
cards and this module agree.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from .geometry import hash_uniform
from .knobs import SIZES

__all__ = ["SIZES", "SetSpec", "SETS", "RunPlan", "run_plans", "kept_indices", "evaluation_runs",
           "OXFORD_TEST_ORDER", "OXFORD_SIZE_RUNS"]

@dataclass(frozen=True)
class SetSpec:
    """One synthetic set: where its world is, what it looks like, how it is driven and cut."""

    name: str                     # dataset card name
    twin_of: str                  # the real set it stands in for
    style: str                    # key of world.STYLES
    set_id: int                   # mixes into every seed of this set
    folder: str                   # benchmark_datasets/<folder>/
    run_prefix: str | None        # in-house run folder prefix (business, residential, university)
    sensor: str                   # pushbroom (Oxford) or spinning (in-house)
    origin: tuple[float, float]   # (northing, easting) of the world's metric frame
    rotation: float               # of the street grid, degrees
    layout_seed: int              # the street grid and the route (fixed: the cards rely on them)
    cover: float                  # submap length (m)
    train_step: float             # start-to-start spacing of the training submaps (m)
    test_step: float              # of the test submaps (disjoint)
    train_folder: str
    train_csv: str
    test_folder: str
    test_csv: str
    ticks_per_second: int         # timestamp unit of the file stems
    runs: dict                    # size -> number of runs
    route: dict                   # size -> route length (m)
    full_runs: int                # runs of the full size (the names the card lists)
    first_day: _dt.datetime       # start of the run schedule
    speed: tuple[float, float] = (6.0, 11.0)   # m/s

    @property
    def route_full(self) -> float:
        return float(self.route["full"])


_OXFORD = dict(folder="oxford", run_prefix=None, sensor="pushbroom", cover=20.0, train_step=10.0,
               test_step=20.0, train_folder="pointcloud_20m_10overlap",
               train_csv="pointcloud_locations_20m_10overlap.csv", test_folder="pointcloud_20m",
               test_csv="pointcloud_locations_20m.csv", ticks_per_second=10**6)
# In-house: 25 m submaps every 12.5 m (training) and 25 m (test), as the SOE-Net paper states;
# the released B.D. file stems have 17 digits (units of 0.1 microsecond).
_INHOUSE = dict(folder="inhouse_datasets", sensor="spinning", cover=25.0, train_step=12.5,
                test_step=25.0, train_folder="pointcloud_25m_10", train_csv="pointcloud_centroids_10.csv",
                test_folder="pointcloud_25m_25", test_csv="pointcloud_centroids_25.csv",
                ticks_per_second=10**7)

SETS: dict[str, SetSpec] = {s.name: s for s in (
    SetSpec(name="synth-oxford", twin_of="oxford", style="oxford", set_id=1,
            origin=(5722400.0, 612300.0), rotation=17.0, layout_seed=1101,
            runs={"smoke": 4, "cpu": 10, "full": 45}, route={"smoke": 380.0, "cpu": 2000.0, "full": 7000.0},
            full_runs=45, first_day=_dt.datetime(2081, 3, 2), **_OXFORD),
    SetSpec(name="synth-us", twin_of="university", style="university", set_id=2, run_prefix="university",
            origin=(371200.0, 134600.0), rotation=-8.0, layout_seed=2202,
            runs={"smoke": 3, "cpu": 4, "full": 5}, route={"smoke": 280.0, "cpu": 2000.0, "full": 5000.0},
            full_runs=5, first_day=_dt.datetime(2087, 8, 20), **_INHOUSE),
    SetSpec(name="synth-ra", twin_of="residential", style="residential", set_id=3, run_prefix="residential",
            origin=(353800.0, 151900.0), rotation=31.0, layout_seed=3303,
            runs={"smoke": 3, "cpu": 4, "full": 5}, route={"smoke": 280.0, "cpu": 1600.0, "full": 4000.0},
            full_runs=5, first_day=_dt.datetime(2087, 8, 23), speed=(5.0, 9.0), **_INHOUSE),
    SetSpec(name="synth-bd", twin_of="business", style="business", set_id=4, run_prefix="business",
            origin=(378500.0, 146800.0), rotation=4.0, layout_seed=4404,
            runs={"smoke": 3, "cpu": 4, "full": 5}, route={"smoke": 280.0, "cpu": 2000.0, "full": 5000.0},
            full_runs=5, first_day=_dt.datetime(2087, 8, 27), **_INHOUSE),
)}


@dataclass(frozen=True)
class RunPlan:
    """One traversal: its folder name, when it started, which stretch of the route it covers."""

    name: str
    index: int                    # position among the full size's runs (seeds the run)
    start: _dt.datetime
    span: tuple[float, float]     # metres along the route: [from, to)
    partial: bool


def _schedule(spec: SetSpec) -> list[_dt.datetime]:
    """Start times of the full size's runs (fixed; Oxford: irregular days over 18 months)."""
    rng = np.random.default_rng([spec.layout_seed, 9])
    out, day = [], spec.first_day
    for _ in range(spec.full_runs):
        minutes = int(rng.integers(7 * 60 + 30, 19 * 60 + 30))
        out.append(day + _dt.timedelta(minutes=minutes, seconds=int(rng.integers(0, 60))))
        gap = int(rng.integers(4, 21)) if spec.run_prefix is None else int(rng.integers(14, 29))
        day = day + _dt.timedelta(days=gap)
    return out


#: Oxford-style sets: the order of the card's ``runs.test`` list (indices into the full size's
#: sorted runs: the official test positions, the first six reordered so that any prefix spans the
#: seasons), and the runs each size keeps: a prefix of that list (smoke 4, cpu 6) plus, at the cpu
#: size, four training-only runs. The last run (44), which the training rule leaves out, is kept by
#: every size, as in the official ``range(len(all_folders) - 1)``.
OXFORD_TEST_ORDER = (44, 22, 31, 5, 14, 38, 6, 7, 9, 10, 11, 12, 13, 15, 16, 17, 18, 19, 24, 32, 33, 39, 43)
OXFORD_SIZE_RUNS = {"smoke": OXFORD_TEST_ORDER[:4], "cpu": OXFORD_TEST_ORDER[:6] + (0, 20, 27, 35),
                    "full": tuple(range(45))}


def kept_indices(spec: SetSpec, size: str) -> list[int]:
    """Which of the full size's runs (indices in sorted order) a size keeps.

    In-house: ``run1 .. runN``, the first ``n``. Oxford-style: :data:`OXFORD_SIZE_RUNS`. Either way
    the test runs of a size are a leading prefix of the card's ``runs.test`` list (the rule
    ``prbench.data.runs.card_runs`` applies to synthetic cards).
    """
    if spec.run_prefix is not None:
        return list(range(spec.runs[size]))
    return sorted(OXFORD_SIZE_RUNS[size])


def evaluation_runs(spec: SetSpec, size: str) -> list[str]:
    """The test runs of a size, in the card's order."""
    plans = {p.index: p.name for p in run_plans(spec, size)}
    if spec.run_prefix is not None:
        return [plans[i] for i in sorted(plans)]
    return [plans[i] for i in OXFORD_TEST_ORDER if i in plans]


def run_plans(spec: SetSpec, size: str, partial_runs: float = 0.25) -> list[RunPlan]:
    """The runs of one set at one size.

    Partial runs (Oxford-style sets, sizes other than smoke): a run is partial when a fixed hash
    of its index falls below ``partial_runs``; it covers a contiguous 45-85 % of the route. The
    last run is always complete.
    """
    starts = _schedule(spec)
    length = float(spec.route[size])
    out = []
    for i in kept_indices(spec, size):
        if spec.run_prefix is not None:
            name = f"{spec.run_prefix}_run{i + 1}"
        else:
            name = starts[i].strftime("%Y-%m-%d-%H-%M-%S")
        h = float(hash_uniform(np.array([spec.set_id]), np.array([i]), salt=11)[0])
        partial = (spec.run_prefix is None and size != "smoke" and i != spec.full_runs - 1
                   and h < partial_runs)
        if partial:
            g = float(hash_uniform(np.array([spec.set_id]), np.array([i]), salt=12)[0])
            frac = 0.45 + 0.4 * g
            a = float(hash_uniform(np.array([spec.set_id]), np.array([i]), salt=13)[0]) * (1.0 - frac) * length
            span = (a, a + frac * length)
        else:
            span = (0.0, length)
        out.append(RunPlan(name, i, starts[i], span, partial))
    return out
