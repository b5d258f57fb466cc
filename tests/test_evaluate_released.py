"""Golden numbers from outside: the evaluator on the descriptors released by the PointNetVLAD,
PCAN, LPD-Net and MinkLoc3D authors for the Business District set (shipped in
``tests/data/released-descriptors/``) reproduces the table of its README to 0.01."""

from __future__ import annotations

import hashlib
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from prbench.evaluate import average_recall

FOLDER = Path(__file__).resolve().parent / "data" / "released-descriptors"
needs_folder = pytest.mark.skipif(not (FOLDER / "business_evaluation_query.pickle").is_file(),
                                  reason=f"{FOLDER} is missing (it is part of the repository: restore it with git)")

# model: (AR@1%, AR@1) from the README's table
TABLE = {
    "pointnetvlad": (65.30, 57.21),
    "pcan": (66.82, 58.15),
    "lpd": (89.14, 82.33),
    "minkloc": (88.48, 82.66),
}


def load(path: Path):
    with open(path, "rb") as f:  # data the project ships for this test, named explicitly
        return pickle.load(f)


@needs_folder
@pytest.mark.parametrize("model", sorted(TABLE))
def test_released_descriptors_reproduce_the_table(model):
    query_sets = load(FOLDER / "business_evaluation_query.pickle")
    database = load(FOLDER / model / "business_dataset_vectors.pickle")
    queries = load(FOLDER / model / "business_query_vectors.pickle")
    r = average_recall(database, queries, query_sets)
    one, top1 = TABLE[model]
    assert len(r.pairs) == 20 and not r.excluded_pairs
    assert round(r.recall_at_1pct, 2) == pytest.approx(one, abs=1e-9)
    assert round(r.recall_at_1, 2) == pytest.approx(top1, abs=1e-9)


@needs_folder
def test_the_shipped_files_are_the_published_ones():
    sums = [line.split() for line in (FOLDER / "SHA256SUMS").read_text().splitlines() if line.strip()]
    assert len(sums) == 10
    for digest, name in sums:
        assert hashlib.sha256((FOLDER / name).read_bytes()).hexdigest() == digest, name


@needs_folder
def test_prbench_eval_prints_the_table_and_writes_json(tmp_path):
    out = tmp_path / "pcan.json"
    cmd = [sys.executable, "-m", "prbench.cli", "eval",
           "--query-sets", str(FOLDER / "business_evaluation_query.pickle"),
           "--database-vectors", str(FOLDER / "pcan" / "business_dataset_vectors.pickle"),
           "--query-vectors", str(FOLDER / "pcan" / "business_query_vectors.pickle"), "--json", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "AR@1% (official)" in res.stdout and "66.82" in res.stdout and "58.15" in res.stdout
    assert "without the 25-neighbour cap" in res.stdout and "pooled" in res.stdout
    import json

    data = json.loads(out.read_text())
    assert round(data["recall_at_1pct"], 2) == 66.82 and len(data["pairs"]) == 20
    assert set(data["extras"]) == {"pooled_recall_at_1", "pooled_recall_at_1pct", "pooled_recall_at_n",
                                   "recall_at_1pct_uncapped"}


def test_prbench_eval_bad_input_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "vectors.pickle"
    bad.write_bytes(b"not a pickle")
    qs = tmp_path / "q.pickle"
    with open(qs, "wb") as f:
        pickle.dump([{0: {"query": "a", "northing": 0.0, "easting": 0.0, 1: [0]}},
                     {0: {"query": "b", "northing": 0.0, "easting": 0.0, 0: [0]}}], f)
    cmd = [sys.executable, "-m", "prbench.cli", "eval", "--query-sets", str(qs),
           "--database-vectors", str(bad), "--query-vectors", str(bad)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr and str(bad) in res.stderr and "not a readable pickle" in res.stderr
