"""Prepared sets: the cached entry points and ``prbench prepare``.

:func:`training_set`, :func:`validation_set` and :func:`evaluation_set` validate the tree every
time (cheap: sizes and CSVs; the points of an unchanged tree are read once) and cache the set in a
file keyed by :func:`~prbench.data.build.input_hash`, so a changed tree is never served stale sets.
:func:`prepare` writes every set of some protocols and datasets, in prbench's format (NPZ, negatives
implicit, ``manifest.json``) or as the official pickles.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from ..errors import DataError
from ..atomic import atomic_write_json
from .build import _protocol_datasets, build_evaluation_set, build_sets, build_training_set, input_hash
from .official import write_official_evaluation, write_official_training
from .sets import FORMAT_VERSION, EvaluationSet, TrainingSet, load_prepared

if TYPE_CHECKING:
    from .sources import Source
    from .validate import TreeReport

log = logging.getLogger("prbench.data")

FORMATS = ("prbench", "official")


def _default_cache() -> Path:
    from ..paths import data_home

    return data_home() / "prepared"


@dataclass(frozen=True)
class _Inputs:
    """A validated tree and the canonical names of what was asked of it."""

    source: Source
    report: TreeReport
    train_of: dict[str, list[str]]  # protocol name -> its training datasets
    eval_names: list[str]           # the datasets to evaluate on


def _validated_inputs(data_root, protos: Sequence[Mapping], datasets, *, synthetic: bool, size: str, seed: int,
                      cache: Path, progress: bool, check_points: bool) -> _Inputs:
    """The preamble of every entry point: resolve the source (the real tree or the synthetic
    stand-in) and every dataset name on it (a real name maps to its twin there), then validate the
    parts of the tree they need (the training runs of each protocol in ``protos``, the test runs of
    each of ``datasets``), stamping a points check under ``cache/"verified"``."""
    from .sources import dataset_names, resolve_source
    from .validate import validate_tree

    source = resolve_source(data_root, synthetic=synthetic, size=size, seed=seed)
    eval_names = dataset_names(datasets, synthetic=source.synthetic)
    train_of = {p["name"]: _protocol_datasets(p, source.synthetic) for p in protos}
    needs: dict[str, list[str]] = {}
    for names in train_of.values():
        for d in names:
            needs.setdefault(d, [])
            if "train" not in needs[d]:
                needs[d].append("train")
    for d in eval_names:
        needs.setdefault(d, [])
        if "test" not in needs[d]:
            needs[d].append("test")
    report = validate_tree(source.root, needs, check_points=check_points, stamp_dir=cache / "verified",
                           progress=progress)
    return _Inputs(source, report, train_of, eval_names)


def _cached(path: Path, build, write: bool = True):
    """Load ``path`` if present, else build, save atomically (unless not ``write``: a dry run
    plans from the set without leaving a file) and return it."""
    if path.is_file():
        try:
            out = load_prepared(path)
            log.debug("using %s", path)
            return out
        except DataError as e:  # a file from another version: rebuild it
            log.info("rebuilding %s (%s)", path, e.problems[0])
    obj = build()
    if write:
        obj.save(path)
    return obj


def _cached_set(kind: str, data_root, proto: Mapping | None, dataset: str | None, *,
                cache_dir: str | os.PathLike | None, cache_write: bool = True, **options) -> TrainingSet | EvaluationSet:
    """The set of ``kind`` ("training" or "validation" of ``proto``, "evaluation" of ``dataset``):
    validate the tree, then load the cached set or build and cache it (``cache_write`` False:
    build it in memory, write nothing)."""
    cache = Path(cache_dir) if cache_dir is not None else _default_cache()
    inputs = _validated_inputs(data_root, [proto] if proto is not None else [],
                               [dataset] if kind == "evaluation" else None, cache=cache, **options)
    report = inputs.report
    if kind == "evaluation":
        (name,) = inputs.eval_names
        probe = input_hash(report, None, [name], kind)
        build = partial(build_evaluation_set, report, name)
    else:
        name = proto["name"]
        train = inputs.train_of[name]
        probe = input_hash(report, proto, train, kind)
        build = partial(build_training_set, report, proto, train, kind)
    return _cached(cache / f"{kind}-{name}-{probe[:16]}.npz", build, cache_write)


def training_set(data_root=None, protocol: str = "baseline", *, synthetic: bool = False, size: str = "cpu",
                 seed: int = 0, cache_dir: str | os.PathLike | None = None, progress: bool = True,
                 check_points: bool = True, cache_write: bool = True) -> TrainingSet:
    """The training tuples of ``protocol`` on a tree (the real one or, with ``synthetic``, the
    synthetic stand-in; see :func:`prbench.data.sources.resolve_source`).

    The tree is validated every time (cheap: sizes and CSVs; the points of each unchanged tree are
    read once). The tuples are cached under ``cache_dir`` (default ``data_home()/"prepared"``) in a
    file keyed by a hash of every input (the CSV bytes, the resolved cards, the protocol and the
    prbench and format versions), so a changed tree is never served stale tuples.
    """
    from .sources import protocol as get_protocol

    return _cached_set("training", data_root, get_protocol(protocol), None, cache_dir=cache_dir,
                       synthetic=synthetic, size=size, seed=seed, progress=progress, check_points=check_points,
                       cache_write=cache_write)


def validation_set(data_root=None, protocol: str = "baseline", *, synthetic: bool = False, size: str = "cpu",
                   seed: int = 0, cache_dir: str | os.PathLike | None = None, progress: bool = True,
                   check_points: bool = True, cache_write: bool = True) -> TrainingSet:
    """The validation tuples of ``protocol`` (``test_queries_baseline``: the in-region rows of the
    baseline training folders; the refine protocol uses the same, as the official code does)."""
    from .sources import protocol as get_protocol

    proto = get_protocol(get_protocol(protocol).get("validation") or "baseline")
    return _cached_set("validation", data_root, proto, None, cache_dir=cache_dir,
                       synthetic=synthetic, size=size, seed=seed, progress=progress, check_points=check_points,
                       cache_write=cache_write)


def evaluation_set(data_root=None, dataset: str = "oxford", *, synthetic: bool = False, size: str = "cpu",
                   seed: int = 0, cache_dir: str | os.PathLike | None = None, progress: bool = True,
                   check_points: bool = True, cache_write: bool = True) -> EvaluationSet:
    """The evaluation sets of one dataset (with ``synthetic``, a real name maps to its twin)."""
    return _cached_set("evaluation", data_root, None, dataset, cache_dir=cache_dir,
                       synthetic=synthetic, size=size, seed=seed, progress=progress, check_points=check_points,
                       cache_write=cache_write)


def _manifest_entry(obj, kind: str, name: str) -> dict:
    entry = {"kind": kind, "name": name, "data_hash": obj.data_hash}
    if isinstance(obj, TrainingSet):
        entry.update(queries=len(obj), positives=int(obj._pos_idx.size))
    else:
        entry.update(runs=obj.runs, database=sum(map(len, obj.database_files)), queries=obj.num_queries,
                     pairs=obj.num_pairs)
    return entry


def prepare(data_root, out_dir, *, protocols: Sequence[str] | str = ("baseline", "refine"),
            datasets: Sequence[str] | str | None = None, fmt: str = "prbench", synthetic: bool = False,
            size: str = "cpu", seed: int = 0, progress: bool = True, check_points: bool = True,
            shuffle_seed: int = 0) -> Path:
    """Write the training tuples of ``protocols`` (and the validation set) and the evaluation sets
    of ``datasets`` (default: every dataset the protocols evaluate on) into ``out_dir``.

    ``fmt="prbench"``: NPZ files (no pickle), negatives implicit, plus ``manifest.json``.
    ``fmt="official"``: the official pickles (``training_queries_baseline.pickle``,
    ``test_queries_baseline.pickle``, ``training_queries_refine.pickle``,
    ``{oxford,university,residential,business}_evaluation_{database,query}.pickle``); negatives are
    shuffled with ``shuffle_seed``. Every name is resolved and the whole tree validated before
    anything is written; every file is written atomically. Returns ``out_dir``.
    """
    import time

    from .sources import protocol as get_protocol, protocol_names

    if fmt not in FORMATS:
        from ..errors import UnknownNameError

        raise UnknownNameError("format", fmt, FORMATS)
    t0 = time.perf_counter()
    protos = [get_protocol(p) for p in protocol_names(protocols)]
    if datasets is None:
        wanted: list[str] = []
        for p in protos:
            wanted += [d for d in p["evaluate"] if d not in wanted]
        datasets = wanted
    inputs = _validated_inputs(data_root, protos, datasets, synthetic=synthetic, size=size, seed=seed,
                               cache=_default_cache(), progress=progress, check_points=check_points)
    source, report, train_of, eval_names = inputs.source, inputs.report, inputs.train_of, inputs.eval_names
    out = Path(out_dir)
    rng = np.random.default_rng(shuffle_seed)
    written: dict[str, dict] = {}
    for kind, name, obj, official_names in build_sets(report, protos, train_of, eval_names):
        if isinstance(obj, TrainingSet):
            if fmt == "official":
                path = write_official_training(obj, out / official_names[0], rng=rng, progress=progress)
            else:
                path = obj.save(out / f"{kind}_{name}.npz")
            written[path.name] = _manifest_entry(obj, kind, name)
        elif fmt == "official":
            dbp, qp = write_official_evaluation(obj, out / official_names[0], out / official_names[1])
            written[dbp.name] = _manifest_entry(obj, "evaluation_database", name)
            written[qp.name] = _manifest_entry(obj, "evaluation_query", name)
        else:
            path = obj.save(out / f"evaluation_{name}.npz")
            written[path.name] = _manifest_entry(obj, "evaluation", name)
    from .. import __version__

    manifest = {"prbench": __version__, "format": fmt, "format_version": FORMAT_VERSION,
                "data_root": str(source.root), "synthetic": source.synthetic, "size": source.size, "seed": source.seed,
                "protocols": [p["name"] for p in protos], "datasets": eval_names,
                "ignored": report.ignored, "warnings": report.warnings, "files": written,
                "seconds": round(time.perf_counter() - t0, 3)}
    atomic_write_json(out / "manifest.json", manifest)
    log.info("prepared %d files in %s (%.1f s)", len(written), out, time.perf_counter() - t0)
    return out
