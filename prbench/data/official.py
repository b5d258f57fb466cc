"""The official pickles (reference §2): written with the official dict layouts and contents, and read.

``training_queries_{baseline,refine}.pickle`` and ``test_queries_baseline.pickle`` hold
``{i: {"query", "positives", "negatives"}}`` and are written as a stream, one query at a time;
``<name>_evaluation_{database,query}.pickle`` hold one dict per run. What is written equals the
official scripts' output on the same tree (``tests/test_prepare_official.py``:
``test_training_pickles_match_the_official_scripts``, negatives compared as sets since both
shuffle them, and ``test_evaluation_pickles_match_the_official_scripts``). Reading unpickles, so
prbench reads only files from a path the user names.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..atomic import atomic_open
from ..progress import progress_bar
from .neighbours import _index_dtype
from .sets import EvaluationSet, TrainingSet


def _pickle_body(obj) -> bytes:
    """``obj`` pickled with protocol 2, without the PROTO header and the STOP opcode."""
    return pickle.dumps(obj, protocol=2)[2:-1]


def write_official_training(ts: TrainingSet, path: str | os.PathLike, *, rng: np.random.Generator | None = None,
                            progress: bool = True) -> Path:
    """Write ``training_queries_*.pickle`` / ``test_queries_baseline.pickle`` (the official dict
    layout, negatives shuffled) as a stream, one query at a time, so memory stays at one query's
    lists instead of the ~17 GB the official script holds at Oxford scale. ``pickle.load`` reads
    it back as the plain dict."""
    rng = rng if rng is not None else np.random.default_rng(0)
    with atomic_open(path, "wb") as f:
        f.write(b"\x80\x02}")  # PROTO 2, EMPTY_DICT
        it = progress_bar(range(len(ts)), len(ts), f"writing {Path(path).name}", progress)
        batch = []
        for i in it:
            batch.append(_pickle_body(i) + _pickle_body(ts._official_entry(i, rng)))
            if len(batch) == 1000:  # MARK ... SETITEMS, as pickle batches dict items
                f.write(b"(" + b"".join(batch) + b"u")
                batch = []
        if batch:
            f.write(b"(" + b"".join(batch) + b"u")
        f.write(b".")
    return Path(path)


def write_official_evaluation(es: EvaluationSet, database_path: str | os.PathLike,
                              query_path: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``<name>_evaluation_database.pickle`` and ``<name>_evaluation_query.pickle``."""
    database, queries = es.to_official()
    for obj, p in ((database, database_path), (queries, query_path)):
        with atomic_open(p, "wb") as f:
            pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
    return Path(database_path), Path(query_path)


def _unpickle(path: Path, what: str):
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what=what) from None
    except Exception as e:  # a truncated or foreign file
        raise DataError([f"{path}: not a readable pickle ({type(e).__name__}: {e})"], what=what) from None


def load_official_training(path: str | os.PathLike, *, protocol: str | None = None) -> TrainingSet:
    """Read an official training pickle (``{i: {"query", "positives", "negatives"}}``).

    Security: a pickle can run arbitrary code when loaded. prbench only unpickles a file from a
    path the user names; never call this on a file you did not make or do not trust. The official
    files carry no coordinates: ``coords`` is NaN.
    """
    path = Path(path)
    what = "an official training pickle"
    obj = _unpickle(path, what)
    if not isinstance(obj, dict) or (obj and not isinstance(next(iter(obj.values())), dict)):
        raise DataError([f"{path}: expected a dict {{i: {{'query', 'positives', 'negatives'}}}}, "
                         f"got {type(obj).__name__}"], what=what)
    n = len(obj)
    if sorted(obj) != list(range(n)):
        raise DataError([f"{path}: keys are not 0..{n - 1}"], what=what)
    files, pos_lists, nn_lists = [], [], []
    for i in range(n):
        e = obj[i]
        try:
            files.append(str(e["query"]))
            pos = np.asarray(e["positives"], dtype=np.int64)
            neg = np.asarray(e["negatives"], dtype=np.int64)
        except (KeyError, TypeError, ValueError) as err:
            raise DataError([f"{path}: entry {i} is malformed ({err})"], what=what) from None
        mask = np.ones(n, dtype=bool)
        mask[neg] = False
        pos_lists.append(pos)
        nn_lists.append(np.flatnonzero(mask))
    dt = _index_dtype(n)
    def csr(lists):
        ptr = np.zeros(n + 1, np.int64)
        np.cumsum([len(x) for x in lists], out=ptr[1:])
        return ptr, (np.concatenate(lists).astype(dt) if n else np.zeros(0, dt))
    pos_ptr, pos_idx = csr(pos_lists)
    nn_ptr, nn_idx = csr(nn_lists)
    from ..atomic import sha256_file

    name = protocol or path.stem.replace("training_queries_", "").replace("_queries_baseline", "")
    return TrainingSet(name, files, np.full((n, 2), np.nan), pos_ptr, pos_idx, nn_ptr, nn_idx,
                       sha256_file(path), kind="official")


