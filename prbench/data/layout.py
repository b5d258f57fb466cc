"""The PointNetVLAD benchmark tree: ``.bin`` submaps, location CSVs, run discovery, validation.

Contract (reference §1): ``.bin`` = 4096 x 3 little-endian float64, 98,304 bytes, no header, row =
point; CSVs have the header ``timestamp,northing,easting`` where ``timestamp`` is the file stem.

Runs are chosen **by name** from the dataset cards (``datasets/*.yaml``), never by position in a
directory listing as the official scripts do; :func:`validate_tree` says when the tree would make
the official scripts' positional selection pick different runs. Every problem of a tree is
collected and reported at once in one :class:`~prbench.errors.DataError`; nothing is dropped
silently. This module does not import torch.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from ..errors import DataError, PrbenchError
from ..io import atomic_open, atomic_write_text
from ..progress import progress_bar

log = logging.getLogger("prbench.data")

POINTS_PER_SUBMAP = 4096
BIN_DTYPE = np.dtype("<f8")
BIN_BYTES = POINTS_PER_SUBMAP * 3 * BIN_DTYPE.itemsize  # 98,304
CSV_COLUMNS = ("timestamp", "northing", "easting")
#: the folder the official scripts call ``benchmark_datasets``
ROOT_NAME = "benchmark_datasets"
SPLITS = ("train", "test")

#: where the real benchmark can be downloaded (reference §1.3)
DOWNLOAD_LINKS = (
    "PointNetVLAD README, benchmark folder: https://drive.google.com/open?id=1Wn1Lvvk0oAkwOUwR0R6apbrekdXAUg7D",
    "PointNetVLAD README, zip for set-up: https://drive.google.com/open?id=1rflmyfZ1v9cGGH0RL4qXRrKhg-8A-U9q",
    "MinkLoc3D README, alternative: https://drive.google.com/file/d/1-1HA9Etw2PpZ8zHd3cjrfiZa8xzbp41J",
)

_MAX_NAMED = 10  # files named per problem before "... and N more"


# -- .bin and .csv I/O -----------------------------------------------------------------------------

def read_bin(path: str | os.PathLike, num_points: int = POINTS_PER_SUBMAP) -> np.ndarray:
    """Read one submap as a ``(num_points, 3)`` float64 array; any other size is an error.

    The official loader returns an empty array for a wrong-sized file and its batch loader then
    drops it silently, misaligning indices; prbench refuses it, naming the file. NaN or infinite
    coordinates are refused too.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what="a submap") from None
    expected = num_points * 3 * BIN_DTYPE.itemsize
    if size != expected:
        raise DataError([f"{path}: {size} bytes, expected {expected} ({num_points} x 3 float64)"],
                        what="a submap")
    try:
        pts = np.fromfile(path, dtype=BIN_DTYPE)
    except OSError as e:
        raise DataError([f"{path}: cannot read: {e.strerror or e}"], what="a submap") from None
    if pts.size != num_points * 3:  # the file changed under us
        raise DataError([f"{path}: read {pts.size} values, expected {num_points * 3}"], what="a submap")
    if not np.isfinite(pts).all():
        bad = int((~np.isfinite(pts.reshape(num_points, 3))).any(axis=1).sum())
        raise DataError([f"{path}: {bad} point(s) with NaN or infinite coordinates"], what="a submap")
    return pts.reshape(num_points, 3)


