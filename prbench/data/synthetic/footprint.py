"""What a synthetic tree of each size holds and costs to generate, measured once per size and
generator version: what a plan (``--dry-run``) made before the tree exists says it would generate,
and how many training queries and evaluation submaps its runs would see.

:data:`FOOTPRINTS` is measured with :func:`measure` on trees of the default knobs and seed 0 (the
command is in ``examples/diagnostics/synth_footprint.py``); ``tests/test_footprint.py`` measures
the smoke tree again and fails when the generator or the protocol's cards change what it holds, so
the figures of a generator are never served for another one's trees.
"""

from __future__ import annotations

import os
from pathlib import Path

#: size -> what generating it made (seed 0, default knobs, the shipped dataset cards and
#: protocols): ``bytes`` of the tree, ``cpu_seconds`` of generation (user + system time of the
#: worker processes) and ``wall_seconds`` with ``workers`` processes, the training queries of each
#: protocol and the database and query submaps of each evaluation set. Measured on a 2-core AMD
#: EPYC (the times scale with the CPU).
FOOTPRINTS: dict[str, dict] = {
    # 2026-12-24, examples/diagnostics/synth_footprint.py on a quiet machine (full: prbench synth
    # under /usr/bin/time, the same measure())
    "smoke": {"generator_version": 2, "bytes": 44948320, "cpu_seconds": 6.1, "wall_seconds": 3.6, "workers": 2,
              "training_queries": {"baseline": 58, "refine": 115},
              "evaluation": {"synth-bd": {"database": 30, "queries": 30}, "synth-oxford": {"database": 68, "queries": 31},
                             "synth-ra": {"database": 30, "queries": 14}, "synth-us": {"database": 29, "queries": 15}}},
    "cpu": {"generator_version": 2, "bytes": 505325465, "cpu_seconds": 64.6, "wall_seconds": 35.8, "workers": 2,
            "training_queries": {"baseline": 1034, "refine": 1703},
            "evaluation": {"synth-bd": {"database": 296, "queries": 296},
                           "synth-oxford": {"database": 570, "queries": 213},
                           "synth-ra": {"database": 236, "queries": 83}, "synth-us": {"database": 295, "queries": 100}}},
    "full": {"generator_version": 2, "bytes": 4817681482, "cpu_seconds": 590.4, "wall_seconds": 339.7, "workers": 2,
             "training_queries": {"baseline": 18849, "refine": 21135},
             "evaluation": {"synth-bd": {"database": 926, "queries": 926},
                            "synth-oxford": {"database": 7060, "queries": 2141},
                            "synth-ra": {"database": 736, "queries": 211},
                            "synth-us": {"database": 930, "queries": 250}}},
}


def footprint(size: str) -> dict | None:
    """The measured footprint of ``size`` (seed 0, default knobs) when it is of the current
    generator, else None. Another seed or other knobs give trees of about the same size (the
    plan says "about")."""
    from . import GENERATOR_VERSION

    fp = FOOTPRINTS.get(size)
    if fp is None or fp.get("generator_version") != GENERATOR_VERSION or not fp.get("bytes"):
        return None
    return fp


def generation_seconds(fp: dict, workers: int) -> float:
    """Wall seconds to generate a tree of footprint ``fp`` with ``workers`` processes: its CPU time
    shared among them, at the parallel efficiency its measurement had (start-up, the last runs)."""
    measured = max(1, int(fp.get("workers") or 1))
    efficiency = min(1.0, fp["cpu_seconds"] / (fp["wall_seconds"] * measured)) if fp.get("wall_seconds") else 1.0
    return float(fp["cpu_seconds"]) / max(1, int(workers)) / efficiency


def tree_bytes(root: str | os.PathLike) -> int:
    """Bytes of every file under ``root``."""
    total = 0
    for folder, _, files in os.walk(root):
        for f in files:
            total += os.path.getsize(os.path.join(folder, f))
    return total


def measure(root: str | os.PathLike, cpu_seconds: float = 0.0, wall_seconds: float = 0.0, workers: int = 1) -> dict:
    """The footprint of the synthetic tree at ``root`` (its ``benchmark_datasets`` folder): what
    :data:`FOOTPRINTS` records, read from the tree with the shipped cards, writing nothing."""
    from ..prepare import evaluation_set, training_set
    from ..sources import dataset_names, protocols
    from . import tree_info

    info = tree_info(root)
    if info is None:
        from ...errors import PrbenchError

        raise PrbenchError(f"{root} is not a synthetic tree (no {Path(root).name}/.prbench_synthetic.json)")
    opts = dict(synthetic=True, progress=False, check_points=False, cache_write=False)
    queries = {p: len(training_set(root, p, **opts)) for p in sorted(protocols())}
    evaluated: list[str] = []
    for proto in protocols().values():
        evaluated += [d for d in dataset_names(proto.get("evaluate") or [], synthetic=True) if d not in evaluated]
    evaluation = {}
    for d in sorted(evaluated):
        es = evaluation_set(root, d, **opts)
        evaluation[d] = {"database": int(sum(map(len, es.database_files))), "queries": int(es.num_queries)}
    return {"generator_version": info.get("generator_version"), "bytes": tree_bytes(root),
            "cpu_seconds": round(float(cpu_seconds), 1), "wall_seconds": round(float(wall_seconds), 1),
            "workers": int(workers), "training_queries": queries, "evaluation": evaluation}
