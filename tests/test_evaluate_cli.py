"""``prbench eval`` on prbench's own files: an evaluation set from ``prepare`` (NPZ) and descriptor
NPZ files (arrays run0, run1, ...), the same numbers as the Python API."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from prbench.data.prepare import evaluation_set
from prbench.evaluate import average_recall


def test_eval_reads_prepared_npz_and_descriptor_npz(benchmark_root, prbench_home, tmp_path):
    es = evaluation_set(benchmark_root, "university", progress=False)
    path = es.save(tmp_path / "evaluation_university.npz")
    rng = np.random.default_rng(0)
    # descriptors that know the place: position plus noise, so recall is neither 0 nor 100
    database = [np.c_[c / 50.0, rng.normal(0, 0.3, (len(c), 4))].astype(np.float32) for c in es.database_coords]
    queries = [database[n][es.query_rows[n]] for n in range(len(es.runs))]
    np.savez(tmp_path / "db.npz", **{f"run{k}": a for k, a in enumerate(database)})
    np.savez(tmp_path / "q.npz", **{f"run{k}": a for k, a in enumerate(queries)})
    expected = average_recall(database, queries, es)
    res = subprocess.run([sys.executable, "-m", "prbench.cli", "eval", "--query-sets", str(path),
                          "--database-vectors", str(tmp_path / "db.npz"), "--query-vectors", str(tmp_path / "q.npz"),
                          "--json", str(tmp_path / "r.json"), "--pairs"], capture_output=True, text=True,
                         env={**os.environ, "PRBENCH_NO_PROGRESS": "1"})
    assert res.returncode == 0, res.stderr
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["recall_at_n"] == expected.recall_at_n.tolist()
    assert out["recall_at_1pct"] == expected.recall_at_1pct and out["runs"] == es.runs
    assert f"{expected.recall_at_1:.2f}" in res.stdout and "query run" in res.stdout
    # a training set is not an evaluation set
    ts_path = tmp_path / "t.npz"
    from fixtures_train import hand_set

    hand_set(np.c_[np.arange(5.0), np.zeros(5)]).save(ts_path)
    res = subprocess.run([sys.executable, "-m", "prbench.cli", "eval", "--query-sets", str(ts_path),
                          "--database-vectors", str(tmp_path / "db.npz"), "--query-vectors", str(tmp_path / "q.npz")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "not an evaluation set" in res.stderr and "Traceback" not in res.stderr