def write_bin(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write a ``(4096, 3)`` submap as little-endian float64, atomically."""
    pts = np.ascontiguousarray(points, dtype=BIN_DTYPE)
    if pts.shape != (POINTS_PER_SUBMAP, 3):
        raise ValueError(f"a submap must be ({POINTS_PER_SUBMAP}, 3), got {pts.shape}")
    with atomic_open(path, "wb") as f:
        f.write(pts.tobytes())


def write_locations(path: str | os.PathLike, timestamps, northing, easting) -> None:
    """Write a location CSV exactly as the MATLAB generator does (``%s,%f,%f``), atomically."""
    ts = [str(t) for t in timestamps]
    n = np.asarray(northing, dtype=np.float64)
    e = np.asarray(easting, dtype=np.float64)
    if not (len(ts) == len(n) == len(e)):
        raise ValueError("timestamps, northing and easting must have the same length")
    lines = [",".join(CSV_COLUMNS)]
    lines += [f"{t},{a:f},{b:f}" for t, a, b in zip(ts, n, e)]
    with atomic_open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def _rows(lines: Iterable[int]) -> str:
    """'line 3, 7, 9 and 4 more' for CSV line numbers."""
    lines = list(lines)
    shown = ", ".join(str(x) for x in lines[:_MAX_NAMED])
    more = f" and {len(lines) - _MAX_NAMED} more" if len(lines) > _MAX_NAMED else ""
    return f"line{'s' if len(lines) > 1 else ''} {shown}{more}"


def _names(names: Iterable[str]) -> str:
    names = list(names)
    shown = ", ".join(names[:_MAX_NAMED])
    more = f" ... and {len(names) - _MAX_NAMED} more" if len(names) > _MAX_NAMED else ""
    return shown + more


def parse_locations(data: bytes, where: str):
    """Parse the bytes of a location CSV; returns ``(DataFrame or None, problems)``.

    Numbers are parsed by pandas' ``read_csv`` defaults, as the official scripts parse them, so the
    coordinates are bit-identical to theirs. ``timestamp`` is kept as text (the file stem).
    """
    import pandas as pd

    problems: list[str] = []
    if not data.strip():
        return None, [f"{where}: empty file (expected the header {','.join(CSV_COLUMNS)})"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            df = pd.read_csv(io.BytesIO(data), dtype={"timestamp": str}, index_col=False,
                             keep_default_na=False, na_values=["", "nan", "NaN", "NAN", "-nan"])
        except Exception as e:  # pandas' ParserError / UnicodeDecodeError / ...
            msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
            return None, [f"{where}: not a readable CSV ({msg})"]
    for w in caught:
        if issubclass(w.category, pd.errors.ParserWarning):
            problems.append(f"{where}: malformed CSV: {w.message} (each line must be timestamp,northing,easting)")
    cols = [str(c).strip() for c in df.columns]
    missing = [c for c in CSV_COLUMNS if c not in df.columns]
    if missing:
        return None, [f"{where}: header is {','.join(cols)!r}, expected {','.join(CSV_COLUMNS)!r} "
                      f"(missing {', '.join(missing)})"]
    if problems:
        return None, problems
    df = df[list(CSV_COLUMNS)]
    if len(df) == 0:
        return None, [f"{where}: no rows (an empty run: every run needs at least one submap)"]
    ts = df["timestamp"]
    empty = ts.isna().to_numpy() | (ts.fillna("").astype(str).str.strip() == "").to_numpy()
    if empty.any():
        problems.append(f"{where}: empty timestamp on {_rows(np.flatnonzero(empty) + 2)}")
    for col in ("northing", "easting"):
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
        if df[col].dtype != np.float64 and df[col].dtype != np.int64:
            bad_text = pd.to_numeric(df[col], errors="coerce").isna().to_numpy() & df[col].notna().to_numpy()
            if bad_text.any():
                problems.append(f"{where}: {col} is not a number on {_rows(np.flatnonzero(bad_text) + 2)}")
        else:
            bad_text = np.zeros(len(df), bool)
        nonfinite = ~np.isfinite(values) & ~bad_text
        if nonfinite.any():
            problems.append(f"{where}: {col} is NaN, infinite or missing on {_rows(np.flatnonzero(nonfinite) + 2)}")
        df[col] = values
    stems = df["timestamp"].astype(str).str.strip()
    dup = stems.duplicated(keep=False).to_numpy() & ~empty
    if dup.any():
        names = sorted(set(stems[dup]))
        problems.append(f"{where}: duplicate timestamps {_names(names)} on {_rows(np.flatnonzero(dup) + 2)}")
    slash = stems.str.contains(r"[/\\]", regex=True).to_numpy()
    if slash.any():
        problems.append(f"{where}: timestamp is not a file stem (contains a path separator) on "
                        f"{_rows(np.flatnonzero(slash) + 2)}")
    if problems:
        return None, problems
    out = pd.DataFrame({"timestamp": stems.to_numpy(dtype=object),
                        "northing": df["northing"].to_numpy(np.float64),
                        "easting": df["easting"].to_numpy(np.float64)})
    return out, []


def read_locations(csv_path: str | os.PathLike):
    """Read one location CSV as a DataFrame: ``timestamp`` (str), ``northing``, ``easting`` (float64).

    Raises :class:`DataError` naming the file (and the lines) for a missing file, a wrong header,
    non-numeric, NaN or infinite coordinates, duplicate timestamps or no rows.
    """
    path = Path(csv_path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DataError([f"{path}: file not found"], what="a location CSV") from None
    except OSError as e:
        raise DataError([f"{path}: cannot read: {e.strerror or e}"], what="a location CSV") from None
    df, problems = parse_locations(data, str(path))
    if problems:
        raise DataError(problems, what="a location CSV")
    return df


# -- the data root --------------------------------------------------------------------------------

def _looks_like_root(p: Path) -> bool:
    return p.is_dir() and ((p / "oxford").is_dir() or (p / "inhouse_datasets").is_dir())


def find_data_root(arg: str | os.PathLike | None = None) -> Path:
    """The ``benchmark_datasets`` folder: ``arg``, else ``$PRBENCH_DATA_ROOT``, else
    ``prbench.paths.data_home()/"benchmark_datasets"``.

    The folder itself or a folder containing ``benchmark_datasets/`` is accepted. When nothing is
    there, a :class:`PrbenchError` says where prbench looked, how to get the real benchmark and that
    ``--synthetic`` runs the synthetic stand-in instead.
    """
    from ..paths import data_home

    if arg is not None and str(arg) != "":
        base, how = Path(arg).expanduser(), "--data-root"
    elif os.environ.get("PRBENCH_DATA_ROOT"):
        base, how = Path(os.environ["PRBENCH_DATA_ROOT"]).expanduser(), "$PRBENCH_DATA_ROOT"
    else:
        base, how = data_home() / ROOT_NAME, "the default data root"
    candidates = [base, base / ROOT_NAME]
    for c in candidates:
        if _looks_like_root(c):
            return c.resolve()
    looked = " and ".join(str(c) for c in candidates)
    if not base.exists():
        what = f"{base} ({how}) does not exist"
    else:
        what = f"no PointNetVLAD benchmark in {base} ({how})"
    raise PrbenchError(
        f"{what}: looked for oxford/ or inhouse_datasets/ in {looked}",
        hint="point --data-root (or PRBENCH_DATA_ROOT) at the benchmark_datasets folder of the real "
             "benchmark, downloadable from\n    " + "\n    ".join(DOWNLOAD_LINKS)
             + "\n  or pass --synthetic to run the synthetic stand-in instead (generated on first use)")


# -- dataset cards and run selection --------------------------------------------------------------

def dataset_card(name: str) -> dict:
    """The resolved dataset card (``base:`` applied) of a dataset name or alias."""
    from ..cards import load_card

    return load_card("datasets", name).data


def _card_where(card: Mapping) -> str:
    return f"datasets/{card['name']}.yaml"


def run_pattern(card: Mapping) -> re.Pattern:
    try:
        return re.compile(card["run_pattern"])
    except KeyError:
        raise PrbenchError(f"{_card_where(card)} has no run_pattern") from None
    except re.error as e:
        raise PrbenchError(f"{_card_where(card)}: run_pattern {card['run_pattern']!r} is not a "
                           f"regular expression: {e}") from None


def run_folders(root: str | os.PathLike, card: Mapping) -> list[str]:
    """The run folders of ``card`` present in the tree (names matching ``run_pattern``), sorted."""
    base = Path(root) / card["folder"]
    if not base.is_dir():
        return []
    pat = run_pattern(card)
    return sorted(e.name for e in os.scandir(base) if e.is_dir() and pat.match(e.name))


def card_runs(card: Mapping, split: str, present: list[str]) -> tuple[list[str], list[str]]:
    """``(selected, missing)`` run names of ``split`` ('train' or 'test') for a card.

    ``runs.<split>`` is a list of names (in evaluation order), or ``{all_except: [names]}``: every
    run folder matching ``run_pattern`` except those, in sorted order (the official scripts'
    ``range(len(all_folders) - 1)`` for Oxford training, said by name). A synthetic card (``source:
    synthetic``) may list more runs than a smaller ``--size`` generates: the generated runs must then
    be a leading prefix of the list (the sizes keep a prefix of the names).
    """
    spec = (card.get("runs") or {}).get(split) or []
    if isinstance(spec, Mapping):
        unknown = set(spec) - {"all_except"}
        if unknown:
            raise PrbenchError(f"{_card_where(card)}: runs.{split} has unknown keys {sorted(unknown)}",
                               hint="runs.<split> is a list of run names or {all_except: [names]}")
        excluded = set(map(str, spec.get("all_except") or []))
        return [r for r in present if r not in excluded], []
    names = [str(r) for r in spec]
    have = set(present)
    missing = [r for r in names if r not in have]
    if missing and card.get("source") == "synthetic":
        selected = [r for r in names if r in have]
        if selected == names[: len(selected)] and selected:
            return selected, []
    return [r for r in names if r in have], missing


def _official_positions(spec, listing_len: int) -> list[int] | None:
    if spec is None:
        return None
    if spec == "all_but_last":
        return list(range(listing_len - 1))
    return [int(p) for p in spec]


def official_selection_warning(root: Path, card: Mapping, split: str, selected: list[str]) -> str | None:
    """A warning when the official scripts, selecting by position in ``sorted(os.listdir(...))``,
    would pick other runs than ``selected`` on this tree (an extra or a missing folder)."""
    spec = (card.get("runs") or {}).get(f"official_{split}_positions")
    folder = Path(root) / card["folder"]
    if spec is None or not folder.is_dir():
        return None
    listing = sorted(os.listdir(folder))  # exactly what the scripts list: files too
    positions = _official_positions(spec, len(listing))
    where = f"{card['folder']}/"
    if positions and max(positions) >= len(listing):
        return (f"{card['name']} {split} runs: the official scripts select them by position "
                f"{_names(map(str, positions))} in sorted(os.listdir('{where}')), which has only "
                f"{len(listing)} entries here, so they would fail (IndexError); prbench selects "
                f"the runs by name ({_card_where(card)})")
    official = [listing[p] for p in positions]
    if official != list(selected):
        extra = [r for r in official if r not in selected]
        lost = [r for r in selected if r not in official]
        detail = []
        if extra:
            detail.append(f"they would take {_names(extra)}")
        if lost:
            detail.append(f"they would leave out {_names(lost)}")
        if not detail:
            detail.append("they would take the same runs in another order")
        return (f"{card['name']} {split} runs: on this tree the official scripts' positional "
                f"selection in sorted(os.listdir('{where}')) differs from the runs named in "
                f"{_card_where(card)}: {'; '.join(detail)}. prbench selects by name, so files "
                f"prepared here differ from what the official scripts would write on this tree")
    return None


# -- validation -----------------------------------------------------------------------------------

@dataclass
class RunTable:
    """The validated locations of one run and split."""

    dataset: str
    split: str
    run: str
    folder: str            # relative to the root, e.g. "oxford/<run>/pointcloud_20m_10overlap"
    csv: str               # relative to the root
    timestamps: list[str]
    coords: np.ndarray     # (n, 2) float64 [northing, easting]
    csv_sha256: str

    @property
    def files(self) -> list[str]:
        """Submap paths relative to the root, in the official form."""
        return [f"{self.folder}/{t}.bin" for t in self.timestamps]

    def __len__(self) -> int:
        return len(self.timestamps)


@dataclass
class TreeReport:
    """What :func:`validate_tree` found in a valid tree."""

    root: Path
    runs: dict = field(default_factory=dict)      # (dataset, split) -> [run names]
    tables: dict = field(default_factory=dict)    # (dataset, split) -> [RunTable]
    cards: dict = field(default_factory=dict)     # dataset -> resolved card
    ignored: list = field(default_factory=list)   # names of folders/files prbench does not use
    warnings: list = field(default_factory=list)
    points_checked: bool = False

    @property
    def num_submaps(self) -> int:
        return sum(len(t) for ts in self.tables.values() for t in ts)


def _needs(datasets) -> dict[str, tuple[str, ...]]:
    if isinstance(datasets, Mapping):
        return {str(k): tuple(v) for k, v in datasets.items()}
    return {str(d): SPLITS for d in datasets}


def _sibling_cards(folder: str, sources: set, cache: dict) -> list[dict]:
    """Every registered dataset card of one of ``sources`` (real, synthetic) whose runs live in
    ``folder``: a real tree is judged by the real cards, a synthetic one by the synthetic cards."""
    from ..registry import DATASETS

    cards = []
    for name in DATASETS.names():
        try:
            if name not in cache:
                cache[name] = dataset_card(name)
            c = cache[name]
        except PrbenchError:
            continue
        if c.get("folder") == folder and c.get("run_pattern") and c.get("source") in sources:
            cards.append(c)
    return cards


def _check_points(root: Path, files: list[str], sizes: list[tuple[int, int]], stamp_dir: Path | None,
                  progress: bool) -> list[str]:
    """Read every listed submap; a NaN or infinite coordinate is a problem naming the file.

    A successful check leaves a stamp keyed by every file's (path, size, mtime), so an unchanged
    tree is read once, not on every call.
    """
    key = hashlib.sha256(json.dumps([str(root), files, sizes]).encode()).hexdigest()[:24]
    stamp = stamp_dir / f"points-{key}.ok" if stamp_dir is not None else None
    if stamp is not None and stamp.is_file():
        return []
    log.info("checking the points of %d submaps in %s", len(files), root)
    bad: dict[str, list[str]] = {}
    for rel in progress_bar(files, len(files), "checking submaps", progress):
        pts = np.fromfile(root / rel, dtype=BIN_DTYPE)
        if not np.isfinite(pts).all():
            nbad = int((~np.isfinite(pts.reshape(-1, 3))).any(axis=1).sum())
            folder, name = rel.rsplit("/", 1)
            bad.setdefault(folder, []).append(f"{name} ({nbad} point{'s' if nbad != 1 else ''})")
    problems = [f"{folder}/: NaN or infinite coordinates in {len(v)} submap(s): {_names(v)}"
                for folder, v in bad.items()]
    if not problems and stamp is not None:
        try:
            atomic_write_text(stamp, json.dumps({"root": str(root), "files": len(files)}) + "\n")
        except PrbenchError:  # a read-only cache only costs a re-check next time
            pass
    return problems


def validate_tree(root: str | os.PathLike, datasets, *, check_points: bool = False,
                  stamp_dir: str | os.PathLike | None = None, progress: bool = True) -> TreeReport:
    """Check the parts of a benchmark tree that ``datasets`` need and read their locations.

    ``datasets`` is a list of dataset names (both splits) or a mapping ``name -> splits``. Every
    problem is collected: run folders the card names but the tree lacks, run folders without
    their CSV or submap folder, CSVs without ``timestamp,northing,easting``, non-numeric, NaN or
    infinite coordinates, duplicate timestamps, empty runs, files listed in a CSV but missing,
    ``.bin`` files of the wrong size and (``check_points``) submaps with NaN or infinite points.
    They are raised together in one :class:`DataError`, each naming the file and what is wrong.
    Folders and files prbench does not use are reported as ignored, by name; a tree on which the
    official scripts' positional run selection would pick other runs gets a warning.
    """
    root = Path(root)
    report = TreeReport(root=root)
    problems: list[str] = []
    needs = _needs(datasets)
    folders_used: dict[str, set[str]] = {}
    bin_files: list[str] = []
    bin_stats: list[tuple[int, int]] = []
    for name, splits in needs.items():
        card = dataset_card(name)
        cname = card["name"]
        report.cards[cname] = card
        folder = card["folder"]
        base = root / folder
        present = run_folders(root, card)
        if not base.is_dir():
            problems.append(f"{folder}/: missing (needed by {cname}, {_card_where(card)})")
            continue
        for split in splits:
            sub = (card.get("submaps") or {}).get(split)
            if not sub:
                continue
            selected, missing = card_runs(card, split, present)
            if not selected and not missing:
                spec = (card.get("runs") or {}).get(split)
                if spec:  # {all_except: ...} with nothing there
                    problems.append(f"{folder}/: no run folder matching {card['run_pattern']!r} "
                                    f"for {cname} {split} ({_card_where(card)})")
                continue
            if missing:
                problems.append(f"{folder}/: {len(missing)} {split} run(s) named in {_card_where(card)} "
                                f"are missing: {_names(missing)}")
            warn = official_selection_warning(root, card, split, selected)
            if warn:
                report.warnings.append(warn)
            report.runs[(cname, split)] = selected
            tables = report.tables.setdefault((cname, split), [])
            for run in selected:
                folders_used.setdefault(folder, set()).add(run)
                rel_run = f"{folder}/{run}"
                csv_rel = f"{rel_run}/{sub['csv']}"
                sub_rel = f"{rel_run}/{sub['folder']}"
                try:
                    data = (root / csv_rel).read_bytes()
                except FileNotFoundError:
                    problems.append(f"{csv_rel}: missing (the run folder has no location CSV for "
                                    f"its {split} submaps)")
                    continue
                except OSError as e:
                    problems.append(f"{csv_rel}: cannot read: {e.strerror or e}")
                    continue
                df, csv_problems = parse_locations(data, csv_rel)
                problems.extend(csv_problems)
                if df is None:
                    continue
                stems = df["timestamp"].tolist()
                sub_dir = root / sub_rel
                if not sub_dir.is_dir():
                    problems.append(f"{sub_rel}/: missing (listed by {csv_rel}: {len(stems)} submaps)")
                    continue
                entries = {e.name: e for e in os.scandir(sub_dir)}
                absent, wrong = [], []
                for t in stems:
                    e = entries.get(f"{t}.bin")
                    if e is None or not e.is_file():
                        absent.append(f"{t}.bin")
                        continue
                    st = e.stat()
                    if st.st_size != BIN_BYTES:
                        wrong.append(f"{t}.bin ({st.st_size} bytes)")
                        continue
                    bin_files.append(f"{sub_rel}/{t}.bin")
                    bin_stats.append((st.st_size, st.st_mtime_ns))
                if absent:
                    problems.append(f"{sub_rel}/: {len(absent)} file(s) listed in {csv_rel} are missing: "
                                    f"{_names(absent)}")
                if wrong:
                    problems.append(f"{sub_rel}/: {len(wrong)} file(s) of the wrong size (expected "
                                    f"{BIN_BYTES} bytes = 4096 x 3 float64): {_names(wrong)}")
                unlisted = len(entries) - len(stems) + len(absent)
                if unlisted > 0:
                    report.ignored.append(f"{sub_rel}/: {unlisted} file(s) not listed in {csv_rel}")
                tables.append(RunTable(cname, split, run, sub_rel, csv_rel, stems,
                                       df[["northing", "easting"]].to_numpy(np.float64),
                                       hashlib.sha256(data).hexdigest()))
    if check_points and bin_files:  # the files of the right size, even when others are wrong
        problems.extend(_check_points(root, bin_files, bin_stats,
                                      Path(stamp_dir) if stamp_dir is not None else None, progress))
        report.points_checked = not problems
    report.ignored[:0] = _ignored_entries(root, folders_used, {c.get("source") for c in report.cards.values()},
                                          dict(report.cards))
    for w in report.warnings:
        log.warning("warning: %s", w)
    if report.ignored:
        log.info("ignored (not used by prbench): %s", "; ".join(report.ignored))
    if problems:
        hint = "fix or restore the files named above (nothing was written)"
        if report.ignored:
            hint += "\n  ignored, not used: " + "; ".join(report.ignored[:_MAX_NAMED])
        raise DataError(problems, what=f"the benchmark tree {root}", hint=hint)
    return report


def _ignored_entries(root: Path, folders_used: dict[str, set[str]], sources: set, cache: dict) -> list[str]:
    """Entries of the tree that no dataset card claims, by name."""
    out: list[str] = []
    known_top = {"oxford", "inhouse_datasets"} | set(folders_used)
    if root.is_dir():
        for e in sorted(os.scandir(root), key=lambda e: e.name):
            if e.name not in known_top and not e.name.startswith("."):
                out.append(f"{e.name}{'/' if e.is_dir() else ''}")
    for folder in folders_used:
        cards = _sibling_cards(folder, sources, cache)
        entries = sorted((e.name, e.is_dir()) for e in os.scandir(root / folder))
        names = [n for n, _ in entries]
        for name, is_dir in entries:
            if name.startswith("."):
                continue
            owners = [c for c in cards if run_pattern(c).match(name)]
            if not owners or not is_dir:
                out.append(f"{folder}/{name}{'/' if is_dir else ''} (matches no dataset card's run names)")
                continue
            named = False
            for c in owners:
                present = [n for n in names if run_pattern(c).match(n)]
                for split in SPLITS:
                    if name in card_runs(c, split, present)[0]:
                        named = True
            if not named:
                out.append(f"{folder}/{name}/ (not named in {', '.join(_card_where(c) for c in owners)})")
    return out
