"""The benchmark reader: .bin and CSV I/O, the data root, run selection by name, and the
validator (every bad input gets its clear error, all reported together)."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

import numpy as np
import pytest

from fixtures_data import OXFORD_RUNS, OXFORD_TEST_RUNS, build_tree, replace_bytes
from prbench.data.files import BIN_BYTES, read_bin, read_locations, write_bin, write_locations
from prbench.data.runs import find_data_root
from prbench.data.validate import validate_tree
from prbench.errors import DataError, PrbenchError

RUN = OXFORD_TEST_RUNS[0]
TRAIN_CSV = f"oxford/{RUN}/pointcloud_locations_20m_10overlap.csv"
TEST_CSV = f"oxford/{RUN}/pointcloud_locations_20m.csv"


# -- .bin and CSV ---------------------------------------------------------------------------------

def test_bin_round_trip_is_4096_x_3_little_endian_float64(tmp_path):
    pts = np.random.default_rng(0).uniform(-1, 1, (4096, 3))
    write_bin(tmp_path / "a.bin", pts)
    raw = (tmp_path / "a.bin").read_bytes()
    assert len(raw) == BIN_BYTES == 98304
    assert np.frombuffer(raw, "<f8")[:3].tolist() == pts[0].tolist()  # row = point, x1 y1 z1 x2 ...
    np.testing.assert_array_equal(read_bin(tmp_path / "a.bin"), pts)


def test_read_bin_refuses_wrong_size_nan_and_missing(tmp_path):
    (tmp_path / "short.bin").write_bytes(np.zeros(4095 * 3).tobytes())
    with pytest.raises(DataError, match=r"short\.bin: 98280 bytes, expected 98304"):
        read_bin(tmp_path / "short.bin")
    pts = np.zeros((4096, 3))
    pts[7, 1] = np.nan
    pts[9, 0] = np.inf
    (tmp_path / "nan.bin").write_bytes(pts.tobytes())
    with pytest.raises(DataError, match=r"nan\.bin: 2 point\(s\) with NaN or infinite"):
        read_bin(tmp_path / "nan.bin")
    with pytest.raises(DataError, match="nope.bin: file not found"):
        read_bin(tmp_path / "nope.bin")


def test_write_locations_and_read_locations(tmp_path):
    write_locations(tmp_path / "l.csv", ["1400000000000000", "1400000001000000"], [5735000.5, 5735010.25],
                    [620000.125, 620001.0])
    text = (tmp_path / "l.csv").read_text()
    assert text.splitlines() == ["timestamp,northing,easting", "1400000000000000,5735000.500000,620000.125000",
                                 "1400000001000000,5735010.250000,620001.000000"]
    df = read_locations(tmp_path / "l.csv")
    assert list(df.columns) == ["timestamp", "northing", "easting"]
    assert df["timestamp"].tolist() == ["1400000000000000", "1400000001000000"]
    assert df["northing"].dtype == np.float64 and df["northing"].tolist() == [5735000.5, 5735010.25]


@pytest.mark.parametrize("text,match", [
    ("time,north,east\n1,2,3\n", r"header is 'time,north,east', expected 'timestamp,northing,easting'"),
    ("timestamp,northing\n1,2\n", "missing easting"),
    ("timestamp,northing,easting\n", "no rows"),
    ("", "empty file"),
    ("timestamp,northing,easting\n1,nan,3\n2,4,5\n", r"northing is NaN, infinite or missing on line 2"),
    ("timestamp,northing,easting\n1,2,inf\n2,4,-inf\n", r"easting is NaN, infinite or missing on lines 2, 3"),
    ("timestamp,northing,easting\n1,2,3\n2,abc,5\n", r"northing is not a number on line 3"),
    ("timestamp,northing,easting\n1,2,3\n1,4,5\n", r"duplicate timestamps 1 on lines 2, 3"),
    ("timestamp,northing,easting\n1,2,3\n2,4\n", r"easting is NaN, infinite or missing on line 3"),
    ("timestamp,northing,easting\n1,2,3,4\n", "malformed CSV"),
])
def test_read_locations_names_the_file_and_the_lines(tmp_path, text, match):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(DataError, match=match) as e:
        read_locations(tmp_path / "bad.csv")
    assert "bad.csv" in str(e.value)


# -- the data root ---------------------------------------------------------------------------------

def test_find_data_root_accepts_the_folder_or_its_parent(benchmark_root, monkeypatch):
    assert find_data_root(benchmark_root) == benchmark_root.resolve()
    assert find_data_root(benchmark_root.parent) == benchmark_root.resolve()
    monkeypatch.setenv("PRBENCH_DATA_ROOT", str(benchmark_root.parent))
    assert find_data_root(None) == benchmark_root.resolve()


def test_find_data_root_default_and_the_error(tmp_path, monkeypatch):
    monkeypatch.delenv("PRBENCH_DATA_ROOT", raising=False)
    monkeypatch.setenv("PRBENCH_HOME", str(tmp_path / "home"))
    with pytest.raises(PrbenchError) as e:
        find_data_root(None)
    msg = str(e.value)
    assert str(tmp_path / "home" / "benchmark_datasets") in msg and "default data root" in msg
    assert "1Wn1Lvvk0oAkwOUwR0R6apbrekdXAUg7D" in msg and "1rflmyfZ1v9cGGH0RL4qXRrKhg-8A-U9q" in msg
    assert "1-1HA9Etw2PpZ8zHd3cjrfiZa8xzbp41J" in msg and "--synthetic" in msg
    build_tree(tmp_path / "home", inhouse=("business",), oxford=False)
    assert find_data_root(None) == (tmp_path / "home" / "benchmark_datasets").resolve()
    (tmp_path / "empty").mkdir()
    with pytest.raises(PrbenchError, match=r"no PointNetVLAD benchmark in .*empty \(--data-root\)"):
        find_data_root(tmp_path / "empty")


# -- the validator on a good tree ------------------------------------------------------------------

def test_valid_tree_selects_runs_by_name(benchmark_root, caplog):
    with caplog.at_level(logging.INFO, logger="prbench.data"):
        rep = validate_tree(benchmark_root, ["oxford", "university", "residential", "business"], check_points=True)
    assert rep.runs[("oxford", "test")] == OXFORD_TEST_RUNS
    assert rep.runs[("oxford", "train")] == [r for r in OXFORD_RUNS if r != "2015-11-13-10-28-08"]
    assert len(rep.runs[("oxford", "train")]) == 44
    assert rep.runs[("university", "train")] == [f"university_run{k}" for k in range(1, 6)]
    assert ("business", "train") not in rep.runs  # test only
    assert rep.warnings == [] and rep.ignored == [] and rep.points_checked
    t = rep.tables[("oxford", "test")][0]
    assert t.files[0] == f"oxford/{RUN}/pointcloud_20m/{t.timestamps[0]}.bin"
    assert t.coords.shape == (6, 2) and len(t.csv_sha256) == 64


def test_extra_folders_are_ignored_by_name_and_shift_the_official_selection(benchmark_copy, caplog):
    (benchmark_copy / "oxford" / "2014-01-01-00-00-00").mkdir()   # sorts first: shifts every position
    (benchmark_copy / "oxford" / "notes").mkdir()
    (benchmark_copy / "inhouse_datasets" / "business_run6").mkdir()
    (benchmark_copy / "inhouse_datasets" / "parking_run1").mkdir()
    (benchmark_copy / "README.txt").write_text("hello")
    with caplog.at_level(logging.INFO, logger="prbench.data"):
        rep = validate_tree(benchmark_copy, {"oxford": ["test"], "business": ["test"], "residential": ["test"]})
    assert rep.runs[("oxford", "test")] == OXFORD_TEST_RUNS  # by name: unchanged
    ignored = "\n".join(rep.ignored)
    assert "README.txt" in ignored and "oxford/notes/" in ignored
    assert "inhouse_datasets/parking_run1/" in ignored
    assert "inhouse_datasets/business_run6/ (not named in datasets/business.yaml)" in ignored
    warn = "\n".join(rep.warnings)
    assert "oxford test runs" in warn and "positional selection" in warn and "2014-01-01-00-00-00" not in ignored
    # in sorted(os.listdir('inhouse_datasets/')) business_run6 and parking_run1 come before residential
    assert "residential test runs" in warn and "business test runs" not in warn
    assert "ignored" in caplog.text and "warning: oxford test runs" in caplog.text


def test_a_short_listing_would_make_the_official_scripts_fail(tmp_path):
    root = build_tree(tmp_path, inhouse=(), oxford_runs=OXFORD_TEST_RUNS)  # 23 runs, positions up to 44
    rep = validate_tree(root, {"oxford": ["test"]})
    assert any("would fail (IndexError)" in w for w in rep.warnings)


# -- every bad input, each named -------------------------------------------------------------------

def problems_of(root, needs, **kw) -> str:
    with pytest.raises(DataError) as e:
        validate_tree(root, needs, **kw)
    return str(e.value)


def test_bin_of_the_wrong_size(benchmark_copy):
    stem = read_locations(benchmark_copy / TEST_CSV)["timestamp"][2]
    replace_bytes(benchmark_copy / f"oxford/{RUN}/pointcloud_20m/{stem}.bin", b"\0" * 1000)
    msg = problems_of(benchmark_copy, {"oxford": ["test"]})
    assert f"oxford/{RUN}/pointcloud_20m/: 1 file(s) of the wrong size" in msg
    assert f"{stem}.bin (1000 bytes)" in msg and "98304" in msg


def test_file_listed_in_the_csv_but_missing(benchmark_copy):
    stem = read_locations(benchmark_copy / TRAIN_CSV)["timestamp"][0]
    (benchmark_copy / f"oxford/{RUN}/pointcloud_20m_10overlap/{stem}.bin").unlink()
    msg = problems_of(benchmark_copy, {"oxford": ["train"]})
    assert f"1 file(s) listed in {TRAIN_CSV} are missing: {stem}.bin" in msg


def test_csv_without_the_columns(benchmark_copy):
    replace_bytes(benchmark_copy / TEST_CSV, b"time,x,y\n1,2,3\n")
    msg = problems_of(benchmark_copy, {"oxford": ["test"]})
    assert f"{TEST_CSV}: header is 'time,x,y', expected 'timestamp,northing,easting'" in msg


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_nan_or_infinite_coordinates(benchmark_copy, value):
    lines = (benchmark_copy / TEST_CSV).read_text().splitlines()
    ts, n, e = lines[3].split(",")
    lines[3] = f"{ts},{n},{value}"
    replace_bytes(benchmark_copy / TEST_CSV, ("\n".join(lines) + "\n").encode())
    msg = problems_of(benchmark_copy, {"oxford": ["test"]})
    assert f"{TEST_CSV}: easting is NaN, infinite or missing on line 4" in msg


def test_nan_or_infinite_points(benchmark_copy, prbench_home):
    stems = read_locations(benchmark_copy / TEST_CSV)["timestamp"]
    for k, bad in ((1, np.nan), (4, -np.inf)):
        pts = np.zeros((4096, 3))
        pts[100, 2] = bad
        replace_bytes(benchmark_copy / f"oxford/{RUN}/pointcloud_20m/{stems[k]}.bin", pts.tobytes())
    validate_tree(benchmark_copy, {"oxford": ["test"]})  # sizes are fine: only a point check sees it
    msg = problems_of(benchmark_copy, {"oxford": ["test"]}, check_points=True)
    assert f"oxford/{RUN}/pointcloud_20m/: NaN or infinite coordinates in 2 submap(s)" in msg
    assert f"{stems[1]}.bin (1 point)" in msg and f"{stems[4]}.bin (1 point)" in msg


def test_a_points_check_is_stamped_and_a_change_is_seen(benchmark_copy, prbench_home):
    stamps = prbench_home / "verified"
    validate_tree(benchmark_copy, {"business": ["test"]}, check_points=True, stamp_dir=stamps)
    assert len(list(stamps.glob("points-*.ok"))) == 1
    stem = read_locations(benchmark_copy / "inhouse_datasets/business_run2/pointcloud_centroids_25.csv")["timestamp"][0]
    pts = np.zeros((4096, 3))
    pts[0, 0] = np.nan
    replace_bytes(benchmark_copy / f"inhouse_datasets/business_run2/pointcloud_25m_25/{stem}.bin", pts.tobytes())
    msg = problems_of(benchmark_copy, {"business": ["test"]}, check_points=True, stamp_dir=stamps)
    assert f"{stem}.bin" in msg


def test_duplicate_timestamps(benchmark_copy):
    lines = (benchmark_copy / TEST_CSV).read_text().splitlines()
    dup = lines[1].split(",")[0]
    lines[2] = ",".join([dup] + lines[2].split(",")[1:])
    replace_bytes(benchmark_copy / TEST_CSV, ("\n".join(lines) + "\n").encode())
    msg = problems_of(benchmark_copy, {"oxford": ["test"]})
    assert f"{TEST_CSV}: duplicate timestamps {dup} on lines 2, 3" in msg


def test_run_folder_without_its_csv(benchmark_copy):
    (benchmark_copy / "inhouse_datasets/university_run3/pointcloud_centroids_25.csv").unlink()
    msg = problems_of(benchmark_copy, {"university": ["test"]})
    assert "inhouse_datasets/university_run3/pointcloud_centroids_25.csv: missing (the run folder has no location CSV" in msg


def test_empty_run(benchmark_copy):
    replace_bytes(benchmark_copy / "inhouse_datasets/residential_run2/pointcloud_centroids_10.csv",
                  b"timestamp,northing,easting\n")
    msg = problems_of(benchmark_copy, {"residential": ["train"]})
    assert "inhouse_datasets/residential_run2/pointcloud_centroids_10.csv: no rows (an empty run" in msg


def test_missing_runs_the_card_names(benchmark_copy):
    import shutil

    shutil.rmtree(benchmark_copy / "oxford" / OXFORD_TEST_RUNS[3])
    shutil.rmtree(benchmark_copy / "inhouse_datasets" / "business_run5")
    msg = problems_of(benchmark_copy, {"oxford": ["test"], "business": ["test"]})
    assert f"oxford/: 1 test run(s) named in datasets/oxford.yaml are missing: {OXFORD_TEST_RUNS[3]}" in msg
    assert "inhouse_datasets/: 1 test run(s) named in datasets/business.yaml are missing: business_run5" in msg


def test_missing_submap_folder_and_dataset_folder(tmp_path):
    root = build_tree(tmp_path, oxford=False, inhouse=("business",))
    import shutil

    shutil.rmtree(root / "inhouse_datasets/business_run1/pointcloud_25m_25")
    msg = problems_of(root, {"business": ["test"], "oxford": ["test"]})
    assert "inhouse_datasets/business_run1/pointcloud_25m_25/: missing (listed by" in msg
    assert "oxford/: missing (needed by oxford" in msg


def test_every_problem_is_reported_at_once(benchmark_copy):
    stem = read_locations(benchmark_copy / TEST_CSV)["timestamp"][0]
    replace_bytes(benchmark_copy / f"oxford/{RUN}/pointcloud_20m/{stem}.bin", b"\0" * 8)
    replace_bytes(benchmark_copy / "inhouse_datasets/business_run1/pointcloud_centroids_25.csv", b"a,b\n1,2\n")
    (benchmark_copy / "inhouse_datasets/university_run1/pointcloud_centroids_10.csv").unlink()
    (benchmark_copy / "stray").mkdir()
    with pytest.raises(DataError) as e:
        validate_tree(benchmark_copy, ["oxford", "business", "university"])
    assert len(e.value.problems) == 3
    msg = str(e.value)
    assert "3 problems in the benchmark tree" in msg and "ignored, not used: stray/" in msg


def run_cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "prbench.cli", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})


def test_the_cli_reports_a_bad_tree_with_exit_2_and_no_traceback(benchmark_copy, tmp_path):
    stem = read_locations(benchmark_copy / TEST_CSV)["timestamp"][1]
    replace_bytes(benchmark_copy / f"oxford/{RUN}/pointcloud_20m/{stem}.bin", b"\0" * 16)
    replace_bytes(benchmark_copy / TRAIN_CSV, b"timestamp,northing,easting\n1,nan,2\n")
    out = tmp_path / "prepared"
    res = run_cli("prepare", "--data-root", str(benchmark_copy), "--out", str(out),
                  env={"PRBENCH_HOME": str(tmp_path / "home")})
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    assert f"oxford/{RUN}/pointcloud_20m/: 1 file(s) of the wrong size" in res.stderr and f"{stem}.bin (16 bytes)" in res.stderr
    assert f"{TRAIN_CSV}: northing is NaN, infinite or missing on line 2" in res.stderr
    assert not out.exists()  # nothing written


def test_the_cli_resolves_names_first(tmp_path):
    res = run_cli("prepare", "--out", str(tmp_path / "x"), "--datasets", "oxfrod", "--data-root", str(tmp_path))
    assert res.returncode == 2 and "unknown dataset 'oxfrod'" in res.stderr and "'oxford'" in res.stderr
    res = run_cli("prepare", "--out", str(tmp_path / "x"), "--protocol", "basline", "--data-root", str(tmp_path))
    assert res.returncode == 2 and "unknown protocol 'basline'" in res.stderr and "'baseline'" in res.stderr
    res = run_cli("prepare", "--out", str(tmp_path / "x"), "--format", "pickle", "--data-root", str(tmp_path))
    assert res.returncode == 2 and "unknown format 'pickle'" in res.stderr
    assert "Traceback" not in res.stderr


# -- every bad input through the CLI (in-process: fast), exit 2, no traceback, the file named ------

def _stem(root, csv, k=0):
    return read_locations(root / csv)["timestamp"][k]


def _edit_csv(root, csv, fn):
    lines = (root / csv).read_text().splitlines()
    fn(lines)
    replace_bytes(root / csv, ("\n".join(lines) + "\n").encode())


def _bad_size(root):
    s = _stem(root, TEST_CSV, 2)
    replace_bytes(root / f"oxford/{RUN}/pointcloud_20m/{s}.bin", b"\0" * 1000)
    return f"{s}.bin (1000 bytes)"


def _missing_file(root):
    s = _stem(root, TRAIN_CSV, 1)
    (root / f"oxford/{RUN}/pointcloud_20m_10overlap/{s}.bin").unlink()
    return f"listed in {TRAIN_CSV} are missing: {s}.bin"


def _bad_header(root):
    replace_bytes(root / TEST_CSV, b"stamp,n,e\n1,2,3\n")
    return f"{TEST_CSV}: header is 'stamp,n,e'"


def _nan_coordinates(root):
    def f(lines):
        t, n, e = lines[2].split(",")
        lines[2] = f"{t},nan,{e}"
    _edit_csv(root, TEST_CSV, f)
    return f"{TEST_CSV}: northing is NaN, infinite or missing on line 3"


def _nan_points(root):
    s = _stem(root, TEST_CSV, 0)
    pts = np.zeros((4096, 3))
    pts[5, 0] = np.inf
    replace_bytes(root / f"oxford/{RUN}/pointcloud_20m/{s}.bin", pts.tobytes())
    return f"oxford/{RUN}/pointcloud_20m/: NaN or infinite coordinates in 1 submap(s): {s}.bin"


def _duplicates(root):
    def f(lines):
        lines[3] = lines[2]
    _edit_csv(root, TRAIN_CSV, f)
    return f"{TRAIN_CSV}: duplicate timestamps"


def _no_csv(root):
    (root / TEST_CSV).unlink()
    return f"{TEST_CSV}: missing (the run folder has no location CSV"


def _empty_run(root):
    replace_bytes(root / TRAIN_CSV, b"timestamp,northing,easting\n")
    return f"{TRAIN_CSV}: no rows (an empty run"


def _missing_run(root):
    import shutil

    shutil.rmtree(root / "oxford" / OXFORD_TEST_RUNS[-2])
    return f"named in datasets/oxford.yaml are missing: {OXFORD_TEST_RUNS[-2]}"


@pytest.fixture
def cli(capsys):
    """Run ``prbench`` in-process; the logging set-up it does is undone afterwards."""
    from prbench.cli import main

    log = logging.getLogger("prbench")
    saved = (list(log.handlers), log.level, log.propagate)

    def run(*argv):
        code = main(list(argv))
        out = capsys.readouterr()
        return code, out.out, out.err

    yield run
    log.handlers[:], log.level, log.propagate = saved[0], saved[1], saved[2]


@pytest.mark.parametrize("mutate", [_bad_size, _missing_file, _bad_header, _nan_coordinates, _nan_points,
                                    _duplicates, _no_csv, _empty_run, _missing_run])
def test_every_bad_input_through_the_cli(mutate, benchmark_copy, prbench_home, tmp_path, cli):
    expected = mutate(benchmark_copy)
    out = tmp_path / "prepared"
    code, stdout, stderr = cli("prepare", "-q", "--data-root", str(benchmark_copy), "--out", str(out),
                               "--protocol", "baseline", "--datasets", "oxford")
    assert code == 2
    assert expected in stderr and "Traceback" not in stderr and "prbench: error: " in stderr
    assert not out.exists()


@pytest.mark.filterwarnings("ignore:prbench.data.layout is deprecated:DeprecationWarning")
def test_the_layout_import_path_re_exports_files_runs_and_validate():
    """The deprecated path still serves every name, for one release (tests/test_registry.py: its warning)."""
    from prbench.data import files, layout, runs, validate

    for name in layout.__all__:
        assert any(vars(m).get(name, files) is getattr(layout, name) for m in (files, runs, validate)), name
    assert {"read_bin", "write_bin", "read_locations", "find_data_root", "card_runs", "validate_tree",
            "TreeReport", "RunTable", "BIN_BYTES"} <= set(layout.__all__)
