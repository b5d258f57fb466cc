"""Where prbench finds its cards, its data and its results.

A checkout keeps the cards at the top level (``methods/``, ``datasets/``, ``results/specs/``); an
installed wheel carries copies in ``prbench/_cards/``. Extra card folders (each laid out like a
checkout: ``methods/``, ``datasets/``, ``results/specs/``) come from ``PRBENCH_CARDS`` (a
``os.pathsep``-separated list) or from ``--cards DIR`` on the command line, and are searched first.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent

#: card kinds and the folder (relative to a card root) that holds them
CARD_FOLDERS = {
    "methods": "methods",
    "datasets": "datasets",
    "tables": "results/specs",
}

_extra_card_roots: list[Path] = []


def checkout_root() -> Path | None:
    """The source checkout this package runs from, or None for an installed wheel."""
    root = PACKAGE_DIR.parent
    if (root / "pyproject.toml").is_file() and (root / "methods").is_dir():
        return root
    return None


def add_card_root(path: str | os.PathLike) -> None:
    """Search ``path`` (laid out like a checkout) for cards before the built-in ones."""
    p = Path(path).expanduser().resolve()
    if p not in _extra_card_roots:
        _extra_card_roots.insert(0, p)


def remove_card_root(path: str | os.PathLike) -> None:
    """Undo :func:`add_card_root` (a command's ``--cards`` ends with the command)."""
    p = Path(path).expanduser().resolve()
    if p in _extra_card_roots:
        _extra_card_roots.remove(p)


def card_roots() -> list[Path]:
    """Card roots, first match wins: ``--cards``, ``PRBENCH_CARDS``, the checkout, the wheel."""
    roots = list(_extra_card_roots)
    for part in os.environ.get("PRBENCH_CARDS", "").split(os.pathsep):
        if part:
            roots.append(Path(part).expanduser().resolve())
    co = checkout_root()
    if co is not None:
        roots.append(co)
    packaged = PACKAGE_DIR / "_cards"
    if packaged.is_dir():
        roots.append(packaged)
    return roots


def card_dirs(kind: str) -> list[Path]:
    """Existing folders holding cards of ``kind`` ('methods', 'datasets', 'tables')."""
    sub = CARD_FOLDERS[kind]
    return [r / sub for r in card_roots() if (r / sub).is_dir()]


def data_home() -> Path:
    """prbench's own data folder: ``PRBENCH_HOME``, else ``datasets/data`` of a checkout, else
    ``~/.cache/prbench``. The synthetic stand-in and prepared query files live here."""
    env = os.environ.get("PRBENCH_HOME")
    if env:
        return Path(env).expanduser().resolve()
    co = checkout_root()
    if co is not None:
        return co / "datasets" / "data"
    return Path.home() / ".cache" / "prbench"


def default_results_dir() -> Path:
    """``PRBENCH_RESULTS``, else ``results/`` of a checkout, else ``./results``."""
    env = os.environ.get("PRBENCH_RESULTS")
    if env:
        return Path(env).expanduser().resolve()
    co = checkout_root()
    if co is not None:
        return co / "results"
    return Path.cwd() / "results"


def existing_ancestor(path: str | os.PathLike) -> Path:
    """``path`` itself if it exists, else the nearest folder above it that does: where a folder
    about to be made would be made (its permissions, its free space)."""
    here = Path(path)
    while not here.exists() and here != here.parent:
        here = here.parent
    return here
