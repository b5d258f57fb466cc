"""Validation of a benchmark tree: every problem found, reported at once, nothing dropped silently.

:func:`validate_tree` checks the parts of a tree that some datasets need (the run folders their
cards name, each run's location CSV and submap folder, the size of every listed ``.bin`` and, on
request, its points) and returns a :class:`TreeReport` holding each run's validated locations
(:class:`RunTable`), the resolved cards, the folders and files it ignores (by name) and warnings.
Every problem is collected into one :class:`~prbench.errors.DataError` naming each file; a points
check is stamped so that an unchanged tree is read once. This module does not import torch.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ..errors import DataError, PrbenchError
from ..atomic import atomic_write_text
from ..progress import progress_bar
from .files import _MAX_NAMED, BIN_BYTES, BIN_DTYPE, _names, parse_locations
from .runs import SPLITS, _card_where, card_runs, dataset_card, official_selection_warning, run_folders, run_pattern

log = logging.getLogger("prbench.data")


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
    from ..catalog import DATASETS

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