def load_official_evaluation(database_path: str | os.PathLike, query_path: str | os.PathLike,
                             *, dataset: str | None = None) -> EvaluationSet:
    """Read ``<name>_evaluation_database.pickle`` and ``<name>_evaluation_query.pickle``.

    Security: a pickle can run arbitrary code when loaded. prbench only unpickles files from paths
    the user names; never call this on a file you did not make or do not trust.
    """
    dbp, qp = Path(database_path), Path(query_path)
    database = _unpickle(dbp, "an official evaluation database pickle")
    queries = _unpickle(qp, "an official evaluation query pickle")
    problems = []
    if not isinstance(database, list) or not isinstance(queries, list):
        raise DataError([f"{dbp} and {qp} must each hold a list over runs of dicts"],
                        what="official evaluation pickles")
    if len(database) != len(queries):
        raise DataError([f"{dbp} has {len(database)} runs but {qp} has {len(queries)}"],
                        what="official evaluation pickles")
    R = len(database)
    db_files, db_coords, q_files, q_coords, q_rows, runs = [], [], [], [], [], []
    for n in range(R):
        d = database[n]
        files = [str(d[k]["query"]) for k in range(len(d))]
        db_files.append(files)
        db_coords.append(np.array([[d[k]["northing"], d[k]["easting"]] for k in range(len(d))],
                                  dtype=np.float64).reshape(-1, 2))
        q = queries[n]
        qf = [str(q[k]["query"]) for k in range(len(q))]
        q_files.append(qf)
        q_coords.append(np.array([[q[k]["northing"], q[k]["easting"]] for k in range(len(q))],
                                 dtype=np.float64).reshape(-1, 2))
        where = {f: k for k, f in enumerate(files)}
        q_rows.append(np.array([where.get(f, -1) for f in qf], dtype=np.int64))
        first = files[0] if files else (qf[0] if qf else f"run{n}")
        parts = first.split("/")
        runs.append(parts[1] if len(parts) > 2 else f"run{n}")
    lists = []
    for n in range(R):
        for i in range(len(queries[n])):
            e = queries[n][i]
            for m in range(R):
                if m == n:
                    lists.append(np.zeros(0, np.int64))
                    continue
                try:
                    lists.append(np.asarray(e[m], dtype=np.int64))
                except KeyError:
                    problems.append(f"{qp}: query {i} of run {n} has no true-neighbour list for run {m}")
                    lists.append(np.zeros(0, np.int64))
    if problems:
        raise DataError(problems, what="an official evaluation query pickle")
    ptr = np.zeros(len(lists) + 1, np.int64)
    np.cumsum([len(x) for x in lists], out=ptr[1:])
    dt = _index_dtype(max((len(f) for f in db_files), default=1))
    idx = np.concatenate(lists).astype(dt) if lists and ptr[-1] else np.zeros(0, dt)
    if dataset is None:
        stem = dbp.name
        dataset = stem[: -len("_evaluation_database.pickle")] if stem.endswith("_evaluation_database.pickle") else stem
    from ..atomic import sha256_file

    h = hashlib.sha256((sha256_file(dbp) + sha256_file(qp)).encode()).hexdigest()
    return EvaluationSet(dataset, runs, db_files, db_coords, q_rows, ptr, idx, h,
                         query_files=q_files, query_coords=q_coords)
