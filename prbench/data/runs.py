"""Where the benchmark tree is and which of its runs a dataset card selects.

:func:`find_data_root` finds the ``benchmark_datasets`` folder (``--data-root``,
``$PRBENCH_DATA_ROOT`` or the data home) and says how to get the real benchmark when it is not
there. Runs are chosen **by name** from the dataset cards (``datasets/*.yaml``), never by position
in a directory listing as the official scripts do; :func:`official_selection_warning` says when the
official scripts' positional selection would pick other runs on a given tree. This module does not
import torch.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Mapping

from ..errors import PrbenchError
from .files import _names

#: the folder the official scripts call ``benchmark_datasets``
ROOT_NAME = "benchmark_datasets"
SPLITS = ("train", "test")

#: where the real benchmark can be downloaded (reference §1.3)
DOWNLOAD_LINKS = (
    "PointNetVLAD README, benchmark folder: https://drive.google.com/open?id=1Wn1Lvvk0oAkwOUwR0R6apbrekdXAUg7D",
    "PointNetVLAD README, zip for set-up: https://drive.google.com/open?id=1rflmyfZ1v9cGGH0RL4qXRrKhg-8A-U9q",
    "MinkLoc3D README, alternative: https://drive.google.com/file/d/1-1HA9Etw2PpZ8zHd3cjrfiZa8xzbp41J",
)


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
    from ..catalog import load_card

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
